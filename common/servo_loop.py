"""One step of the servo process (``vnav run servo``): the newest VP, odometry and behavior in, the velocity
command and the servo's state out. Pure: the wall time is passed in, never read.

* One VelocityCommand for every VanishingPoint, valid or not (``image_seq`` = the VP's), so a lock-step
  simulator never waits for an answer that does not come; without VPs, one every ``period_s`` seconds.
* The controller's clock is the VP's source stamp (sim time in lock-step, camera time otherwise); between
  VPs it runs on from the last one by the wall time elapsed, from 0 at the first step before any VP. On that
  clock the controller applies the one stop-on-lost-VP rule (common/heading_control.py, ``vp_lost``): a
  camera silent for ``vp_timeout_s`` stops every behavior, since the start when no VP has come at all.
* The controller works in pixels of a REF_WIDTH-column image; VPs of other sizes are rescaled.
* Limits: whatever a behavior asks, no command goes faster than ``max_speed`` or backwards, or turns faster
  than the larger of ``max_omega`` and ``turn_rate``; a turn by an angle that is not a number, or by more
  than a full circle, is refused (stopped, and said in ServoState).
"""

from __future__ import annotations

import logging
import math

from vnav.common.heading_control import KINDS, TURNS, ControlParams, HeadingController
from vnav.common.messages import BEHAVIORS, Behavior, Odometry, ServoState, VanishingPoint, VelocityCommand

REF_WIDTH = 192
FULL_CIRCLE = 2 * math.pi  # the largest turn a behavior may ask for
STATE_PERIOD_S = 0.1  # ServoState at most this often, and whenever ``done`` changes


