"""``vnav bench stops``: where the robot stops at each node, and the matcher's switch lag it depends on.

The mission turns where its position ``s`` reaches a link's last reference; ``s`` is fitted to the moments
the match moves on from reference k-1 to k, taken as the robot at the boundary of their cells. The tracker
moves on a few frames after the robot crossed it (``MissionConfig.switch_lag_s``, docs/mission.md). This
bench measures both from recorded tours (the simulator's true pose of every frame): per tour, the median
lag in seconds (metres past the boundary over odometry's speed, on the recording's clock: the camera's,
the simulator's in lock-step), in frames (over the metres per estimate) and in metres, and the true
along-track error of each stop before a turn (negative: short of the node), which the turn in place makes
the next corridor's lateral offset. ``--from DIR`` reads the tours of ``vnav bench mission --out DIR``;
``--runs N`` drives N tours first (``bench/mission.py``'s tours). The lag a tour would be given is the
median of the *other* tours' (leave-one-out), against its own. JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from vnav.common import refset, topics
from vnav.common.errors import VnavError
from vnav.tools.cli import positive_int, progress


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--from", dest="source", default=None, help="a 'vnav bench mission --out' folder to read")
    p.add_argument("--runs", type=positive_int, default=4, help="tours to drive first (without --from)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draw of tours (as vnav bench mission)")


def tour_figures(run_dir: Path) -> dict:
    """One recorded tour's switch lags and stop errors (its taught map in ``run_dir/taught/map``)."""
    from vnav.common.run_summary import load
    from vnav.common.topomap import load_map
    from vnav.common.world import default_floor

    floor = default_floor()  # geometry only
    mapd = run_dir / "taught" / "map"
    topo, lib = load_map(mapd), refset.load(mapd)
    pos = {n: np.asarray(s.positions, float) for n, s in lib.sets.items()}
    run = load(sorted(run_dir.glob("recording*.mcap")), recover=True)
    poses = run.get(topics.SIM_POSE)
    by_frame = {m.frame_seq: m for _, m in poses}

    def along(p, link):
        c = floor.corridor(p.corridor)
        s, _ = c.to_local(p.x, p.y)
        return s - (c.length - topo.links[link].length_m)

    odom = run.get(topics.ODOM)
    odom_t = np.array([t for t, _ in odom])

    def speed(t):  # odometry's over the second before t, on the recording's (the frames') clock
        i, j = int(np.searchsorted(odom_t, t, "right")) - 1, int(np.searchsorted(odom_t, t - 1.0))
        if i <= j:
            return 0.0
        return (odom[i][1].distance - odom[j][1].distance) / (odom_t[i] - odom_t[j])

    lag_m, lag_frames, lag_s = [], [], []
    seen: list[float] = []  # the true s of each estimate's frame along the current corridor
    corridor, last, cand = None, {}, {}
    for t, e in run.get(topics.PLACE):
        p = by_frame.get(e.image_seq)
        if p is None:
            continue
        if p.corridor != corridor:
            corridor, seen = p.corridor, []
        if p.corridor in pos:
            seen.append(along(p, p.corridor))
        usable = e.state in ("tracking", "relocalised") and e.confidence >= 0.5
        if not usable or e.link != p.corridor or e.link not in pos or len(pos[e.link]) != e.ref_count:
            continue
        k, c = e.ref_index, cand.get(e.link)
        if c is None or c[0] != k:
            cand[e.link] = c = [k, 0, len(seen) - 1, speed(t)]
        c[1] += 1
        if e.link not in last:
            last[e.link] = k
            continue
        if not (k > last[e.link] and k > 0 and c[1] == 2):  # the mission's rule: forward, held twice
            continue
        last[e.link] = k
        z = (pos[e.link][k - 1] + pos[e.link][k]) / 2
        i = c[2]
        past = seen[i] - z
        if not -0.3 < past < 0.5:  # a jump the mission's gate rejects
            continue
        step = (seen[i] - seen[max(0, i - 5)]) / max(1, min(5, i))
        lag_m.append(past)
        if step > 1e-3:
            lag_frames.append(past / step)
        if c[3] > 0.02:
            lag_s.append(past / c[3])
    stops, prev = [], None
    for _, p in poses:
        if prev is not None and p.corridor != prev.corridor and prev.corridor in pos:
            stops.append(round(along(prev, prev.corridor) - float(pos[prev.corridor][-1]), 4))
        if p.corridor:
            prev = p
    return {
        "lag_s": round(float(np.median(lag_s)), 3) if lag_s else None,
        "lag_frames": round(float(np.median(lag_frames)), 3) if lag_frames else None,
        "lag_m": round(float(np.median(lag_m)), 4) if lag_m else None,
        "switches": len(lag_m),
        "stop_errors_m": stops,
    }


def run(args) -> int:
    base = Path(args.source) if args.source else Path(tempfile.mkdtemp(prefix="vnav-bench-stops-"))
    try:
        if not args.source:
            from vnav.bench import mission

            margs = argparse.Namespace(
                runs=args.runs, max_offset=0.4, max_heading=15.0, world_level="realistic", seed=args.seed
            )
            rng = np.random.default_rng(args.seed)
            for i in range(args.runs):
                mission.one_tour(i, margs, rng, base)
        tours = []
        for d in sorted(base.glob("run*")):
            try:
                tours.append({"run": d.name, **tour_figures(d)})
            except (OSError, VnavError, ValueError, KeyError) as e:
                progress(f"{d.name}: not measured ({e})")
    finally:
        if not args.source:
            shutil.rmtree(base, ignore_errors=True)
    lags = [t["lag_s"] for t in tours if t["lag_s"] is not None]
    loo = [float(np.median(lags[:i] + lags[i + 1 :])) for i in range(len(lags))] if len(lags) > 1 else []
    frames = [t["lag_frames"] for t in tours if t["lag_frames"] is not None]
    stops = [s for t in tours for s in t["stop_errors_m"]]
    per_tour_stop = [float(np.mean(t["stop_errors_m"])) for t in tours if t["stop_errors_m"]]
    out = {
        "tours": len(tours),
        "lag_s_median": round(float(np.median(lags)), 3) if lags else None,
        "lag_s_per_tour": lags,
        # the lag each tour would be given from the others (its median), minus its own, seconds
        "lag_s_leave_one_out_error": [round(v - own, 3) for v, own in zip(loo, lags, strict=False)],
        "lag_frames_median": round(float(np.median(frames)), 3) if frames else None,
        "stop_error_m_mean": round(float(np.mean(stops)), 4) if stops else None,
        "stop_error_m_abs_max": round(float(np.max(np.abs(stops))), 4) if stops else None,
        "stop_error_m_per_tour_mean": [round(v, 4) for v in per_tour_stop],
        "target": "stop error within +-0.02 m on average",
        "per_tour": tours,
    }
    print(json.dumps(out, indent=2))
    return 0
