"""The ROS 2 edge's step: vnav's velocity commands to a ROS 2 base's ``cmd_vel``, its odometry and camera
back, and the safety rules of the last vnav stage before a ROS base. Free of the bus: ``vnav run ros2``
(``services/ros2.py``) feeds it and publishes what it returns; the CDR and keys are ``common/ros2.py``'s.

``Ros2Edge.command(cmd, now)`` and ``estop(msg, now)`` take vnav's inputs (any thread);
``odometry(payload, now, stamp_ns)`` takes a ROS 2 Odometry (main loop; it raises ``Ros2Error`` for a bad
one, which the process counts); ``step(now)`` says what to send on ``cmd_vel`` now (or nothing) and the
BaseStatus due; ``wait_s(now)`` how long the loop may sleep before the next step is due.

``EdgeLoop`` is one pass of the process's loop around it: ``on_odometry`` and ``on_image`` queue the ROS 2
samples (Zenoh threads), ``step(now, wall_ns)`` turns the queued ones into vnav's ``Odometry`` and camera
frame and thumbnail (``FrameConfig``: the sizes the camera process would publish), names the bad ones, and
returns them with ``Ros2Edge.step``'s Twist and status.

Safety (each rule tested in tests/test_ros2_edge.py):
* deadman: no valid command for ``deadman_s`` (0.3 s), or past the command's own ``ttl_s`` when shorter,
  means a zero Twist at once, repeated at ``rate_hz`` for ``zero_repeat_s`` (1 s), then silence (so a
  teleop node or the base's own stack can take ``cmd_vel`` back);
* never blind: motion is forwarded only while the base's odometry is fresh (a valid Odometry within
  ``odom_timeout_s``); stale or none means zero at once, as for the deadman;
* emergency stop (``safety/estop``): while engaged, zero is sent at ``rate_hz`` without end; after a
  release only a command that arrived after it moves the base;
* commands are capped at ``max_speed`` and ``max_omega`` (one factor for both, so the arc stays);
* on shutdown zero is sent (``close_twists``). If the edge dies instead, nothing more is sent: the ROS
  base's own command timeout stops it (diff_drive_controller's ``cmd_vel_timeout``, 0.5 s by default;
  most base drivers have one): docs/ros2.md.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

from vnav.common import ros2
from vnav.common.camera_sources import to_gray
from vnav.common.errors import VnavError
from vnav.common.messages import BaseStatus, EStop, Image, Odometry, VelocityCommand


@dataclass(frozen=True)
class EdgeConfig:
    deadman_s: float = 0.3  # seconds without a valid command before zero
    rate_hz: float = 20.0  # Twists a second while moving, and while repeating zero
    zero_repeat_s: float = 1.0  # how long zero is repeated after a stop
    odom_timeout_s: float = 0.5  # odometry older than this: the base is not watched, no motion
    max_speed: float = 1.0  # m/s
    max_omega: float = 2.0  # rad/s
    status_period_s: float = 0.2

    def __post_init__(self):
        for name, value, lo, hi in (
            ("--deadman", self.deadman_s, 0.05, 5.0),
            ("--rate", self.rate_hz, 1.0, 200.0),
            ("--zero-repeat", self.zero_repeat_s, 0.0, 60.0),
            ("--odom-timeout", self.odom_timeout_s, 0.05, 10.0),
            ("--max-speed", self.max_speed, 1e-3, 10.0),
            ("--max-turn-rate", self.max_omega, 1e-3, 20.0),
        ):
            if not (lo <= value <= hi):
                raise VnavError(f"{name} {value}: use {lo:g}..{hi:g}")


@dataclass
class EdgeStep:
    twist: tuple[float, float] | None = None  # (v, omega) to send on cmd_vel now, or None
    status: BaseStatus | None = None


@dataclass
class OdometryFrame:
    """ROS odometry in vnav's start frame: the first pose received is the origin, theta unwrapped."""

    origin: tuple[float, float, float] | None = None
    theta: float = 0.0
    last_xy: tuple[float, float] | None = None
    distance: float = 0.0

    def convert(self, o: ros2.PlanarOdometry, stamp_ns: int) -> Odometry:
        if self.origin is None:
            self.origin = (o.x, o.y, o.yaw)
            self.theta = 0.0
        x0, y0, yaw0 = self.origin
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = o.x - x0, o.y - y0
        x, y = c * dx + s * dy, -s * dx + c * dy
        rel = o.yaw - yaw0
        self.theta += math.remainder(rel - self.theta, 2 * math.pi)  # unwrapped: continuous across +-pi
        if self.last_xy is not None:
            self.distance += math.hypot(x - self.last_xy[0], y - self.last_xy[1])
        self.last_xy = (x, y)
        return Odometry(stamp_ns=stamp_ns, x=x, y=y, theta=self.theta, v=o.v, omega=o.omega, distance=self.distance)