class ServoLoop:
    """The servo's state between steps: its controller, the behavior it runs and when it last said what."""

    def __init__(
        self,
        params: ControlParams,
        *,
        period_s: float = 0.1,
        ttl_s: float = 0.3,
        behavior: str = "stop",
        behavior_timeout_s: float = 1.5,
        log: logging.Logger | None = None,
    ):
        self.ctl = HeadingController(params)
        self.period_s, self.ttl_s = period_s, ttl_s
        self.behavior_timeout_s = behavior_timeout_s
        self.log = log or logging.getLogger("vnav.servo")
        if behavior != "stop":
            self.ctl.set_behavior(behavior, 0, 0.0)  # before the first mission/behavior message
        self.health: tuple[str, str] = ("ok", "")  # (state, detail) for the process's health
        self._behavior_id: int | None = None
        self._unsupported = ""  # why the current behavior is not run ("" if it is)
        self._started: float | None = None  # wall time of the first step
        self._anchor: tuple[float, float] | None = None  # (clock, wall time) of the last VP, or of the start
        self._last_valid_wall: float | None = None
        self._last_vp_ns: int | None = None  # source stamp of the last fresh VP
        self._last_cmd_wall = -float("inf")
        self._last_state_wall = -float("inf")
        self._last_done = False
        self._behavior_seen: tuple[int, int] | None = None  # (seq, stamp) of the newest behavior message
        self._behavior_wall: float | None = None  # when it came

    def step(
        self, now: float, vp: VanishingPoint | None, odom: Odometry | None, behavior: Behavior | None
    ) -> tuple[VelocityCommand | None, ServoState | None]:
        """One pass of the loop at wall time ``now`` (s, monotonic) with the VP just taken (None if none came)
        and the newest odometry and behavior: the command to publish and the state to publish (None: nothing
        this time)."""
        if self._started is None:
            self._started, self._anchor = now, (0.0, now)
            self.ctl.watch_camera(0.0)
        heading = odom.theta if odom is not None else 0.0
        distance = odom.distance if odom is not None else None
        if behavior is not None and (behavior.seq, behavior.stamp_ns) != self._behavior_seen:
            self._behavior_seen, self._behavior_wall = (behavior.seq, behavior.stamp_ns), now
        if behavior is not None and behavior.behavior_id != self._behavior_id:
            self._start_behavior(behavior, heading)
        # A VP no newer than the last one is no news of the corridor (a camera repeating a frozen frame): it
        # is answered, for a lock-step simulator, but the clock runs on by wall time, so the stop-on-lost-VP
        # rule still sees a camera that has stopped seeing.
        fresh = vp is not None and (self._last_vp_ns is None or vp.stamp_ns > self._last_vp_ns)
        if fresh:
            self._last_vp_ns = vp.stamp_ns
            t = vp.stamp_ns / 1e9
            self._anchor = (t, now)
            if vp.valid:
                self._last_valid_wall = now
            self._offer(t, vp, heading, distance)
            image_seq = vp.image_seq
        elif vp is not None or now - self._last_cmd_wall >= self.period_s:
            t = self._anchor[0] + (now - self._anchor[1])
            image_seq = vp.image_seq if vp is not None else 0
        else:
            return None, None
        cmd = self.ctl.command(t, heading, distance)
        self._last_cmd_wall = now
        mission_lost = self._mission_lost(now)
        lost = self.ctl.vp_lost(t, distance) or mission_lost
        self.health = ("degraded", f"stopped: {lost}") if lost else ("ok", "")
        v, omega = (0.0, 0.0) if mission_lost else self._clip(cmd.v, cmd.omega)
        command = VelocityCommand(v=v, omega=omega, source="servo", ttl_s=self.ttl_s, image_seq=image_seq)
        if now - self._last_state_wall < STATE_PERIOD_S and cmd.done == self._last_done:
            return command, None
        self._last_state_wall, self._last_done = now, cmd.done
        valid_wall = self._last_valid_wall if self._last_valid_wall is not None else self._started
        state = ServoState(
            behavior_id=self.ctl.behavior_id,
            kind=self.ctl.kind if self.ctl.kind in BEHAVIORS else "stop",
            done=cmd.done,
            heading_ref=cmd.heading_ref,
            heading=heading,
            vp_age_s=max(now - valid_wall, 0.0),
            stopped_reason=(self._unsupported or mission_lost or cmd.stopped_reason)[:512],
        )
        return command, state

    def _mission_lost(self, now: float) -> str:
        """The mission republishes its behavior twice a second: once one has come, none for
        ``behavior_timeout_s`` (wall time) means the mission is gone, and a moving behavior stops ("" if not)."""
        if self._behavior_wall is None or self.behavior_timeout_s <= 0 or self.ctl.kind == "stop":
            return ""
        age = now - self._behavior_wall
        return f"no behavior from the mission for {age:.1f} s" if age > self.behavior_timeout_s else ""

    def _clip(self, v: float, omega: float) -> tuple[float, float]:
        """The command within the servo's own limits (the controller keeps to them; this is the last word)."""
        p = self.ctl.p
        w_max = max(p.max_omega, p.turn_rate)
        v = min(max(v, 0.0), p.max_speed) if math.isfinite(v) else 0.0
        omega = min(max(omega, -w_max), w_max) if math.isfinite(omega) else 0.0
        return v, omega

    def _start_behavior(self, b: Behavior, heading: float) -> None:
        self._behavior_id = b.behavior_id
        self._unsupported = "" if b.kind in KINDS else f"behavior {b.kind} is not the servo's: stopped"
        if b.kind in TURNS and not (math.isfinite(b.angle) and abs(b.angle) <= FULL_CIRCLE):
            self._unsupported = f"behavior {b.kind} by an angle of {b.angle!r} rad (more than a full circle?): stopped"
        kind = "stop" if self._unsupported else b.kind
        self.ctl.set_behavior(kind, b.behavior_id, heading, b.angle, b.speed, near_end=b.near_end)
        near = " (near the end: steering on odometry)" if b.near_end else ""
        self.log.info("behavior %d: %s%s", b.behavior_id, b.kind, near)

    def _offer(self, t: float, vp: VanishingPoint, heading: float, distance: float | None) -> None:
        """The VP to the controller, centred and in pixels of a REF_WIDTH image."""
        scale = REF_WIDTH / max(vp.width, 1)
        two = len(vp.crossings) == 2
        dx = vp.delta_x * scale if two else None  # no crossings: no lateral information
        crossings = (vp.crossings[0] * scale, vp.crossings[1] * scale) if two else None
        self.ctl.on_vp(t, vp.valid, (vp.x_v - vp.cx) * scale, dx, vp.sigma * scale, heading, distance, crossings)
