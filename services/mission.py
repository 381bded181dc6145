"""``vnav run mission``: the mission executive as a process (its client is ``vnav mission``, tools/mission_client.py).

In: ``place`` (PlaceEstimate), ``base/odom`` (Odometry), ``control/state`` (ServoState), ``base/status``
(BaseStatus: the base holding the robot), ``place/node`` (NodeView: the nodes' stored views), queries on
``mission/goal`` (MissionCommand). Out: ``mission/behavior`` (Behavior: on every change and twice a
second, so a restarted servo learns the current request), ``mission/state`` (MissionState: five times a
second, and once for each event with the event's text). The logic is ``common/mission.py`` (``Mission``
and its step, ``Executive``); this file only feeds it and publishes what it decides.

The map comes from ``--map`` (a folder holding ``map.json``, or the file) or, without it, from the
matcher's map queryable (``map/topology``), asked until it answers. Reference positions along each link
(metres, for the fusion of appearance and odometry) come from the map folder's reference sets when they
can be read, or from ``map/refs/<link>``; without them the mission uses the paper's rule (the last
reference matched is the node). ``common/map_source.py`` reads both. A map whose speeds, angles or lengths
exceed ``--max-speed``, ``--max-turn`` or ``--max-link`` is refused in one line (``check_map``); a map file
and the options are checked before the bus is reached.

With ``--state-file PATH`` (the robot's profile: /var/lib/vnav/mission/state.json) the mission under way is
persisted there; a process that finds one comes up ``interrupted``, the robot stopped, until the operator
resumes (``vnav mission resume``), gives a new goal, or cancels (docs/mission.md).
"""

from __future__ import annotations

import argparse
import math
import time

from vnav.common import topics
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.errors import VnavError
from vnav.common.map_source import (
    REFS_INDEX,
    TOPOLOGY,
    folder_positions,
    folder_unmapped,
    map_from_reply,
    positions_from_reply,
    refs_item,
    unmapped_from_reply,
)
from vnav.common.mission import Executive, Mission, MissionConfig, check_map
from vnav.common.topomap import TopoMap, load_map, map_path


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--map", help="route map folder (holding map.json) or file; default: ask the matcher")
    p.add_argument(
        "--map-timeout",
        type=float,
        default=30.0,
        help="seconds to keep asking the matcher for its map before giving up (default 30)",
    )
    p.add_argument("--start", metavar="GOAL", help="start a mission at once: 'tour' or a node name")
    p.add_argument(
        "--state-file",
        metavar="PATH",
        help="persist the mission under way here (JSON, replaced atomically); at the start, a mission found "
        "there comes up 'interrupted' until resumed, replaced or cancelled (default: off)",
    )
    c = MissionConfig()
    p.add_argument("--speed", type=float, default=c.speed_m_s, help="corridor-following speed, m/s")
    p.add_argument(
        "--approach-speed",
        type=float,
        default=c.approach_speed_m_s,
        help="speed within --approach-zone of a link's end, m/s",
    )
    p.add_argument("--approach-zone", type=float, default=c.approach_zone_m, help="metres")
    p.add_argument(
        "--slow-speed",
        type=float,
        default=c.slow_speed_m_s,
        help="speed near a link's end when localised by odometry alone, m/s",
    )
    p.add_argument("--slow-zone", type=float, default=c.slow_zone_m, help="metres")
    p.add_argument(
        "--switch-lag",
        type=float,
        default=c.switch_lag_m,
        help="metres past the boundary of two references' cells where the matcher moves on to the "
        "next, on average (its hysteresis and latency; default 0)",
    )
    p.add_argument(
        "--switch-lag-s",
        type=float,
        default=c.switch_lag_s,
        help="seconds after the robot crossed two references' cells' boundary that the matcher moves on "
        "(its belief's lag: the metres grow with the speed; default 0)",
    )
    p.add_argument(
        "--end-zone",
        type=float,
        default=c.end_zone_m,
        help="metres before a link's end where the servo steers on odometry, not on the VP (0: off)",
    )
    p.add_argument(
        "--place-timeout",
        type=float,
        default=c.place_timeout_s,
        help="seconds without a place estimate before going on by odometry (default 1.5)",
    )
    p.add_argument("--min-confidence", type=float, default=c.min_confidence)
    p.add_argument(
        "--confirm-count",
        type=int,
        default=c.confirm_count,
        help="confident end-of-link matches in a row that confirm a node",
    )
    p.add_argument("--end-refs", type=int, default=c.end_refs, help="the last N references are a link's end")
    p.add_argument(
        "--overrun",
        type=float,
        default=c.overrun_m,
        help="metres past a link's nominal end it may drive without a confirmation",
    )
    p.add_argument(
        "--action-timeout",
        type=float,
        default=c.action_timeout_s,
        help="seconds a turn may take before the mission fails",
    )
    p.add_argument(
        "--progress-timeout",
        type=float,
        default=c.progress_timeout_s,
        help="seconds without progress along a link (0.1 m of odometry) before the mission says 'stalled'",
    )
    p.add_argument(
        "--blocked-timeout",
        type=float,
        default=c.blocked_timeout_s,
        help="seconds held by the base (an obstacle, a bump, a cliff; not the e-stop) before the mission "
        "gives up: state 'blocked' (default %(default)s)",
    )
    p.add_argument(
        "--no-positions", action="store_true", help="ignore the reference positions (use only 'last reference matched')"
    )
    p.add_argument(
        "--max-speed",
        type=float,
        default=c.max_speed_m_s,
        help="the largest speed a map's link (or this mission) may ask, m/s (default %(default)s)",
    )
    p.add_argument(
        "--max-turn",
        type=float,
        default=c.max_turn_deg,
        help="the largest turn or door angle a map's node may ask, degrees (default %(default)s)",
    )
    p.add_argument(
        "--max-link",
        type=float,
        default=c.max_link_m,
        help="the longest link a map may have, metres: by odometry alone a link is driven to its length "
        "(default %(default)s)",
    )


