"""``vnav run servo``: ``vision/vp`` + ``mission/behavior`` + ``base/odom`` -> ``control/cmd_vel`` and
``control/state``. The loop's step is common/servo_loop.py, the control law common/heading_control.py.

* One VelocityCommand for every VanishingPoint received, valid or not, and one every ``--period`` seconds
  when none arrives: zero once the camera has been silent, or the VP invalid, for ``--vp-timeout`` seconds.
* Low confidence (large ``sigma``) means lower gains and a lower speed.
* Limits: never faster than ``--max-speed`` whatever a behavior asks, never turning faster than
  ``--max-omega`` following and ``--turn-rate`` turning.
* Behaviors: ``follow_corridor``, ``turn`` and ``enter_door`` (turn by ``angle`` with odometry; ``done`` in
  ServoState when finished), ``stop``; anything else stops, and says so in ServoState.
* The camera option group: ``--hfov-deg``, ``--pitch-deg`` and ``--cam-height`` turn pixels into angles and
  metres; the principal point comes with each VP (``--cx``, ``--cy`` are the vp process's).
"""

from __future__ import annotations

import contextlib
import math
import time

from vnav.common import topics
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.camera_model import add_camera_arguments, camera_from_args
from vnav.common.errors import VnavError
from vnav.common.heading_control import ControlParams
from vnav.common.servo_loop import REF_WIDTH, ServoLoop


def add_arguments(p):
    add_bus_arguments(p)
    d = ControlParams()
    p.add_argument(
        "--speed", type=float, default=d.speed, help="forward speed along a corridor unless a behavior says, m/s"
    )
    p.add_argument(
        "--max-speed",
        type=float,
        default=d.max_speed,
        help="the servo never commands more, whatever a behavior asks, m/s (default %(default)s)",
    )
    p.add_argument("--k-p", type=float, default=d.k_p, help="eq. (8) gain")
    p.add_argument("--offset-gain", type=float, default=d.offset_gain, help="weight of delta_x (1 in the paper)")
    p.add_argument(
        "--settle",
        type=float,
        default=d.settle_m,
        help="steering on the corridor track, the lateral offset decays over this length, m (0: eq. 8 alone)",
    )
    p.add_argument("--max-omega", type=float, default=d.max_omega, help="the largest turn rate while following, rad/s")
    p.add_argument("--turn-rate", type=float, default=d.turn_rate, help="the largest turn rate in a turn, rad/s")
    p.add_argument(
        "--vp-timeout", type=float, default=d.vp_timeout_s, help="stop after this long without a valid VP, s"
    )
    p.add_argument(
        "--blind-distance",
        type=float,
        default=d.blind_distance_m,
        help="metres to go on odometry heading when frames come but give no valid VP (0: stop after "
        "--vp-timeout; a corridor's end hides the VP for its last ~3.5 m); it ends early when odometry does "
        "not advance for --vp-timeout, or after the time the distance takes at the lowest speed",
    )
    p.add_argument("--period", type=float, default=0.1, help="command period when no VP arrives, s")
    p.add_argument("--ttl", type=float, default=0.3, help="validity of each command, s")
    p.add_argument(
        "--behavior-timeout",
        type=float,
        default=1.5,
        help="stop when no mission/behavior message has come for this long, once one has (the mission sends "
        "one twice a second), s; 0: off",
    )
    p.add_argument(
        "--behavior",
        choices=("stop", "follow_corridor"),
        default="stop",
        help="behavior before the first mission/behavior message",
    )
    add_camera_arguments(p)


def params_from_args(args) -> ControlParams:
    cam = camera_from_args(args, width=REF_WIDTH)
    for name in ("max_speed", "speed", "max_omega", "turn_rate", "vp_timeout", "period", "ttl"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise VnavError(f"--{name.replace('_', '-')}: must be a positive number, got {v!r}")
    if not (math.isfinite(args.behavior_timeout) and args.behavior_timeout >= 0):
        raise VnavError(f"--behavior-timeout: must be 0 (off) or a positive number, got {args.behavior_timeout!r}")
    if args.speed > args.max_speed:
        raise VnavError(f"--speed {args.speed:g} is above --max-speed {args.max_speed:g}")
    return ControlParams(
        k_p=args.k_p,
        offset_gain=args.offset_gain,
        settle_m=max(0.0, args.settle),
        speed=args.speed,
        max_speed=args.max_speed,
        max_omega=args.max_omega,
        turn_rate=args.turn_rate,
        vp_timeout_s=args.vp_timeout,
        s_u=cam.s_u,
        blind_distance_m=max(0.0, args.blind_distance),
        pitch=cam.pitch,
        cam_height=cam.cam_height,
        width=REF_WIDTH,
    )


def run(args) -> int:
    params = params_from_args(args)  # a bad camera description is a one-line error, before the bus
    with Node("servo", BusConfig.from_args(args)) as node:
        loop = ServoLoop(
            params,
            period_s=args.period,
            ttl_s=args.ttl,
            behavior=args.behavior,
            behavior_timeout_s=args.behavior_timeout,
            log=node.log,
        )
        commands = node.publisher(topics.CMD_VEL)
        states = node.publisher(topics.CONTROL_STATE)
        vps = node.latest(topics.VISION_VP)
        newest: dict = {}  # the newest odometry and behavior, set on Zenoh threads (one item, atomically)
        node.subscribe(topics.ODOM, lambda m: newest.update(odom=m))
        node.subscribe(topics.BEHAVIOR, lambda m: newest.update(behavior=m))
        while node.running:
            node.tick()
            vp = vps.take(timeout=min(0.05, args.period))
            with node.timed() if vp is not None else contextlib.nullcontext():
                command, state = loop.step(time.monotonic(), vp, newest.get("odom"), newest.get("behavior"))
            if command is not None:
                commands.put(command)
            if state is not None:
                states.put(state)
            node.set_state(*loop.health)
    return 0
