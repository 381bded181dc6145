"""Every message type vnav carries, defined once, with its msgpack encoding.

Wire format: one msgpack map per message with ``_t`` (type name), ``_v`` (schema version) and the
fields by name. Every message has ``stamp_ns`` (source time, ns since the epoch, or sim time in
lock-step) and ``seq`` (per-publisher counter).

``decode`` validates everything a process relies on: the type and version, the type of every field,
ranges, finite floats, and the image byte count against width*height. Anything invalid raises
``DecodeError`` whose message names the field; nothing else escapes a decoder.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack

MAX_PAYLOAD = 64 * 1024 * 1024  # largest payload we try to unpack at all
MAX_DIM = 8192  # largest image side


class DecodeError(ValueError):
    """A payload that is not a valid message. The text names the message type and field."""


# ---------------------------------------------------------------------------------------------
# Field specifications: each checks one value and returns it normalised, or raises DecodeError.


class Spec:
    def check(self, name: str, value: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Float(Spec):
    lo: float = -math.inf
    hi: float = math.inf

    def check(self, name, value):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DecodeError(f"{name}: expected a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise DecodeError(f"{name}: not finite ({value})")
        if not (self.lo <= value <= self.hi):
            raise DecodeError(f"{name}: {value} outside [{self.lo}, {self.hi}]")
        return value


@dataclass(frozen=True)
class Int(Spec):
    lo: int = -(2**63)
    hi: int = 2**63 - 1

    def check(self, name, value):
        if isinstance(value, bool) or not isinstance(value, int):
            raise DecodeError(f"{name}: expected an integer, got {type(value).__name__}")
        if not (self.lo <= value <= self.hi):
            raise DecodeError(f"{name}: {value} outside [{self.lo}, {self.hi}]")
        return value


@dataclass(frozen=True)
class Bool(Spec):
    def check(self, name, value):
        if not isinstance(value, bool):
            raise DecodeError(f"{name}: expected a boolean, got {type(value).__name__}")
        return value


@dataclass(frozen=True)
class Str(Spec):
    max_len: int = 256
    choices: tuple[str, ...] | None = None

    def check(self, name, value):
        if not isinstance(value, str):
            raise DecodeError(f"{name}: expected a string, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise DecodeError(f"{name}: longer than {self.max_len} characters")
        if self.choices is not None and value not in self.choices:
            raise DecodeError(f"{name}: {value!r} is not one of {', '.join(self.choices)}")
        return value


@dataclass(frozen=True)
class Bytes(Spec):
    max_len: int = MAX_PAYLOAD

    def check(self, name, value):
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise DecodeError(f"{name}: expected bytes, got {type(value).__name__}")
        value = bytes(value)
        if len(value) > self.max_len:
            raise DecodeError(f"{name}: longer than {self.max_len} bytes")
        return value


@dataclass(frozen=True)
class List(Spec):
    item: Spec
    min_len: int = 0
    max_len: int = 1024

    def check(self, name, value):
        if not isinstance(value, (list, tuple)):
            raise DecodeError(f"{name}: expected a list, got {type(value).__name__}")
        if not (self.min_len <= len(value) <= self.max_len):
            raise DecodeError(f"{name}: length {len(value)} outside [{self.min_len}, {self.max_len}]")
        return [self.item.check(f"{name}[{i}]", v) for i, v in enumerate(value)]


@dataclass(frozen=True)
class Tuple(Spec):
    items: tuple[Spec, ...]

    def check(self, name, value):
        if not isinstance(value, (list, tuple)) or len(value) != len(self.items):
            raise DecodeError(f"{name}: expected a list of {len(self.items)} items")
        return [s.check(f"{name}[{i}]", v) for i, (s, v) in enumerate(zip(self.items, value, strict=True))]


@dataclass(frozen=True)
class Map(Spec):
    """A map from short strings to values of one spec."""

    value: Spec
    max_len: int = 256

    def check(self, name, value):
        if not isinstance(value, dict):
            raise DecodeError(f"{name}: expected a map, got {type(value).__name__}")
        if len(value) > self.max_len:
            raise DecodeError(f"{name}: more than {self.max_len} entries")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str) or len(k) > 256:
                raise DecodeError(f"{name}: keys must be strings of at most 256 characters")
            out[k] = self.value.check(f"{name}[{k!r}]", v)
        return out


def spec(s: Spec, default: Any = None, factory: Any = None):
    """A dataclass field carrying its wire specification."""
    if factory is not None:
        return field(default_factory=factory, metadata={"spec": s})
    return field(default=default, metadata={"spec": s})


STAMP = Int(0, 2**63 - 1)
SEQ = Int(0, 2**64 - 1)
SHORT = Str(64)
TEXT = Str(512)

T = TypeVar("T", bound="Message")
REGISTRY: dict[str, type[Message]] = {}


@dataclass
class Message:
    """Base of every message: schema version, source stamp and sequence number."""

    TYPE: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    stamp_ns: int = spec(STAMP, 0)
    seq: int = spec(SEQ, 0)

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if cls.TYPE:
            REGISTRY[cls.TYPE] = cls

    def to_dict(self) -> dict:
        d = {"_t": self.TYPE, "_v": self.VERSION}
        for f in dataclasses.fields(self):
            d[f.name] = getattr(self, f.name)
        return d

    def encode(self) -> bytes:
        return msgpack.packb(self.to_dict(), use_bin_type=True)

    @classmethod
    def from_dict(cls: type[T], d: Any) -> T:
        name = cls.TYPE
        if not isinstance(d, dict):
            raise DecodeError(f"{name}: expected a map, got {type(d).__name__}")
        if d.get("_t") != name:
            raise DecodeError(f"{name}._t: expected {name!r}, got {d.get('_t')!r}")
        if d.get("_v") != cls.VERSION:
            raise DecodeError(f"{name}._v: schema version {d.get('_v')!r}, this build reads {cls.VERSION}")
        values = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                raise DecodeError(f"{name}.{f.name}: missing")
            values[f.name] = f.metadata["spec"].check(f"{name}.{f.name}", d[f.name])
        msg = cls(**values)
        msg.validate()
        return msg

    @classmethod
    def decode(cls: type[T], payload: bytes | bytearray | memoryview) -> T:
        return cls.from_dict(unpack(payload, cls.TYPE))

    def validate(self) -> None:
        """Checks that span several fields; raises DecodeError."""


def unpack(payload: Any, name: str = "message") -> Any:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise DecodeError(f"{name}: payload is {type(payload).__name__}, not bytes")
    if len(payload) > MAX_PAYLOAD:
        raise DecodeError(f"{name}: payload of {len(payload)} bytes is larger than {MAX_PAYLOAD}")
    try:
        return msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises many kinds on garbage; all mean "not a message"
        raise DecodeError(f"{name}: not a msgpack payload ({type(e).__name__})") from None


def decode_any(payload: bytes) -> Message:
    """Decode a payload of any registered type (for the recorder, replay and tools)."""
    d = unpack(payload)
    t = d.get("_t") if isinstance(d, dict) else None
    cls = REGISTRY.get(t) if isinstance(t, str) else None
    if cls is None:
        raise DecodeError(f"message._t: unknown message type {t!r}")
    return cls.from_dict(d)


def type_name(payload: bytes) -> str | None:
    """The ``_t`` of a payload, or None if it has none (cheap peek for the recorder)."""
    try:
        d = unpack(payload)
    except DecodeError:
        return None
    t = d.get("_t") if isinstance(d, dict) else None
    return t if isinstance(t, str) else None


# JPEG start-of-frame markers (baseline, extended, progressive, lossless; Huffman or arithmetic): the
# segment that carries the frame's height and width. C4 (DHT), C8 (JPG) and CC (DAC) are not frames.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_JPEG_NO_LENGTH = {0x01, *range(0xD0, 0xD8)}  # TEM and RSTn stand alone


def jpeg_frame_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's frame header, read without decoding (a walk over the segment
    headers before the first scan). Raises DecodeError for data that is not a JPEG or has no size."""
    if data[:2] != b"\xff\xd8":
        raise DecodeError("Image.data: not a JPEG (no start-of-image marker)")
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise DecodeError(f"Image.data: JPEG segment header expected at byte {i}")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker in _JPEG_NO_LENGTH:
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, or start of scan: the frame header must come before
            break
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if length < 2:
            raise DecodeError(f"Image.data: JPEG segment of length {length} at byte {i}")
        if marker in _JPEG_SOF:
            if length < 8 or i + 9 > n:
                raise DecodeError("Image.data: JPEG frame header is cut short")
            height = int.from_bytes(data[i + 5 : i + 7], "big")
            width = int.from_bytes(data[i + 7 : i + 9], "big")
            if width == 0 or height == 0:
                raise DecodeError(f"Image.data: JPEG header says {width} x {height}")
            return width, height
        i += 2 + length
    raise DecodeError("Image.data: JPEG has no frame header (no size) before its image data")


