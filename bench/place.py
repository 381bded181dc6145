"""``vnav bench place``: how often the causal tracker knows the place, on the development sets, which of
its parts earn their place, how well its confidence is calibrated, and what a second experience buys.

Sets (causal: each query sees only the frames before it):

- ``nordland``: Nordland summer references, winter queries, 1,200 places; correct within 2 frames. Run
  from the route's start (what a robot on a mission, or a run along its references, knows) and from an
  unknown start (a global search first). The first 17 summer frames are black (the camera saw nothing),
  so from an unknown start those 17 winter frames cannot be placed by anyone: at most 98.6%.
- ``gardens``: Gardens Point, night references, day queries, 10 places; correct within 1.
- ``sim``: the shipped office map (taught under lighting seed 0) against repeat runs of the tour rendered
  under other lighting (``--sim-lightings``), a weaving robot and odometry with a scale error; correct
  within one reference (and within two, reported too). Frames turning at a node (on no link) do not count.

Ablation: the full tracker, then each part off in turn (``TrackerParams`` switches and the
representation): the representation (raw SSD instead of lcn), the shift search, the sequence (each frame
alone within the causal window), the motion prior (no expected advance), the blank rule (featureless
references are no evidence), and on the simulator odometry (the default advance instead).

Calibration: the confidence the tracker reports against how often it is right, in bins, over all sets;
the calibration it ships (``appearance.CONFIDENCE_CALIBRATION``) fitted on all sets, and leave-one-out
(fitted on two, scored on the third).

Experiences (``--experiences``): a teach of the office in daylight lighting, a repeat run at night added
as a second experience (``refset.add_experience``, as ``vnav map update`` does), then a third run at
night, matched with one experience and with two.

Progress goes to stderr; ``--json`` prints one JSON object on stdout.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from vnav.common import appearance as ap
from vnav.common.matching import default_map, read_images, single_thread_blas
from vnav.tools.cli import progress

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

# Other lighting for the simulated repeat runs (the map was taught under RenderSettings(seed=0)).
SIM_LIGHTINGS = {
    "dim": dict(seed=5, exposure=0.8, lights_off=0.15, noise_sigma=3.0),
    "bright": dict(seed=7, exposure=1.25, lights_off=0.1, noise_sigma=2.5),
}


def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object (progress goes to stderr)")
    p.add_argument("--data", default=str(DATA), help="the development sets (default ../shared/data)")
    p.add_argument("--no-ablation", action="store_true", help="the full tracker only")
    p.add_argument("--experiences", action="store_true", help="also the day/night experiences measurement")
    p.add_argument("--sim-lightings", default=",".join(SIM_LIGHTINGS), help="simulated repeat lightings")


@dataclasses.dataclass
class DevSet:
    """References (one or more links) and a causal run of queries, each with its truth."""

    name: str
    links: list  # (name, images, positions or None)
    queries: np.ndarray  # (n, h, w) uint8
    odom: list  # per query: distance since the previous one (None: no odometry)
    truth: list  # per query: (link, index) or None (not on a link: not scored)
    tol: int
    start: bool = True  # the run starts at the first reference of the first link
    turn: list | None = None  # per query: heading change since the previous one, rad (None: not known)


def nordland(data: Path) -> DevSet:
    d = data / "nordland-64x32"
    _, refs = read_images(d / "summer")
    _, q = read_images(d / "winter")
    return DevSet("nordland", [("refs", refs, None)], q, [None] * len(q), [("refs", i) for i in range(len(q))], 2)


def gardens(data: Path) -> DevSet:
    d = data / "gardenspoint-sample"
    _, refs = read_images(d / "ref")
    _, q = read_images(d / "query")
    return DevSet("gardens", [("refs", refs, None)], q, [None] * len(q), [("refs", i) for i in range(len(q))], 1)


def office_links(folder: Path | None = None, experience: str | None = None):
    from vnav.common import refset
    from vnav.common.topomap import load_map

    folder = folder or default_map()
    topo = load_map(folder)
    lib = refset.load(folder)
    sets = {n: s for n, s in lib.sets.items()}
    return topo, [(lk.refs, sets[lk.refs].images, sets[lk.refs].positions) for lk in topo.tour_links()]


def sim_run(name: str, light: dict, links, seed: int = 1, topo=None) -> DevSet:
    from vnav.common import teach_run
    from vnav.common.render import RenderSettings
    from vnav.common.world import default_floor

    pos = {n: p for n, _, p in links}
    imgs, odom, truth, turn = [], [], [], []
    for f in teach_run.render_route_run(topo, default_floor(), RenderSettings(**light), seed=seed, wobble_m=0.1):
        imgs.append(f.image)
        odom.append(f.odom_m)
        turn.append(f.turn_rad)
        truth.append((f.link, int(np.argmin(np.abs(pos[f.link] - f.s)))) if f.link else None)
    return DevSet(name, links, np.stack(imgs), odom, truth, 1, turn=turn)


def track(ds: DevSet, rep: ap.Representation, params: ap.TrackerParams, start: bool | None = None):
    """Run the tracker causally over the set -> per query (link, index, confidence, raw mass), or None."""
    enc = ap.Encoder(rep)
    db = ap.Database.build(enc, ds.links)
    qd = enc.encode_queries(ds.queries)
    tr = ap.PlaceTracker(db, params)
    if ds.start if start is None else start:
        tr.start_at(0)
    out = []
    turn = ds.turn if ds.turn is not None else [0.0] * len(ds.odom)
    for q, o, b, t in zip(qd, ds.odom, ap.blank_images(ds.queries), turn, strict=True):
        e = tr.update(q, o, bool(b), t)
        out.append((e.link, e.index, e.confidence, e.mass))
    return out


def score(ds: DevSet, est, tol: int | None = None) -> tuple[float, np.ndarray]:
    """Share of scored queries placed within ``tol`` (default the set's), and per scored query right/wrong."""
    tol = ds.tol if tol is None else tol
    ok = [e[0] == t[0] and abs(e[1] - t[1]) <= tol for e, t in zip(est, ds.truth, strict=True) if t is not None]
    ok = np.array(ok, bool)
    return float(ok.mean()), ok


def params_for(ds: DevSet, **over) -> ap.TrackerParams:
    # Offline sets: one query per reference. The simulator's run has odometry; its default advance (the
    # matcher process's) only matters with odometry off.
    base = dict(advance=1.0) if ds.odom[0] is None else dict(advance=0.05)
    base.update(over)
    return ap.TrackerParams(**base)


ABLATIONS = {
    "full": ({}, None),
    "representation off (raw ssd)": ({}, "ssd"),
    "shift search off": ({}, "noshift"),
    "sequence off": (dict(sequence=False), None),
    "motion prior off": (dict(motion=False), None),
    "blank rule off": (dict(blank_rule=False), None),
    "adaptive window off (fixed 24 ahead)": (dict(window_growth=0.0), None),
    "alias rule off (look-alikes count as evidence)": (dict(alias_rule=False), None),
    "evidence per distance off (every frame in full)": (dict(evidence_m=0.0), None),
    "turns not counted as new views (distance only)": (dict(evidence_rad=0.0), None),
    "handover off (a next link's start via the global search)": (dict(handover=False), None),
}


def _rep(which: str | None) -> ap.Representation:
    rep = ap.representation(ap.DEFAULT_REPRESENTATION)
    if which == "ssd":
        return ap.representation("ssd")
    if which == "noshift":
        return dataclasses.replace(rep, shift=0.0)
    return rep


def calibration_table(conf: np.ndarray, ok: np.ndarray, edges=(0, 0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 1.0001)):
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (conf >= lo) & (conf < hi)
        if m.any():
            rows.append(
                {
                    "bin": f"{lo:.2f}-{min(hi, 1):.2f}",
                    "n": int(m.sum()),
                    "mean_confidence": round(float(conf[m].mean()), 3),
                    "accuracy": round(float(ok[m].mean()), 3),
                }
            )
    ece = sum(r["n"] * abs(r["mean_confidence"] - r["accuracy"]) for r in rows) / max(1, len(conf))
    return rows, round(float(ece), 4)


def measure(args) -> dict:
    data = Path(args.data)
    out: dict = {"load_average": [round(x, 2) for x in __import__("os").getloadavg()]}
    sets: list[DevSet] = []
    if (data / "nordland-64x32").is_dir():
        sets.append(nordland(data))
    if (data / "gardenspoint-sample").is_dir():
        sets.append(gardens(data))
    topo, links = office_links()
    for name in [n for n in args.sim_lightings.split(",") if n]:
        progress(f"rendering the simulated repeat run under {name} lighting")
        sets.append(sim_run(f"sim-{name}", SIM_LIGHTINGS[name], links, topo=topo))
    acc: dict = {}
    pooled = {}
    for ds in sets:
        progress(f"{ds.name}: {len(ds.queries)} queries")
        t0 = time.perf_counter()
        est = track(ds, _rep(None), params_for(ds))
        a, ok = score(ds, est)
        row = {"within_tol": round(a, 4), "tol": ds.tol, "queries": int(len(ok))}
        row["ms_per_query"] = round(1000 * (time.perf_counter() - t0) / len(ds.queries), 2)
        if ds.name.startswith("sim"):
            row["within_2"] = round(score(ds, est, 2)[0], 4)
        if ds.name == "nordland":
            cold = track(ds, _rep(None), params_for(ds), start=False)
            a_cold, ok_cold = score(ds, cold)
            row["unknown_start"] = round(a_cold, 4)
            # the calibration pools this run too: a search from nowhere is where confidence is low
            pooled["nordland-unknown-start"] = (np.array([e[2] for e in cold]), ok_cold, np.array([e[3] for e in cold]))
        pf = per_frame(ds)
        row["per_frame"] = round(pf, 4)
        acc[ds.name] = row
        pooled[ds.name] = (
            np.array([e[2] for e, t in zip(est, ds.truth, strict=True) if t is not None]),
            ok,
            np.array([e[3] for e, t in zip(est, ds.truth, strict=True) if t is not None]),
        )
    out["accuracy"] = acc
    if not args.no_ablation:
        abl: dict = {}
        for label, (over, rep) in ABLATIONS.items():
            progress(f"ablation: {label}")
            abl[label] = {ds.name: round(score(ds, track(ds, _rep(rep), params_for(ds, **over)))[0], 4) for ds in sets}
        for ds in [d for d in sets if d.odom[0] is not None]:
            blind = dataclasses.replace(ds, odom=[None] * len(ds.odom))
            abl.setdefault("odometry off (default advance)", {})[ds.name] = round(
                score(blind, track(blind, _rep(None), params_for(ds)))[0], 4
            )
        out["ablation"] = abl
    out["calibration"] = calibration(pooled)
    if args.experiences:
        out["experiences"] = experiences(topo)
    return out


def per_frame(ds: DevSet) -> float:
    """The same representation, each query alone against every reference (no causality)."""
    enc = ap.Encoder(_rep(None))
    db = ap.Database.build(enc, ds.links)
    est = []
    for q in enc.encode_queries(ds.queries):
        d, _ = db.standardised(q)
        link, i = db.locate(int(np.argmin(d)))
        est.append((link, i, 0.0, 0.0))
    return score(ds, est)[0]


def calibration(pooled: dict) -> dict:
    """The shipped confidence against accuracy, pooled; and the fit, leave-one-out."""
    conf = np.concatenate([c for c, _, _ in pooled.values()])
    ok = np.concatenate([k for _, k, _ in pooled.values()])
    rows, ece = calibration_table(conf, ok)
    out = {"shipped": {"table": rows, "expected_calibration_error": ece}}
    raw_rows, raw_ece = calibration_table(np.concatenate([m for _, _, m in pooled.values()]), ok)
    out["raw_mass"] = {"table": raw_rows, "expected_calibration_error": raw_ece}
    fit_all = ap.fit_calibration(np.concatenate([m for _, _, m in pooled.values()]), ok)
    out["fitted_on_all"] = [[round(a, 3), round(b, 3)] for a, b in fit_all]
    loo = {}
    groups = {
        "nordland": ["nordland", "nordland-unknown-start"],
        "gardens": ["gardens"],
        "sim": [n for n in pooled if n.startswith("sim")],
    }
    for held, names in groups.items():
        names = [n for n in names if n in pooled]
        rest = [n for n in pooled if n not in names]
        if not names or not rest:
            continue
        table = ap.fit_calibration(
            np.concatenate([pooled[n][2] for n in rest]), np.concatenate([pooled[n][1] for n in rest])
        )
        m = np.concatenate([pooled[n][2] for n in names])
        k = np.concatenate([pooled[n][1] for n in names])
        rows, ece = calibration_table(ap.calibrate(m, table), k)
        loo[held] = {"table": rows, "expected_calibration_error": ece}
    out["leave_one_out"] = loo
    return out


def _route_run_as_teach_links(frames):
    """A driven repeat run's frames per link, positions from its own odometry (what the robot knows)."""
    from vnav.common.teach_run import TeachLink

    out, cur, imgs, pos, d = [], None, [], [], 0.0
    for f in [*frames, None]:
        name = f.link if f is not None else None
        if name != cur and cur:
            out.append(TeachLink(cur, np.stack(imgs), np.array(pos), pos[-1]))
        if name != cur:
            cur, imgs, pos, d = name, [], [], 0.0
        if f is not None and name:
            d += f.odom_m if imgs else 0.0
            imgs.append(f.image)
            pos.append(d)
    return out


def experiences(topo) -> dict:
    """Teach in daylight, a driven repeat at night added as a second experience (after the same check as
    ``vnav map update``), then a third night run matched with one experience and with two."""
    from vnav.common import refset, teach_run
    from vnav.common.matching import ExperienceTracker, align_views, build_layers, run_matches
    from vnav.common.render import RenderSettings
    from vnav.common.world import default_floor
    from vnav.tools.map_build import LIGHTINGS

    floor = default_floor()
    progress("experiences: teaching the office in daylight")
    day = teach_run.render_teach_run(topo, floor, RenderSettings(seed=0, **LIGHTINGS["day"]))
    one = teach_run.build_library(day, "appearance", "day teach")
    night = dict(seed=3, **LIGHTINGS["night"])  # the same lamps on (seed) on every night
    progress("experiences: a repeat run at night")
    rep = list(teach_run.render_route_run(topo, floor, RenderSettings(**night), seed=11, wobble_m=0.1))
    links = _route_run_as_teach_links(rep)
    matched = run_matches(one, links)
    new = teach_run.build_library(links, "appearance", "night repeat")
    stamped = [
        align_views(one.sets[x.name], refset.RefSet(**{**x.__dict__, "experience": "night1", "lighting": "night"}))
        for x in new.sets.values()
    ]
    two = refset.add_experience(one, stamped)
    progress("experiences: a third run at night, with one experience and with two")
    third = list(teach_run.render_route_run(topo, floor, RenderSettings(**night), seed=12, wobble_m=0.1))
    order = [lk.refs for lk in topo.tour_links()]
    out = {"repeat_matched": {n: round(v, 3) for n, v in matched.items()}, "references": {}}
    for label, lib in (("one experience (day)", one), ("two experiences (day + night)", two)):
        enc, layers = build_layers(lib, order=order)
        # answers in the first experience's index space (the map's references, what the mission reads)
        tracker = ExperienceTracker(layers, ap.TrackerParams(advance=0.05), {n: lib.sets[n].positions for n in order})
        tracker.start_at(0)
        errs, own_errs, within1, exact, chose = [], [], [], [], {}
        for f in third:
            e = tracker.update(enc.encode_query(f.image), f.odom_m, bool(ap.blank_images(f.image[None])[0]), f.turn_rad)
            if not f.link:
                continue
            x = tracker.chosen[3].get(e.link, tracker.chosen[0])
            chose[x] = chose.get(x, 0) + 1
            if e.link != f.link:
                errs.append(np.inf)
                own_errs.append(np.inf)
                within1.append(False)
                exact.append(False)
                continue
            pos = lib.sets[e.link].positions  # the first (day) experience's, the same for both maps
            true = int(np.argmin(np.abs(pos - f.s)))
            errs.append(abs(float(pos[e.index]) - f.s))
            own_errs.append(abs(float(tracker.chosen[1].positions[e.row]) - f.s))
            within1.append(abs(e.index - true) <= 1)
            exact.append(e.index == true)
        errs = np.array(errs)
        out[label] = {
            "within_1_reference": round(float(np.mean(within1)), 4),
            "nearest_reference": round(float(np.mean(exact)), 4),
            "within_0.5_m": round(float(np.mean(errs <= 0.5)), 4),
            "within_0.25_m": round(float(np.mean(errs <= 0.25)), 4),
            "median_error_m": round(float(np.median(errs)), 3),
            "median_error_m_own_experience": round(float(np.median(own_errs)), 3),
            "frames_by_experience": chose,
        }
        out["references"][label] = sum(len(r) for n in lib.sets for r in lib.experiences_of(n))
    return out


def run(args) -> int:
    with single_thread_blas():
        out = measure(args)
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=1))
    return 0
