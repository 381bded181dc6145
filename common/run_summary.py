"""A run's numbers from its recording: the series the report draws and the demo measures, and the summary.

``load`` reads a recording once (``common/recording.py``) and keeps, per topic, the decoded messages the
report and the demo use (a record that does not decode, or is a message of another type than its key's,
is skipped and counted), as ``(t_s, message)`` with ``t_s`` in seconds since the first message of the
file, on the recording's one clock (the source stamp: simulated time in lock-step; recordings made
before the recorder wrote one clock are put on it as they are read). The rest is arithmetic on those
series: ``summarize`` (the numbers of the report's ``summary.json``), ``align_odometry`` (odometry in the floor frame),
``node_events`` and ``choose_moments`` (which estimates the SSD-profile figure shows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vnav.common import topics
from vnav.common.errors import VnavError
from vnav.common.messages import DecodeError, decode_any
from vnav.common.recording import RecordingReader, SourceClock

SIM_CLOCK_BEFORE_NS = 10 * 365 * 86_400 * 10**9  # stamps before 1980: the simulator's clock (it starts at 1 s)

WANTED = (
    topics.ODOM,
    topics.SIM_POSE,
    topics.VISION_VP,
    topics.PLACE,
    topics.MISSION_STATE,
    topics.CONTROL_STATE,
    topics.CMD_VEL,
)


@dataclass
class Run:
    """The series of a recording, by topic: lists of (t_s, message)."""

    file: str
    robot: str
    t0_ns: int | None
    duration_s: float
    messages: int
    complete: bool
    channels: dict[str, dict] = field(default_factory=dict)
    series: dict[str, list] = field(default_factory=dict)
    invalid: dict[str, int] = field(default_factory=dict)
    wrong_type: dict[str, int] = field(default_factory=dict)
    sim_clock: bool = False  # the recording's clock is the simulator's (lock-step), not the wall clock

    def get(self, topic: str) -> list:
        return self.series.get(topic, [])


def _relative(topic: str) -> str:
    """``vnav/<robot>/base/odom`` -> ``base/odom``."""
    parts = topic.split("/", 2)
    return parts[2] if len(parts) == 3 else topic


def load(path: str | Path | list, recover: bool = False, progress=None) -> Run:
    """Read a recording into a ``Run`` (only the topics in ``WANTED`` are decoded). ``path`` may also be the
    files of one recording in order (a rotated recorder's parts, or a restarted one's: nothing recorded is
    left out of the report); their times share the first file's start."""
    paths = [Path(path)] if isinstance(path, (str, Path)) else [Path(p) for p in path]
    if not paths:
        raise VnavError("no recording given")
    series: dict[str, list] = {}
    invalid: dict[str, int] = {}
    wrong_type: dict[str, int] = {}  # valid messages of another type than the key's (a bad publisher)
    channels: dict[str, dict] = {}
    wanted = {str(t): t for t in WANTED}
    n = 0
    readers = []
    times: list[tuple[int, int | None]] = []  # each message's time, and the newest simulated time before it
    sim_ns = None
    clock = SourceClock()  # for recordings before the one-clock format: their stamps, as the recorder now does
    for part in paths:
        reader = RecordingReader(part, recover=recover)
        readers.append(reader)
        if not reader.foxglove_format and clock.last is None:
            _seed_clock(clock, RecordingReader(part, recover=recover))
        for m in reader.messages(progress=progress):
            n += 1
            ns = m.log_time_ns if reader.foxglove_format else clock.time(m.publish_time_ns, m.log_time_ns)
            if ns < SIM_CLOCK_BEFORE_NS:
                sim_ns = max(sim_ns or 0, ns)
            times.append((ns, sim_ns))
            rel = _relative(m.topic)
            topic = wanted.get(rel)
            if topic is None:
                continue
            try:
                msg = decode_lenient(m.payload)
            except DecodeError:
                invalid[rel] = invalid.get(rel, 0) + 1
                continue
            if not isinstance(msg, topic.type):
                wrong_type[rel] = wrong_type.get(rel, 0) + 1
                continue
            series.setdefault(rel, []).append((len(times) - 1, msg))
        for c in reader.channels.values():
            if c.derived:
                continue
            ch = channels.setdefault(_relative(c.key), {"type": c.type, "count": 0, "rate_hz": 0.0})
            ch["count"] += c.count
            ch["rate_hz"] = round(max(ch["rate_hz"], c.rate_hz), 3)
    if n == 0:
        raise VnavError(f"{', '.join(map(str, paths))}: the recording holds no messages")
    on_sim_clock = sim_ns is not None
    if on_sim_clock:
        # A record at wall time in a run on the simulated clock came before the simulator's first frame (the
        # recorder's hold ran out) or between its frames: put it at the simulated time it came at.
        first_sim = min(t for t, _ in times if t < SIM_CLOCK_BEFORE_NS)
        times = [(t if t < SIM_CLOCK_BEFORE_NS else (s if s is not None else first_sim), s) for t, s in times]
    ns_all = [t for t, _ in times]
    t0, last = min(ns_all), max(ns_all)
    for rel, items in series.items():  # seconds since the first message, in time order
        series[rel] = sorted((((times[i][0] - t0) / 1e9, msg) for i, msg in items), key=lambda x: x[0])
    return Run(
        file=", ".join(map(str, paths)),
        robot=readers[0].metadata.get("robot", ""),
        t0_ns=t0,
        duration_s=(last - t0) / 1e9 if n > 1 else 0.0,
        messages=n,
        complete=all(r.complete for r in readers),
        channels=channels,
        series=series,
        invalid=invalid,
        wrong_type=wrong_type,
        sim_clock=on_sim_clock,
    )