# ---------------------------------------------------------------------------------------------
# The messages.

ENCODINGS = ("mono8", "jpeg")


@dataclass
class Image(Message):
    """A camera frame: mono8 (row-major, width*height bytes) or JPEG."""

    TYPE: ClassVar[str] = "Image"
    camera_id: str = spec(SHORT, "cam0")
    width: int = spec(Int(1, MAX_DIM), 1)
    height: int = spec(Int(1, MAX_DIM), 1)
    encoding: str = spec(Str(16, ENCODINGS), "mono8")
    data: bytes = spec(Bytes(), b"\x00")

    def validate(self):
        if self.encoding == "mono8" and len(self.data) != self.width * self.height:
            raise DecodeError(f"Image.data: {len(self.data)} bytes, expected width*height = {self.width * self.height}")
        if self.encoding == "jpeg" and len(self.data) < 4:
            raise DecodeError("Image.data: too short for a JPEG")
        if self.encoding == "jpeg":
            # A JPEG's header must say the message's size (which the width/height specs bound): the decoder
            # allocates what the header says, and 333 bytes can claim 30000 x 30000 (1.7 GB, 4 s to decode).
            try:
                size = jpeg_frame_size(self.data)
            except DecodeError:  # no readable header: array() refuses it, and vp answers the frame no_image
                return
            self._check_jpeg_size(size)

    def _check_jpeg_size(self, size: tuple[int, int]) -> None:
        if size != (self.width, self.height):
            raise DecodeError(
                f"Image.data: JPEG header says {size[0]} x {size[1]}, the message {self.width} x {self.height}"
            )

    def array(self):
        """The frame as a (height, width) uint8 array (decodes JPEG)."""
        import numpy as np

        if self.encoding == "mono8":
            return np.frombuffer(self.data, np.uint8).reshape(self.height, self.width)
        import cv2

        self._check_jpeg_size(jpeg_frame_size(self.data))  # before the decoder allocates what the header says
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None or img.shape != (self.height, self.width):
            raise DecodeError("Image.data: JPEG does not decode to width x height")
        return img

    @classmethod
    def from_array(cls, img, stamp_ns: int, seq: int, camera_id: str = "cam0") -> Image:
        h, w = img.shape[:2]
        return cls(
            stamp_ns=stamp_ns, seq=seq, camera_id=camera_id, width=w, height=h, encoding="mono8", data=img.tobytes()
        )


