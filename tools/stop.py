"""``vnav stop`` / ``vnav stop --release``: the emergency stop.

``vnav stop`` engages it: the base driver (the safety stage, ``common/motion_safety.py``) sends the base
STOP at once and holds it at rest, whatever any other process sends, until a release; a restarted driver
comes up engaged. The command repeats its engage every 0.2 s until the base confirms it and its odometry
says it is at rest (or ``--timeout``), then exits 0 (1: no base confirmed it). ``vnav stop --release``
releases it; the driver refuses a release while the base still moves, so it is repeated until confirmed.
Run it on the robot's side of the link (``--connect`` the robot's router) so it works when the
workstation's link is cut. ``--json`` prints what happened (the time from the first engage to the base's
confirmation and to rest) as JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.errors import VnavError
from vnav.common.estop import EStopper


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--release", action="store_true", help="release the emergency stop (the base must be at rest)")
    p.add_argument("--reason", default="", help="why (logged by the base driver)")
    p.add_argument("--source", default="cli", help="who: shown in base/status (default cli)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the base to confirm")
    p.add_argument("--json", action="store_true", help="print what happened as JSON")
    add_bus_arguments(p)


def run(args) -> int:
    if not (0.1 <= args.timeout <= 60):
        raise VnavError(f"--timeout {args.timeout}: use 0.1..60 s")
    # no waiting for the router: an e-stop that cannot be delivered says so within --timeout
    with Node.client("stop", BusConfig.from_args(args), handle_signals=True) as node:
        stopper = EStopper(node, args.source[:32])
        t0 = time.monotonic()
        wall0 = time.time()
        (stopper.release if args.release else stopper.engage)(args.reason)
        out = stopper.wait(not args.release, args.timeout, t0)
    out["sent_at"] = round(wall0, 3)
    if args.json:
        print(json.dumps(out))
    else:
        what = "released" if args.release else "engaged"
        if out["confirmed"]:
            rest = f", at rest after {out['at_rest_after_s']} s" if out["at_rest_after_s"] is not None else ""
            print(f"emergency stop {what}: the base confirmed after {out['confirmed_after_s']} s{rest}")
        else:
            print(f"emergency stop {what} sent, but no base confirmed it within {args.timeout:g} s", file=sys.stderr)
    return 0 if out["confirmed"] and (args.release or out["at_rest_after_s"] is not None) else 1
