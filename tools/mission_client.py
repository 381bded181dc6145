"""``vnav mission start --tour | goto NODE | cancel | resume | status | pause | confirm | set NODE [--via LINK]``:
the mission process's client (pause, confirm and set are the operator's, for when the matcher is gone).

It asks the mission process's ``mission/goal`` queryable (a MissionCommand; the reply is the
MissionState after it, or a Reply with a one-line error) and, with ``--wait``, follows ``mission/state``
until the mission ends. ``request`` and ``StateLog`` are the client's two halves; ``vnav demo`` drives
its tour with them too.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from collections.abc import Callable

from vnav.common import topics
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.errors import VnavError
from vnav.common.messages import DecodeError, MissionCommand, MissionState, Reply, decode_any
from vnav.common.mission import ACTIVE, INTERRUPTED

ENDED = ("succeeded", "failed", "cancelled", "blocked")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "action",
        choices=("start", "goto", "cancel", "resume", "status", "pause", "confirm", "set"),
        help="start --tour, goto NODE, cancel, resume (an interrupted, paused or stalled mission, from where it "
        "was), status, pause (stop along the link), confirm (the robot is at the current link's end node), "
        "set NODE [--via LINK] (the robot is at NODE, arrived by LINK)",
    )
    p.add_argument("node", nargs="?", help="goto: the node to go to; set: the node the robot is at")
    p.add_argument(
        "--via", default="", metavar="LINK", help="set: the link the robot arrived by (default: it faces its next link)"
    )
    p.add_argument("--tour", action="store_true", help="start: the map's tour")
    p.add_argument("--wait", action="store_true", help="then follow the mission until it ends (exit 0 if it succeeded)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the mission process's reply")
    p.add_argument("--json", action="store_true", help="print the reply as JSON")
    add_bus_arguments(p)


def request(node: Node, cmd: MissionCommand, timeout: float) -> MissionState:
    """Ask the mission process; the MissionState after the command. A refusal is a one-line VnavError."""
    key = node.keys.key(topics.MISSION_GOAL)
    replies = node.query(key, cmd.encode(), timeout=timeout)
    if not replies:
        raise VnavError(f"no mission process answered on {key} within {timeout:g} s")
    try:
        msg = decode_any(replies[0])
    except DecodeError as e:
        raise VnavError(f"bad reply from the mission process: {e}") from None
    if isinstance(msg, Reply):
        raise VnavError(msg.error or "the mission process refused")
    if not isinstance(msg, MissionState):
        raise VnavError(f"unexpected reply {type(msg).__name__} from the mission process")
    return msg


class StateLog:
    """Every MissionState the mission publishes, in arrival order (a subscription of ``node``).

    ``on_state`` (optional) is called for each, on the bus's thread."""

    def __init__(self, node: Node, on_state: Callable[[MissionState], None] | None = None):
        self.states: list[MissionState] = []
        self._lock = threading.Lock()
        self._on_state = on_state
        node.subscribe(topics.MISSION_STATE, self._add)

    def _add(self, st: MissionState) -> None:
        with self._lock:
            self.states.append(st)
        if self._on_state is not None:
            self._on_state(st)

    def latest(self) -> MissionState | None:
        with self._lock:
            return self.states[-1] if self.states else None

    def since(self, i: int) -> list[MissionState]:
        """The states that arrived after the first ``i``."""
        with self._lock:
            return self.states[i:]

    def events(self) -> list[str]:
        with self._lock:
            return [s.event for s in self.states if s.event]


def describe(st: MissionState) -> str:
    where = f"{st.link} {st.distance_m:.1f} m ({100 * st.progress:.0f}%) -> {st.next_node}" if st.link else ""
    parts = [f"mission {st.mission_id}: {st.state}"]
    if st.goal:
        parts.append(st.goal)
    if where and (st.state in ACTIVE or st.state == INTERRUPTED):
        parts.append(where)
    parts.append(f"at {st.node}" if st.node else "")
    parts.append(f"behavior {st.behavior}, localised by {st.localisation}")
    if st.nodes_visited:
        parts.append("visited " + " ".join(st.nodes_visited))
    return "; ".join(p for p in parts if p)


def state_dict(st: MissionState) -> dict:
    d = st.to_dict()
    d.pop("_t", None)
    d.pop("_v", None)
    return d


def run(args) -> int:
    if args.action == "start" and not args.tour:
        raise VnavError("start needs --tour (or use: vnav mission goto NODE)")
    if args.action == "goto" and not args.node:
        raise VnavError("goto needs a node: vnav mission goto NODE")
    if args.action == "set" and not args.node:
        raise VnavError("set needs a node: vnav mission set NODE [--via LINK]")
    if args.action not in ("goto", "set") and args.node:
        raise VnavError(f"{args.action} takes no node")
    if args.via and args.action != "set":
        raise VnavError("--via goes with set only")
    action = {"start": "tour", "set": "set_node"}.get(args.action, args.action)
    cmd = MissionCommand(action=action, node=args.node or "", link=args.via)
    with Node.client("mission-client", BusConfig.from_args(args)) as node:
        st = request(node, cmd, args.timeout)
        print(json.dumps(state_dict(st)) if args.json else describe(st), flush=True)
        if not args.wait:
            return 0
        done = threading.Event()
        last: list[MissionState] = [st]

        def on_state(s: MissionState):
            if s.mission_id != st.mission_id:
                return
            last[0] = s
            if s.event:
                print(json.dumps(state_dict(s)) if args.json else f"  {s.event}", flush=True)
            if s.state not in ACTIVE:
                done.set()

        StateLog(node, on_state)
        try:
            while not done.wait(0.5):
                pass
        except KeyboardInterrupt:
            return 130
        final = last[0]
        print(describe(final), file=sys.stderr if args.json else sys.stdout, flush=True)
        return 0 if final.state == "succeeded" else 1