def config_from_args(args) -> MissionConfig:
    if not (math.isfinite(args.map_timeout) and args.map_timeout > 0):
        raise VnavError(f"--map-timeout: must be a positive number of seconds, got {args.map_timeout!r}")
    return MissionConfig(
        speed_m_s=args.speed,
        approach_speed_m_s=args.approach_speed,
        approach_zone_m=args.approach_zone,
        slow_speed_m_s=args.slow_speed,
        slow_zone_m=args.slow_zone,
        end_zone_m=args.end_zone,
        switch_lag_m=args.switch_lag,
        switch_lag_s=args.switch_lag_s,
        place_timeout_s=args.place_timeout,
        min_confidence=args.min_confidence,
        confirm_count=args.confirm_count,
        end_refs=args.end_refs,
        overrun_m=args.overrun,
        action_timeout_s=args.action_timeout,
        progress_timeout_s=args.progress_timeout,
        blocked_timeout_s=args.blocked_timeout,
        max_speed_m_s=args.max_speed,
        max_turn_deg=args.max_turn,
        max_link_m=args.max_link,
    ).check()


def run(args) -> int:
    cfg = config_from_args(args)
    # A map file (and --start on it) is checked before the bus: a bad one is a one-line error at once.
    topo = _check_start(check_map(load_map(args.map), cfg), args.start) if args.map else None
    with Node("mission", BusConfig.from_args(args)) as node:
        topo, positions = _map_and_positions(node, args, topo)
        # Behavior ids continue across restarts of this process, so the servo never mistakes a new
        # request for one it has already finished.
        first_id = int(time.time() * 10) % (2**31)
        unmapped = _unmapped_links(node, args, topo)  # a partial map: links driven on odometry and the VP
        mission = Mission(topo, cfg, positions, first_behavior_id=first_id, unmapped=unmapped)
        ex = Executive(mission, state_path=args.state_file)
        node.subscribe(topics.PLACE, ex.on_place)
        node.subscribe(topics.PLACE_NODE, ex.on_node_view)  # issue 14: the nodes' stored views
        node.subscribe(topics.ODOM, ex.on_odom)
        node.subscribe(topics.CONTROL_STATE, ex.on_servo)
        node.subscribe(topics.BASE_STATUS, ex.on_base)  # the base's safety stage holding the robot: "held"
        behavior_pub = node.publisher(topics.BEHAVIOR)
        state_pub = node.publisher(topics.MISSION_STATE)
        node.queryable(
            node.keys.key(topics.MISSION_GOAL), lambda payload: ex.answer(payload, time.monotonic(), time.time_ns())
        )
        if args.start and (warning := ex.start_at_launch(args.start, time.monotonic())):
            node.log.warning("%s", warning)

        while node.running:
            ex.wait(0.05)
            with node.timed():
                out = ex.step(time.monotonic())
            if out.behavior is not None:
                behavior_pub.put(out.behavior)
            for e in out.events:
                node.log.info("%s", e)
            for w in out.warnings:
                node.log.warning("%s", w)
            for st in out.states:
                state_pub.put(st)
            node.set_state(*out.health)
            node.tick()
        behavior_pub.put(ex.behavior())
    return 0


