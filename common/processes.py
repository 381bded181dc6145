"""The table of vnav's processes, in start order: the one place that says which processes exist, what
each reads and writes, and where it runs. ``vnav run NAME`` dispatches on it; the launcher, the demo, the
systemd unit test and docs/architecture.md's process table are read from it.

A process's module provides ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from vnav.common import topics as T

# Where a process runs: on the robot's PC, on a workstation, on either (the recorder: the workstation, or
# the robot where there is none), or only in simulation (the simulator stands in for camera and base).
ROBOT, WORKSTATION, EITHER, SIMULATION = "robot", "workstation", "either", "simulation"
# The ROS 2 edge runs on the robot's PC in place of base (and camera) when the base is a ROS 2 robot: its
# unit ships, but no target pulls it in (enable it by hand there; docs/ros2.md).
ROS2_ROBOT = "robot (a ROS 2 base)"
VIEWER = "viewer"  # a viewer's machine (the read-only identity), started by hand: no systemd unit


@dataclass(frozen=True)
class Process:
    name: str
    summary: str  # one line, for `vnav run --help` and the docs
    inputs: tuple[str, ...]  # topics, or what else it reads (a device, a serial port)
    outputs: tuple[str, ...]
    host: str  # ROBOT, WORKSTATION, EITHER, SIMULATION (stands in for camera and base), ROS2_ROBOT or VIEWER

    @property
    def module(self) -> str:
        return f"vnav.services.{self.name}"

    def load(self, what: str = "run"):
        """The process module's ``add_arguments`` or ``run``."""
        return getattr(importlib.import_module(self.module), what)


PROCESSES: tuple[Process, ...] = (
    Process("router", "the Zenoh router every other process is a client of", (), (), ROBOT),
    Process(
        "camera",
        "frames from a V4L2 device, a video file or an image folder",
        ("a V4L2 device, video file or image folder",),
        (T.CAMERA_IMAGE, T.CAMERA_THUMB),
        ROBOT,
    ),
    Process(
        "sim",
        "the simulated office: rendered frames, the emulated Labmate on a pseudo-terminal",
        ("serial commands on a pseudo-terminal", f"{T.CMD_VEL} (lock-step clock)"),
        (T.CAMERA_IMAGE, T.CAMERA_THUMB, T.SIM_POSE),
        SIMULATION,
    ),
    Process(
        "base",
        "the base driver (labmate, create2, kobuki): velocity commands to the serial line, odometry back",
        (T.CMD_VEL, T.ESTOP, "the base's serial port"),
        (T.ODOM, T.BASE_STATUS, T.BASE_SENSORS),
        ROBOT,
    ),
    Process(
        "ros2",
        "the ROS 2 edge: velocity commands to a ROS 2 base's cmd_vel (CDR over Zenoh), its odometry and camera back",
        (T.CMD_VEL, T.ESTOP, "ROS 2 odom (nav_msgs/Odometry)", "ROS 2 camera (sensor_msgs/Image)"),
        ("ROS 2 cmd_vel (geometry_msgs/Twist)", T.ODOM, T.BASE_STATUS, T.CAMERA_IMAGE, T.CAMERA_THUMB),
        ROS2_ROBOT,
    ),
    Process(
        "vp",
        "the vanishing point and guidelines of each newest frame",
        (f"{T.CAMERA_IMAGE} (newest only)",),
        (T.VISION_VP,),
        ROBOT,
    ),
    Process(
        "servo",
        "heading servo on the vanishing point, turns on odometry, the camera watchdog",
        (T.VISION_VP, T.BEHAVIOR, T.ODOM),
        (T.CMD_VEL, T.CONTROL_STATE),
        ROBOT,
    ),
    Process(
        "matcher",
        "place along the route by matching thumbnails against the reference images",
        (f"{T.CAMERA_THUMB} (newest only)", T.ODOM),
        (T.PLACE, T.PLACE_NODE, f"{T.MAP}/** (queryable)"),
        WORKSTATION,
    ),
    Process(
        "mission",
        "the topological map's route: behaviors per link and node, node confirmation",
        (T.PLACE, T.PLACE_NODE, T.ODOM, T.CONTROL_STATE, T.BASE_STATUS),
        (T.BEHAVIOR, T.MISSION_STATE, f"{T.MISSION_GOAL} (queryable)"),
        ROBOT,
    ),
    Process("recorder", "every topic of the robot into an MCAP file", ("vnav/<robot>/**",), ("an MCAP file",), EITHER),
    Process(
        "console",
        "the live console: a web page bridged to the bus (reads as viewer, commands as operator)",
        (T.CAMERA_IMAGE, T.VISION_VP, T.MISSION_STATE, T.CONTROL_STATE, T.CMD_VEL, T.PLACE, T.HEALTH),
        (f"{T.MISSION_GOAL} (queries)", T.ESTOP, f"{T.CMD_VEL} (teleop)", "a web page and its WebSockets"),
        EITHER,
    ),
    Process(
        "foxglove",
        "the robot live in Foxglove, over its WebSocket protocol (read-only)",
        ("every topic, one subscription each",),
        ("a Foxglove WebSocket server (ws://127.0.0.1:8765)",),
        VIEWER,
    ),
)

NAMES: tuple[str, ...] = tuple(p.name for p in PROCESSES)


def process(name: str) -> Process:
    for p in PROCESSES:
        if p.name == name:
            return p
    raise KeyError(f"no process {name!r} (processes: {', '.join(NAMES)})")


def markdown_table() -> str:
    """The process table of docs/architecture.md (a test keeps the page equal to it)."""
    lines = ["| process | runs on | in | out | what |", "| --- | --- | --- | --- | --- |"]
    for p in PROCESSES:
        lines.append(f"| {p.name} | {p.host} | {', '.join(p.inputs)} | {', '.join(p.outputs)} | {p.summary} |")
    return "\n".join(lines)