LINE = Tuple((Float(), Float(), Float()))  # a*x + b*y + c = 0 in pixel coordinates, (a, b) unit
VP_REASONS = (
    "ok",
    "too_few_points",
    "parallel_lines",
    "implausible",
    "sigma_too_large",
    "no_image",
    "off_horizon",  # issue 13: a known camera's VP off its horizon
)


@dataclass
class VanishingPoint(Message):
    """The corridor vanishing point, pixel coordinates (origin top-left pixel, x right, y down).

    ``cx, cy`` is the principal point used; the control law's centred coordinate is ``x_v - cx``.
    ``crossings`` (pixels) are the left and the right guideline's crossings of the principal row, relative
    to the VP column (empty without both guidelines); ``delta_x`` is their mean, as in the paper (see
    common/camera_model.py), 0 without them. ``sigma`` is the 1-sigma error of ``x_v`` (pixels) from edge
    localisation. ``image_seq`` is the seq of the frame it was measured on.
    """

    TYPE: ClassVar[str] = "VanishingPoint"
    image_seq: int = spec(SEQ, 0)
    width: int = spec(Int(1, MAX_DIM), 192)
    height: int = spec(Int(1, MAX_DIM), 144)
    cx: float = spec(Float(-1e6, 1e6), 96.0)
    cy: float = spec(Float(-1e6, 1e6), 72.0)
    x_v: float = spec(Float(-1e6, 1e6), 0.0)
    y_v: float = spec(Float(-1e6, 1e6), 0.0)
    sigma: float = spec(Float(0.0, 1e9), 0.0)
    delta_x: float = spec(Float(-1e6, 1e6), 0.0)
    line_left: list = spec(LINE, factory=lambda: [0.0, 0.0, 0.0])
    line_right: list = spec(LINE, factory=lambda: [0.0, 0.0, 0.0])
    crossings: list = spec(List(Float(-1e6, 1e6), 0, 2), factory=list)  # [left, right], or []
    inliers_left: int = spec(Int(0, 10**7), 0)
    inliers_right: int = spec(Int(0, 10**7), 0)
    valid: bool = spec(Bool(), False)
    reason: str = spec(Str(32, VP_REASONS), "ok")
    mode: str = spec(SHORT, "")
    proc_ms: float = spec(Float(0.0, 1e6), 0.0)

    def validate(self):
        if len(self.crossings) == 1:
            raise DecodeError("VanishingPoint.crossings: one value; expected [left, right] or none")