# ---------------------------------------------------------------------------------------------
# Asking for the map and the reference positions (this process's I/O; the parsing is map_source's).


def _check_start(topo: TopoMap, goal: str | None) -> TopoMap:
    try:
        if goal == "tour":
            topo.tour_links()
        elif goal:
            topo.resolve(goal)
    except VnavError as e:
        raise VnavError(f"--start {goal}: {e}") from None
    return topo


def _map_and_positions(node: Node, args, topo: TopoMap | None) -> tuple[TopoMap, dict[str, list[float]]]:
    if topo is not None:
        positions = {} if args.no_positions else folder_positions(map_path(args.map).parent, topo)
    else:
        topo = _fetch_map(node, args.map_timeout)
        positions = {} if args.no_positions else _bus_positions(node, topo)
    node.log.info(
        "map %s: %d nodes, %d links; reference positions for %d links",
        topo.name,
        len(topo.nodes),
        len(topo.links),
        len(positions),
    )
    return topo, positions


def _unmapped_links(node: Node, args, topo: TopoMap) -> frozenset:
    """Links of a partial map that have no references (from the folder, or the matcher's map/refs)."""
    if args.map:
        out = folder_unmapped(map_path(args.map).parent, topo)
    else:
        try:
            replies = node.query(node.keys.map_item(REFS_INDEX), timeout=1.0)
        except Exception:
            replies = []
        out = next((u for u in (unmapped_from_reply(p, topo) for p in replies)), frozenset())
    if out:
        node.log.info("partial map: no references for %s (driven on odometry and the VP alone)", ", ".join(sorted(out)))
    return out


def _fetch_map(node: Node, timeout_s: float) -> TopoMap:
    key = node.keys.map_item(TOPOLOGY)
    end = time.monotonic() + timeout_s
    said = False
    while node.running:
        node.tick()  # waiting for the matcher is the loop working as meant: keep systemd's watchdog fed
        for payload in node.query(key, timeout=2.0):
            try:
                return map_from_reply(payload, f"map from {key}")
            except VnavError as e:
                node.log.warning("%s", e)
        if time.monotonic() > end:
            break
        if not said:
            node.log.info("waiting for the matcher's map on %s", key)
            said = True
        node.wait(1.0)
    raise VnavError(f"no map: nobody answered on {key} within {timeout_s:g} s (give --map FOLDER)")


def _bus_positions(node: Node, topo: TopoMap) -> dict[str, list[float]]:
    """Positions served by the matcher on map/refs/<link>, if it does."""
    out = {}
    for link in topo.links.values():
        try:
            replies = node.query(node.keys.map_item(refs_item(link.refs)), timeout=1.0)
        except Exception:
            return out
        for payload in replies:
            pos = positions_from_reply(payload)
            if pos is not None:
                out[link.refs] = pos
                break
    return out
