"""The simulator's step: the floor, the renderer and the emulated base on one clock, one step at a time.

``vnav run sim`` (``services/sim.py``) loops: ``out = sim.step(now)``; when ``out.frame_due``,
``sim.render()`` and publish its frame, thumbnail and pose; publish ``out.pose`` (the start pose while
waiting for a driver) and health when due; ``sim.wait()``.

Clocks:
* ``lockstep``: before frame 1 the sim waits (up to ``link_wait_s``) for a driver to open the link, so that
  every run starts the same way, meanwhile publishing the start pose (frame_seq 0) twice a second. Then
  frame N is published and the sim waits (up to ``step_timeout_s`` wall seconds) until a VelocityCommand
  answering frame N (``image_seq == N``, given to ``on_command``) has been seen *and* the emulated firmware
  has received that velocity over the serial line; then one frame period of simulated time passes. The bus
  only says that frame N was answered: the motion comes from the serial packet. Stamps are simulated time
  (``SIM_EPOCH_NS`` + t). Deterministic for a seed.
* ``realtime``: simulated time is wall time; frames at ``fps``; latency shows.

Frame N is the N-th image the sim publishes on ``camera/image``, so its seq there is N.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from vnav.common.errors import VnavError
from vnav.common.messages import Image, TruePose, VelocityCommand
from vnav.common.obstacles import Obstacle
from vnav.common.render import Renderer
from vnav.common.sim_base import SimBase
from vnav.common.world import Floor

SIM_EPOCH_NS = 1_000_000_000  # lock-step stamps start at 1 s, so no stamp is 0 ("unset")
THUMB_SIZE = (64, 48)
CLOCKS = ("lockstep", "realtime")

log = logging.getLogger("vnav.sim")


@dataclass(frozen=True)
class SimClock:
    mode: str = "lockstep"  # or "realtime"
    fps: float = 15.0  # frames per second of simulated time
    step_timeout_s: float = 0.5  # lock-step: wall seconds a frame waits for its command
    link_wait_s: float = 10.0  # lock-step: wall seconds to wait for a driver before frame 1
    max_frames: int = 0  # stop after this many frames (0: never)

    def __post_init__(self):
        if self.mode not in CLOCKS:
            raise VnavError(f"--clock {self.mode}: use one of {', '.join(CLOCKS)}")
        if not (0 < self.fps <= 1000):
            raise VnavError(f"--fps {self.fps}: use 0 < fps <= 1000")

    @property
    def lockstep(self) -> bool:
        return self.mode == "lockstep"


@dataclass
class SimStep:
    """What one step says is due: a frame to render, a pose to publish alone, health, a reopened port."""

    frame_due: bool = False
    pose: TruePose | None = None
    health_due: bool = False
    reopened: bool = False


@dataclass
class SimFrame:
    image: Image
    thumb: Image  # its seq is to be the image's
    pose: TruePose  # frame_seq: the image's seq


def start_pose(
    floor: Floor,
    corridor: str | None = None,
    s: float | None = None,
    offset: float | None = None,
    heading_deg: float | None = None,
    robot_radius: float = 0.3,
) -> tuple[float, float, float]:
    """The floor pose (x, y, theta) to start at (the floor file's where not given); VnavError in a wall."""
    start = floor.start_pose(
        lateral=offset, heading=None if heading_deg is None else math.radians(heading_deg), s=s, corridor=corridor
    )
    name = floor.locate(start[0], start[1], start[2])[0]
    c = floor.corridor(name) if name else None
    if c is None or abs(c.to_local(start[0], start[1])[1]) > c.width / 2 - robot_radius:
        raise VnavError(
            f"start pose ({start[0]:.2f}, {start[1]:.2f}) puts the robot in a wall "
            f"(--start-offset must keep {robot_radius} m clear of the walls)"
        )
    return start


class Simulation:
    """The stepping logic of ``vnav run sim``, free of the bus (see the module docstring)."""

    def __init__(
        self,
        floor: Floor,
        renderer: Renderer,
        base: SimBase,
        clock: SimClock,
        camera_id: str = "cam0",
        thumb_size: tuple[int, int] = THUMB_SIZE,
    ):
        self.floor, self.renderer, self.base, self.clock = floor, renderer, base, clock
        self.camera_id, self.thumb_size = camera_id, thumb_size
        self.t = 0.0  # simulated seconds
        self.frames = 0
        self.answered: dict[int, tuple[int, int]] = {}  # image_seq -> commanded (mm/s, mrad/s)
        self.answered_lock = threading.Lock()
        # image_seq -> VELOCITY frames the firmware had received when that command was seen on the bus: the
        # base's safety stage may send another velocity than the command (slowed, stopped), and the next
        # VELOCITY it sends is then the answer
        self.answered_count: dict[int, int] = {}
        self.waits_timed_out = 0
        self._reopen = threading.Event()
        self._phase = "link" if clock.lockstep else "run"  # lock-step: link, then frame / answer in turn
        self._deadline: float | None = None  # link: end of the link wait; answer: end of the step's wait
        self._next_pose = 0.0
        self._last: float | None = None  # realtime: the previous step's wall time (None before the first)
        self._t0 = self._next_frame = 0.0  # realtime: the first step's wall time, the next frame's
        # the obstacles (people, chairs) the camera sees at simulated time t; None: an empty corridor
        self.obstacles: Callable[[float], list[Obstacle]] | None = None

    # -- inputs --------------------------------------------------------------------------------
    def on_command(self, cmd: VelocityCommand) -> None:
        """A command seen on the bus (lock-step): which velocity answers which frame."""
        if cmd.image_seq <= 0:
            return
        try:
            units = self.base.units(cmd.v, cmd.omega)  # as the driver sends it to this base
        except ValueError:
            return
        with self.answered_lock:
            self.answered[cmd.image_seq] = units
            self.answered_count.setdefault(cmd.image_seq, self.base.velocity_count)
            if len(self.answered) > 64:
                for k in sorted(self.answered)[:-32]:
                    del self.answered[k]
                    self.answered_count.pop(k, None)

    def request_reopen(self) -> None:
        """Close the pty and open a new one behind the same link at the next step (SIGHUP)."""
        self._reopen.set()

    # -- the step ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """``max_frames`` frames published (and, in lock-step, the last one's period simulated)."""
        c = self.clock
        return c.max_frames > 0 and self.frames >= c.max_frames and self._phase in ("frame", "run")

    def step(self, now: float) -> SimStep:
        """Serve the serial line and move the clock on; ``now`` is monotonic wall time."""
        out = SimStep()
        if self._phase != "frame":  # a frame due is rendered from the pose just simulated, before more bytes move
            out.reopened = self._service(now)
        if self.clock.lockstep:
            self._step_lockstep(now, out)
        else:
            self._step_realtime(now, out)
        return out

    def _service(self, now: float) -> bool:
        reopened = self._reopen.is_set()
        if reopened:
            self._reopen.clear()
            self.base.port.reopen()
        # lock-step: the status stream keeps its 20 Hz on simulated time too (odometry every 50 ms of motion,
        # as on the real base), not only on wall time, which lock-step outruns 8-fold
        self.base.service(now, self.t if self.clock.lockstep else None)
        return reopened

    def _step_lockstep(self, now: float, out: SimStep) -> None:
        c = self.clock
        if self._phase == "link":  # a run starts when a driver has the link: frame 1 is answered alike
            if self._deadline is None:
                self._deadline = now + c.link_wait_s
            if self.base.attached:
                self._phase, self._deadline = "frame", None
            elif now >= self._deadline:
                log.warning("no driver opened %s within %g s; running without one", self.base.port.link, c.link_wait_s)
                self._phase, self._deadline = "frame", None
            elif now >= self._next_pose:  # meanwhile the start pose (frame_seq 0) says the sim is up
                out.pose = self._pose(SIM_EPOCH_NS, 0, self._true_pose())
                self._next_pose = now + 0.5
        if self._phase == "frame":
            out.frame_due = True
        elif self._phase == "answer":
            if self._deadline is None:
                self._deadline = now + c.step_timeout_s
            with self.answered_lock:
                want = self.answered.get(self.frames)
                seen_count = self.answered_count.get(self.frames, math.inf)
            if not self.base.answers(want, seen_count):
                if now < self._deadline:
                    return
                self.waits_timed_out += 1
            dt = 1.0 / c.fps
            n = max(1, int(round(dt / min(dt, 0.01))))
            for i in range(n):
                self.base.advance(dt / n)
                if self.base.streams_encoders:  # their feedback packets, on the simulated clock, within the frame
                    self.base.emit(time.monotonic(), self.t + (i + 1) * dt / n)
            self.t += dt
            self._phase, self._deadline = "frame", None
            out.health_due = True

    def _step_realtime(self, now: float, out: SimStep) -> None:
        if self._last is None:
            self._t0 = self._last = self._next_frame = now
        self.base.advance(now - self._last)
        self._last = now
        self.t = now - self._t0
        if now >= self._next_frame:
            dt = 1.0 / self.clock.fps
            self._next_frame = max(self._next_frame + dt, now - dt)
            out.frame_due = out.health_due = True

    def render(self) -> SimFrame:
        """The frame due now: what the camera sees from the true pose, its thumbnail and that pose."""
        pose = self._true_pose()
        x, y, th, _ = pose
        obstacles = self.obstacles(self.t) if self.obstacles is not None else ()
        img = self.renderer.render(x, y, th, frame=self.frames, obstacles=obstacles, velocity=self._velocity())
        stamp = SIM_EPOCH_NS + int(round(self.t * 1e9)) if self.clock.lockstep else time.time_ns()
        thumb = cv2.resize(img, self.thumb_size, interpolation=cv2.INTER_AREA)
        self.frames += 1
        if self.clock.lockstep:
            self._phase = "answer"
        return SimFrame(
            image=Image.from_array(img, stamp, 0, self.camera_id),
            thumb=Image.from_array(np.ascontiguousarray(thumb), stamp, 0, self.camera_id),
            pose=self._pose(stamp, self.frames, pose),
        )

    def wait(self) -> None:
        """Wait for the serial line until the next step is due (at most a few milliseconds)."""
        port = self.base.port
        if self._phase == "link":
            port.wait_readable(0.01)
        elif self._phase == "answer" and self._deadline is not None:  # not before the frame's first step
            port.wait_readable(min(self._deadline - time.monotonic(), 0.005))
        elif self._phase == "run":
            port.wait_readable(max(0.0, min(self._next_frame - time.monotonic(), 0.005)))

    def health(self) -> tuple[str, str]:
        """(state, detail) for the process's health."""
        em = self.base.emulator
        detail = (
            f"t={self.t:.1f}s frames={self.frames} base={self.base.kind} "
            f"link={'open' if self.base.attached else 'idle'} watchdog_trips={em.watchdog_trips} "
            f"bad_frames={em.frames_bad} timeouts={self.waits_timed_out}"
        )
        return ("degraded" if em.watchdog_tripped else "ok"), detail

    def link_line(self, reopened: bool = False) -> str:
        """The base's link as the sim prints it at start and after a reopen: its stable name -> what it is now."""
        port = self.base.port
        what = "ros2 cmd_vel" if self.base.kind == "ros2" else f"{self.base.kind} port"
        return f"{what}: {port.link} -> {port.name}" + (" (reopened)" if reopened else "")

    def close(self) -> None:
        self.base.close()

    # -- poses ---------------------------------------------------------------------------------
    def _velocity(self) -> tuple[float, float]:
        """The base's velocity now (forward m/s, turn rad/s, from its wheels): the motion blur's."""
        r = self.base.robot
        with self.base.lock:
            return (r.wheel_l + r.wheel_r) / 2.0, (r.wheel_r - r.wheel_l) / r.params.wheelbase

    def _true_pose(self) -> tuple[float, float, float, int]:
        r = self.base.robot
        with self.base.lock:
            return r.true.x, r.true.y, r.true.theta, r.wall_contacts

    def _pose(self, stamp_ns: int, frame_seq: int, pose: tuple[float, float, float, int]) -> TruePose:
        x, y, th, contacts = pose
        corridor, _, lateral = self.floor.locate(x, y, th)
        touched = {}  # the people and the chair touched, in a world with obstacles
        if self.base.world is not None:
            c = self.base.world.contacts
            touched = dict(person_contacts=c.person, chair_contacts=c.chair, max_push_m=min(10.0, c.max_push_m))
        return TruePose(
            stamp_ns=stamp_ns,
            x=x,
            y=y,
            theta=th,
            corridor=corridor,
            lateral=lateral,
            wall_contacts=contacts,
            frame_seq=frame_seq,
            sim_time_s=self.t,
            **touched,
        )