MAX_V = 2.0  # m/s, far above what the Labmate is ever asked for
MAX_OMEGA = 4.0  # rad/s


@dataclass
class VelocityCommand(Message):
    """Forward speed (m/s) and turn rate (rad/s, counter-clockwise positive); valid for ``ttl_s``."""

    TYPE: ClassVar[str] = "VelocityCommand"
    v: float = spec(Float(-MAX_V, MAX_V), 0.0)
    omega: float = spec(Float(-MAX_OMEGA, MAX_OMEGA), 0.0)
    source: str = spec(SHORT, "")
    ttl_s: float = spec(Float(0.0, 5.0), 0.3)
    image_seq: int = spec(SEQ, 0)  # the frame this command answers (lock-step), 0 if none


@dataclass
class Odometry(Message):
    """Unwrapped odometry in the base's start frame: metres, radians (theta unwrapped), m/s, rad/s."""

    TYPE: ClassVar[str] = "Odometry"
    x: float = spec(Float(-1e7, 1e7), 0.0)
    y: float = spec(Float(-1e7, 1e7), 0.0)
    theta: float = spec(Float(-1e7, 1e7), 0.0)
    v: float = spec(Float(-100.0, 100.0), 0.0)
    omega: float = spec(Float(-100.0, 100.0), 0.0)
    distance: float = spec(Float(0.0, 1e9), 0.0)  # path length travelled, metres


BASE_STATES = ("disconnected", "syncing", "ok", "stopped", "fault")
SAFETY_HOLDS = ("", "estop", "cliff", "bump", "obstacle", "slow")  # common/motion_safety.py's HOLDS


SENSOR_KINDS = ("bump", "cliff", "wheel_drop", "range", "proximity")


@dataclass
class BaseStatus(Message):
    TYPE: ClassVar[str] = "BaseStatus"
    state: str = spec(Str(16, BASE_STATES), "disconnected")
    port: str = spec(Str(256), "")
    motors_enabled: bool = spec(Bool(), False)
    deadman: bool = spec(Bool(), True)  # true while stopped for lack of a valid command
    battery_v: float = spec(Float(0.0, 100.0), 0.0)
    frames_ok: int = spec(Int(0), 0)
    frames_bad: int = spec(Int(0), 0)
    reconnects: int = spec(Int(0), 0)
    error: str = spec(TEXT, "")
    # what the base's last status packet said of itself, and the packets the driver could not trust
    stalled: bool = spec(Bool(), False)  # the base's stall flag: it is pushing against something
    watchdog: bool = spec(Bool(), False)  # the base's watchdog flag: its link watchdog stopped the motors
    unknown_flags: int = spec(Int(0, 0xFFFF), 0)  # flag bits this driver does not know (newer firmware)
    implausible: int = spec(Int(0), 0)  # status packets refused: beyond the base's speed or acceleration, or a jump
    base: str = spec(Str(16), "")  # the backend driving it: labmate, create2, kobuki (docs/bases.md)
    # the safety stage (common/motion_safety.py): the e-stop, and why the motion is held or limited
    estop: bool = spec(Bool(), False)  # the emergency stop is engaged: held at rest until released
    hold: str = spec(Str(16, SAFETY_HOLDS), "")  # "estop", "cliff", "bump", "obstacle" (held), "slow", ""
    hold_detail: str = spec(TEXT, "")
    bump_left: bool = spec(Bool(), False)
    bump_right: bool = spec(Bool(), False)
    cliff: bool = spec(Bool(), False)  # a cliff sensor or a wheel drop
    range_ahead_m: float = spec(Float(-1.0, 100.0), -1.0)  # nearest echo in the path ahead, m (-1: none)