@dataclass
class Ros2Edge:
    config: EdgeConfig = field(default_factory=EdgeConfig)
    distro: str = "jazzy"
    port: str = "cmd_vel"  # the cmd_vel key, for base/status

    def __post_init__(self):
        self.lock = threading.Lock()
        self.wake = threading.Event()
        self.cmd: VelocityCommand | None = None
        self.cmd_t = -math.inf
        self.cmd_new = False  # a command arrived since the last step: sent at once
        self.estop_engaged = False
        self.estop_t = -math.inf  # when the e-stop last changed
        self.released_t = -math.inf  # commands that arrived before the last release never move the base
        self.odom_t = -math.inf
        self.odom_ok = 0
        self.odom_bad = 0
        self.frame = OdometryFrame()
        self.moving = False  # the last Twist sent was motion
        self.zero_until = None  # while repeating zero after a stop (monotonic s); None: not yet started
        self.next_send = -math.inf
        self.sent = 0
        self._status_key = None
        self._status_t = -math.inf
        self._capping = False

    # -- inputs --------------------------------------------------------------------------------
    def command(self, cmd: VelocityCommand, now: float) -> None:
        with self.lock:
            self.cmd, self.cmd_t, self.cmd_new = cmd, now, True
        self.wake.set()

    def estop(self, msg: EStop, now: float) -> None:
        with self.lock:
            if msg.engaged != self.estop_engaged:
                self.estop_t = now
                if not msg.engaged:
                    self.released_t = now
            self.estop_engaged = msg.engaged
        self.wake.set()

    def odometry(self, payload: bytes, now: float, stamp_ns: int) -> Odometry:
        """The vnav Odometry of a ROS Odometry sample (Ros2Error if it is not a valid one: counted)."""
        try:
            o = ros2.read_odometry(payload, self.distro)
        except ros2.Ros2Error:
            self.odom_bad += 1
            raise
        self.odom_t, self.odom_ok = now, self.odom_ok + 1
        return self.frame.convert(o, o.stamp_ns or stamp_ns)

    # -- the decision ----------------------------------------------------------------------------
    def expiry(self) -> float:
        with self.lock:
            cmd, t = self.cmd, self.cmd_t
        if cmd is None:
            return -math.inf
        ttl = cmd.ttl_s if cmd.ttl_s > 0 else self.config.deadman_s
        return t + min(self.config.deadman_s, ttl)

    def blind(self, now: float) -> bool:
        return now - self.odom_t > self.config.odom_timeout_s

    def wanted(self, now: float) -> tuple[float, float, str]:
        """(v, omega, why): the capped command, or zero and why ("" when moving is allowed)."""
        with self.lock:
            cmd, cmd_t, engaged, released = self.cmd, self.cmd_t, self.estop_engaged, self.released_t
        if engaged:
            return 0.0, 0.0, "estop"
        if cmd is None or now > self.expiry() or cmd_t < released:
            return 0.0, 0.0, "deadman"
        if self.blind(now):
            return 0.0, 0.0, "odometry stale"
        return (*self.capped(cmd.v, cmd.omega), "")

    def capped(self, v: float, w: float) -> tuple[float, float]:
        c = self.config
        scale = min(1.0, c.max_speed / abs(v) if v else 1.0, c.max_omega / abs(w) if w else 1.0)
        self._capping = scale < 1.0
        return v * scale, w * scale

    def step(self, now: float) -> EdgeStep:
        out = EdgeStep()
        v, w, why = self.wanted(now)
        motion = why == "" and (v != 0.0 or w != 0.0)
        period = 1.0 / self.config.rate_hz
        if motion:
            if not self.moving or now >= self.next_send or self.cmd_new:
                out.twist = (v, w)
        else:
            if self.moving or self.zero_until is None:  # a stop (or the start): zero at once, then repeated
                self.zero_until = now + self.config.zero_repeat_s
                out.twist = (0.0, 0.0)
            elif now >= self.next_send and (why == "estop" or now < self.zero_until):
                out.twist = (0.0, 0.0)
        self.wake.clear()
        self.cmd_new = False
        if out.twist is not None:
            self.moving = motion
            self.next_send = now + period
            self.sent += 1
        out.status = self._status(now, why)
        return out

    def wait_s(self, now: float) -> float:
        """Seconds the loop may sleep: until the next Twist is due, or the command expires."""
        t = self.next_send
        if self.moving:
            t = min(t, self.expiry(), self.odom_t + self.config.odom_timeout_s)
        return max(0.0, min(t - now, self.config.status_period_s))

    def close_twists(self) -> list[tuple[float, float]]:
        """What to send on shutdown: zero, three times (a lost sample must not leave the base moving)."""
        self.moving = False
        return [(0.0, 0.0)] * 3

    def _status(self, now: float, why: str) -> BaseStatus | None:
        if self.odom_ok == 0 or self.blind(now):
            state = "disconnected"
        elif why == "estop":
            state = "stopped"
        else:
            state = "ok"
        key = (state, why == "deadman")
        if key == self._status_key and now - self._status_t < self.config.status_period_s:
            return None
        self._status_key, self._status_t = key, now
        return BaseStatus(
            state=state,
            port=self.port[:256],
            motors_enabled=self.odom_ok > 0,
            deadman=why == "deadman",
            frames_ok=self.odom_ok,
            frames_bad=self.odom_bad,
            error="" if state == "ok" else ("emergency stop engaged" if why == "estop" else why or state),
        )

    @property
    def health(self) -> tuple[str, str]:
        if self.odom_ok == 0:
            return "degraded", f"no odometry from the ROS 2 base yet (its cmd_vel: {self.port})"
        with self.lock:
            engaged = self.estop_engaged
        detail = f"twists={self.sent} odom={self.odom_ok} bad_odom={self.odom_bad}"
        if engaged:
            return "degraded", "emergency stop engaged; " + detail
        if self._capping:
            detail += " (capping commands)"
        return "ok", detail


