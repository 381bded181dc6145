"""``vnav run ros2``: the ROS 2 edge. vnav drives a ROS 2 base and reads a ROS 2 camera, with no ROS
installed here: CDR over Zenoh on zenoh-bridge-ros2dds's keys (or rmw_zenoh's, ``--layout rmw_zenoh``).

In: ``control/cmd_vel``, ``safety/estop``; ROS ``nav_msgs/msg/Odometry`` on ``--odom`` and
``sensor_msgs/msg/Image`` (or ``CompressedImage`` with ``--compressed``) on ``--image``. Out: ROS
``geometry_msgs/msg/Twist`` on ``--cmd-vel``; ``base/odom``, ``base/status``, ``camera/image`` and
``camera/thumb`` as the base driver and the camera publish them. It stands in for both. The loop's step
(``EdgeLoop``: the ROS samples in, vnav's messages out) and the safety rules (deadman, no motion on stale
odometry, e-stop hold, zero on shutdown) are ``common/ros2_edge.py``'s; what a ROS 2 user runs on their side
is docs/ros2.md.
"""

from __future__ import annotations

import contextlib
import time

from vnav.common import ros2, topics
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.ros2_bus import Ros2Bus
from vnav.common.ros2_edge import EdgeConfig, EdgeLoop, FrameConfig, Ros2Edge


def add_arguments(p):
    add_bus_arguments(p)
    g = p.add_argument_group("ROS 2")
    g.add_argument("--layout", choices=ros2.LAYOUTS, default="ros2dds", help="Zenoh keys of the ROS 2 side")
    g.add_argument("--namespace", default="", help="zenoh-bridge-ros2dds's namespace (e.g. /bot1), or the ROS one")
    g.add_argument("--domain-id", type=int, default=0, help="rmw_zenoh: ROS_DOMAIN_ID")
    g.add_argument("--distro", choices=ros2.DISTROS, default="jazzy", help="message definitions and type hashes")
    g.add_argument("--cmd-vel", default="cmd_vel", help="ROS topic of the base's velocity commands")
    g.add_argument("--odom", default="odom", help="ROS topic of the base's odometry")
    g.add_argument("--image", default="camera/image_raw", help="ROS topic of the camera ('' for no camera)")
    g.add_argument("--compressed", action="store_true", help="the camera topic is a CompressedImage (JPEG/PNG)")
    g = p.add_argument_group("frames (as the camera process publishes them)")
    g.add_argument("--width", type=int, default=192)
    g.add_argument("--height", type=int, default=144)
    g.add_argument("--thumb-width", type=int, default=64)
    g.add_argument("--thumb-height", type=int, default=48)
    g.add_argument("--camera-id", default="cam0")
    g = p.add_argument_group("safety")
    d = EdgeConfig()
    g.add_argument("--deadman", type=float, default=d.deadman_s, help="seconds without a valid command before zero")
    g.add_argument("--rate", type=float, default=d.rate_hz, help="Twists a second while moving or repeating zero")
    g.add_argument("--zero-repeat", type=float, default=d.zero_repeat_s, help="seconds zero is repeated after a stop")
    g.add_argument("--odom-timeout", type=float, default=d.odom_timeout_s, help="older odometry: no motion")
    g.add_argument("--max-speed", type=float, default=d.max_speed, help="m/s, commands are capped at it")
    g.add_argument("--max-turn-rate", type=float, default=d.max_omega, help="rad/s, commands are capped at it")


def run(args) -> int:
    f = FrameConfig(args.width, args.height, args.thumb_width, args.thumb_height, args.camera_id, args.compressed)
    layout = ros2.Layout(args.layout, args.namespace, args.domain_id, args.distro)
    cfg = EdgeConfig(args.deadman, args.rate, args.zero_repeat, args.odom_timeout, args.max_speed, args.max_turn_rate)
    edge = Ros2Edge(cfg, args.distro, layout.key(args.cmd_vel, ros2.TWIST))
    loop = EdgeLoop(edge, f)
    with Node("ros2", BusConfig.from_args(args)) as node:
        ros = Ros2Bus(node, layout)
        twist_pub = ros.publisher(args.cmd_vel, ros2.TWIST)
        odom_pub, status_pub = node.publisher(topics.ODOM), node.publisher(topics.BASE_STATUS)
        image_pub, thumb_pub = node.publisher(topics.CAMERA_IMAGE), node.publisher(topics.CAMERA_THUMB)
        node.subscribe(topics.CMD_VEL, lambda c: edge.command(c, time.monotonic()))
        node.subscribe(topics.ESTOP, lambda e: edge.estop(e, time.monotonic()))
        ros.subscribe(args.odom, ros2.ODOMETRY, loop.on_odometry)
        if args.image:
            ros.subscribe(args.image, f.ros_type, loop.on_image)
        ros.announce()
        print(f"ros2: {layout.kind} keys, cmd_vel on {twist_pub.key}", flush=True)
        try:
            while node.running:
                with node.timed() if loop.frame_waiting else contextlib.nullcontext():  # a frame's work
                    out = loop.step(time.monotonic(), time.time_ns())
                for odom in out.odometry:
                    odom_pub.put(odom)
                if out.frame is not None:
                    thumb_pub.seq = image_pub.put(out.frame[0]).seq - 1  # a thumbnail carries its frame's seq
                    thumb_pub.put(out.frame[1])
                for key, why in out.invalid:
                    node.invalid(key, why)
                if out.twist is not None:
                    twist_pub.put(ros2.twist(*out.twist, args.distro))
                if out.status is not None:
                    status_pub.put(out.status)
                node.set_state(*edge.health)
                node.tick()
                edge.wake.wait(edge.wait_s(time.monotonic()))
        finally:
            for v, w in edge.close_twists():  # zero on the way out; if we die instead, the base's own timeout
                twist_pub.put(ros2.twist(v, w, args.distro))
    return 0