RANGE_READING = Tuple((Float(-math.pi, math.pi), Float(0.0, 100.0)))  # (bearing rad ccw from ahead, range m)
PROXIMITY = Tuple((Float(-math.pi, math.pi), Bool()))  # (bearing rad, something near) for sensors without metres


@dataclass
class BaseSensors(Message):
    """What the base's own sensors say, the same for every backend (docs/bases.md): bumpers, cliff sensors,
    wheel drops and range readings. A sensor the base does not have is reported as not triggered, and
    ``has`` lists the kinds it does have, so that a safety rule can tell "clear" from "not fitted"."""

    TYPE: ClassVar[str] = "BaseSensors"
    base: str = spec(Str(16), "")
    has: list = spec(List(Str(16, SENSOR_KINDS), 0, 8), factory=list)  # kinds fitted: bump, cliff, wheel_drop, ...
    bump_left: bool = spec(Bool(), False)  # a front bumper at the left (or a central one: both) is pressed
    bump_right: bool = spec(Bool(), False)
    cliffs: list = spec(List(Bool(), 0, 8), factory=list)  # each cliff sensor, left to right: no floor under it
    wheel_drop_left: bool = spec(Bool(), False)  # the wheel hangs: the base is lifted or over an edge
    wheel_drop_right: bool = spec(Bool(), False)
    ranges: list = spec(List(RANGE_READING, 0, 64), factory=list)  # (bearing, metres) of each range sensor
    proximity: list = spec(List(PROXIMITY, 0, 16), factory=list)  # (bearing, near) of sensors without metres

    @property
    def bumped(self) -> bool:
        return self.bump_left or self.bump_right

    @property
    def cliff(self) -> bool:
        return any(self.cliffs)

    @property
    def wheel_drop(self) -> bool:
        return self.wheel_drop_left or self.wheel_drop_right


CANDIDATE = Tuple((Str(64), Int(0, 10**9), Float()))  # (link, reference index, score)
PROFILE_MAX = 512  # PlaceEstimate.profile: at most this many distances
PLACE_STATES = ("tracking", "lost", "relocalised", "unmapped")  # unmapped: lost on a partial map


@dataclass
class PlaceEstimate(Message):
    """Where the robot is by appearance: near reference ``ref_index`` of ``link``."""

    TYPE: ClassVar[str] = "PlaceEstimate"
    image_seq: int = spec(SEQ, 0)
    link: str = spec(Str(64), "")
    ref_index: int = spec(Int(0, 10**9), 0)
    ref_count: int = spec(Int(0, 10**9), 0)
    score: float = spec(Float(), 0.0)
    confidence: float = spec(Float(0.0, 1.0), 0.0)
    state: str = spec(Str(16, PLACE_STATES), "lost")
    top_k: list = spec(List(CANDIDATE, 0, 64), factory=list)
    # Issue 14. The reference run (experience) of ``link`` that matched best: "" on a map of one experience.
    experience: str = spec(Str(64), "")
    # The distance of this image to every reference of ``link``'s chosen experience, in order (the
    # paper's Fig. 8); evenly downsampled to PROFILE_MAX values on a longer link; [] when lost.
    profile: list = spec(List(Float(0.0, 1e12), 0, PROFILE_MAX), factory=list)


