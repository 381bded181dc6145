"""Every topic vnav carries, defined once: its key (under ``vnav/<robot-id>/``), its message type, whether
frames on it may be dropped, and the rate it is expected at.

A ``Topic`` is its relative key (a ``str``), so it can be used wherever a key is, and it carries the rest:
the bus subscribes, decodes and chooses congestion control from it, so a call site names a topic and
nothing else (``node.publisher(topics.CMD_VEL)``, ``node.latest(topics.CAMERA_IMAGE)``).
"""

from __future__ import annotations

from vnav.common.messages import (
    BaseSensors,
    BaseStatus,
    Behavior,
    EStop,
    Health,
    Image,
    Message,
    MissionState,
    NodeView,
    Odometry,
    PlaceEstimate,
    ServoState,
    TruePose,
    VanishingPoint,
    VelocityCommand,
)


class Topic(str):
    """A relative key with what travels on it.

    ``frames``: consumers take the newest only and publishers drop under congestion (camera frames);
    everything else is sent express and waits briefly rather than being lost (commands, states).
    ``rate_hz``: the rate it is published at in normal running (None: on change or on request).
    """

    type: type[Message] | None
    frames: bool
    rate_hz: float | None
    doc: str

    def __new__(
        cls, rel: str, mtype: type[Message] | None, doc: str, *, frames: bool = False, rate_hz: float | None = None
    ):
        t = super().__new__(cls, rel)
        t.type, t.frames, t.rate_hz, t.doc = mtype, frames, rate_hz, doc
        return t

    def at(self, name: str) -> Topic:
        """The topic of one process on a per-process family (``HEALTH.at("vp")`` is ``health/vp``)."""
        if not self.endswith("/*"):
            raise ValueError(f"{self} is not a per-process family of topics")
        return Topic(self[:-1] + name, self.type, self.doc, frames=self.frames, rate_hz=self.rate_hz)


CAMERA_IMAGE = Topic("camera/image", Image, "full-resolution frames (192x144 by default)", frames=True, rate_hz=15)
CAMERA_THUMB = Topic("camera/thumb", Image, "downscaled frames for an offboard matcher", frames=True, rate_hz=15)
VISION_VP = Topic("vision/vp", VanishingPoint, "one vanishing point per frame the vp process takes", rate_hz=15)
CMD_VEL = Topic("control/cmd_vel", VelocityCommand, "the servo's velocity commands", rate_hz=15)
CONTROL_STATE = Topic("control/state", ServoState, "the servo's behavior and why it stopped", rate_hz=10)
ODOM = Topic("base/odom", Odometry, "dead-reckoned pose from the base's wheel encoders", rate_hz=20)
BASE_STATUS = Topic("base/status", BaseStatus, "the serial link and the base's state", rate_hz=5)
BASE_SENSORS = Topic(
    "base/sensors", BaseSensors, "the base's bumpers, cliff sensors, wheel drops and range readings", rate_hz=5
)
PLACE = Topic("place", PlaceEstimate, "where the matcher puts the robot along its link", rate_hz=15)
PLACE_NODE = Topic(
    "place/node", NodeView, "each image against the nodes' stored views (maps with node views)", rate_hz=15
)
MISSION_STATE = Topic("mission/state", MissionState, "the mission's state and progress, and each event", rate_hz=5)
BEHAVIOR = Topic(
    "mission/behavior", Behavior, "what the mission asks the servo (on change, and every 0.5 s)", rate_hz=2
)
SIM_POSE = Topic("sim/pose", TruePose, "the simulator's true pose (ground truth, simulator only)", rate_hz=15)
ESTOP = Topic(
    "safety/estop", EStop, "the emergency stop: engage or release (on change, and every 0.2 s while engaged)", rate_hz=5
)
HEALTH = Topic("health/*", Health, "each process's health, once a second (health/<process>)", rate_hz=1)

# Queryables and liveliness: keys without a message stream of their own.
MISSION_GOAL = "mission/goal"  # queryable: MissionCommand -> MissionState
TEACH_COMMAND = "teach/command"  # queryable of vnav teach --drive: TeachCommand -> Reply (body: its state)
MAP = "map"  # queryable prefix: map/** (map/topology, map/refs/<link>)
ALIVE = "alive"  # alive/<process>: liveliness tokens

TOPICS: tuple[Topic, ...] = (
    CAMERA_IMAGE,
    CAMERA_THUMB,
    VISION_VP,
    CMD_VEL,
    CONTROL_STATE,
    ODOM,
    BASE_STATUS,
    BASE_SENSORS,
    PLACE,
    PLACE_NODE,
    MISSION_STATE,
    BEHAVIOR,
    SIM_POSE,
    ESTOP,
    HEALTH,
)


def markdown_table() -> str:
    """The topic table of docs/architecture.md (a test keeps the page equal to it)."""
    lines = [
        "| key (under vnav/<robot>/) | message | frames may drop | rate, Hz | what |",
        "| --- | --- | --- | --- | --- |",
    ]
    for t in TOPICS:
        rate = "on change" if t.rate_hz is None else f"{t.rate_hz:g}"
        lines.append(f"| {t} | {t.type.__name__} | {'yes' if t.frames else 'no'} | {rate} | {t.doc} |")
    return "\n".join(lines)
