"""The demo's figures of one tour, from its recording: how well the robot followed, and was placed.

Pure arithmetic on a ``run_summary.Run``, the route map and the simulator's floor (its true poses are the
reference): lateral error, path length, wall contacts (and touches of people and the chair, with the
deepest push), the share of valid vanishing points and of
correct place estimates (docs/mission.md, "The demo").
"""

from __future__ import annotations

import numpy as np

from vnav.common import topics
from vnav.common.run_summary import Run
from vnav.common.topomap import TopoMap
from vnav.common.world import Floor


def measure(run: Run, topo: TopoMap, floor: Floor | None = None, positions: dict | None = None) -> dict:
    """The demo's figures from a recording; ``floor``: the floor the tour ran on (for the place figure)."""
    out: dict = {}
    poses = [m for _, m in run.get(topics.SIM_POSE)]
    if poses:
        xy = np.array([[p.x, p.y] for p in poses])
        lat = np.array([p.lateral for p in poses])
        out["path_length_m"] = round(float(np.sum(np.hypot(*np.diff(xy, axis=0).T))), 3) if len(xy) > 1 else 0.0
        out["sim_duration_s"] = round(poses[-1].sim_time_s - poses[0].sim_time_s, 3)
        out["frames"] = int(poses[-1].frame_seq - poses[0].frame_seq + 1)
        # Lateral error once the robot has converged from its start offset (the first time it is within
        # 5 cm of the centre line), so the figure says how well it follows, not where it started.
        settled = np.flatnonzero(np.abs(lat) <= 0.05)
        tail = lat[settled[0] :] if settled.size else lat
        out["rms_lateral_m"] = round(float(np.sqrt(np.mean(tail**2))), 4)
        out["max_abs_lateral_m"] = round(float(np.max(np.abs(tail))), 4)
        out["rms_lateral_all_m"] = round(float(np.sqrt(np.mean(lat**2))), 4)
        out["max_abs_lateral_all_m"] = round(float(np.max(np.abs(lat))), 4)
        out["wall_contacts"] = int(max(p.wall_contacts for p in poses))
        out["person_contacts"] = int(max(p.person_contacts for p in poses))
        out["chair_contacts"] = int(max(p.chair_contacts for p in poses))
        out["max_push_m"] = round(float(max(p.max_push_m for p in poses)), 4)
    vps = [m for _, m in run.get(topics.VISION_VP)]
    if vps:
        out["vp_valid_ratio"] = round(sum(v.valid for v in vps) / len(vps), 4)
    places = [m for _, m in run.get(topics.PLACE)]
    if places and poses and floor is not None:
        out["place_correct_ratio"] = place_correct_ratio(places, poses, topo, floor, positions)
    return out


def place_correct_ratio(places, poses, topo: TopoMap, floor: Floor, positions: dict | None = None) -> float | None:
    """The share of place estimates naming the right link and a reference within one of the true nearest.

    The truth is the simulator's pose of the frame the estimate answers (``image_seq``), located along
    the link's corridor (a link ends at its corridor's end node, so it starts ``corridor length - length_m``
    along it); reference positions come from the reference sets, or are spread evenly over the link.
    Estimates of frames taken while turning at a node (the pose is in the corner square) are left out.
    """
    by_frame = {p.frame_seq: p for p in poses}
    positions = positions or {}
    good = total = 0
    for e in places:
        p = by_frame.get(e.image_seq)
        if p is None or not p.corridor:
            continue
        link = next((lk for lk in topo.links.values() if lk.name == p.corridor or lk.refs == p.corridor), None)
        if link is None:
            continue
        c = floor.corridor(p.corridor)
        s, _ = c.to_local(p.x, p.y)
        if turning(p, c):
            continue  # turning in place at a node: between links
        s -= c.length - link.length_m
        if s < 0.0 or s > link.length_m:
            continue  # in a corner square: between links
        total += 1
        if e.state == "lost" or e.link != link.refs:
            continue
        pos = positions.get(link.refs)
        if pos is None or len(pos) != e.ref_count:
            pos = np.linspace(0.0, link.length_m, max(1, e.ref_count))
        k_true = int(np.argmin(np.abs(np.asarray(pos) - s)))
        good += abs(k_true - e.ref_index) <= 1
    return round(good / total, 4) if total else None


TURNING_DEG = 20.0  # beyond any start heading of the tours (15 deg) and the servo's weave: turning


def turning(pose, corridor) -> bool:
    """Is the robot turning at a node: in a corner square of ``corridor`` and off its axis (either way)?"""
    s, _ = corridor.to_local(pose.x, pose.y)
    half = corridor.width / 2.0
    if half <= s <= corridor.length - half:
        return False
    off = abs((pose.theta - corridor.heading + np.pi) % (2 * np.pi) - np.pi)
    return min(off, np.pi - off) > np.radians(TURNING_DEG)
