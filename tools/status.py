"""``vnav status [--json]``: which processes of a robot are alive (liveliness tokens) and their health.

Exit status 1 when no process answers (in both forms), so a script can test for a running robot.

Two live processes with the same name share one liveliness token (its key is the name), but each sends
its own health, with its pid: status lists the pids of a name whose processes run at once (``pids``,
``same_name``) and warns. A process the launcher restarted while status listened is not two: the new one
started after the old one's last health (``running_at_once``)."""

from __future__ import annotations

import json
import sys
import threading
import time

from vnav.common import topics
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.messages import Health


def add_arguments(p):
    add_bus_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--wait", type=float, default=1.3, help="seconds to listen for health (sent once a second)")


OVERLAP_MARGIN_S = 0.25  # more than the jitter between two health messages' delivery on one link


def running_at_once(seen: list[tuple[int, Health, float]]) -> list[int]:
    """The pids among ``seen`` (pid, its latest health, when it was heard, on the listener's monotonic
    clock) whose processes ran at the same time as another one: a process started at ``heard -
    uptime_s``, and is known alive until its latest health was heard. A replacement starts after its
    predecessor's last health; two that both run overlap."""
    lives = {pid: (heard - h.uptime_s, heard) for pid, h, heard in seen}
    both = set()
    for a, (start_a, last_a) in lives.items():
        for b, (start_b, last_b) in lives.items():
            if a < b and max(start_a, start_b) < min(last_a, last_b) - OVERLAP_MARGIN_S:
                both |= {a, b}
    return sorted(both)


def collect(node: Node, wait_s: float) -> dict:
    healths: dict[str, dict[int, tuple[Health, float]]] = {}  # name -> pid -> (latest health, heard at)
    latest: dict[str, Health] = {}
    lock = threading.Lock()

    def on_health(msg: Health):
        with lock:
            healths.setdefault(msg.process, {})[msg.pid] = (msg, time.monotonic())
            latest[msg.process] = msg

    node.subscribe(topics.HEALTH, on_health)
    time.sleep(wait_s)
    alive = node.alive(timeout=1.0)
    out = {}
    with lock:
        same_name = {
            name: running_at_once([(pid, h, t) for pid, (h, t) in by_pid.items()]) for name, by_pid in healths.items()
        }
    for name in sorted(set(alive) | set(latest)):
        h = latest.get(name)
        pids = same_name.get(name, [])
        out[name] = {
            "alive": name in alive,
            **({"pids": pids, "same_name": len(pids)} if len(pids) > 1 else {}),
            **(
                {
                    "state": h.state,
                    "detail": h.detail,
                    "uptime_s": round(h.uptime_s, 1),
                    "pid": h.pid,
                    "msgs_in": h.msgs_in,
                    "msgs_out": h.msgs_out,
                    "dropped": h.dropped,
                    "invalid": h.invalid,
                    "invalid_by_key": h.invalid_by_key,
                    "rates_hz": {k: round(v, 1) for k, v in h.rates_hz.items()},
                    "proc_ms_p50": round(h.proc_ms_p50, 3),
                    "proc_ms_p99": round(h.proc_ms_p99, 3),
                }
                if h
                else {"state": "unknown"}
            ),
        }
    return out


def run(args) -> int:
    with Node.client("status", BusConfig.from_args(args)) as node:
        procs = collect(node, args.wait)
    if args.json:
        print(json.dumps({"robot": args.robot, "processes": procs}))
        if not procs:
            print(f"vnav status: robot {args.robot}: no process is alive", file=sys.stderr)
        return 0 if procs else 1
    if not procs:
        print(f"robot {args.robot}: no process is alive")
        return 1
    print(f"robot {args.robot}")
    print(f"  {'process':<10} {'alive':<6} {'state':<9} {'in':>8} {'out':>8} {'invalid':>8} {'p99 ms':>8}  rates (Hz)")
    for name, p in procs.items():
        rates = ", ".join(
            f"{k} {v}" for k, v in sorted(p.get("rates_hz", {}).items()) if not k.startswith("out:health/")
        )
        print(
            f"  {name:<10} {'yes' if p['alive'] else 'NO':<6} {p['state']:<9} {p.get('msgs_in', 0):>8} "
            f"{p.get('msgs_out', 0):>8} {p.get('invalid', 0):>8} {p.get('proc_ms_p99', 0):>8}  {rates}"
        )
    for name, p in procs.items():
        if p.get("same_name"):
            pids = ", ".join(map(str, p["pids"]))
            print(f"  WARNING: {p['same_name']} processes with the same name {name} are running (pids {pids})")
    return 0
