"""The servo loop's control law (pure: numbers in, numbers out; times are passed in, never read).

Follow the corridor (eq. 8 of the paper)
    The VP gives the error ``e = x_v + k_o delta_x`` (centred pixels): ``x_v`` carries the heading,
    ``delta_x`` the lateral offset (common/camera_model.py; positive when the robot points or stands left).
    It is turned into an angle, ``e_a = atan(e cos p / S_u)`` (for ``delta_x = 0`` the heading error
    itself, the inverse of eq. 7). The heading reference is updated as in eq. (8),
    ``theta_c(k) = theta_c(k-1) - K_p e_a(k)``, with one change that lets it run at camera rate instead of
    the paper's 1 Hz: the part of the error that only says the robot has not yet reached the current
    reference (``theta(k) - theta_c(k-1)``, from odometry at the frame's time) is taken out first, so the
    reference integrates the corridor's direction, not the lag of the heading loop. A PID on the heading
    error ``theta_c - theta`` (odometry) gives the turn rate; the forward speed is constant.

    Paper's law with ``k_o = 1``: the robot settles on heading ``-x_r tan(p)/h`` towards the centre line,
    so the offset decays over a length ``h / tan p`` (5.7 m with the default camera, p = 10 deg, h = 1 m).
    The default ``k_o = 1.5`` shortens that to 3.8 m, so the robot is centred within 5 cm after 10 m
    (tests/test_heading_control.py, the paper's Fig. 5); ``k_o = 0`` is the VP-only law of Fig. 5.

Outliers
    A frame whose implied corridor direction (``theta - e_a``) jumps by more than ``gate_deg`` from the last
    accepted one is ignored (not even counted as valid), unless ``gate_frames`` frames in a row do so.

Confidence
    ``q = 1 / (1 + (sigma / sigma_ref)^2)``: K_p and the heading PID's gains are multiplied by ``q`` and the
    speed by ``max(q, min_speed_share)``.

Losing the VP (``vp_lost``: the one rule, on the VPs' clock)
    Following a corridor, no valid VP for ``vp_timeout_s`` (1 s) stops the robot. Optionally
    (``blind_distance_m > 0``, off by default) it first goes on on odometry at the lowest speed for that
    distance past the last valid VP, steering on the corridor track (below): within ~3.5 m of a corridor's
    end wall the VP is not measurable (one guideline meets the end wall, the other opens into the next
    corridor), yet the robot must reach the node there. Going on blind needs a distance it can measure: it
    ends too when odometry has not advanced for ``vp_timeout_s`` (counted from the last valid VP at the
    earliest: odometry stalled, or no longer arriving, or the robot blocked), and when it has lasted longer
    than the blind distance takes at the blind speed, plus ``vp_timeout_s`` (odometry that creeps: a
    slipping wheel, a scale fault). In every behavior, a camera that goes silent (no VP at all, valid or
    not, for ``vp_timeout_s``) stops the robot: counted from the last VP, or from the time given to
    ``watch_camera`` (the servo loop's start) when none has come.

The corridor track (``CorridorTrack``, when odometry's path length is given)
    The corridor's axis in the odometry frame and the robot's lateral offset, learnt from the accepted VPs.
    It gates: a frame whose axis or offset is far off the track is ignored (not valid), unless
    ``relock_frames`` in a row agree among themselves. And it steers, once it has ``track_min_frames``: the
    heading reference is the track's axis (carried on at the drift rate odometry's heading showed) turned
    towards the centre line by the offset, ``atan(x_r / settle_m)`` (at most ``max_approach_deg``), so
    that the offset decays over ``settle_m`` (1 m: a corridor-start offset of 10 cm is within 1 cm after
    ~2.5 m, without overshoot; eq. 8's own equilibrium, ``atan(k_o sin p cos p x_r / h)``, decays over
    ``h / (k_o sin p cos p)``, 3.8 m, and steers on each frame's raw delta_x). Eq. (8) is the law with the
    VP's filtered values: the axis (x_v over the last metre) and the offset (a Kalman filter on delta_x
    whose measurement variance is the VP's sigma, so a frame the estimator doubts moves it less, and
    dead-reckoned between frames so the loop has no filter lag); ``settle_m = 0`` steers on eq. (8)
    itself. Near a corridor's end (``near_end``, from the mission, which knows where the link ends; the
    guidelines drift by degrees there before they vanish, and the one on the side that opens into the next
    corridor is pulled off by several pixels, always the same way) delta_x does not move the offset
    (``near_end_lateral_gain`` 0), and in the blind distance nothing does: the offset is dead-reckoned.
    (The floor-edge window that once stood in for a skirting board's top taken as the floor edge is gone:
    the estimator now picks the floor edge itself, common/vanishing_point.py's ``_floor_edges``.)

Limits: whatever a behavior asks, the forward speed is at most ``max_speed``, the turn rate at most
``max_omega`` following and ``turn_rate`` turning (the servo loop also clips each command it sends).

Turn in place by an angle (odometry, unwrapped): PID on ``theta_start + angle - theta``, no forward
speed, done (and stopped) once within ``turn_tol_deg``. ``enter_door`` is the same turn (to face the
door; what follows is the mission's next behavior). Stop: zero command.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from vnav.common import camera_model as cm

KINDS = ("follow_corridor", "turn", "enter_door", "stop")
TURNS = ("turn", "enter_door")  # enter_door: the servo turns to face the door by ``angle`` and reports done


@dataclass(frozen=True)
class ControlParams:
    k_p: float = 0.3  # eq. (8)
    offset_gain: float = 1.5  # k_o: weight of delta_x in the error (1 in the paper)
    kp_heading: float = 2.0  # heading PID, rad/s per rad
    ki_heading: float = 0.2
    kd_heading: float = 0.05
    integral_limit: float = 0.3  # rad*s
    speed: float = 0.3  # m/s, follow_corridor default (a Behavior may give its own) ...
    max_speed: float = 0.5  # ... up to this, whatever it asks (the speed the tours were tested at)
    max_omega: float = 0.8  # rad/s while following
    turn_rate: float = 0.6  # rad/s, the largest turn rate in place
    turn_tol_deg: float = 2.0
    vp_timeout_s: float = 1.0  # no valid VP for this long: stop
    blind_distance_m: float = 0.0  # ... unless VPs keep coming (camera alive) and the robot has gone less
    # than this since the last valid one: then it holds its heading on odometry, at the lowest speed
    sigma_ref_px: float = 1.0  # sigma (pixels at 192 columns) at which gains halve
    min_speed_share: float = 0.3
    gate_deg: float = 6.0  # a VP whose implied corridor direction jumps by more than this is an outlier ...
    gate_frames: int = 5  # ... unless this many in a row jump: then it is believed (0 or gate_deg 0: off)
    # The corridor track (CorridorTrack; needs the odometry distance): where the corridor's axis lies in the
    # odometry frame and the robot's lateral offset, from the VPs of the last track_window_m metres.
    track_window_m: float = 1.0  # the axis's level: the mean of the last metre (odometry's heading random-walks)
    track_min_frames: int = 10  # accepted frames before the track gates anything
    axis_gate_deg: float = 1.5  # a frame whose axis (heading minus x_v's angle) is this far off is rejected
    lateral_gate_m: float = 0.15  # ... or whose offset (from delta_x) is this far off the dead-reckoned one
    relock_frames: int = 15  # ... unless this many in a row agree among themselves: a real change
    # The offset is a scalar Kalman filter: dead-reckoned between frames (its variance growing by
    # offset_walk_m^2 per metre: the axis's error, odometry's), each frame's delta_x weighted by its variance,
    # which is sigma (taken as delta_x's error, pixels, at least lateral_sigma_floor_px) through the camera
    lateral_sigma_floor_px: float = 0.5
    offset_walk_m: float = 0.02  # m per sqrt(m)
    settle_m: float = 1.0  # steering on the track, the offset decays over this length (0: eq. 8 only)
    max_approach_deg: float = 20.0  # ... at most this steep towards the centre line
    # The corridor's width, from the two guidelines' crossings: a frame whose guidelines imply another width
    # has one guideline off (a skirting board's top, a door's foot, the opening of a side corridor), which
    # moves delta_x by half the width's error, so its variance grows by that squared. The width is the
    # median of the first width_frames frames, then follows the consistent ones by width_rate (about a
    # corridor's length: a guideline that is off for a whole corridor must not teach it), and carries on to
    # the next corridor (0: no width check).
    width_frames: int = 15
    width_rate: float = 0.002
    # Guidelines implying a width off the corridor's by more than this share are not its two floor edges
    # (a side opening's or a door's floor line: the robot cannot be that far off centre without one wall
    # line moving out as the other moves in): the frame gives the axis only, so a run of them can neither
    # pull the offset nor relock the track onto their offset (measured: 1 tour in 20 drove into a wall so)
    width_reject: float = 0.35
    near_end_gate_scale: float = 0.5  # near a corridor's end the gates are this much tighter (no relock) ...
    near_end_lateral_gain: float = 0.0  # ... and delta_x's weight there is this share of the usual: the
    # guideline on the side that opens into the next corridor, or meets the end wall, is pulled off by
    # several pixels, always the same way (measured: 5-20 cm of bias), so it must not move the offset
    max_axis_drift_deg_m: float = 1.0  # the fitted drift of the axis in the odometry frame is clipped to this
    # (0: no drift model)
    # camera (to turn pixels into angles): s_u, pitch and cam_height are what the closed forms of
    # common/camera_model.py read, so these parameters serve as their camera
    s_u: float = 166.3  # focal length, pixels (192 columns, 60 degrees)
    pitch: float = math.radians(10.0)
    width: int = 192
    cam_height: float = 1.0  # metres (delta_x to a lateral offset)


@dataclass
class Command:
    v: float
    omega: float
    kind: str
    done: bool
    heading_ref: float
    stopped_reason: str = ""


def heading_error(p: ControlParams, x_v: float, delta_x: float) -> float:
    """The control error as an angle, rad, from the centred ``x_v`` and ``delta_x`` (pixels): the heading
    itself when ``delta_x = 0`` (the inverse of eq. 7); positive when the robot points or stands left."""
    return math.atan((x_v + p.offset_gain * delta_x) * math.cos(p.pitch) / p.s_u)  # eq. (8): e = x_v + k_o delta_x


def confidence(sigma: float, p: ControlParams) -> float:
    """1 for a perfect VP, 1/2 at ``sigma_ref`` (scaled to the image width), towards 0 beyond."""
    ref = p.sigma_ref_px * p.width / 192.0
    if not math.isfinite(sigma):
        return 0.0
    return 1.0 / (1.0 + (sigma / ref) ** 2)


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class CorridorTrack:
    """The corridor in the odometry frame, from the accepted VPs (pure; one per corridor).

    Each frame gives the corridor's axis, ``heading_at_image - atan(x_v cos p / S_u)`` (x_v depends on the
    heading only), and the robot's lateral offset from ``delta_x`` (the inverse of the closed form in
    common/camera_model.py). In the odometry frame the axis drifts along the corridor at a rate that is
    mostly the base's (unequal wheel diameters: ~0.25 deg/m on the simulated Labmate): that rate is a
    least-squares slope over every corridor driven so far (``prior``: the previous corridors' sums), the
    axis's level the mean of the last ``track_window_m`` metres. The offset is a scalar Kalman filter:
    dead-reckoned with odometry between frames (variance growing by ``offset_walk_m^2`` a metre), each
    measurement weighted by the variance its sigma gives (``lateral_var``).

    Uses: a frame far off both (the guidelines meeting an end wall, a door edge) is rejected, unless
    ``relock_frames`` in a row agree among themselves; and where the VP cannot be trusted (the last metres
    before an end wall) the robot steers on the track: the axis extrapolated, the offset dead-reckoned.
    """

    DRIFT_SKIP_M = 1.5  # the first metres of a corridor (the turn's transient) say nothing of the drift rate
    DRIFT_RIDGE_M3 = 20.0  # prior "no drift", as strong as a ~6 m corridor's evidence

    def __init__(self, p: ControlParams, prior: tuple[float, float] = (0.0, 0.0), width: float | None = None):
        self.p = p
        self.prior = prior  # (sum xy, sum xx) of the drift fit over the previous corridors
        self.width = width  # metres, the corridor's, from the guidelines (None: not yet known)
        self._widths: list = []  # the first frames' widths, until width_frames
        self.samples: deque = deque(maxlen=1000)  # (distance, axis) of accepted frames, last track_window_m metres
        self.pending: list = []  # (distance, axis, offset) of frames rejected in a row
        self.offset = 0.0  # metres, left positive, at distance self._d
        self.offset_var = math.inf  # its variance, m^2 (no measurement yet)
        self._d: float | None = None
        self._theta = 0.0
        self._fit: tuple[float, float, float] | None = None  # (d0, axis at d0, slope) of the last fit
        self._start_d: float | None = None
        self._sums = [0.0] * 5  # distance-weighted w, wd, wa, wdd, wda of this corridor (drift fit)
        self._ref: tuple[float, float] | None = None  # (d, axis) the sums are relative to
        self._last_d: float | None = None

    @property
    def ready(self) -> bool:
        return len(self.samples) >= max(1, self.p.track_min_frames)

    def measure(self, heading: float, x_v: float, delta_x: float) -> tuple[float, float]:
        """(axis, offset) that one frame says."""
        th = cm.heading_from_xv(self.p, x_v)  # heading relative to the axis (inverse of eq. 7)
        return heading - th, cm.lateral_from_delta_x(self.p, delta_x, th)

    def axis(self, distance: float) -> float:
        d0, a0, slope = self._fit if self._fit is not None else (distance, 0.0, 0.0)
        return a0 + slope * (distance - d0)

    def drift_stats(self) -> tuple[float, float]:
        """(sum xy, sum xx) of the drift fit over the previous corridors and this one."""
        w, wd, wa, wdd, wda = self._sums
        sxx = wdd - wd * wd / w if w > 0 else 0.0
        sxy = wda - wd * wa / w if w > 0 else 0.0
        return self.prior[0] + sxy, self.prior[1] + max(0.0, sxx)

    def drift_rate(self) -> float:
        """rad per metre of odometry path: the axis's slope in the odometry frame."""
        if self.p.max_axis_drift_deg_m <= 0:
            return 0.0
        sxy, sxx = self.drift_stats()
        lim = math.radians(self.p.max_axis_drift_deg_m)
        return max(-lim, min(lim, sxy / (sxx + self.DRIFT_RIDGE_M3)))

    def advance(self, distance: float, heading: float) -> None:
        """Dead-reckon the offset to ``distance`` (odometry path length) at ``heading``."""
        if self._d is None or self._fit is None:
            self._d, self._theta = distance, heading
            return
        ds = distance - self._d
        if ds > 0:
            mid = self._theta + wrap(heading - self._theta) / 2
            step = math.sin(wrap(mid - self.axis(distance))) * ds
            self.offset += step
            self.offset_var += self.p.offset_walk_m**2 * ds
        self._d, self._theta = distance, heading

    def lateral_var(self, sigma: float) -> float:
        """The variance (m^2) of the offset one frame's delta_x says: its error taken as the VP's sigma
        (pixels; the guidelines' fit errors that make x_v's make their crossings'), through the closed form's
        slope ``S_u sin p / h`` pixels per metre."""
        p = self.p
        px = max(sigma if math.isfinite(sigma) else 1e6, p.lateral_sigma_floor_px)
        return (px * p.cam_height / (p.s_u * math.sin(p.pitch))) ** 2

    def implied_width(self, x_v: float, crossings) -> float:
        """The corridor's width (m) the two guidelines imply: each one's distance to its wall from where it
        crosses the principal row (``crossings``: relative to ``x_v``, pixels), the inverse of
        common/camera_model.py's ``row0_crossing``, summed."""
        p = self.p
        th = cm.heading_from_xv(p, x_v)
        return (crossings[1] - crossings[0]) * p.cam_height * math.cos(th) / (p.s_u * math.sin(p.pitch))

    def _width_var(self, w: float | None, learn: bool) -> float:
        """The variance (m^2) a frame's delta_x gets from the width its guidelines imply (``w``, metres;
        None: no two guidelines) disagreeing with the corridor's (half the width's error: one guideline off
        moves delta_x by half its own error); learns the width (``learn``: not near the end)."""
        p = self.p
        if w is None or not math.isfinite(w) or p.width_rate <= 0 or p.width_frames <= 0:
            return 0.0
        if self.width is None:
            if learn:
                self._widths.append(w)
                if len(self._widths) >= p.width_frames:
                    self.width = float(sorted(self._widths)[len(self._widths) // 2])
            return 0.0
        err = w - self.width
        if learn:
            self.width += p.width_rate * max(-0.1, min(0.1, err))
        return (err / 2.0) ** 2

    def offer(
        self,
        distance: float,
        heading: float,
        x_v: float,
        delta_x: float | None,
        strict: bool = False,
        sigma: float = 0.0,
        crossings=None,
    ) -> bool:
        """A valid frame: True if accepted (it then updates the track), False if rejected as an outlier.
        ``strict`` (near a corridor's end, where the guidelines drift): tighter gates, no relock, delta_x
        weighted by ``near_end_lateral_gain`` only. ``delta_x`` None (a VP without both guidelines): the axis
        only; the offset is dead-reckoned. ``sigma`` (pixels) weights the frame's delta_x, and so does the
        width its guidelines' ``crossings`` (left, right, relative to x_v) imply."""
        p = self.p
        w = self.implied_width(x_v, crossings) if delta_x is not None and crossings is not None else None
        if w is not None and self.width is not None and p.width_reject > 0:
            if math.isfinite(w) and abs(w - self.width) > p.width_reject * self.width:
                delta_x, w = None, None  # not the corridor's floor edges: the axis only
        r = self.lateral_var(sigma) + self._width_var(w, not strict)
        self.advance(distance, heading)
        axis, off = self.measure(heading, x_v, 0.0 if delta_x is None else delta_x)
        if delta_x is None:
            off = self.offset
        if strict and p.near_end_gate_scale <= 0:
            return False  # near the end the VP does not touch the track at all
        if self.ready:
            k = p.near_end_gate_scale if strict else 1.0
            bad = (
                p.axis_gate_deg > 0 and abs(wrap(axis - self.axis(distance))) > k * math.radians(p.axis_gate_deg)
            ) or (p.lateral_gate_m > 0 and abs(off - self.offset) > k * p.lateral_gate_m)
            if bad:
                if strict:
                    return False
                self.pending.append((distance, axis, off))
                if len(self.pending) < max(1, p.relock_frames) or not self._pending_agree():
                    return False
                # a persistent, self-consistent change: start the track again from these frames
                pend, self.pending = self.pending[-max(1, p.relock_frames) :], []
                self.samples.clear()
                self._sums, self._ref, self._last_d = [0.0] * 5, None, None
                for d, a, _ in pend:
                    self._add(d, a)
                self.offset, self.offset_var = pend[-1][2], max(r, p.lateral_gate_m**2)
                self._refit()
                return True
        self.pending.clear()
        self._add(distance, axis)
        first = self._fit is None
        self._refit()
        if delta_x is not None:
            if first or not math.isfinite(self.offset_var):
                self.offset, self.offset_var = off, r
            else:
                gain = self.offset_var / (self.offset_var + r) * (p.near_end_lateral_gain if strict else 1.0)
                self.offset += gain * (off - self.offset)
                self.offset_var *= 1.0 - gain
        return True

    def _add(self, distance: float, axis: float) -> None:
        self.samples.append((distance, axis))
        while self.samples and distance - self.samples[0][0] > self.p.track_window_m:
            self.samples.popleft()
        if self._start_d is None:
            self._start_d = distance
        if distance - self._start_d < self.DRIFT_SKIP_M:
            return
        if self._ref is None:
            self._ref, self._last_d = (distance, axis), distance
            return
        w = distance - self._last_d  # weight by distance, not frames (frames per metre follow the speed)
        self._last_d = distance
        if w <= 0:
            return
        x, y = distance - self._ref[0], wrap(axis - self._ref[1])
        for i, v in enumerate((w, w * x, w * y, w * x * x, w * x * y)):
            self._sums[i] += v

    def _pending_agree(self) -> bool:
        p = self.p
        last = self.pending[-max(1, p.relock_frames) :]
        a0 = last[0][1]
        axes = [wrap(a - a0) for _, a, _ in last]
        offs = [o for _, _, o in last]
        return max(axes) - min(axes) <= 2 * math.radians(max(p.axis_gate_deg, 0.1)) and max(offs) - min(
            offs
        ) <= 2 * max(p.lateral_gate_m, 0.01)

    def _refit(self) -> None:
        """The axis at the last sample: the window's mean, each sample carried along at the drift rate."""
        d_last, a_ref = self.samples[-1]
        slope = self.drift_rate()
        n = len(self.samples)
        level = sum(wrap(a - a_ref) - slope * (d - d_last) for d, a in self.samples) / n
        self._fit = (d_last, a_ref + level, slope)


class HeadingController:
    """State of the servo loop: the behavior, the heading reference and the PID."""

    def __init__(self, params: ControlParams | None = None):
        self.p = params or ControlParams()
        self.kind = "stop"
        self.behavior_id = 0
        self.speed = self.p.speed
        self.heading_ref = 0.0
        self.turn_target = 0.0
        self.done = False
        self.last_valid_t: float | None = None
        self.last_valid_distance: float | None = None
        self.last_vp_t: float | None = None  # any VP, valid or not: the camera's sign of life
        self.quality = 0.0
        self._integral = 0.0
        self._prev_err: float | None = None
        self._prev_t: float | None = None
        self._ref_set = False
        self._target: float | None = None  # heading that zeroes the last accepted error (innovation gate)
        self._rejected = 0
        self.rejected_total = 0
        self.track = CorridorTrack(self.p)
        self.near_end = False
        self._odom_distance: float | None = None  # the odometry distance last seen, and when it last advanced
        self._odom_advanced_t: float | None = None
        self._renewed = False  # a renewed follow_corridor request, not yet seen by vp_lost

    # -- inputs --------------------------------------------------------------------------------
    def watch_camera(self, t: float) -> None:
        """VPs are expected from time ``t`` on: with none by ``t + vp_timeout_s`` the camera counts as silent
        (without this call, only once a first VP has come)."""
        self.last_vp_t = t

    def set_behavior(
        self,
        kind: str,
        behavior_id: int,
        heading: float,
        angle: float = 0.0,
        speed: float = 0.0,
        t: float | None = None,
        near_end: bool = False,
    ) -> None:
        """Start a behavior at odometry heading ``heading`` (rad). Unknown kinds stop. ``near_end``
        (follow_corridor): the corridor's end is near, steer on the corridor's track, not on the VP."""
        if kind not in KINDS:
            kind = "stop"
        self.near_end = bool(near_end) and kind == "follow_corridor"
        if kind == "follow_corridor" and self.kind == "follow_corridor":
            # a new request to go on along a corridor (the next link): keep the reference and the VP's state
            self.behavior_id, self.done = behavior_id, False
            self.speed = self._speed(speed)
            # and odometry gets a fresh vp_timeout to advance (a base that held the robot, for a person
            # in its path, then let go: the mission renews its request, and the blind distance goes on)
            self._renewed = True
            return
        self.kind, self.behavior_id, self.done = kind, behavior_id, False
        self._target, self._rejected = None, 0
        self.speed = self._speed(speed)
        self.heading_ref = heading
        self.turn_target = heading + angle
        self._ref_set = True
        self._integral, self._prev_err, self._prev_t = 0.0, None, None
        if kind == "follow_corridor":
            # a new corridor: a VP must come before the robot moves (no stale validity from before)
            self.last_valid_t = None
            self.last_valid_distance = None
            # a new corridor: a new track, which inherits what the last one learnt of odometry's drift
            self.track = CorridorTrack(self.p, self.track.drift_stats(), self.track.width)

    def _speed(self, asked: float) -> float:
        """The speed a behavior asks (0, or anything not a positive number: the default), capped at max_speed."""
        return min(asked if asked > 0 else self.p.speed, self.p.max_speed)

    def on_vp(
        self,
        t: float,
        valid: bool,
        x_v: float,
        delta_x: float | None,
        sigma: float,
        heading_at_image: float,
        distance: float | None = None,
        crossings=None,
    ) -> None:
        """A VP measurement: ``x_v`` centred (pixels, ``x_v - cx``), ``delta_x`` pixels, ``sigma`` pixels,
        taken when odometry said ``heading_at_image`` (and path length ``distance``). Updates the heading
        reference by eq. (8). ``delta_x`` None: the VP came without both guidelines (no lateral information):
        eq. (8) then takes delta_x from the corridor track's dead-reckoned offset (0 before it has one)."""
        self.last_vp_t = t
        self._see_odometry(t, distance)
        if not valid or not (math.isfinite(x_v) and (delta_x is None or math.isfinite(delta_x))):
            return
        p = self.p
        if delta_x is None:
            ready = self.kind == "follow_corridor" and distance is not None and self.track.ready
            offset = self.track.offset if ready else 0.0
            e_a = heading_error(p, x_v, cm.delta_x_closed(p, cm.heading_from_xv(p, x_v), offset))
        else:
            e_a = heading_error(p, x_v, delta_x)
        # innovation gate: the heading that would zero the error ("target") moves slowly; a frame whose
        # target jumps by more than gate_deg is an outlier (a door edge taken for a guideline), unless the
        # jumps persist (a real change: the robot re-locks after gate_frames)
        target = heading_at_image - e_a
        if (
            self.kind == "follow_corridor"
            and self._target is not None
            and p.gate_deg > 0
            and abs(wrap(target - self._target)) > math.radians(p.gate_deg)
            and self._rejected < p.gate_frames
        ):
            self._rejected += 1
            self.rejected_total += 1
            return
        steering_on_track = self.near_end and self.track.ready
        if (
            self.kind == "follow_corridor"
            and distance is not None
            and not self.track.offer(
                distance, heading_at_image, x_v, delta_x, strict=steering_on_track, sigma=sigma, crossings=crossings
            )
        ):
            self.rejected_total += 1  # off the corridor's track (an end wall's edges, a door's)
            if not steering_on_track:
                return
            # near the end the track steers anyway: a valid VP off it still says the camera sees a corridor
        self._target, self._rejected = target, 0
        self.last_valid_t = t
        self.last_valid_distance = distance
        self.quality = confidence(sigma, self.p)
        if self.kind != "follow_corridor" or self._on_track(distance):
            return  # (the VP refined the track, which steers)
        if not self._ref_set:
            self.heading_ref, self._ref_set = heading_at_image, True
        # the error the robot would see if it already had the reference heading (x_v grows to the right
        # as the heading turns left: e_a ~ heading - axis)
        e_ref = e_a + wrap(self.heading_ref - heading_at_image)
        self.heading_ref -= p.k_p * self.quality * e_ref

    # -- output --------------------------------------------------------------------------------
    def command(self, t: float, heading: float, distance: float | None = None) -> Command:
        """The velocity command now, for odometry heading ``heading`` (and path length ``distance``, m)."""
        p = self.p
        self._see_odometry(t, distance)
        if self.kind == "stop":
            return Command(0.0, 0.0, "stop", self.done, self.heading_ref, "stop requested")
        if self.kind in TURNS:
            err = self.turn_target - heading  # odometry heading is unwrapped
            omega = self._pid(err, t, 1.0, p.turn_rate)
            if abs(err) < math.radians(p.turn_tol_deg):
                self.done = True
            if self.done:
                return Command(0.0, 0.0, self.kind, True, self.turn_target, "turn done")
            lost = self.vp_lost(t, distance)
            if lost:
                return Command(0.0, 0.0, self.kind, False, self.turn_target, self._lost_reason(t, lost))
            return Command(0.0, omega, self.kind, False, self.turn_target)
        # follow_corridor
        lost = self.vp_lost(t, distance)
        if lost:
            self._integral, self._prev_err = 0.0, None
            return Command(0.0, 0.0, "follow_corridor", False, self.heading_ref, self._lost_reason(t, lost))
        if self._valid_age(t) > p.vp_timeout_s:
            # the corridor's end (an end wall, a junction) hides the VP: steer on the corridor's track (its
            # axis, and the offset dead-reckoned from the last VPs), slowly
            self._steer_on_track(distance, heading)
            err = wrap(self.heading_ref - heading)
            gone = distance - self.last_valid_distance
            return Command(
                self.speed * p.min_speed_share,
                self._pid(err, t, 1.0, p.max_omega),
                "follow_corridor",
                False,
                self.heading_ref,
                f"no valid vanishing point: holding the heading on odometry ({gone:.1f} m)",
            )
        q = self.quality
        on_track = self._on_track(distance)
        if on_track:
            self._steer_on_track(distance, heading)
        err = wrap(self.heading_ref - heading)
        omega = self._pid(err, t, 1.0 if on_track else q, p.max_omega)
        v = self.speed * max(q, p.min_speed_share)
        return Command(v, omega, "follow_corridor", False, self.heading_ref)

    def vp_lost(self, t: float, distance: float | None = None) -> str:
        """The one stop-on-lost-VP rule (module doc) at time ``t`` of the VPs' clock: "" if the VP is not
        lost, else what is missing: "no vanishing point" (the camera is silent, any behavior) or "no valid
        vanishing point" (following a corridor, with no blind distance left to go on odometry)."""
        p = self.p
        if self._renewed:  # (set_behavior)
            self._renewed, self._odom_advanced_t = False, t
        if self.kind == "stop":
            return ""
        if self.last_vp_t is not None and t - self.last_vp_t > p.vp_timeout_s:
            return "no vanishing point"
        if self.kind == "follow_corridor" and self._valid_age(t) > p.vp_timeout_s:
            refused = self._blind_refused(t, distance)
            if refused is not None:
                return "no valid vanishing point" + (f": {refused}" if refused else "")
        return ""

    def _valid_age(self, t: float) -> float:
        return math.inf if self.last_valid_t is None else t - self.last_valid_t

    def _lost_reason(self, t: float, lost: str) -> str:
        since = self.last_vp_t if lost == "no vanishing point" else self.last_valid_t
        return f"{lost} yet" if since is None else f"{lost} for {t - since:.1f} s"

    def _on_track(self, distance: float | None) -> bool:
        """Whether the track steers now (near the end, or everywhere with ``settle_m``), not eq. (8) itself."""
        return distance is not None and self.track.ready and (self.near_end or self.p.settle_m > 0)

    def _steer_on_track(self, distance: float | None, heading: float) -> None:
        """The heading reference from the corridor's track: its axis, turned towards the centre line by the
        offset (filtered, dead-reckoned between frames) so that it decays over ``settle_m``; with
        ``settle_m`` 0, by the heading eq. (8) settles on for that offset (k_o)."""
        p = self.p
        if distance is None or not self.track.ready:
            return
        self.track.advance(distance, heading)
        if p.settle_m > 0:
            lim = math.radians(p.max_approach_deg)
            lean = max(-lim, min(lim, math.atan(self.track.offset / p.settle_m)))
        else:
            lean = math.atan(p.offset_gain * math.sin(p.pitch) * math.cos(p.pitch) * self.track.offset / p.cam_height)
        self.heading_ref = self.track.axis(distance) - lean

    def _see_odometry(self, t: float, distance: float | None) -> None:
        if distance is not None and (self._odom_distance is None or distance > self._odom_distance):
            self._odom_distance, self._odom_advanced_t = distance, t

    def _blind_refused(self, t: float, distance: float | None) -> str | None:
        """None while the robot may go on blind (no valid VP) at time ``t``; else why not: "" (no blind
        distance, or all of it gone) or what ended it early (odometry not advancing, the time it takes)."""
        p = self.p
        if (
            p.blind_distance_m <= 0
            or distance is None
            or self.last_valid_distance is None
            or distance - self.last_valid_distance >= p.blind_distance_m
        ):
            return ""
        advanced = max(self._odom_advanced_t if self._odom_advanced_t is not None else -math.inf, self.last_valid_t)
        if t - advanced > p.vp_timeout_s:
            return "odometry not advancing"
        blind_speed = self.speed * p.min_speed_share
        takes = p.blind_distance_m / blind_speed if blind_speed > 0 else math.inf
        if t - self.last_valid_t > p.vp_timeout_s + takes + p.vp_timeout_s:
            return "blind for longer than the blind distance takes"
        return None

    def _pid(self, err: float, t: float, gain: float, limit: float) -> float:
        p = self.p
        dt = 0.0 if self._prev_t is None else max(0.0, t - self._prev_t)
        if dt > 0.5:
            dt = 0.0  # a gap (a pause): do not integrate or differentiate over it
        self._integral = max(-p.integral_limit, min(p.integral_limit, self._integral + err * dt))
        deriv = 0.0 if (self._prev_err is None or dt <= 0) else (err - self._prev_err) / dt
        self._prev_err, self._prev_t = err, t
        u = gain * (p.kp_heading * err + p.ki_heading * self._integral + p.kd_heading * deriv)
        return max(-limit, min(limit, u))
