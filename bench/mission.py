"""``vnav bench mission``: closed-loop tours of the simulated office (``vnav demo``, ``tools/demo.py``).

``--runs N`` tours with different seeds (each its own office, taught first), start offsets (up to
``--max-offset`` m) and headings (up to ``--max-heading`` degrees); it reports completion, lateral error,
wall contacts, the place-correct ratio and wall time against the targets. A line of progress per tour on
stderr; the result, JSON, on stdout (``--json`` adds every tour's row).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from vnav.common import camera_model as cm
from vnav.common import topics, vp_truth
from vnav.common.errors import VnavError
from vnav.tools.cli import positive_int, progress
from vnav.tools.demo import DemoOptions, run_demo

ROW = (
    "success",
    "rms_lateral_m",
    "max_abs_lateral_m",
    "rms_lateral_all_m",
    "wall_contacts",
    "wall_s",
    "sim_duration_s",
    "path_length_m",
    "frames",
    "vp_valid_ratio",
    "place_correct_ratio",
    "nodes_visited",
    "nodes_confirmed_by",  # issue 14: "image" or "odometry" per node
    "nodes_confirmed_how",  # ... and by what: "node-view", "after-view", "reference", "end-view", "odometry"
    "error",
    "vp_valid_mid_ratio",
    "vp_mid_frames",
    "corner_offset_m",
    "lateral_by_phase",
)

# The phases of a corridor that the lateral error is split into (bench figures, not targets): the first
# AFTER_TURN_M metres of each corridor after a turn (converging from where the stop at the node left it),
# the last END_ZONE_M (the mission's end zone: the servo steers on its track) and, within either, the frames
# with no valid VP for a second (blind: on odometry alone); the rest is mid-corridor.
AFTER_TURN_M = 3.0
END_ZONE_M = 4.5
PHASES = ("after_turn", "mid", "end", "blind")


def vp_figures(recording_files, floor) -> dict:
    """From a tour's recording: the share of frames more than 4 m from either end of their corridor that
    gave a valid VP (target 0.95), and each valid VP's x error against the true one (the simulator's true
    pose through the camera model, common/vp_truth.py) with its sigma, for the calibration table."""
    from vnav.common.run_summary import load

    run = load(recording_files, recover=True)
    poses = {m.frame_seq: m for _, m in run.get(topics.SIM_POSE)}
    cam = cm.CameraModel()
    mid = mid_valid = 0
    errors, sigmas = [], []
    for _, m in run.get(topics.VISION_VP):
        pose = poses.get(m.image_seq)
        if pose is None:
            continue
        t = vp_truth.true_vp(cam.with_size(m.width, m.height), floor, pose.x, pose.y, pose.theta)
        if vp_truth.in_mid_corridor(t):
            mid += 1
            mid_valid += bool(m.valid)
        if m.valid and t is not None:
            errors.append(m.x_v - t.x)
            sigmas.append(m.sigma)
    # where each corridor after the first starts, off its centre line: the along-track error of the stop
    # at the node before it (the turn in place makes it lateral), which no VP can undo before metres
    first: dict = {}
    for _, pose in run.get(topics.SIM_POSE):
        first.setdefault(pose.corridor, pose.lateral)
    starts = [v for k, v in first.items() if k and k != next(iter(first), None)]
    return {
        "lateral_by_phase": lateral_by_phase(run, floor),
        "corner_offset_m": round(float(np.mean(starts)), 4) if starts else None,
        "vp_valid_mid_ratio": round(mid_valid / mid, 4) if mid else None,
        "vp_mid_frames": mid,
        "errors": errors,
        "sigmas": sigmas,
    }


def lateral_by_phase(run, floor) -> dict:
    """RMS lateral error (m) by phase of its corridor (``PHASES``), over the frames that the tour's RMS
    figure counts (from the first within 5 cm of the centre line on, common/tour_metrics.py)."""
    valid_t = {m.image_seq: bool(m.valid) for _, m in run.get(topics.VISION_VP)}
    poses = [m for _, m in run.get(topics.SIM_POSE)]
    settled = [i for i, m in enumerate(poses) if abs(m.lateral) <= 0.05]
    start_s: dict = {}
    first_corridor = poses[0].corridor if poses else ""
    last_valid = None
    sq: dict = {k: [] for k in PHASES}
    for i, m in enumerate(poses):
        if valid_t.get(m.frame_seq):
            last_valid = m.sim_time_s
        if not m.corridor or not settled or i < settled[0]:
            continue
        c = floor.corridor(m.corridor)
        s, _ = c.to_local(m.x, m.y)
        s0 = start_s.setdefault(m.corridor, s)
        if last_valid is None or m.sim_time_s - last_valid > 1.0:
            phase = "blind"
        elif m.corridor != first_corridor and s - s0 < AFTER_TURN_M:
            phase = "after_turn"
        elif s > c.length - END_ZONE_M:
            phase = "end"
        else:
            phase = "mid"
        sq[phase].append(m.lateral**2)
    return {k: (round(float(np.sqrt(np.mean(v))), 4) if v else None) for k, v in sq.items()}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=positive_int, default=20, help="how many tours (default 20)")
    p.add_argument("--json", action="store_true", help="print every tour's row too")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw of seeds, offsets and headings")
    p.add_argument("--out", default=None, help="keep each run's output here (default: a temporary folder)")
    p.add_argument("--max-offset", type=float, default=0.4, help="metres")
    p.add_argument("--max-heading", type=float, default=15.0, help="degrees")
    p.add_argument(
        "--world-level",
        default="realistic",
        help="the simulated world (common/render.py WORLD_LEVELS; default realistic)",
    )


def teach_map(out: Path, seed: int, level: str) -> Path:
    """The office map taught in the world the tour drives in: the floor of look ``seed`` at world ``level``,
    rendered along each link (as ``vnav map build --render`` does for the plain world), into ``out/map``;
    its floor file (``out/floor.json``) carries the seed, so the demo takes the map as taught for it."""
    from vnav.common import refset
    from vnav.common.render import world_level
    from vnav.common.teach_run import (
        DEFAULT_MAX_SPACING,
        DEFAULT_MIN_SPACING,
        DEFAULT_THRESHOLD,
        build_library,
        render_teach_run,
    )
    from vnav.common.topomap import load_map
    from vnav.common.world import DEFAULT_FLOOR, load_floor
    from vnav.tools.demo import DEFAULT_MAP

    out.mkdir(parents=True, exist_ok=True)
    floor_file = out / "floor.json"
    data = json.loads(DEFAULT_FLOOR.read_text())
    data["seed"] = seed
    floor_file.write_text(json.dumps(data))
    d = out / "map"
    d.mkdir(exist_ok=True)
    m = json.loads((DEFAULT_MAP / "map.json").read_text())
    m["floor"] = str(floor_file)
    (d / "map.json").write_text(json.dumps(m))
    topo = load_map(d)
    features, settings = world_level(level, seed=0)
    floor = load_floor(floor_file, features=features)
    links = render_teach_run(topo, floor, settings, step_m=0.05)
    lib = build_library(
        links,
        "appearance",
        f"rendered along the office at world level {level} (look seed {seed})",
        threshold=DEFAULT_THRESHOLD,
        min_spacing_m=DEFAULT_MIN_SPACING,
        max_spacing_m=DEFAULT_MAX_SPACING,
    )
    refset.save(d, lib)
    from vnav.common.teach_run import node_views_from_links
    from vnav.common.topomap import save_node_views

    save_node_views(d, node_views_from_links(topo, links))  # issue 14: the nodes' own views
    return d


def one_tour(i: int, args, rng, base: Path) -> dict:
    seed = int(rng.integers(1, 10**6))
    offset = float(rng.uniform(-args.max_offset, args.max_offset))
    heading = float(rng.uniform(-args.max_heading, args.max_heading))
    out = base / f"run{i:02d}"
    opts = DemoOptions(
        seed=seed,
        world_level=args.world_level,
        out=out,
        start_offset=round(offset, 3),
        start_heading=round(heading, 2),
        report=False,
    )
    t0 = time.monotonic()
    try:
        if args.world_level != "plain":  # the demo teaches the plain world: teach the world driven in
            opts.map = teach_map(out / "taught", seed, args.world_level)
        s = run_demo(opts, quiet=True)
    except VnavError as e:
        s = {"success": False, "error": str(e), "wall_s": round(time.monotonic() - t0, 2)}
    errors: list = []
    if opts.out.is_dir():
        try:
            from vnav.common.world import default_floor

            vp = vp_figures(sorted(opts.out.glob("recording*.mcap")), default_floor())  # geometry only
            s.update(
                vp_valid_mid_ratio=vp["vp_valid_mid_ratio"],
                vp_mid_frames=vp["vp_mid_frames"],
                corner_offset_m=vp["corner_offset_m"],
                lateral_by_phase=vp["lateral_by_phase"],
            )
            errors = list(zip(vp["errors"], vp["sigmas"], strict=True))
        except (OSError, VnavError, ValueError) as e:
            progress(f"run {i + 1}: no VP figures ({e})")
    row = {k: s.get(k) for k in ROW}
    row["_vp_errors"] = errors
    row.update(seed=seed, start_offset_m=opts.start_offset, start_heading_deg=opts.start_heading)
    progress(
        f"run {i + 1}/{args.runs}: seed {seed} offset {offset:+.2f} m heading {heading:+.1f} deg: "
        f"{'ok' if row['success'] else 'FAILED'} rms {row['rms_lateral_m']} m "
        f"contacts {row['wall_contacts']} wall {row['wall_s']} s mid-corridor valid VPs {row['vp_valid_mid_ratio']}"
    )
    return row


def run(args) -> int:
    rng = np.random.default_rng(args.seed)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vnav-bench-mission-"))
    try:
        runs = [one_tour(i, args, rng, base) for i in range(args.runs)]
    finally:
        if not args.out:
            shutil.rmtree(base, ignore_errors=True)

    def stat(key, fn):
        vals = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
        return round(float(fn(vals)), 4) if vals else None

    completed = sum(bool(r["success"]) for r in runs)
    pairs = [e for r in runs for e in r.pop("_vp_errors")]
    result = {
        "runs": len(runs),
        "world_level": args.world_level,
        "completed": completed,
        "completion_ratio": round(completed / len(runs), 4),
        "rms_lateral_m_mean": stat("rms_lateral_m", np.mean),
        "rms_lateral_m_max": stat("rms_lateral_m", np.max),
        "max_abs_lateral_m_max": stat("max_abs_lateral_m", np.max),
        "runs_with_wall_contact": sum(1 for r in runs if (r.get("wall_contacts") or 0) > 0),
        "wall_s_median": stat("wall_s", np.median),
        "wall_s_max": stat("wall_s", np.max),
        "sim_duration_s_median": stat("sim_duration_s", np.median),
        "vp_valid_ratio_min": stat("vp_valid_ratio", np.min),
        "vp_valid_mid_ratio_min": stat("vp_valid_mid_ratio", np.min),
        "vp_valid_mid_ratio_mean": stat("vp_valid_mid_ratio", np.mean),
        "corner_offset_m_mean": stat("corner_offset_m", np.mean),
        # RMS lateral error by phase of the corridor (PHASES): mean over the runs, and the worst run's
        "lateral_by_phase_m": _by_phase(runs),
        # sigma against the true VP over every valid frame of every tour (common/vp_truth.py)
        "vp_sigma_calibration": vp_truth.calibration([e for e, _ in pairs], [s for _, s in pairs]),
        "place_correct_ratio_min": stat("place_correct_ratio", np.min),
        # issue 14: the share of nodes confirmed by image, over all runs and in the worst run
        "nodes_by_image_ratio": _by_image(sum((r.get("nodes_confirmed_by") or [] for r in runs), [])),
        "nodes_by_image_ratio_min": min(_by_image(r.get("nodes_confirmed_by") or []) or 0.0 for r in runs),
        # ... by the nodes' own stored views (before or after the turn; the rest by the last references)
        "nodes_by_node_view_ratio": _by_node_view(sum((r.get("nodes_confirmed_how") or [] for r in runs), [])),
        "targets": {
            "completion": "every run",
            "rms_lateral_m": "mean <= 0.03, every run <= 0.05",
            "vp_valid_mid_ratio": ">= 0.95 (more than 4 m from either end)",
            "wall_contacts": 0,
            "wall_s": "<= 60 on 2 cores",
        },
        "cpus": os.cpu_count(),
    }
    if args.json:
        result["per_run"] = runs
    print(json.dumps(result, indent=2))
    return 0 if completed == len(runs) else 1


def _by_image(how: list) -> float | None:
    """Issue 14: the share of "image" among the nodes' confirmations."""
    return round(how.count("image") / len(how), 4) if how else None


def _by_node_view(how: list) -> float | None:
    """Issue 14: the share of nodes confirmed by their stored views (before or after the turn)."""
    return round(sum(h in ("node-view", "after-view") for h in how) / len(how), 4) if how else None


def _by_phase(runs: list) -> dict:
    out = {}
    for k in PHASES:
        vals = [(r.get("lateral_by_phase") or {}).get(k) for r in runs]
        vals = [v for v in vals if v is not None]
        out[k] = {"mean": round(float(np.mean(vals)), 4), "max": round(float(np.max(vals)), 4)} if vals else None
    return out
