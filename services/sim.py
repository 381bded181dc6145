"""``vnav run sim``: the simulated office floor, the robot, and an emulated base on a real pseudo-terminal.

The sim renders what the camera would see and publishes it exactly as the camera process does
(``camera/image`` and ``camera/thumb``, the thumbnail carrying its frame's seq), and the true pose on
``sim/pose`` (TruePose). The robot moves only on what arrives over the serial line: the real base driver
(``vnav run base --base NAME --port <pty>``) talks to the emulated firmware (``--base``: labmate,
create2 or kobuki; docs/bases.md) through a pseudo-terminal behind a stable symlink, printed at start. The
clocks (``lockstep``, ``realtime``) are ``common/simulation.py``'s.

The firmware's own timing (status stream, 1 s link watchdog) runs on wall time, as a real base's does; in
lock-step the status stream also keeps its rate on simulated time (lock-step runs several times faster than
real time: on wall time alone odometry would reach the driver every ~15 cm of motion).
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import time
from collections.abc import Callable

from vnav.common import ros2, topics
from vnav.common.base_backends import BASE_NAMES, profile
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.camera_model import add_camera_arguments, camera_from_args
from vnav.common.errors import VnavError
from vnav.common.kinematics import BaseParams
from vnav.common.obstacles import SENSOR_KITS, Crowd, SensedWorld, SensorKit
from vnav.common.render import DEFAULT_WORLD_LEVEL, WORLD_LEVELS, Renderer, parse_world_set, world_level
from vnav.common.ros2_emulator import Ros2BaseConfig, Ros2SimBase, ros2_image_topic
from vnav.common.sim_base import SimBase, emulator_config
from vnav.common.simulation import CLOCKS, THUMB_SIZE, SimClock, SimFrame, Simulation, start_pose
from vnav.common.world import load_floor


def add_arguments(p):
    add_bus_arguments(p)
    g = p.add_argument_group("world")
    g.add_argument("--floor", default=None, help="floor JSON file (default: the paper's four-corridor office)")
    g.add_argument(
        "--world-level",
        choices=WORLD_LEVELS,
        default=DEFAULT_WORLD_LEVEL,
        help="plain: walls, doors and posters as before; realistic: open doors, pilasters, radiators, notice boards, "
        "skirting per wall, a glossy floor, light pools, motion blur, auto-exposure, shot noise, JPEG "
        "(docs/simulator.md)",
    )
    g.add_argument(
        "--world-set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override one feature of the level, e.g. jpeg_quality=0,open_doors=0.8 (repeatable)",
    )
    g.add_argument("--seed", type=int, default=1, help="look of the floor, lighting, exposure, noise, wheel noise")
    g.add_argument("--start-corridor", default=None, help="corridor to start in (default: the floor file's)")
    g.add_argument("--start-s", type=float, default=None, help="metres along the start corridor")
    g.add_argument("--start-offset", type=float, default=None, help="metres left of the corridor's centre line")
    g.add_argument(
        "--start-heading", type=float, default=None, help="degrees off the corridor's axis, counter-clockwise positive"
    )
    add_camera_arguments(p, size=True)
    g = p.add_argument_group("frames")
    g.add_argument("--thumb-width", type=int, default=THUMB_SIZE[0])
    g.add_argument("--thumb-height", type=int, default=THUMB_SIZE[1])
    g.add_argument("--camera-id", default="cam0")
    g.add_argument(
        "--noise", type=float, default=None, help="sensor noise, grey levels (1 sigma; default: the level's)"
    )
    g.add_argument(
        "--exposure-variation", type=float, default=None, help="per-run exposure spread (default: the level's)"
    )
    g.add_argument("--flicker", type=float, default=None, help="per-frame exposure jitter (default: the level's)")
    g = p.add_argument_group("clock")
    g.add_argument("--clock", choices=CLOCKS, default="lockstep")
    g.add_argument("--fps", type=float, default=15.0, help="frames per second of simulated time")
    g.add_argument(
        "--step-timeout",
        type=float,
        default=0.5,
        help="lock-step: wall seconds a frame waits for its command before time moves on",
    )
    g.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0: run until stopped)")
    g.add_argument(
        "--link-wait",
        type=float,
        default=10.0,
        help="lock-step: wall seconds to wait for a driver to open the link before the first frame",
    )
    g = p.add_argument_group("base")
    g.add_argument("--base", choices=BASE_NAMES, default="labmate", help="the base emulated (docs/bases.md)")
    g.add_argument(
        "--pty",
        default=None,
        help="stable path of the emulated base's serial port (a symlink; default /tmp/vnav-<robot>-<base>)",
    )
    g.add_argument("--robot-radius", type=float, default=0.3)
    g.add_argument("--wheel-noise", type=float, default=0.02)
    g.add_argument("--slip", type=float, default=0.01)
    g.add_argument("--status-rate", type=float, default=20.0, help="status packets per second (labmate)")
    g.add_argument("--watchdog", type=float, default=1.0, help="firmware link watchdog, seconds (labmate)")
    g = p.add_argument_group("ROS 2 (instead of the Labmate pty and vnav's camera topics)")
    g.add_argument("--ros2", action="store_true", help="a ROS 2 base and camera on Zenoh (common/ros2_emulator.py)")
    g.add_argument("--ros2-layout", choices=ros2.LAYOUTS, default="ros2dds", help="their Zenoh keys")
    g.add_argument("--ros2-namespace", default="", help="the bridge's namespace (e.g. /bot1)")
    g.add_argument(
        "--ros2-compressed",
        action="store_true",
        help="the camera sends CompressedImage (JPEG) on camera/image_raw/compressed",
    )
    g = p.add_argument_group("obstacles and the base's sensors (common/obstacles.py)")
    g.add_argument("--people", type=int, default=0, help="people walking along and across the corridors")
    g.add_argument("--chair", action="store_true", help="a chair left in a corridor (beside the path or in it)")
    g.add_argument(
        "--obstacle-seed", type=int, default=None, help="where the people and the chair are (default --seed)"
    )
    g.add_argument(
        "--sensors", choices=SENSOR_KITS, default="none", help="the base's: none, bumpers, or range (bumpers and beams)"
    )


def run(args) -> int:
    import cv2

    cv2.setNumThreads(1)  # one frame is too small to share out; threads only compete with the other processes
    sim = _simulation(args)  # a bad floor or option fails here, at once, before the bus is joined
    print(sim.link_line(), flush=True)
    try:
        with Node("sim", BusConfig.from_args(args)) as node:
            put_frame = _camera(node, sim, args.ros2)
            pose_pub = node.publisher(topics.SIM_POSE)
            if sim.clock.lockstep:
                node.subscribe(topics.CMD_VEL, sim.on_command)  # which command answers which frame
            with contextlib.suppress(ValueError):  # not the main thread: no reopen on SIGHUP
                signal.signal(signal.SIGHUP, lambda *_: sim.request_reopen())
            while node.running and not sim.done:
                out = sim.step(time.monotonic())
                if out.reopened:
                    print(sim.link_line(reopened=True), flush=True)
                if out.frame_due:
                    with node.timed():
                        frame = sim.render()
                    put_frame(frame)
                    pose_pub.put(frame.pose)
                elif out.pose is not None:
                    pose_pub.put(out.pose)
                if out.health_due:
                    node.set_state(*sim.health())
                node.tick()
                sim.wait()
    finally:
        sim.close()
    return 0


def _camera(node, sim: Simulation, ros2: bool) -> Callable[[SimFrame], None]:
    """Where the frames go: vnav's camera topics, as the camera process publishes them, or (``--ros2``) the
    ROS 2 camera's topic, of which the edge makes vnav's frame and thumbnail (the ROS 2 base joins the bus)."""
    if ros2:
        sim.base.attach(node)  # the emulated ROS 2 base and camera speak CDR on their own keys
        return lambda frame: sim.base.publish_frame(frame.image.array(), frame.image.stamp_ns)
    image_pub, thumb_pub = node.publisher(topics.CAMERA_IMAGE), node.publisher(topics.CAMERA_THUMB)

    def put(frame: SimFrame) -> None:
        thumb_pub.seq = image_pub.put(frame.image).seq - 1  # a thumbnail carries the seq of its frame
        thumb_pub.put(frame.thumb)

    return put


def _simulation(args) -> Simulation:
    """The options, read into the simulation's pieces (VnavError names a bad one)."""
    if args.status_rate < 1 or args.status_rate > 200:
        raise VnavError(f"--status-rate {args.status_rate}: use 1..200")
    if args.thumb_width < 4 or args.thumb_height < 4:
        raise VnavError("thumbnails must be at least 4x4")
    clock = SimClock(args.clock, args.fps, args.step_timeout, args.link_wait, args.max_frames)
    given = {"noise_sigma": args.noise, "exposure_variation": args.exposure_variation, "flicker": args.flicker}
    features, settings = world_level(
        args.world_level,
        args.seed,
        parse_world_set(args.world_set),
        **{k: v for k, v in given.items() if v is not None},
    )
    floor = load_floor(args.floor, seed=args.seed, features=features)
    start = start_pose(
        floor, args.start_corridor, args.start_s, args.start_offset, args.start_heading, args.robot_radius
    )
    renderer = Renderer(floor, camera_from_args(args), settings)
    if args.ros2:
        layout = ros2.Layout(args.ros2_layout, args.ros2_namespace)
        params = BaseParams(radius=args.robot_radius, wheel_noise=args.wheel_noise, slip=args.slip)
        base = Ros2SimBase(
            Ros2BaseConfig(layout, image=ros2_image_topic(args.ros2_compressed), compressed=args.ros2_compressed),
            start,
            floor.walls,
            params,
            args.seed,
        )
        return Simulation(floor, renderer, base, clock, args.camera_id, (args.thumb_width, args.thumb_height))
    kit = SensorKit(args.sensors)
    world = None
    if args.people or args.chair or kit.name != "none":
        oseed = args.seed if args.obstacle_seed is None else args.obstacle_seed
        crowd = Crowd(floor, args.people, args.chair, oseed, args.robot_radius) if args.people or args.chair else None
        world = SensedWorld(floor.walls, crowd, kit, args.robot_radius, seed=oseed)
    emulator = emulator_config(args.base, args.status_rate, args.watchdog)
    if kit.name != "none":  # the bumpers and beams are the Labmate-like base's (docs/labmate-protocol.md)
        if args.base != "labmate":
            raise VnavError(f"--sensors {kit.name} is the labmate base's; the {args.base} reports its own sensors")
        emulator = dataclasses.replace(emulator, bumpers=kit.bumpers, range_bearings=kit.range_bearings)
    base = SimBase(
        args.pty or profile(args.base).port(args.robot),
        start,
        floor.walls,
        BaseParams(radius=args.robot_radius, wheel_noise=args.wheel_noise, slip=args.slip),
        emulator,
        seed=args.seed,
        base=args.base,
        world=world,
    )
    sim = Simulation(floor, renderer, base, clock, args.camera_id, (args.thumb_width, args.thumb_height))
    if world is not None and world.crowd is not None:  # the camera sees the people and the chair the base senses
        sim.obstacles = lambda t: world.obstacles  # (the crowd moves with the base's simulated time)
    return sim