# Issue 14: what a node's stored views say of one image (common/node_views.py): for each (node, side, link),
# its nearest view: (node, "before" | "after", link, the view's offset from the node in metres, SSD, z).
NODE_VIEW_SCORE = Tuple((Str(64), Str(8, ("before", "after")), Str(64), Float(0.0, 1e6), Float(0.0, 1e12), Float()))


@dataclass
class NodeView(Message):
    """The matcher's comparison of one image with every node's stored views, nearest first (issue 14)."""

    TYPE: ClassVar[str] = "NodeView"
    image_seq: int = spec(SEQ, 0)
    scores: list = spec(List(NODE_VIEW_SCORE, 0, 512), factory=list)


BEHAVIORS = ("follow_corridor", "turn", "enter_door", "stop")


@dataclass
class Behavior(Message):
    """What the servo loop should do now. ``behavior_id`` identifies one request."""

    TYPE: ClassVar[str] = "Behavior"
    kind: str = spec(Str(32, BEHAVIORS), "stop")
    behavior_id: int = spec(Int(0), 0)
    angle: float = spec(Float(-4 * math.pi, 4 * math.pi), 0.0)  # turn: radians, ccw positive
    speed: float = spec(Float(0.0, MAX_V), 0.0)  # follow: forward speed, m/s
    reason: str = spec(TEXT, "")
    near_end: bool = spec(Bool(), False)  # follow: the link's end is near (guidelines unreliable: odometry)


@dataclass
class ServoState(Message):
    """The servo loop's view: the behavior it executes and whether it has finished it."""

    TYPE: ClassVar[str] = "ServoState"
    behavior_id: int = spec(Int(0), 0)
    kind: str = spec(Str(32, BEHAVIORS), "stop")
    done: bool = spec(Bool(), False)
    heading_ref: float = spec(Float(-1e7, 1e7), 0.0)
    heading: float = spec(Float(-1e7, 1e7), 0.0)
    vp_age_s: float = spec(Float(0.0, 1e9), 0.0)
    stopped_reason: str = spec(TEXT, "")


MISSION_STATES = (
    "idle",
    "running",
    "succeeded",
    "failed",
    "cancelled",
    "stopped_unconfirmed",
    "stalled",
    "interrupted",
    "paused",  # the operator paused it (vnav mission pause, the console): stopped until resumed
    "held",  # the base holds the robot (an obstacle, a bump, a cliff, the e-stop): waiting for the path to clear
    "blocked",  # held past the mission's --blocked-timeout: given up
)


CONFIRM_HOW = ("node-view", "after-view", "reference", "end-view", "odometry")  # MissionState.confirmed_how


@dataclass
class MissionState(Message):
    TYPE: ClassVar[str] = "MissionState"
    mission_id: int = spec(Int(0), 0)
    state: str = spec(Str(32, MISSION_STATES), "idle")
    goal: str = spec(Str(128), "")
    route: list = spec(List(Str(64), 0, 1024), factory=list)
    link: str = spec(Str(64), "")
    node: str = spec(Str(64), "")  # last node reached
    next_node: str = spec(Str(64), "")
    progress: float = spec(Float(0.0, 1.0), 0.0)
    distance_m: float = spec(Float(-1e9, 1e9), 0.0)
    behavior: str = spec(Str(32), "")
    localisation: str = spec(Str(16, ("appearance", "odometry", "none")), "none")
    nodes_visited: list = spec(List(Str(64), 0, 1024), factory=list)
    event: str = spec(TEXT, "")
    # Issue 14: how each node reached so far was confirmed, in order: "image" or "odometry".
    confirmed_by: list = spec(List(Str(16, ("image", "odometry")), 0, 1024), factory=list)
    # ... and by what, in the same order: "node-view" (the node's stored view before its turn),
    # "after-view" (its view after the turn, which told look-alike end walls apart, or upgraded odometry),
    # "reference" (the link's last references: a map without node views), "end-view" (a corridor's end
    # seen while stopped there), "odometry".
    confirmed_how: list = spec(List(Str(16, CONFIRM_HOW), 0, 1024), factory=list)


MISSION_ACTIONS = ("tour", "goto", "cancel", "status", "resume")
# The operator's: pause the mission (resume goes on), confirm the node at the current link's end (the robot
# is there), set the current node (and the link it arrived by, so the next goal knows which way it faces).
MISSION_ACTIONS += ("pause", "confirm", "set_node")


