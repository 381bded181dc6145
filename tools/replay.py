"""``vnav replay FILE``: republish a recording with its original spacing.

Replay reads the file front to back (``common/recording.py``) and puts each payload, unchanged, on its
key at ``first + (log_time - log_time_0) / speed`` on the wall clock, so the processes downstream (vp,
servo, matcher, mission) see the run as they would on the robot. Health keys are not replayed unless
asked for (``--keys 'health/*'``): a recording's health would make ``vnav status`` show ghosts.
``--to-robot`` republishes under another robot id. Progress goes to stderr once a second.
"""

from __future__ import annotations

import sys
import threading
import time

from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.errors import VnavError
from vnav.common.keys import ROOT, check_name
from vnav.common.recording import Progress, RecordingReader

DEFAULT_SKIP = ("health/**",)


def add_arguments(p):
    add_bus_arguments(p)
    p.add_argument("file", help="an MCAP recording")
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="playback speed: 1 = original spacing, 2 = twice as fast, 0 = as fast as possible",
    )
    p.add_argument(
        "--keys",
        action="append",
        metavar="PATTERN",
        help="replay only keys matching this pattern, relative to vnav/<robot>/ (repeatable; "
        "default: everything but health/**)",
    )
    p.add_argument("--to-robot", metavar="ID", help="republish under vnav/ID/ instead of the recorded robot id")
    p.add_argument("--recover", action="store_true", help="read a truncated recording up to where it was cut")
    p.add_argument(
        "--wait-s",
        type=float,
        default=0.5,
        help="pause after connecting, so subscribers' routes are in place before the first message",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def split_topic(topic: str) -> tuple[str, str]:
    """``vnav/<robot>/<rel>`` -> (robot, rel)."""
    parts = topic.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        raise ValueError(topic)
    return parts[1], parts[2]


def key_filter(patterns: list[str] | None):
    """A predicate on relative keys from Zenoh key-expression patterns (``*``, ``**``)."""
    import zenoh

    include = patterns is None
    exprs = []
    for pat in patterns or DEFAULT_SKIP:
        pat = pat.strip().strip("/")
        try:
            exprs.append(zenoh.KeyExpr(pat))
        except Exception:
            raise VnavError(f"bad key pattern {pat!r}: expected e.g. 'camera/**' or 'base/odom'") from None

    def accept(rel: str) -> bool:
        try:
            k = zenoh.KeyExpr(rel)
        except Exception:
            return False
        hit = any(e.intersects(k) for e in exprs)
        return hit if not include else not hit

    return accept


WARM_KEY = "vnav-replay-warmup"  # outside vnav/**: no vnav process (not even a recorder) receives it


def _warm_up(node: Node) -> None:
    """Send a few large payloads through the router before the timeline starts.

    Measured on loopback: the first one or two payloads of some 10 kB from a fresh Zenoh session arrive
    10-25 ms late (transport warm-up); later ones take under a millisecond. Zenoh does not send what no
    one subscribes to, so a second, short-lived session of ours receives the warm-up on a key outside
    vnav/**. This keeps the replayed spacing faithful from the first message.
    """
    size = 320 * 1024  # a 640x480 frame and then some
    key = f"{WARM_KEY}/{node.config.robot}"
    got = threading.Event()
    try:
        with Node.client("replay-warmup", node.config) as sink:
            sink.session.declare_subscriber(key, lambda _sample: got.set())
            pub = node.session.declare_publisher(key)
            for _ in range(20):
                pub.put(bytes(size))
                if got.wait(0.05):
                    break
            for _ in range(2):
                pub.put(bytes(size))
                node.wait(0.02)
            pub.undeclare()
    except Exception as e:  # warming is an optimisation; never a reason to fail
        node.log.debug("warm-up failed: %s", e)


def run(args) -> int:
    if args.speed < 0:
        raise VnavError("--speed must be 0 (as fast as possible) or positive")
    if args.to_robot is not None:
        check_name("robot id", args.to_robot)  # before reading what may be a long file
    reader = RecordingReader(args.file, recover=args.recover)
    accept = key_filter(args.keys)
    # the robot the messages are published under: --to-robot, else the one recorded
    robot = args.to_robot or reader.metadata_robot()
    if not robot:
        raise VnavError(f"{args.file}: no robot id recorded; give --to-robot")
    check_name("robot id", robot)
    cfg = BusConfig.from_args(args)
    cfg.robot = robot
    with Node("replay", cfg) as node:
        pubs = {}
        # Declare the publishers up front where the summary lists the keys: a first put on a new
        # publisher is slow while Zenoh sets up its route, and would skew the replayed spacing.
        for topic in reader.summary_topics() or []:
            try:
                _, rel = split_topic(topic)
            except ValueError:
                continue
            if accept(rel):
                pubs[rel] = node.publisher(node.keys.key(rel), drop_if_congested=False)
        _warm_up(node)
        node.wait(args.wait_s)
        progress = None if args.quiet else Progress(f"replay {args.file}")
        t_wall0 = t_log0 = None
        n = 0
        for m in reader.messages(progress=progress):
            if not node.running:
                break
            try:
                _, rel = split_topic(m.topic)
            except ValueError:
                continue  # not a vnav key
            if not accept(rel):
                continue
            if t_log0 is None:
                t_wall0, t_log0 = time.monotonic(), m.log_time_ns
            elif args.speed > 0:
                due = t_wall0 + (m.log_time_ns - t_log0) / 1e9 / args.speed
                while True:  # sleep in short steps so Ctrl-C and SIGTERM stay prompt
                    left = due - time.monotonic()
                    if left <= 0 or node.wait(min(left, 0.2)):
                        break
                if not node.running:
                    break
            pub = pubs.get(rel)
            if pub is None:
                pub = pubs[rel] = node.publisher(node.keys.key(rel), drop_if_congested=False)
            pub.put_raw(m.payload)
            n += 1
            node.tick()
        if reader.truncated_at is not None:
            print(
                f"vnav replay: {args.file} was truncated at byte {reader.truncated_at}; "
                f"replayed the {n} messages before it",
                file=sys.stderr,
            )
        node.wait(0.2)  # let the last puts leave before the session closes
    if n == 0:
        raise VnavError(f"{args.file}: no messages matched")
    return 0