@dataclass(frozen=True)
class FrameConfig:
    """The frames the edge makes of the ROS camera's images: grey, at the sizes the camera process publishes."""

    width: int = 192
    height: int = 144
    thumb_width: int = 64
    thumb_height: int = 48
    camera_id: str = "cam0"
    compressed: bool = False  # the ROS topic is a CompressedImage (JPEG/PNG), not an Image

    def __post_init__(self):
        if min(self.width, self.height) < 8 or min(self.thumb_width, self.thumb_height) < 4:
            raise VnavError("image sizes must be at least 8x8 (thumbnails 4x4)")

    @property
    def ros_type(self) -> str:
        return ros2.COMPRESSED_IMAGE if self.compressed else ros2.IMAGE


@dataclass
class LoopStep:
    """One pass of the edge's loop: what to publish on vnav's bus and on cmd_vel, and the ROS samples dropped."""

    odometry: list[Odometry] = field(default_factory=list)  # for base/odom, in the order received
    frame: tuple[Image, Image] | None = None  # camera/image and its camera/thumb (the thumbnail takes its seq)
    invalid: list[tuple[str, str]] = field(default_factory=list)  # (key, why) of each bad ROS sample
    twist: tuple[float, float] | None = None  # (v, omega) to send on cmd_vel now, or None
    status: BaseStatus | None = None


class EdgeLoop:
    """The ROS 2 samples in, vnav's messages and the edge's decision out, one pass at a time (no bus)."""

    def __init__(self, edge: Ros2Edge, frames: FrameConfig | None = None):
        self.edge, self.frames = edge, frames or FrameConfig()
        self.odom_in: deque[tuple[bytes, str]] = deque(maxlen=256)  # odometry is a stream: every sample
        self.image_in: deque[tuple[bytes, str]] = deque(maxlen=1)  # frames are newest-only

    # -- inputs (Zenoh threads) -------------------------------------------------------------------
    def on_odometry(self, payload: bytes, key: str) -> None:
        self.odom_in.append((payload, key))
        self.edge.wake.set()

    def on_image(self, payload: bytes, key: str) -> None:
        self.image_in.append((payload, key))
        self.edge.wake.set()

    @property
    def frame_waiting(self) -> bool:
        return bool(self.image_in)

    # -- the step ----------------------------------------------------------------------------------
    def step(self, now: float, wall_ns: int) -> LoopStep:
        """The queued odometry (first: the decision sees it fresh), the newest image, then the decision.
        ``now`` is monotonic seconds, ``wall_ns`` the stamp of a sample that carries none."""
        out = LoopStep()
        while self.odom_in:
            payload, key = self.odom_in.popleft()
            try:
                out.odometry.append(self.edge.odometry(payload, now, wall_ns))
            except ros2.Ros2Error as e:
                out.invalid.append((key, str(e)))
        if self.image_in:
            payload, key = self.image_in.pop()
            try:
                out.frame = self.frame(payload, wall_ns)
            except ros2.Ros2Error as e:
                out.invalid.append((key, str(e)))
        decided = self.edge.step(now)
        out.twist, out.status = decided.twist, decided.status
        return out

    def frame(self, payload: bytes, wall_ns: int) -> tuple[Image, Image]:
        """The camera's frame and thumbnail of a ROS image (Ros2Error if it is not a valid one)."""
        f = self.frames
        read = ros2.read_compressed_image if f.compressed else ros2.read_image
        gray, stamp = read(payload, self.edge.distro)
        gray = to_gray(gray, f.width, f.height)
        stamp = stamp or wall_ns
        thumb = to_gray(gray, f.thumb_width, f.thumb_height)
        return Image.from_array(gray, stamp, 0, f.camera_id), Image.from_array(thumb, stamp, 0, f.camera_id)