@dataclass
class MissionCommand(Message):
    """A request to the mission queryable; the reply is a MissionState (or a Reply on error)."""

    TYPE: ClassVar[str] = "MissionCommand"
    action: str = spec(Str(16, MISSION_ACTIONS), "status")
    node: str = spec(Str(64), "")
    link: str = spec(Str(64), "")  # set_node: the link the robot arrived by ("": it faces its next link)


@dataclass
class Reply(Message):
    """A generic reply to a query: ``ok`` and a one-line ``error``, with an optional payload."""

    TYPE: ClassVar[str] = "Reply"
    ok: bool = spec(Bool(), True)
    error: str = spec(TEXT, "")
    body: bytes = spec(Bytes(), b"")


@dataclass
class TruePose(Message):
    """Simulator only: the robot's true pose in the floor frame and its contact count."""

    TYPE: ClassVar[str] = "TruePose"
    x: float = spec(Float(-1e7, 1e7), 0.0)
    y: float = spec(Float(-1e7, 1e7), 0.0)
    theta: float = spec(Float(-1e7, 1e7), 0.0)
    corridor: str = spec(Str(64), "")
    lateral: float = spec(Float(-1e7, 1e7), 0.0)  # signed offset from the corridor's centre line, m
    wall_contacts: int = spec(Int(0), 0)
    frame_seq: int = spec(SEQ, 0)
    sim_time_s: float = spec(Float(0.0, 1e9), 0.0)  # simulated time of the frame (issue 3)
    # touches of obstacles (common/obstacles.py): rising edges, and the deepest push into one so far
    person_contacts: int = spec(Int(0), 0)
    chair_contacts: int = spec(Int(0), 0)
    max_push_m: float = spec(Float(0.0, 10.0), 0.0)


HEALTH_STATES = ("ok", "degraded", "error", "starting")


@dataclass
class Health(Message):
    """A process's counters, once a second."""

    TYPE: ClassVar[str] = "Health"
    process: str = spec(SHORT, "")
    pid: int = spec(Int(0), 0)
    uptime_s: float = spec(Float(0.0), 0.0)
    state: str = spec(Str(16, HEALTH_STATES), "ok")
    detail: str = spec(TEXT, "")
    msgs_in: int = spec(Int(0), 0)
    msgs_out: int = spec(Int(0), 0)
    dropped: int = spec(Int(0), 0)
    invalid: int = spec(Int(0), 0)
    invalid_by_key: dict = spec(Map(Int(0)), factory=dict)
    rates_hz: dict = spec(Map(Float(0.0)), factory=dict)  # per relative key, in and out
    proc_ms_p50: float = spec(Float(0.0), 0.0)
    proc_ms_p99: float = spec(Float(0.0), 0.0)


@dataclass
class EStop(Message):
    """The emergency stop. ``engaged`` holds the base at rest until a message with ``engaged`` False
    releases it; the base driver (the safety layer) owns the hold, so no other process can command past it."""

    TYPE: ClassVar[str] = "EStop"
    engaged: bool = spec(Bool(), True)
    source: str = spec(SHORT, "")  # who pressed or released it: "cli", "console", ...
    reason: str = spec(TEXT, "")


TEACH_ACTIONS = ("node", "finish", "status")


@dataclass
class TeachCommand(Message):
    """To a teach run by driving (``vnav teach --drive``, queryable ``teach/command``): mark a node where
    the robot is (``node``, with the action the mission will perform there), finish (write the map), or
    ask its status. The reply is a Reply whose ``body`` is the run's state as JSON."""

    TYPE: ClassVar[str] = "TeachCommand"
    action: str = spec(Str(16, TEACH_ACTIONS), "status")
    node: str = spec(Str(64), "")
    kind: str = spec(Str(16, ("turn", "enter_door", "stop", "pass")), "pass")
    angle_deg: float = spec(Float(-360.0, 360.0), 0.0)  # 0 with a turn or a door: measured by odometry
    wait_s: float = spec(Float(0.0, 3600.0), 0.0)


ALL_TYPES: tuple[type[Message], ...] = tuple(REGISTRY.values())