def _seed_clock(clock: SourceClock, reader: RecordingReader) -> None:
    """An older recording (receive times): find its first stamp on another clock than the wall clock (the
    simulator's), so the messages received before it go on that clock too, at its start."""
    for m in reader.messages():
        if clock.off_wall(m.publish_time_ns, m.log_time_ns):
            clock.last = (m.publish_time_ns, m.log_time_ns)
            return


def align_odometry(odom: list, truth: list) -> tuple[np.ndarray, np.ndarray] | None:
    """Odometry (x, y) in the floor frame: rotated and shifted so its first pose is the true pose at
    that moment (odometry starts in the base's own frame). None without both series."""
    if not odom or not truth:
        return None
    tt = np.array([t for t, _ in truth])
    t_first, o0 = odom[0]
    p0 = truth[int(np.argmin(np.abs(tt - t_first)))][1]
    dth = p0.theta - o0.theta
    c, s = math.cos(dth), math.sin(dth)
    ox = np.array([m.x - o0.x for _, m in odom])
    oy = np.array([m.y - o0.y for _, m in odom])
    return p0.x + c * ox - s * oy, p0.y + s * ox + c * oy


def node_events(mission: list) -> list:
    """Mission states whose event text is new (each event once, as it happened)."""
    out, prev = [], ""
    for t, m in mission:
        if m.event and m.event != prev:
            out.append((t, m))
        prev = m.event
    return out


def choose_moments(place: list, n: int) -> list[int]:
    """Indices of up to ``n`` estimates that carry an SSD profile (``profile``, the distance to every
    reference of the link; else the candidates of ``top_k``), spread over the run's distinct matches: a
    robot standing still for minutes does not get all the moments."""
    with_profile = [i for i, (_, m) in enumerate(place) if m.profile and m.state != "lost"]
    with_k = with_profile or [i for i, (_, m) in enumerate(place) if m.top_k]
    if not with_k or n <= 0:
        return []
    changes, last = [], None
    for i in with_k:  # the first estimate of each new (link, reference) match
        key = (place[i][1].link, place[i][1].ref_index)
        if key != last:
            changes.append(i)
        last = key
    pool = changes if len(changes) >= n else with_k
    if len(pool) <= n:
        return pool
    picks = np.linspace(0, len(pool) - 1, n + 2)[1:-1]
    return sorted({pool[int(round(p))] for p in picks})


