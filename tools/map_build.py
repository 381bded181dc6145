"""``vnav map build|update|experiences --map FOLDER``: a route's reference sets from teach runs.

- ``build (--run RUN | --render)``: ``--run RUN`` reads a teach run (``vnav teach``); ``--render`` makes one
  by rendering the map's floor along each link's corridor centre line (simulator only). Each link's
  references are selected (``--select appearance|spacing``, ``common/reference_selection.py``) and
  written to ``FOLDER/refs/`` (``common/refset.py``), replacing what was there; each node's own views (the
  last metre before it, the first metre after it: ``common/node_views.py``) to ``FOLDER/nodes/``.
- ``update (--run RUN | --render) --experience NAME [--lighting TEXT] [--date DATE]``: the run is first
  matched against the map's references (every link of it must match on at least ``--min-matched`` of its
  frames: the same route, not another floor), then its references are selected as for ``build`` and added
  to each link as a further *experience*; the matcher picks per frame the experience that matches best.
- ``experiences [--prune NAME ...] [--keep N]``: lists each link's experiences (name, lighting, date,
  references); ``--prune`` removes the named ones, ``--keep N`` all but each link's N newest.

Progress goes to stderr; stdout gets one JSON line.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
from pathlib import Path

from vnav.common import refset
from vnav.common.appearance import DEFAULT_REPRESENTATION
from vnav.common.errors import VnavError
from vnav.common.matching import MIN_MATCHED, align_views, run_matches
from vnav.common.teach_run import (
    DEFAULT_MAX_SPACING,
    DEFAULT_MIN_SPACING,
    DEFAULT_THRESHOLD,
    build_library,
    load_run,
    node_views_from_links,
    render_teach_run,
)
from vnav.common.topomap import load_map, save_node_views
from vnav.common.world import floor_path
from vnav.tools.cli import progress

# Lighting presets for --render (the simulator's RenderSettings): a daylit floor and one at night.
LIGHTINGS = {
    "day": dict(ambient=0.9, exposure=1.1, lights_off=0.05),
    "night": dict(ambient=0.12, exposure=0.75, lights_off=0.35, noise_sigma=4.0),
}


def add_arguments(p) -> None:
    p.add_argument(
        "action",
        choices=["build", "update", "experiences"],
        help="build: select references and write FOLDER/refs/; update: add a run as a new experience; "
        "experiences: list (and prune) them",
    )
    p.add_argument("--map", required=True, help="route map folder (holding map.json); refs/ is written into it")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--run", help="teach-run folder (from vnav teach)")
    src.add_argument(
        "--render",
        action="store_true",
        help="make the teach run by rendering the map's floor along each link (simulator only)",
    )
    p.add_argument("--select", choices=["appearance", "spacing"], default="appearance")
    p.add_argument(
        "--threshold",
        type=float,
        default=DEFAULT_THRESHOLD,
        help="appearance: largest change (lcn distance) a frame may have from its nearer reference",
    )
    p.add_argument("--spacing", type=float, default=1.0, help="spacing: metres between references")
    p.add_argument("--min-spacing", type=float, default=DEFAULT_MIN_SPACING)
    p.add_argument("--max-spacing", type=float, default=DEFAULT_MAX_SPACING)
    p.add_argument("--seed", type=int, default=0, help="--render: lighting seed of the rendered teach run")
    p.add_argument("--lighting-preset", choices=sorted(LIGHTINGS), help="--render: daylight or night lighting")
    p.add_argument(
        "--floor-seed",
        type=int,
        default=None,
        help="--render: the floor's look (doors, posters) as 'vnav run sim --seed' draws it; "
        "default: the floor file's own seed",
    )
    p.add_argument("--step", type=float, default=0.05, help="--render: metres between rendered frames")
    p.add_argument(
        "--world-level",
        choices=("plain", "realistic"),
        default="plain",
        help="--render: the simulated office's level, as 'vnav run sim --world-level' draws it (docs/simulator.md)",
    )
    p.add_argument("--experience", help="update: the new experience's name (letters, digits, '_', '-')")
    p.add_argument("--lighting", default="", help="build/update: the run's lighting, free text (e.g. night)")
    p.add_argument("--date", default=None, help="build/update: when it was recorded (default: today)")
    p.add_argument(
        "--min-matched",
        type=float,
        default=MIN_MATCHED,
        help=f"update: share of each link's frames that must match the map (default {MIN_MATCHED})",
    )
    p.add_argument("--prune", nargs="+", default=[], metavar="NAME", help="experiences: remove these")
    p.add_argument("--keep", type=int, default=None, help="experiences: keep each link's N newest")


def _teach_links(args, topo):
    if args.render:
        from vnav.common.render import world_level
        from vnav.common.world import default_floor, load_floor

        features, settings = world_level(args.world_level, args.seed)
        floor = (
            load_floor(floor_path(topo.floor), seed=args.floor_seed, features=features)
            if topo.floor
            else default_floor(args.floor_seed, features)
        )
        light = LIGHTINGS.get(args.lighting_preset or "", {})
        if light:  # a preset's lighting over the level's (dataclasses.replace keeps every other setting)
            settings = dataclasses.replace(settings, **light)
        links = render_teach_run(topo, floor, settings, step_m=args.step, progress=progress)
        source = (
            f"rendered along floor {floor.name!r} (look seed {floor.seed}), lighting seed {args.seed}"
            + (f" ({args.lighting_preset})" if args.lighting_preset else "")
            + f", every {args.step:g} m"
        )
        return links, source
    if not args.run:
        raise VnavError(f"map {args.action}: give --run RUN or --render")
    _, links = load_run(args.run)
    return links, f"teach run {args.run}"


def _select_kw(args) -> dict:
    if args.select == "appearance":
        return dict(threshold=args.threshold, min_spacing_m=args.min_spacing, max_spacing_m=args.max_spacing)
    return dict(spacing_m=args.spacing)


def _stamp(lib: refset.RefLibrary, experience: str, lighting: str, date: str) -> list[refset.RefSet]:
    return [
        refset.RefSet(**{**s.__dict__, "experience": experience, "lighting": lighting, "date": date})
        for s in lib.sets.values()
    ]


def run(args) -> int:
    topo = load_map(args.map)
    date = args.date or datetime.date.today().isoformat()
    if args.action == "experiences":
        return _experiences(args)
    links, source = _teach_links(args, topo)
    if args.action == "build":
        lib = build_library(links, args.select, source, progress=progress, **_select_kw(args))
        lib.check_links([lk.refs for lk in topo.links.values() if lk.refs in lib.sets] or list(lib.sets))
        if args.lighting or args.date:
            lib = refset.RefLibrary.of(_stamp(lib, "", args.lighting, date), source)
        d = refset.save(Path(args.map), lib)
        views = node_views_from_links(topo, links)  # issue 14: each node's own views, beside map.json
        save_node_views(Path(args.map), views, source)
        out = {"refs": str(d), "sets": {n: len(s) for n, s in lib.sets.items()}}
        out["node_views"] = {v.node: len(v) for v in views}
        print(json.dumps({**out, "representation": DEFAULT_REPRESENTATION}))
        return 0
    # update: a new experience, after checking that the run is this route
    if not args.experience:
        raise VnavError("map update: give --experience NAME for the new reference run")
    old = refset.load(Path(args.map))
    progress(f"matching the run against the map's {len(old.experience_names())} experience(s)")
    matched = run_matches(old, links)
    poor = {n: v for n, v in matched.items() if v < args.min_matched}
    if poor:
        n, v = next(iter(poor.items()))
        raise VnavError(
            f"map update: link {n!r} of the run matched the map on {v:.0%} of its frames "
            f"(needs {args.min_matched:.0%}): not this route, or the map is not this floor; nothing written"
        )
    new = build_library(links, args.select, source, progress=progress, **_select_kw(args))
    stamped = [align_views(old.sets[s.name], s) for s in _stamp(new, args.experience, args.lighting, date)]
    lib = refset.add_experience(old, stamped)
    d = refset.save(Path(args.map), lib)
    out = {"refs": str(d), "experience": args.experience, "matched": {n: round(v, 3) for n, v in matched.items()}}
    out["sets"] = {n: len(s) for n, s in new.sets.items()}
    print(json.dumps(out))
    return 0


def _experiences(args) -> int:
    lib = refset.load(Path(args.map))
    removed: list[str] = []
    if args.prune or args.keep is not None:
        lib, removed = refset.prune(lib, args.prune, args.keep)
        refset.save(Path(args.map), lib)
    listing = {
        n: [
            {
                "experience": refset.experience_name(e),
                "lighting": e.lighting,
                "date": e.date,
                "references": len(e),
                "selection": e.selection,
            }
            for e in lib.experiences_of(n)
        ]
        for n in lib.sets
    }
    print(json.dumps({"experiences": listing, "removed": removed}))
    return 0