def _path_length(xy: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if len(xy) > 1 else 0.0


def _final_pose(m) -> dict:
    return {"x_m": round(m.x, 3), "y_m": round(m.y, 3), "theta_deg": round(math.degrees(m.theta), 2)}


def summarize(run: Run) -> dict:
    """The report's numbers (its summary.json)."""
    out: dict = {
        "file": run.file,
        "robot": run.robot,
        "complete": run.complete,
        "messages": run.messages,
        "duration_s": round(run.duration_s, 3),
        "time": "seconds since the first message, on the source clock (simulated time in lock-step)",
        "channels": run.channels,
        "invalid": run.invalid,
        "wrong_type": run.wrong_type,
    }
    odom = run.get(topics.ODOM)
    if odom:
        last = odom[-1][1]
        out["odometry"] = {
            "samples": len(odom),
            "distance_m": round(last.distance, 3),
            "path_length_m": round(_path_length(np.array([[m.x, m.y] for _, m in odom])), 3),
            "final": _final_pose(last),
        }
    truth = run.get(topics.SIM_POSE)
    if truth:
        xy = np.array([[m.x, m.y] for _, m in truth])
        out["truth"] = {
            "samples": len(truth),
            "path_length_m": round(_path_length(xy), 3),
            "final": _final_pose(truth[-1][1]),
            "wall_contacts": max(m.wall_contacts for _, m in truth),
            "lateral_rms_m": round(float(np.sqrt(np.mean([m.lateral**2 for _, m in truth]))), 4),
        }
        aligned = align_odometry(odom, truth)
        if aligned is not None:
            ax, ay = aligned
            ot = np.array([t for t, _ in odom])
            tt = np.array([t for t, _ in truth])
            err = np.hypot(ax - np.interp(ot, tt, xy[:, 0]), ay - np.interp(ot, tt, xy[:, 1]))
            out["odometry_error"] = {
                "final_m": round(float(err[-1]), 3),
                "max_m": round(float(err.max()), 3),
                "note": "odometry aligned to the true pose at its first sample",
            }
    vp = run.get(topics.VISION_VP)
    if vp:
        valid = [m for _, m in vp if m.valid]
        xc = np.array([m.x_v - m.cx for m in valid])
        sig = np.array([m.sigma for m in valid])
        reasons: dict[str, int] = {}
        for _, m in vp:
            if not m.valid:
                reasons[m.reason] = reasons.get(m.reason, 0) + 1
        out["vp"] = {
            "count": len(vp),
            "valid": len(valid),
            "valid_fraction": round(len(valid) / len(vp), 4),
            "x_v_centred_mean_px": round(float(xc.mean()), 3) if len(xc) else None,
            "x_v_centred_rms_px": round(float(np.sqrt(np.mean(xc**2))), 3) if len(xc) else None,
            "sigma_median_px": round(float(np.median(sig)), 3) if len(sig) else None,
            "invalid_reasons": reasons,
        }
    place = run.get(topics.PLACE)
    if place:
        states: dict[str, int] = {}
        links: list[str] = []
        for _, m in place:
            states[m.state] = states.get(m.state, 0) + 1
            if m.link and m.link not in links:
                links.append(m.link)
        last = place[-1][1]
        out["place"] = {
            "count": len(place),
            "states": states,
            "links": links,
            "last": {"link": last.link, "ref_index": last.ref_index, "state": last.state},
        }
    mission = run.get(topics.MISSION_STATE)
    if mission:
        events = [
            {"t_s": round(t, 3), "event": m.event, "node": m.node, "state": m.state} for t, m in node_events(mission)
        ]
        last = mission[-1][1]
        out["mission"] = {
            "updates": len(mission),
            "final_state": last.state,
            "goal": last.goal,
            "nodes_visited": list(last.nodes_visited),
            "events": events,
        }
    return out


def decode_lenient(payload: bytes):
    """A message of a recording made before a field was added to its type (same version): the missing
    fields take their defaults (``PlaceEstimate.profile`` came after the first recordings). Raises
    DecodeError as ``decode_any`` does for anything else."""
    from vnav.common.foxglove_record import with_defaults
    from vnav.common.messages import REGISTRY, unpack

    try:
        return decode_any(payload)
    except DecodeError:
        d = unpack(payload)
        cls = REGISTRY.get(d.get("_t")) if isinstance(d, dict) and isinstance(d.get("_t"), str) else None
        if cls is None or d.get("_v") != cls.VERSION:
            raise
        return cls.from_dict(with_defaults(cls, d))


CONFIRMED = "confirmed: "
CONFIRMED_BY = " confirmed by "


def corridor_table(run: Run, topo=None, floor=None, positions: dict | None = None) -> list[dict]:
    """One row per corridor the robot followed, in order: frames, RMS and largest lateral error (the true
    pose's offset from the centre line), the share of valid vanishing points and of correct place estimates
    (``tour_metrics.place_correct_ratio``, with the route map and the floor), and how the node at its end
    was confirmed (the mission's event). Frames are assigned to corridors by the true pose (``corridor``);
    a vanishing point or place estimate by the frame it was measured on (``image_seq``)."""
    truth = [m for _, m in run.get(topics.SIM_POSE)]
    corridor_of = {p.frame_seq: p.corridor for p in truth}
    order: list[str] = []
    for p in truth:
        if p.corridor and p.corridor not in order:
            order.append(p.corridor)
    confirmations, following, before = {}, None, None
    for _, m in node_events(run.get(topics.MISSION_STATE)):
        if m.event.startswith("following "):
            following, before = m.event[len("following ") :].split(":", 1)[0], following
            if following not in order:
                order.append(following)
        elif CONFIRMED in m.event and following is not None:
            confirmations[following] = m.event.split(CONFIRMED, 1)[1]
        elif CONFIRMED_BY in m.event and following is not None:  # the mission's "node X confirmed by how: why"
            after = "after the turn" in m.event or "the view after it" in m.event  # the node left behind
            if not after or before is not None:
                confirmations[before if after else following] = m.event.split(CONFIRMED_BY, 1)[1]
    rows = []
    for name in order:
        poses = [p for p in truth if p.corridor == name]
        lat = np.array([p.lateral for p in poses])
        vps = [v for _, v in run.get(topics.VISION_VP) if corridor_of.get(v.image_seq) == name]
        places = [e for _, e in run.get(topics.PLACE) if corridor_of.get(e.image_seq) == name]
        row = {
            "corridor": name,
            "frames": len(poses),
            "lateral_rms_m": round(float(np.sqrt(np.mean(lat**2))), 4) if len(lat) else None,
            "lateral_max_m": round(float(np.max(np.abs(lat))), 4) if len(lat) else None,
            "vp_valid_ratio": round(sum(v.valid for v in vps) / len(vps), 4) if vps else None,
            "place_correct_ratio": None,
            "node_confirmed": confirmations.get(name, "not confirmed" if name in confirmations or poses else ""),
        }
        if places and poses and topo is not None and floor is not None:
            from vnav.common.tour_metrics import place_correct_ratio

            row["place_correct_ratio"] = place_correct_ratio(places, poses, topo, floor, positions)
        rows.append(row)
    return rows
