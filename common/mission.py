"""The mission executive: a pure state machine that drives a route of the topological map leg by leg.

Inputs (each call carries ``t``, seconds on the caller's monotonic clock; nothing here reads a clock):
``on_place(PlaceEstimate, t)``, ``on_node_view(NodeView, t)``, ``on_odom(Odometry, t)``,
``on_servo(ServoState, t)``, ``tick(t)`` and the commands ``start_tour``, ``goto``, ``cancel``. Outputs:
``behavior`` (the ``Behavior`` the servo loop should execute now; a new request has a new
``behavior_id``), ``state(t)`` (a ``MissionState``) and ``pop_events()`` (one line per thing that
happened, in order).

Along a link the robot follows the corridor. Its position ``s`` (metres from the link's start) comes from
odometry (``Odometry.distance``) corrected by appearance: when the references' positions along the link
are known, each confirmed forward switch of the match (k-1 -> k: the robot at the boundary of their
cells) is a measurement, and ``s`` is a straight-line fit of them against the odometry distance, which
averages the matcher's errors and absorbs odometry's scale error (``_fuse``). The node at the link's end
is *confirmed* by its own stored views (``on_node_view``, issue 14: the view before the turn, look-alike end
walls told apart by the view after it), when the link's last reference(s) are matched with confidence on
``confirm_count`` estimates in a row, or when a confident match put the robot within ``dead_reckon_m`` of the end and
odometry has covered the rest; the node's action starts once it is confirmed and ``s`` has reached the
last reference (immediately, when positions are unknown: the paper's rule).

When no usable place estimate (confident, about the current link) has arrived for ``place_timeout_s``
(the workstation or its link is gone, or the matcher is lost), the mission goes on by odometry alone
(``localisation = "odometry"``), slows down within ``slow_zone_m`` of the link's nominal end, and stops
at the end if the node was not confirmed: the state becomes ``stopped_unconfirmed`` and the behavior
``stop``. When confident estimates come back it relocalises: the end confirmed means the node's action
and on; an earlier reference means following the corridor on to the end. While localised by appearance,
the robot never drives more than ``overrun_m`` past the nominal end without a confirmation
(``stopped_unconfirmed`` again), so a matcher that never confirms cannot drive it into the end wall.

A mission that was under way when its process died is persisted (``snapshot``, written by ``StateFile``):
a restart ``restore``s it as ``interrupted``, the robot stopped, and waits for the operator: ``resume``
(the same route, from the persisted link and distance), a new goal (from where it was), or ``cancel``.

``Executive`` is the mission process's step: it queues the inputs that arrive on the bus's threads,
applies them in arrival order, answers the mission/goal commands under the same lock, says what to
publish each time round the loop (``services/mission.py``) and keeps the state file. See ``docs/mission.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path

from vnav.common import node_views as nv
from vnav.common.errors import VnavError
from vnav.common.messages import (
    BaseStatus,
    Behavior,
    DecodeError,
    MissionCommand,
    MissionState,
    NodeView,
    Odometry,
    PlaceEstimate,
    Reply,
    ServoState,
)
from vnav.common.motion_safety import HELD as HELD_BY_BASE
from vnav.common.topomap import Leg, Link, TopoMap


@dataclass
class MissionConfig:
    speed_m_s: float = 0.5  # corridor following, unless the link says otherwise
    approach_speed_m_s: float = 0.3  # within approach_zone_m of the end, localised by appearance
    approach_zone_m: float = 1.0
    slow_speed_m_s: float = 0.15  # within slow_zone_m of the end, localised by odometry alone
    slow_zone_m: float = 2.0
    end_zone_m: float = 4.5  # this close to a link's end (unless driven straight through) the servo steers on
    # odometry (Behavior.near_end): one guideline meets the end wall there and the VP drifts
    place_timeout_s: float = 1.5  # no place estimate for this long: localise by odometry alone
    min_confidence: float = 0.5  # an estimate counts only above this
    end_refs: int = 1  # the last end_refs references of a link are its end
    confirm_count: int = 2  # confident end matches in a row that confirm the node
    arrive_margin_m: float = 0.0  # act when s is this close to the last reference (positions known)
    # The fusion of odometry and reference switches (positions known), see Mission._fuse:
    start_sigma_m: float = 0.15  # where a link starts: where the robot turned, vs where it was taught
    switch_sigma_m: float = 0.15  # where the match moves to the next reference, vs the cells' boundary
    switch_lag_m: float = 0.0  # ... and how far past the boundary it does so on average (the matcher's
    # hysteresis and the estimate's latency; measured for the demo: tools/demo.py)
    switch_lag_s: float = 0.0  # ... or how many seconds after the robot crossed it: the tracker's belief
    # needs a few frames to move over a boundary, so the lag in metres grows with the speed (at an end wall
    # the robot creeps, mid-corridor it drives): the point is put where odometry was that long before, at
    # odometry's speed over the frames' capture times (the camera's clock, which the lag is measured on);
    # measured for the demo, leave-one-out: docs/mission.md
    scale_sigma: float = 0.05  # prior on odometry's scale error
    gate_m: float = 0.5  # a switch further than this from the fit is rejected
    dead_reckon_m: float = 1.5  # a confident match this close to the end, then odometry to it, confirms too
    overrun_m: float = 0.5  # appearance mode: stop this far past the nominal end without confirmation
    relocalise_count: int = 10  # confident estimates in a row on a link further on (straight on): jump there
    action_timeout_s: float = 40.0  # a turn or door entry the servo has not finished by then: failure
    max_odom_step_m: float = 1.0  # a larger jump of Odometry.distance is a base restart, not motion
    # Bounds on what a map may ask (check_map): a map is data from the workstation, not a say over the motion.
    max_speed_m_s: float = 0.5  # a link's speed_m_s, and this mission's own speeds (the servo caps too)
    max_turn_deg: float = 180.0  # a turn's or a door's angle at a node (turning back is the largest)
    max_link_m: float = 100.0  # a link's length: by odometry alone the mission drives a link to its length
    # Following a link, less than progress_m of odometry for progress_timeout_s: the robot is not moving (the
    # servo waits for a VP, the base is blocked): state "stalled" until it moves again. 0.1 m is more than
    # encoder jitter at rest and less than the slowest the servo drives (0.045 m/s) covers in the time.
    progress_timeout_s: float = 10.0
    progress_m: float = 0.1
    # Stalled this much longer (no progress for progress_timeout_s + stall_stop_s): the robot is stopped and
    # the mission waits for the operator (resume, a new goal, cancel). A servo waiting for a VP gets 30 s in
    # all; a robot pushing against a wall (a goal started facing one) is stopped, not left to push.
    stall_stop_s: float = 20.0
    # Issue 14: the place estimate's confidence is calibrated (right about as often as it says). Below
    # low_confidence the robot drives at low_confidence_speed_m_s, giving the matcher more frames per
    # metre to settle before it must decide anything (the paper: slow down when unsure of the place).
    low_confidence: float = 0.8
    low_confidence_speed_m_s: float = 0.3
    # The base holds the robot (base/status: an obstacle in the path, a bump, a cliff): state "held" until
    # it lets go, then on; held this long (the e-stop excepted: the operator releases it) is "blocked".
    blocked_timeout_s: float = 60.0

    def check(self) -> MissionConfig:
        for name in (
            "speed_m_s",
            "approach_speed_m_s",
            "slow_speed_m_s",
            "place_timeout_s",
            "action_timeout_s",
            "max_odom_step_m",
            "max_speed_m_s",
            "max_turn_deg",
            "max_link_m",
            "progress_timeout_s",
            "progress_m",
            "stall_stop_s",
            "blocked_timeout_s",
            "start_sigma_m",
            "switch_sigma_m",
            "scale_sigma",
            "gate_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise VnavError(f"mission config: {name} must be a positive number, got {v!r}")
        for name in (
            "approach_zone_m",
            "slow_zone_m",
            "arrive_margin_m",
            "overrun_m",
            "dead_reckon_m",
            "end_zone_m",
            "switch_lag_m",
            "switch_lag_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise VnavError(f"mission config: {name} must be a number >= 0, got {v!r}")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise VnavError(f"mission config: min_confidence must lie in [0, 1], got {self.min_confidence!r}")
        for name in ("end_refs", "confirm_count", "relocalise_count"):
            if getattr(self, name) < 1:
                raise VnavError(f"mission config: {name} must be at least 1")
        for name in ("speed_m_s", "approach_speed_m_s", "slow_speed_m_s"):
            if getattr(self, name) > self.max_speed_m_s:
                raise VnavError(
                    f"mission config: {name} {getattr(self, name):g} is above max_speed_m_s {self.max_speed_m_s:g}"
                )
        return self


def check_map(topo: TopoMap, cfg: MissionConfig) -> TopoMap:
    """``topo`` if its speeds, angles and lengths keep within the mission's bounds, else a one-line VnavError
    naming the map, the link or node, and the bound (a map file and a map served over ``map/**`` alike)."""
    where = f"map {topo.name!r}" + (f" ({topo.source})" if topo.source else "")
    for lk in topo.links.values():
        if lk.speed_m_s is not None and lk.speed_m_s > cfg.max_speed_m_s:
            raise VnavError(
                f"{where}: link {lk.name!r}: speed_m_s {lk.speed_m_s:g} is above the mission's bound "
                f"{cfg.max_speed_m_s:g} m/s (--max-speed)"
            )
        if lk.length_m > cfg.max_link_m:
            raise VnavError(
                f"{where}: link {lk.name!r}: length_m {lk.length_m:g} is above the mission's bound "
                f"{cfg.max_link_m:g} m (--max-link)"
            )
    actions = [(f"node {n.name!r}", n.action) for n in topo.nodes.values()]
    actions += [(f"transition {a!r} -> {b!r}", act) for (a, b), act in topo.transitions.items()]
    for what, act in actions:
        deg = math.degrees(act.angle)
        if act.kind in ("turn", "enter_door") and abs(deg) > cfg.max_turn_deg + 1e-9:
            raise VnavError(
                f"{where}: {what}: {act.kind.replace('_', ' ')} of {deg:g} deg is beyond the mission's bound "
                f"{cfg.max_turn_deg:g} deg (--max-turn)"
            )
    return topo


# A mission in one of these states is under way (it can be cancelled; a new one cannot start).
ACTIVE = ("running", "stopped_unconfirmed", "stalled", "paused", "held")
# A mission found under way in the state file when the process started: the robot is stopped, and the
# mission waits for the operator (resume, a new goal, or cancel). Not under way: it drives nothing.
INTERRUPTED = "interrupted"

# Phases of a running mission.
FOLLOW = "follow"  # corridor following along the current leg's link
ACTION = "action"  # a turn or door entry requested, waiting for the servo to report it done
WAIT = "wait"  # a stop with wait_s at an intermediate node
HOLD = "hold"  # stopped at a link's end, node not confirmed (state stopped_unconfirmed)
STALL = "stall"  # stopped along a link after stalling too long (state stalled), until the operator says
PAUSE = "pause"  # stopped along a link by the operator (state paused), until resumed
STOPPED_ALONG = (STALL, PAUSE)  # stopped along a link: odometry still counts, nothing else happens


@dataclass
class _Track:
    """Where the robot is along the current link: ``s = a + b d``, with ``d`` the odometry distance driven
    since the link began, ``a`` and ``b`` fitted to the reference switches (``Mission._fuse``)."""

    s: float = 0.0  # metres from the link's start
    d: float = 0.0  # odometry distance since the link began
    a: float = 0.0
    b: float = 1.0
    points: list = field(default_factory=list)  # (d, position, sigma) the fit goes through
    last_index: int = -1  # the reference whose cell boundary was last used (only moves forward)
    cand_index: int = -1  # the latest matched reference, how many times in a row, and d when first seen
    cand_hits: int = 0
    cand_d: float = 0.0
    cand_speed: float = 0.0  # odometry's speed when it was first seen (the switch lag in seconds)
    cand_gap: float = 0.0  # odometry since the frame before it: the robot crossed somewhere in there
    rejected: int = 0  # switches rejected by the gate
    end_hits: int = 0  # confident end matches in a row
    other_end_hits: int = 0  # while stopped at this link's end: confident matches of another link's end
    confirmed: bool = False
    near_end: bool = False  # matched with confidence within dead_reckon_m of the end
    ahead_link: str = ""  # a link further on the route that estimates keep naming
    ahead_hits: int = 0
    after_turn_hits: int = 0  # confident matches of this link's first references (the view after the node)
    node_view_hits: int = 0  # images in a row that are the end node's stored before-view (issue 14)
    after_view_hits: int = 0  # ... that are the start node's stored after-view of this link
    other_after_hits: int = 0  # ... that are another node's after-view of this link
    after_view_done: bool = False  # the start node's after-view has been decided (either way)

    def start(self, s: float, sigma: float) -> None:
        self.s, self.d, self.a, self.b = s, 0.0, s, 1.0
        self.points = [(0.0, s, sigma)]

    def advance(self, step: float) -> None:
        self.d += step
        self.s = self.a + self.b * self.d

    def fit(self, scale_sigma: float) -> None:
        """Weighted least squares of ``position = a + b d`` over the points, with a prior ``b ~ 1``."""
        lam = 1.0 / scale_sigma**2
        sw = swd = swdd = swz = swdz = 0.0
        for d, z, sig in self.points:
            w = 1.0 / sig**2
            sw, swd, swdd, swz, swdz = sw + w, swd + w * d, swdd + w * d * d, swz + w * z, swdz + w * d * z
        det = sw * (swdd + lam) - swd * swd
        if det <= 0:
            return
        self.a = (swz * (swdd + lam) - swd * (swdz + lam)) / det
        self.b = (sw * (swdz + lam) - swd * swz) / det
        self.s = self.a + self.b * self.d


@dataclass
class Mission:
    """The executive. ``positions[refs]`` are the reference positions along a link, metres, if known."""

    topo: TopoMap
    config: MissionConfig = field(default_factory=MissionConfig)
    positions: dict[str, list[float]] = field(default_factory=dict)
    first_behavior_id: int = 1
    # Links of a partial map that have no references (issue 14): driven on odometry and the VP alone, the
    # node at their end reached by odometry (said so), never held for an image confirmation.
    unmapped: frozenset = frozenset()

    def __post_init__(self) -> None:
        self.config.check()
        check_map(self.topo, self.config)
        self.mission_id = 0
        self.status = "idle"
        self.goal = ""
        self.legs: list[Leg] = []
        self.leg = 0
        self.phase = ""
        self.node = self.topo.start  # last node reached
        self.visited: list[str] = []
        self.track = _Track()
        self.last_place_t: float | None = None  # the last usable estimate (confident, on the current link)
        self.last_any_place_t: float | None = None
        self.last_odom_distance: float | None = None
        # (the frame's capture time, odometry distance) at each place estimate of the last second: the speed
        # on the camera's clock (the simulator's, in lock-step), which the tracker's lag is measured on
        self._frame_times: list[tuple[float, float]] = []
        self.odom_jumps = 0  # jumps of Odometry.distance ignored so far
        self._moved: tuple[float, float] = (0.0, 0.0)  # (t, track.d) when the robot last made progress_m
        self.servo_reason = ""  # why the servo says it is stopped, for the current behavior
        self.phase_t = 0.0
        self._events: list[str] = []
        self._next_id = self.first_behavior_id
        self.behavior = Behavior(kind="stop", behavior_id=self._take_id(), reason="no mission")
        self.localisation = "none"
        self._mid_link: tuple[Link, float] | None = None  # a cancelled mission's link and position
        self.interrupted: dict | None = None  # the persisted state of an interrupted mission (restore)
        self.ref_counts: dict[str, int] = {}  # references per link, as the matcher has reported them
        # The link the robot arrived at self.node by (None: it faces its next link, as at the map's start),
        # so that a new goal from there first performs the node's action (a chained goal turns at the node).
        self.arrived_by: Link | None = None
        self.confirmed_by = ""  # how the last node was confirmed: "image" or "odometry" (issue 14)
        self.place_confidence = 1.0  # the latest estimate's calibrated confidence (1 until one arrives)
        self.confirmations: list[tuple[str, str]] = []  # (node, how) for every node confirmed so far
        self.confirmed_hows: list[str] = []  # ... and by what (messages.CONFIRM_HOW), in the same order
        self.node_views_seen = False  # the matcher compares images with the nodes' stored views (issue 14)
        self.look_alike: tuple[str, str] = ("", "")  # (node, the node whose before-view looked alike)
        self.base_hold = ""  # why the base holds the robot (base/status's hold, if one of HELD_BY_BASE)
        self.base_hold_detail = ""
        self.held_since = 0.0

    # -- commands ---------------------------------------------------------------------------------
    def start_tour(self, t: float) -> None:
        """The map's tour, from the tour's first node (reached first from here, if elsewhere)."""
        self._check_can_start()
        links = self.topo.tour_links()
        first = links[0].src
        if self._mid_link is None and self.node != first:
            links = self.topo.shortest_path(self.node, first) + links
        self._start(f"tour {' -> '.join(self.topo.tour)}", links, t)

    def goto(self, node: str, t: float) -> None:
        self._check_can_start()
        target = self.topo.resolve(node)
        if self._mid_link is not None:
            link, _ = self._mid_link
            links = [link] + self.topo.shortest_path(link.dst, target)
        else:
            if target == self.node:
                raise VnavError(f"already at node {target!r}")
            links = self.topo.shortest_path(self.node, target)
        self._start(f"goto {target}", links, t)

    def cancel(self, t: float) -> None:
        if self.status not in ACTIVE and self.status != INTERRUPTED:
            raise VnavError(f"no mission to cancel (mission is {self.status})")
        if self.phase in (FOLLOW, HOLD, *STOPPED_ALONG):
            self._mid_link = (self.legs[self.leg].link, self.track.s)
        elif self.phase == ACTION:
            self.arrived_by = None  # a turn half done: which way the robot faces is unknown
            self._event(
                f"cancelled during the {self.legs[self.leg].action.describe()} at {self.legs[self.leg].link.dst}: "
                f"face the robot along the next corridor before a new goal (or set the node)"
            )
        self.interrupted = None  # (an interrupted mission's _mid_link is its persisted position)
        self._finish("cancelled", "mission cancelled", t)

    def resume(self, t: float) -> None:
        """An interrupted mission goes on: the same route, from the persisted link and distance, odometry
        counted from its reading now (the base's count may have restarted; the operator says the robot is
        where the mission was). A mission interrupted during a turn or a door is not resumed: the turn may
        be half done and a relative angle cannot be finished blind."""
        if self.status in ACTIVE and self.phase in STOPPED_ALONG:
            self._go_on(t)
            return
        if self.status != INTERRUPTED:
            raise VnavError(f"nothing to resume (mission is {self.status})")
        saved, leg = self.interrupted, self.legs[self.leg]
        if saved["phase"] == ACTION:
            raise VnavError(
                f"mission {self.mission_id} was interrupted during the {leg.action.describe()} at {leg.link.dst}, "
                f"which may be half done: face the robot along the next corridor and give a new goal "
                f"(vnav mission goto NODE), or cancel"
            )
        self.status, self.interrupted, self._mid_link = "running", None, None
        if saved["phase"] == WAIT:
            self._event(f"mission {self.mission_id} resumed at {leg.link.dst}")
            self._next_leg(t)
            return
        s = self.track.s
        self._event(f"mission {self.mission_id} resumed on {leg.link.name} at {s:.2f} m (odometry counts from here)")
        self._begin_leg(self.leg, t, s)

    def _check_can_start(self) -> None:
        if self.status in ACTIVE:
            raise VnavError(f"mission {self.mission_id} is {self.status}: cancel it first")

    def _start(self, goal: str, links: list[Link], t: float) -> None:
        if self._mid_link is not None and (not links or links[0] is not self._mid_link[0]):
            raise VnavError("the robot is in the middle of a link: its route must start with that link")
        pending = self._pending_link(links)
        self.legs = self.topo.legs(([pending] if pending else []) + links)
        self.mission_id += 1
        self.interrupted = None
        self.goal = goal
        self.status = "running"
        self.visited = [] if self._mid_link else [links[0].src]
        self.confirmations = []
        self.confirmed_hows = []
        self._event(
            f"mission {self.mission_id} started: {goal}, {len(links)} links, {self.topo.route_length(links):.1f} m"
        )
        resume_s = self._mid_link[1] if self._mid_link else 0.0
        self._mid_link = None
        if pending:
            self._begin_pending_action(t)
            return
        self._begin_leg(0, t, resume_s)

    # -- the operator's commands (issue 18) -----------------------------------------------------------
    def pause(self, t: float) -> None:
        """Stop along the link until ``resume`` (a turn is not paused half done: it is finished first)."""
        if self.status not in ACTIVE:
            raise VnavError(f"no mission to pause (mission is {self.status})")
        if self.phase not in (FOLLOW, HOLD, STALL):
            what = "paused" if self.phase == PAUSE else f"in its {self.phase or 'start'} phase"
            raise VnavError(f"mission {self.mission_id} is {what}: pause it along a link (or press the emergency stop)")
        self.status = "paused"
        self._set_phase(PAUSE, t)
        self._behave("stop", f"paused by the operator on {self.legs[self.leg].link.name}")
        self._event(f"paused by the operator on {self.legs[self.leg].link.name} at {self.track.s:.2f} m")

    def _go_on(self, t: float) -> None:
        """``resume`` of a mission stopped along its link (paused, or stopped after stalling)."""
        link = self.legs[self.leg].link
        self._event(f"mission {self.mission_id} resumed on {link.name} at {self.track.s:.2f} m ({self.status})")
        self.status = "running"
        self._set_phase(FOLLOW, t)
        self._check_end(t)

    def _stop_stalled(self, t: float) -> None:
        cfg, link = self.config, self.legs[self.leg].link
        self._set_phase(STALL, t)
        self._behave("stop", f"stalled on {link.name}: waiting for the operator")
        self._event(
            f"stalled on {link.name} for {cfg.progress_timeout_s + cfg.stall_stop_s:g} s at {self.track.s:.2f} m: "
            f"robot stopped; resume, goto NODE, or cancel"
        )

    def confirm_node(self, t: float) -> None:
        """The operator says the robot is at the current link's end node (the matcher is gone, the robot
        waits at a corridor's end): the node is reached and its action starts."""
        if self.status not in ACTIVE or self.phase not in (FOLLOW, HOLD, *STOPPED_ALONG):
            raise VnavError(f"no node to confirm: the mission is {self.status}, not along a link")
        link = self.legs[self.leg].link
        self.track.confirmed = True
        self._event(f"node {link.dst} confirmed by the operator ({link.name} at {self.track.s:.2f} m)")
        self._arrive(t)

    def set_node(self, node: str, via: str, t: float) -> None:
        """The operator says where the robot is: at ``node``, having arrived by link ``via`` (facing along
        it), or with ``via`` empty facing the node's next link. No mission may be under way; an interrupted
        one is dropped."""
        if self.status in ACTIVE:
            raise VnavError(f"mission {self.mission_id} is {self.status}: cancel it first")
        target = self.topo.resolve(node)
        link = None
        if via:
            link = self.topo.links.get(via)
            if link is None or link.dst != target:
                ends = ", ".join(sorted(lk.name for lk in self.topo.links.values() if lk.dst == target)) or "none"
                raise VnavError(f"map {self.topo.name!r}: no link {via!r} ends at {target!r} (links there: {ends})")
        if self.status == INTERRUPTED:
            self.status, self.interrupted = "cancelled", None
            self._event(f"mission {self.mission_id} dropped: the operator set the node")
        self.node, self.arrived_by, self._mid_link = target, link, None
        self.legs, self.phase = [], ""
        how = f"arrived by {link.name}" if link else "facing its next link"
        self._event(f"current node set to {target} by the operator ({how})")

    def _pending_link(self, links: list[Link]) -> Link | None:
        """The link the robot arrived at its node by, when the node's action must come first: a goal that
        starts where the last one ended (at a corner, facing its end wall) turns there before following
        the first link."""
        prev = self.arrived_by
        if self._mid_link is not None or prev is None or not links or links[0].src != prev.dst:
            return None
        return prev if self.topo.action_at(prev, links[0]).kind in ("turn", "enter_door") else None

    def _begin_pending_action(self, t: float) -> None:
        """Leg 0 is the link arrived by: the robot is at its end; perform the action there, then leg 1."""
        self.leg = 0
        leg = self.legs[0]
        self.track = _Track()
        self.track.start(leg.link.length_m, self.config.start_sigma_m)
        self._set_phase(ACTION, t)
        self._behave(leg.action.kind, f"{leg.action.describe()} at {self.node}", angle=leg.action.angle)
        self._event(f"{leg.action.describe()} at {self.node} first (arrived by {leg.link.name})")

    # -- inputs -----------------------------------------------------------------------------------
    def on_odom(self, odom: Odometry, t: float) -> None:
        d = odom.distance
        last, self.last_odom_distance = self.last_odom_distance, d
        if last is None:
            return
        step = d - last
        if step < 0 or step > self.config.max_odom_step_m:
            # Said the first time, then only at 10, 100, 1000 ... jumps: a fault that jumps on every message
            # (two bases on one key) must not become one log line and one MissionState per message.
            self.odom_jumps += 1
            n = self.odom_jumps
            if n == 1 or (n % 10 == 0 and 10 ** round(math.log10(n)) == n):
                total = f" ({n} jumps so far)" if n > 1 else ""
                self._event(f"odometry distance jumped by {step:+.2f} m (base restarted?): ignored{total}")
            return
        if self.status in ACTIVE and self.phase in (FOLLOW, HOLD):
            self.track.advance(step)
            self._check_progress(t)
            self._check_end(t)
        elif self.status in ACTIVE and self.phase in STOPPED_ALONG:
            self.track.advance(step)  # coasting to rest, or pushed: where it is when it goes on

    def on_place(self, est: PlaceEstimate, t: float) -> None:
        self.last_any_place_t = t
        stamp, d = (est.stamp_ns * 1e-9 if est.stamp_ns else t), self.last_odom_distance or 0.0
        kept = [x for x in self._frame_times if stamp - 1.0 <= x[0] < stamp] or self._frame_times[-1:]
        self._frame_times = [*kept, (stamp, d)]  # the last second, and at least the frame before
        self.place_confidence = est.confidence if est.state in ("tracking", "relocalised") else 0.0
        if self.status not in ACTIVE or self.phase not in (FOLLOW, HOLD):
            return
        cfg = self.config
        tr = self.track
        link = self.legs[self.leg].link
        tracked = est.state in ("tracking", "relocalised")  # not lost, not "unmapped" (lost on a partial map)
        usable = tracked and est.confidence >= cfg.min_confidence and est.ref_count >= 1
        if self.phase == HOLD and not (usable and est.link == link.refs):
            if self._is_an_end_view(link, est, usable):
                self._end_view_while_stopped(link, est, t)
                return
            tr.other_end_hits = 0
        if not usable:
            tr.end_hits = 0
            return
        if est.link != link.refs:
            tr.end_hits = 0
            self._maybe_jump_ahead(est, t)
            return
        tr.other_end_hits = 0
        self.ref_counts[link.refs] = est.ref_count
        # A usable estimate: confident, tracking this link.
        self.last_place_t = t
        if self.localisation != "appearance":
            self.localisation = "appearance"
            self._event(f"localised by appearance: reference {est.ref_index + 1}/{est.ref_count} of {link.name}")
        tr.ahead_hits = 0
        self._view_after_node(link, est)
        self._fuse(link, est)
        if self._ref_position(link, est) >= self._end_position(link) - cfg.dead_reckon_m:
            tr.near_end = True
        if est.ref_index >= est.ref_count - cfg.end_refs:
            tr.end_hits += 1
            if tr.end_hits >= cfg.confirm_count and not tr.confirmed:
                tr.confirmed = True
                self._confirm_by(
                    link,
                    "image",
                    f"reference {est.ref_index + 1}/{est.ref_count} of {link.name} matched "
                    f"(confidence {est.confidence:.2f})"
                    + ("" if self.node_views_seen else "; the map has no node views: the last-reference rule"),
                    "reference",
                )
        else:
            tr.end_hits = 0
            if self.phase == HOLD and not tr.confirmed and tr.s < link.length_m + cfg.overrun_m:
                # Appearance says the end is still ahead: odometry stopped us short. Go on, at most
                # overrun_m past the nominal end (the appearance-mode limit) unless the node is confirmed.
                self._event(
                    f"relocalised at reference {est.ref_index + 1}/{est.ref_count} of {link.name}: "
                    f"going on to {link.dst}"
                )
                self.status = "running"
                self._set_phase(FOLLOW, t)
        self._check_end(t)

    def on_node_view(self, msg: NodeView, t: float) -> None:
        """The matcher's comparison of an image with the nodes' stored views (issue 14). Approaching a
        node (within ``dead_reckon_m`` of the link's end by ``s``), the end node's before-view seen
        ``confirm_count`` times in a row confirms it ("node-view"); just after the turn, the node's view
        after it (of the link now followed) tells look-alike end walls apart and confirms by image a node
        that was reached by odometry ("after-view"). The topology decides between look-alikes: only the
        node the route expects is asked about, and a view that is clearly another node's is not it."""
        if not self.node_views_seen:
            self.node_views_seen = True
            self._event("node views: the matcher compares each image with the nodes' stored views")
        if self.status not in ACTIVE or self.phase not in (FOLLOW, HOLD):
            return
        cfg, tr, link = self.config, self.track, self.legs[self.leg].link
        match = nv.match_from_message(msg)
        self._after_view(link, match)
        if tr.confirmed or link.name in self.unmapped or tr.s < self._end_position(link) - cfg.dead_reckon_m:
            tr.node_view_hits = 0
            return
        dec = match.decide(link.dst, nv.BEFORE, link.name)
        tr.node_view_hits = tr.node_view_hits + 1 if dec.ok else 0
        if tr.node_view_hits < cfg.confirm_count:
            return
        tr.confirmed = True
        self.look_alike = (link.dst, dec.look_alike)
        self._confirm_by(link, "image", f"its stored view before the turn: {dec.why}", "node-view")
        self._check_end(t)

    def _after_view(self, link: Link, match: nv.NodeViewMatch) -> None:
        """Just after a node (the first ``VIEW_SPAN_M`` of the link leaving it): is this its view after the
        turn? Decided once per link: agreeing ``confirm_count`` times, or naming another node's as often."""
        tr, node = self.track, link.src
        if tr.after_view_done or not self.confirmations or self.confirmations[-1][0] != node:
            return
        if tr.s > nv.VIEW_SPAN_M + self.config.gate_m:
            tr.after_view_done = True
            return
        dec = match.decide(node, nv.AFTER, link.name)
        if dec.ok:
            tr.after_view_hits, tr.other_after_hits = tr.after_view_hits + 1, 0
        else:
            tr.after_view_hits, tr.other_after_hits = 0, tr.other_after_hits + 1 if dec.other else 0
        if tr.other_after_hits >= self.config.confirm_count:
            tr.after_view_done = True
            self._event(f"node {node}: the view after the turn does not agree ({dec.why})")
            return
        if tr.after_view_hits < self.config.confirm_count:
            return
        tr.after_view_done = True
        alike = self.look_alike[1] if self.look_alike[0] == node else ""
        before = self.confirmed_hows[-1]
        if before in ("odometry", "end-view", "reference") or alike:
            self.confirmations[-1] = (node, "image")
            self.confirmed_hows[-1] = "after-view"
            told = f", told apart from the look-alike {alike}" if alike else f" (it was reached by {before})"
            self._event(f"node {node} confirmed by image: its stored view after the turn{told}: {dec.why}")
        else:
            self._event(f"node {node}: its stored view after the turn agrees: {dec.why}")

    def on_base(self, st: BaseStatus, t: float) -> None:
        """The base's status: when its safety stage holds the robot, the mission holds (state "held")."""
        hold = st.hold if st.hold in HELD_BY_BASE else ""
        if hold != self.base_hold:
            self.base_hold, self.base_hold_detail = hold, st.hold_detail
            if self.status == "held" and hold:  # the reason changed (an e-stop stops the clock towards blocked)
                self.held_since = t
                self._event(f"held by the base: {st.hold_detail or hold}")
        self._apply_hold(t)

    def _apply_hold(self, t: float) -> None:
        if self.base_hold and self.status in ("running", "stalled") and self.phase in (FOLLOW, ACTION):
            self.status, self.held_since = "held", t
            self._event(
                f"held by the base on {self.legs[self.leg].link.name}: {self.base_hold_detail or self.base_hold}"
            )
        elif not self.base_hold and self.status == "held":
            self.status = "running"
            self._moved = (t, self.track.d)  # the time held is not a stall
            if self.behavior.kind == "follow_corridor":  # renewed: the servo's blind distance may go on
                self.behavior = dataclasses.replace(self.behavior, behavior_id=self._take_id())
            if self.phase == ACTION:
                self.phase_t += t - self.held_since  # nor counts against the action's time
            self._event(f"path clear after {t - self.held_since:.1f} s: going on along {self.legs[self.leg].link.name}")

    def on_servo(self, st: ServoState, t: float) -> None:
        if st.behavior_id == self.behavior.behavior_id:
            self.servo_reason = st.stopped_reason
        if self.status not in ("running", "held") or self.phase != ACTION:
            return
        if st.behavior_id == self.behavior.behavior_id and st.done:
            leg = self.legs[self.leg]
            self._event(f"{leg.action.describe()} at {leg.link.dst} done")
            self._next_leg(t)

    def tick(self, t: float) -> None:
        if self.status not in ACTIVE:
            return
        cfg = self.config
        # Localisation matters along a link; during a turn the matcher is expected to lose track.
        stale = self.phase in (FOLLOW, HOLD) and (
            self.last_place_t is None or t - self.last_place_t > cfg.place_timeout_s
        )
        if stale and self.localisation == "appearance":
            silent = self.last_any_place_t is None or t - self.last_any_place_t > cfg.place_timeout_s
            why = "no place estimate" if silent else "no usable place estimate (the matcher is lost)"
            self._event(
                f"{why} for {cfg.place_timeout_s:g} s: going on by odometry along {self.legs[self.leg].link.name}"
            )
        if stale:
            self.localisation = "odometry"
        if self.status == "held":
            if self.base_hold != "estop" and t - self.held_since > cfg.blocked_timeout_s:
                if self.phase in (FOLLOW, HOLD):
                    self._mid_link = (self.legs[self.leg].link, self.track.s)  # a new goal goes on from here
                self._finish(
                    "blocked",
                    f"blocked on {self.legs[self.leg].link.name} at {self.track.s:.2f} m: held by the base for "
                    f"{cfg.blocked_timeout_s:g} s ({self.base_hold_detail or self.base_hold})",
                    t,
                )
            return
        if self.phase == ACTION and t - self.phase_t > cfg.action_timeout_s:
            leg = self.legs[self.leg]
            self._finish(
                "failed", f"{leg.action.describe()} at {leg.link.dst} not done after {cfg.action_timeout_s:g} s", t
            )
            return
        if self.phase == WAIT and t - self.phase_t >= self.legs[self.leg].action.wait_s:
            self._next_leg(t)
            return
        if self.phase == FOLLOW:
            self._check_progress(t)
            self._check_end(t)

    def _check_progress(self, t: float) -> None:
        """Following a link: stalled after progress_timeout_s without progress_m of odometry, running again
        once it has moved progress_m."""
        cfg, tr = self.config, self.track
        if self.phase != FOLLOW or self.status not in ("running", "stalled"):
            return  # (held by the base is not a stall: _apply_hold)
        if tr.d - self._moved[1] >= cfg.progress_m:
            self._moved = (t, tr.d)
            if self.status == "stalled":
                self.status = "running"
                self._event(f"moving again along {self.legs[self.leg].link.name}")
        elif self.status == "running" and t - self._moved[0] > cfg.progress_timeout_s:
            self.status = "stalled"
            servo = f"servo: {self.servo_reason}" if self.servo_reason else "no word from the servo"
            self._event(
                f"no progress along {self.legs[self.leg].link.name} for {cfg.progress_timeout_s:g} s ({servo}): stalled"
            )
        elif self.status == "stalled" and t - self._moved[0] > cfg.progress_timeout_s + cfg.stall_stop_s:
            self._stop_stalled(t)

    # -- outputs ----------------------------------------------------------------------------------
    def pop_events(self) -> list[str]:
        ev, self._events = self._events, []
        return ev

    def state(self, t: float | None = None, event: str = "") -> MissionState:
        leg = self.legs[self.leg] if self.legs else None
        link = leg.link if leg else None
        along = self.phase in (FOLLOW, HOLD, *STOPPED_ALONG) or self.status == INTERRUPTED
        s = self.track.s if leg and along else (link.length_m if link else 0.0)
        return MissionState(
            mission_id=self.mission_id,
            state=self.status,
            goal=self.goal,
            route=[lg.link.src for lg in self.legs[:1]] + [lg.link.dst for lg in self.legs],
            link=link.name if link else "",
            node=self.node,
            next_node=link.dst if link and (self.status in ACTIVE or self.status == INTERRUPTED) else "",
            progress=min(1.0, max(0.0, s / link.length_m)) if link else 0.0,
            distance_m=s,
            behavior=self.behavior.kind,
            localisation=self.localisation,
            nodes_visited=list(self.visited),
            event=event,
            confirmed_by=[how for _, how in self.confirmations[-1024:]],
            confirmed_how=self.confirmed_hows[-1024:],
        )

    @property
    def active(self) -> bool:
        return self.status in ACTIVE

    # -- persistence ------------------------------------------------------------------------------
    def snapshot(self) -> dict | None:
        """What a restarted process needs to know of the mission under way (a JSON object), or None when
        none is: the route and goal, the link, how far along it, the last node reached, the status. An
        interrupted mission's snapshot is the persisted one, unchanged, until the operator decides."""
        if self.status == INTERRUPTED:
            return self.interrupted
        if self.status not in ACTIVE:
            return None
        leg = self.legs[self.leg]
        return {
            "format": STATE_FORMAT,
            "version": 1,
            "map": self.topo.name,
            "mission_id": self.mission_id,
            "status": self.status,
            "goal": self.goal,
            "route": [lg.link.name for lg in self.legs],
            "leg": self.leg,
            "phase": HOLD if self.phase in STOPPED_ALONG else self.phase,  # stopped along the link, either way
            "link": leg.link.name,
            "distance_m": self.track.s,
            "node": self.node,
            "visited": list(self.visited),
        }

    def restore(self, saved: dict) -> None:
        """Come up with a persisted mission as ``interrupted``: where it was, the robot stopped (the
        behavior stays ``stop``), nothing driven until ``resume``, a new goal (from the persisted position
        along the link, as after a cancel) or ``cancel``. A state that does not fit this map is a VnavError."""
        legs, leg, phase, s, node, visited = _check_saved(saved, self.topo)
        self.mission_id, self.goal = saved["mission_id"], saved["goal"]
        self.legs, self.leg, self.node, self.visited = legs, leg, node, visited
        self.phase, self.track = "", _Track()
        self.track.s = s
        self.status, self.interrupted = INTERRUPTED, saved
        link = legs[leg].link
        self._mid_link = (link, s) if phase in (FOLLOW, HOLD) else None
        self.arrived_by = link if phase == WAIT else None  # (during a turn: which way it faces is unknown)
        where = (
            f"on {link.name} at {s:.2f} m from {link.src}, towards {link.dst}"
            if phase in (FOLLOW, HOLD)
            else f"during the {legs[leg].action.describe()} at {link.dst}"
            if phase == ACTION
            else f"waiting at {link.dst}"
        )
        self.behavior = Behavior(
            kind="stop",
            behavior_id=self._take_id(),
            reason=f"mission {self.mission_id} interrupted: waiting for the operator",
        )
        self._event(
            f"mission {self.mission_id} was interrupted {where} (was {saved['status']}, {self.goal}, last node "
            f"{node}): the robot is stopped; resume, goto NODE, or cancel"
        )

    # -- internals --------------------------------------------------------------------------------
    def _take_id(self) -> int:
        i = self._next_id
        self._next_id += 1
        return i

    def _event(self, text: str) -> None:
        self._events.append(text)

    def _behave(self, kind: str, reason: str, angle: float = 0.0, speed: float = 0.0, near_end: bool = False) -> None:
        b = self.behavior
        if b.kind == kind and b.angle == angle and b.speed == speed and b.near_end == near_end:
            return  # the same request: the servo keeps executing it
        self.behavior = Behavior(
            kind=kind, behavior_id=self._take_id(), angle=angle, speed=speed, reason=reason, near_end=near_end
        )

    def _set_phase(self, phase: str, t: float) -> None:
        self.phase, self.phase_t = phase, t
        self._moved = (t, self.track.d)

    def _begin_leg(self, i: int, t: float, s: float = 0.0) -> None:
        self.leg = i
        self.track = _Track()
        self.track.start(s, self.config.start_sigma_m)
        if self.last_place_t is not None:
            self.last_place_t = max(self.last_place_t, t)  # the matcher gets place_timeout_s to find the link
        leg = self.legs[i]
        self._set_phase(FOLLOW, t)
        self._event(
            f"following {leg.link.name}: {leg.link.src} -> {leg.link.dst}, {leg.link.length_m:.1f} m, "
            f"then {'the end' if leg.final else leg.action.describe()}"
        )
        self._follow(leg.link)

    def _follow(self, link: Link) -> None:
        cfg = self.config
        speed = link.speed_m_s or cfg.speed_m_s
        to_end = link.length_m - self.track.s
        if self.localisation != "appearance" and to_end <= cfg.slow_zone_m:
            speed = min(speed, cfg.slow_speed_m_s)
        elif to_end <= cfg.approach_zone_m:
            speed = min(speed, cfg.approach_speed_m_s)
        speed = self._confidence_speed(speed)
        leg = self.legs[self.leg]
        near_end = 0 < cfg.end_zone_m and to_end <= cfg.end_zone_m and (leg.final or leg.action.kind != "pass")
        self._behave(
            "follow_corridor",
            f"follow {link.name} to {link.dst}" + (" (near its end)" if near_end else ""),
            speed=speed,
            near_end=near_end,
        )

    def _fuse(self, link: Link, est: PlaceEstimate) -> None:
        """Correct s with the references' positions, when they are known.

        The measurement is the moment the match moves on from reference k-1 to k: the robot is then at the
        boundary of their cells, ``(pos[k-1] + pos[k]) / 2``, to within ``switch_sigma_m``. A switch must
        hold for ``confirm_count`` estimates (a flicker is not a switch) and only forward switches count.
        s is a straight-line fit ``a + b d`` of these switches (and the link's start, to within
        ``start_sigma_m``) against the odometry distance ``d``, so it averages the matcher's switch errors
        and absorbs odometry's scale error (``b``, with a prior of 1 +- ``scale_sigma``). A switch further
        than ``gate_m`` from the fit is rejected (near an end wall the matcher sometimes jumps a reference
        or two).
        """
        tr = self.track
        pos = self.positions.get(link.refs)
        k = est.ref_index
        if pos is None or len(pos) != est.ref_count or k >= len(pos):
            return
        cfg = self.config
        if k != tr.cand_index:
            tr.cand_index, tr.cand_hits, tr.cand_d = k, 0, tr.d
            tr.cand_speed = self._speed()
            h = self._frame_times
            tr.cand_gap = h[-1][1] - h[-2][1] if len(h) >= 2 else 0.0
        tr.cand_hits += 1
        if tr.last_index < 0:
            tr.last_index = k
            return
        if not (k > tr.last_index and k > 0 and tr.cand_hits == cfg.confirm_count):
            return
        tr.last_index = k
        z = (pos[k - 1] + pos[k]) / 2 + cfg.switch_lag_m
        # Where odometry was when the robot crossed: the tracker's lag before it, or, when its frames are
        # further apart than that (a slow workstation), the middle of the gap since the frame before.
        d = tr.cand_d - max(cfg.switch_lag_s * tr.cand_speed, tr.cand_gap / 2 if cfg.switch_lag_s else 0.0)
        if abs(z - (tr.a + tr.b * d)) > cfg.gate_m:
            tr.rejected += 1
            return
        # A matcher that processes few frames (a slow workstation) sees the switch late by up to the odometry
        # between two of its frames: uniform over that gap, so its deviation is the gap / sqrt(12).
        tr.points.append((d, z, math.hypot(cfg.switch_sigma_m, tr.cand_gap / math.sqrt(12.0))))
        tr.fit(cfg.scale_sigma)

    def _speed(self) -> float:
        """Odometry's speed over the last second of frames (m/s on the camera's clock), 0 before two."""
        h = self._frame_times
        if len(h) < 2 or h[-1][0] <= h[0][0]:
            return 0.0
        return max(0.0, (h[-1][1] - h[0][1]) / (h[-1][0] - h[0][0]))

    def _end_position(self, link: Link) -> float:
        pos = self.positions.get(link.refs)
        return pos[-1] if pos else link.length_m

    def _ref_position(self, link: Link, est: PlaceEstimate) -> float:
        pos = self.positions.get(link.refs)
        if pos and len(pos) == est.ref_count and est.ref_index < len(pos):
            return pos[est.ref_index]
        return link.length_m * est.ref_index / max(1, est.ref_count - 1)

    def _at_end(self, link: Link) -> bool:
        if not self.positions.get(link.refs):
            return True  # positions unknown: the confirmation is the event (the paper's rule)
        return self.track.s >= self._end_position(link) - self.config.arrive_margin_m

    def _reached_by_dead_reckoning(self, link: Link) -> bool:
        """Matched near the end (s anchored there by the references' positions), then odometry covered the
        rest: the matcher often loses track in the last metre, where the end wall fills the view and the
        ends of corridors look alike."""
        tr = self.track
        if not self.positions.get(link.refs):
            return False  # without positions s is not anchored to the references: odometry alone
        return tr.near_end and tr.s >= self._end_position(link) - self.config.arrive_margin_m

    def _check_end(self, t: float) -> None:
        if self.status not in ACTIVE or self.phase not in (FOLLOW, HOLD):
            return
        link = self.legs[self.leg].link
        tr = self.track
        if self._unmapped_end(link, t):
            return
        if not tr.confirmed and self._reached_by_dead_reckoning(link):
            tr.confirmed = True
            self._confirm_by(
                link,
                "odometry",
                f"matched {link.name} within {self.config.dead_reckon_m:g} m of its end, odometry covered the rest",
            )
        if tr.confirmed and self._at_end(link):
            self._arrive(t)
            return
        if self.phase == HOLD:
            if not tr.confirmed:
                return
            self.status = "running"  # confirmed, the last reference still ahead: drive up to it
            self._set_phase(FOLLOW, t)
        by_odometry = self.localisation != "appearance"
        limit = link.length_m if by_odometry else link.length_m + self.config.overrun_m
        if not tr.confirmed and tr.s >= limit:
            why = (
                "no place estimates"
                if by_odometry
                else f"appearance did not confirm it {self.config.overrun_m:g} m past the nominal end"
            )
            self.status = "stopped_unconfirmed"
            self._set_phase(HOLD, t)
            self._behave("stop", f"end of {link.name}, {link.dst} not confirmed")
            self._event(f"stopped at the end of {link.name} ({tr.s:.2f} m): node {link.dst} not confirmed ({why})")
            return
        self._follow(link)

    def _confidence_speed(self, speed: float) -> float:
        """Localised by appearance, but the latest estimate is unsure: slower (issue 14)."""
        cfg = self.config
        if self.localisation == "appearance" and self.place_confidence < cfg.low_confidence:
            return min(speed, cfg.low_confidence_speed_m_s)
        return speed

    def _unmapped_end(self, link: Link, t: float) -> bool:
        """A link without references (partial map): odometry says where its end is, and that is the node
        (``confirmed_by`` "odometry"). True when it has taken over ``_check_end``."""
        if link.name not in self.unmapped:
            return False
        tr = self.track
        if tr.s >= link.length_m and self.phase == FOLLOW:
            tr.confirmed = True
            self._confirm_by(link, "odometry", f"{link.name} has no references: {tr.s:.2f} m by odometry")
            self._arrive(t)
            return True
        self._follow(link)
        return True

    def _view_after_node(self, link: Link, est: PlaceEstimate) -> None:
        """The node just left was confirmed by odometry: the view after it (this link's first references,
        matched with confidence ``confirm_count`` times) confirms by image that it was that node: end walls
        look alike, the corridors beyond them do not (issue 14)."""
        tr = self.track
        if not self.confirmations or self.confirmations[-1] != (link.src, "odometry"):
            return
        if est.ref_index > self.config.end_refs:  # past the first references: too late to say
            tr.after_turn_hits = 0
            return
        tr.after_turn_hits += 1
        if tr.after_turn_hits >= self.config.confirm_count:
            self.confirmations[-1] = (link.src, "image")
            self.confirmed_hows[-1] = "reference"
            self._event(
                f"node {link.src} confirmed by image: the view after it, reference {est.ref_index + 1}/"
                f"{est.ref_count} of {link.name}, matched (confidence {est.confidence:.2f})"
            )

    def _confirm_by(self, link: Link, how: str, why: str, detail: str = "") -> None:
        """Record how the node at the end of ``link`` was confirmed ("image" or "odometry"; ``detail``, one of
        messages.CONFIRM_HOW, by what) and say it."""
        self.confirmed_by = how
        self.confirmations.append((link.dst, how))
        self.confirmed_hows.append(detail or ("odometry" if how == "odometry" else "reference"))
        self._event(f"node {link.dst} confirmed by {how}: {why}")

    def _arrive(self, t: float) -> None:
        leg = self.legs[self.leg]
        self.status = "running"
        self.node = leg.link.dst
        self.arrived_by = leg.link
        self.visited.append(self.node)
        self._event(f"reached {self.node} after {leg.link.name} ({self.track.s:.2f} m by odometry)")
        act = leg.action
        if leg.final:
            self._behave("stop", f"arrived at {self.node}")
            self._finish("succeeded", f"mission {self.mission_id} succeeded at {self.node}", t)
        elif act.kind in ("turn", "enter_door"):
            self._set_phase(ACTION, t)
            self._behave(act.kind, f"{act.describe()} at {self.node}", angle=act.angle)
            self._event(f"{act.describe()} at {self.node}")
        elif act.kind == "stop":
            self._set_phase(WAIT, t)
            self._behave("stop", f"stop at {self.node} for {act.wait_s:g} s")
            self._event(f"stop at {self.node} for {act.wait_s:g} s")
        else:
            self._next_leg(t)

    def _next_leg(self, t: float) -> None:
        self._begin_leg(self.leg + 1, t)

    def _is_an_end_view(self, link, est: PlaceEstimate, usable: bool) -> bool:
        """Does ``est`` say "a corridor's end"? Either it confidently names another link's last references,
        or (a matcher lost between look-alike ends) this link's last references are among its best three
        candidates."""
        cfg = self.config
        if usable and est.link != link.refs and est.ref_index >= est.ref_count - cfg.end_refs:
            return True
        n = self.ref_counts.get(link.refs) or len(self.positions.get(link.refs) or ())
        return bool(n) and any(name == link.refs and i >= n - cfg.end_refs for name, i, _ in est.top_k[:3])

    def _end_view_while_stopped(self, link, est: PlaceEstimate, t: float) -> None:
        """Stopped at this link's nominal end by odometry, appearance sees *a* corridor's end but not this
        one's for sure. The end walls of an office look alike, so a matcher that has just (re)started, with
        no track yet, may name another one, or stay lost between two of them while the robot stands still
        (no motion, no new evidence); odometry has already said which end this is. Seeing an end,
        ``confirm_count`` times in a row, confirms the node."""
        tr = self.track
        tr.other_end_hits += 1
        if tr.other_end_hits >= self.config.confirm_count and not tr.confirmed:
            tr.confirmed = True
            self.last_place_t = t
            self._confirm_by(
                link,
                "image",
                f"stopped at the end of {link.name} by odometry, and the view is a corridor's end "
                f"({est.state}: {est.link} reference {est.ref_index + 1}/{est.ref_count}; end walls look alike)",
                "end-view",
            )
            self._arrive(t)

    def _maybe_jump_ahead(self, est: PlaceEstimate, t: float) -> None:
        """Estimates that keep naming a link further on the route, past nodes the robot drives straight
        through: it is there (it passed a node unnoticed, or was carried)."""
        tr = self.track
        # Only links the robot can reach without a turn or a door the mission has not commanded: the
        # ones beyond nodes it drives straight through (pass, stop).
        reachable = []
        for i in range(self.leg + 1, len(self.legs)):
            if self.legs[i - 1].action.kind not in ("pass", "stop"):
                break
            reachable.append(i)
        ahead = [i for i in reachable if self.legs[i].link.refs == est.link]
        if not ahead or self.phase not in (FOLLOW, HOLD):
            tr.ahead_link, tr.ahead_hits = "", 0
            return
        if est.link != tr.ahead_link:
            tr.ahead_link, tr.ahead_hits = est.link, 0
        tr.ahead_hits += 1
        if tr.ahead_hits < self.config.relocalise_count:
            return
        j = ahead[0]
        skipped = [self.legs[i].link.dst for i in range(self.leg, j)]
        self._event(
            f"relocalised on {self.legs[j].link.name} (reference {est.ref_index + 1}/{est.ref_count}): "
            f"skipping {', '.join(skipped)}"
        )
        self.visited += skipped
        self.node = skipped[-1]
        self.arrived_by = self.legs[j - 1].link
        self.status = "running"
        pos = self.positions.get(est.link)
        link = self.legs[j].link
        s = (
            pos[est.ref_index]
            if pos and len(pos) == est.ref_count
            else link.length_m * est.ref_index / max(1, est.ref_count - 1)
        )
        self._begin_leg(j, t, s)
        self.track.last_index = est.ref_index

    def _finish(self, status: str, text: str, t: float) -> None:
        self.status = status
        self._set_phase("", t)
        self._behave("stop", text)
        self._event(text)


# ---------------------------------------------------------------------------------------------
# The persisted state: a small JSON file, replaced atomically.

STATE_FORMAT = "vnav-mission-state"
STATE_MAX_BYTES = 64 * 1024  # a route of a few hundred links; anything larger is not a state file


def _check_saved(saved, topo: TopoMap):
    """The persisted fields, checked against ``topo``: (legs, leg, phase, s, node, visited), or a VnavError."""

    def get(name, kinds, what):
        v = saved.get(name) if isinstance(saved, dict) else None
        if not isinstance(v, kinds) or isinstance(v, bool):
            raise VnavError(f"{name}: missing or not {what}")
        return v

    if not isinstance(saved, dict) or saved.get("format") != STATE_FORMAT:
        raise VnavError(f"not a mission state (no format {STATE_FORMAT!r})")
    if saved.get("version") != 1:
        raise VnavError(f"version {saved.get('version')!r} is not 1")
    if get("map", str, "a string") != topo.name:
        raise VnavError(f"made on map {saved['map']!r}, this is map {topo.name!r}")
    if get("status", str, "a string") not in (*ACTIVE, INTERRUPTED):
        raise VnavError(f"status {saved['status']!r} is not a mission under way")
    get("mission_id", int, "an integer")
    get("goal", str, "a string")
    route = get("route", list, "a list of link names")
    for name in route:
        if not isinstance(name, str) or name not in topo.links:
            raise VnavError(f"route: map {topo.name!r} has no link {name!r}")
    if not route:
        raise VnavError("route: empty")
    legs = topo.legs([topo.links[n] for n in route])
    leg = get("leg", int, "an integer")
    if not 0 <= leg < len(legs):
        raise VnavError(f"leg {leg} is not one of the route's {len(legs)}")
    if get("link", str, "a string") != route[leg]:
        raise VnavError(f"link {saved['link']!r} is not the route's leg {leg} ({route[leg]!r})")
    phase = get("phase", str, "a string")
    if phase not in (FOLLOW, ACTION, WAIT, HOLD):
        raise VnavError(f"phase {phase!r} is not one of {FOLLOW}, {ACTION}, {WAIT}, {HOLD}")
    s = float(get("distance_m", (int, float), "a number"))
    if not (math.isfinite(s) and abs(s) <= 2 * legs[leg].link.length_m + 10.0):
        raise VnavError(f"distance_m {s!r} is not a position along {route[leg]!r}")
    node = get("node", str, "a string")
    visited = get("visited", list, "a list of node names")
    for name in [node, *visited]:
        if not isinstance(name, str) or name not in topo.nodes:
            raise VnavError(f"map {topo.name!r} has no node {name!r}")
    return legs, leg, phase, s, node, list(visited)


class StateFile:
    """The mission's state on disk, one JSON object. ``save`` replaces it atomically (a temporary file
    beside it, flushed to the disk, renamed over it), so a kill or a power cut at any moment leaves the old
    state or the new, never part of one."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.writes = 0

    def load(self) -> dict | None:
        """The persisted object, None when there is no file; a VnavError when it cannot be used."""
        for tmp in self.path.parent.glob(f".{self.path.name}.*.tmp"):  # a write a kill interrupted
            tmp.unlink(missing_ok=True)
        try:
            with open(self.path, "rb") as f:
                data = f.read(STATE_MAX_BYTES + 1)
        except FileNotFoundError:
            return None
        except OSError as e:
            raise VnavError(f"cannot read it ({e.strerror})") from None
        if len(data) > STATE_MAX_BYTES:
            raise VnavError(f"larger than {STATE_MAX_BYTES} bytes")
        try:
            return json.loads(data.decode("utf-8"))
        except (ValueError, RecursionError) as e:
            raise VnavError(f"not valid JSON ({str(e).splitlines()[0][:80] if str(e) else type(e).__name__})") from None

    def save(self, doc: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(json.dumps(doc, indent=1) + "\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)
        self.writes += 1
        try:  # the rename itself, to the disk
            fd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)

    def clear(self) -> None:
        self.path.unlink(missing_ok=True)
        self.writes += 1

    def keep_aside(self) -> Path:
        """A file that cannot be used, renamed beside itself with .bad (nothing lost), out of the way."""
        bad = self.path.with_name(self.path.name + ".bad")
        os.replace(self.path, bad)
        return bad


def _without_distance(doc: dict | None):
    return None if doc is None else {k: v for k, v in doc.items() if k != "distance_m"}


# ---------------------------------------------------------------------------------------------
# The executive's step: what the mission process does each time round its loop.


@dataclass
class Outputs:
    """What one step of the executive publishes."""

    behavior: Behavior | None  # a copy to publish now (a new request, or the period passed), else None
    states: list[MissionState]  # one per event (with its text), else one per state period, else none
    events: list[str]  # what happened, for the log
    health: tuple[str, str]  # the process's health state and detail
    warnings: list[str] = field(default_factory=list)  # problems of the state file, for the log


def _fresh(msg):
    """A copy to publish (the bus sets seq and stamp on the object it is given)."""
    out = dataclasses.replace(msg)
    out.stamp_ns = 0
    return out


class Executive:
    """The Mission fed in arrival order from one thread.

    The bus's threads queue the inputs (``on_place``, ``on_odom``, ``on_servo``) and ``step(now)`` applies
    them in order, ticks the mission and says what to publish: the behavior on every change and every
    ``behavior_period_s`` (so a restarted servo learns the current request), the state every
    ``state_period_s`` and once for each event with the event's text. Commands (``answer``, the
    mission/goal queryable, on a bus thread) take the same lock and wake the loop.

    With ``state_path``, the mission under way is persisted there (``StateFile``): at once on every change
    but the distance along the link, and the distance at most every ``save_period_s``; the file is removed
    when no mission is under way. A file found at the start restores an interrupted mission; one that
    cannot be used is a one-line warning, renamed aside with .bad, and the mission starts idle.
    """

    def __init__(
        self,
        mission: Mission,
        state_period_s: float = 0.2,
        behavior_period_s: float = 0.5,
        state_path: str | Path | None = None,
        save_period_s: float = 0.5,
    ):
        self.mission = mission
        self.state_period_s = state_period_s
        self.behavior_period_s = behavior_period_s
        self._lock = threading.Lock()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._taken: list = []  # what wait() took off the queue, applied by the next step
        self._behavior_id: int | None = None
        self._behavior_t = self._state_t = -math.inf
        self.state_file = StateFile(state_path) if state_path else None
        self.save_period_s = save_period_s
        self._saved: dict | None = None  # what the file holds
        self._saved_t = -math.inf
        self._save_error = ""
        self._warnings: list[str] = []
        if self.state_file is not None:
            self._recover()

    def _recover(self) -> None:
        sf = self.state_file
        try:
            saved = sf.load()
            if saved is not None:
                self.mission.restore(saved)
                self._saved = saved
        except VnavError as e:
            try:
                aside = f"kept as {sf.keep_aside()}"
            except OSError as err:
                aside = f"not kept as .bad ({err.strerror})"
            self._warnings.append(f"mission state file {sf.path}: {e}; {aside}; the mission starts idle")

    def _persist(self, now: float) -> None:
        """The file follows the mission: every change at once, the distance at a bounded rate."""
        doc = self.mission.snapshot()
        if doc == self._saved:
            return
        if _without_distance(doc) == _without_distance(self._saved) and now - self._saved_t < self.save_period_s:
            return
        try:
            self.state_file.save(doc) if doc is not None else self.state_file.clear()
        except OSError as e:
            if not self._save_error:  # said once, until a write succeeds again
                self._warnings.append(f"mission state file {self.state_file.path}: cannot write it ({e})")
            self._save_error = str(e)
            return
        self._saved, self._saved_t, self._save_error = doc, now, ""

    # -- inputs, from any thread ----------------------------------------------------------------
    def on_place(self, msg: PlaceEstimate) -> None:
        self._inbox.put((Mission.on_place, msg))

    def on_odom(self, msg: Odometry) -> None:
        self._inbox.put((Mission.on_odom, msg))

    def on_servo(self, msg: ServoState) -> None:
        self._inbox.put((Mission.on_servo, msg))

    def on_base(self, msg: BaseStatus) -> None:
        self._inbox.put((Mission.on_base, msg))

    def on_node_view(self, msg: NodeView) -> None:
        self._inbox.put((Mission.on_node_view, msg))

    def wait(self, timeout: float) -> None:
        """Until an input or a command arrives, or ``timeout`` seconds."""
        if not self._taken:
            try:
                self._taken.append(self._inbox.get(timeout=timeout))
            except queue.Empty:
                pass

    # -- commands -------------------------------------------------------------------------------
    def command(self, cmd: MissionCommand, t: float) -> MissionState:
        """Apply a command; the state after it. A command the mission refuses is a VnavError."""
        with self._lock:
            m = self.mission
            if cmd.action == "tour":
                m.start_tour(t)
            elif cmd.action == "goto":
                m.goto(cmd.node, t)
            elif cmd.action == "cancel":
                m.cancel(t)
            elif cmd.action == "resume":
                m.resume(t)
            elif cmd.action == "pause":
                m.pause(t)
            elif cmd.action == "confirm":
                m.confirm_node(t)
            elif cmd.action == "set_node":
                m.set_node(cmd.node, cmd.link, t)
            if self.state_file is not None:
                self._persist(t)  # before the reply: what the operator was told is what a restart finds
            st = m.state(t)
        self._inbox.put(None)  # wake the loop: the new behavior goes out at once
        return st

    def start_at_launch(self, goal: str, t: float) -> str:
        """``--start GOAL`` as the process comes up: started, or a warning when a mission was interrupted
        (the operator decides then: resume, goto or cancel). A goal the map lacks is a VnavError."""
        if self.mission.status == "interrupted":
            return f"--start {goal}: not started, a mission was interrupted (resume, goto or cancel)"
        try:
            self.start(goal, t)
        except VnavError as e:
            raise VnavError(f"--start {goal}: {e}") from None
        return ""

    def start(self, goal: str, t: float) -> MissionState:
        """``goal``: "tour" or a node's name."""
        tour = goal == "tour"
        return self.command(MissionCommand(action="tour" if tour else "goto", node="" if tour else goal), t)

    def answer(self, payload: bytes, t: float, stamp_ns: int) -> bytes:
        """The mission/goal queryable: a MissionCommand -> the MissionState after it, or Reply(ok=False)."""
        try:
            cmd = MissionCommand.decode(payload)
        except DecodeError as e:
            return Reply(ok=False, error=f"bad mission command: {e}").encode()
        try:
            st = self.command(cmd, t)
        except VnavError as e:
            return Reply(ok=False, error=str(e)).encode()
        st.stamp_ns = stamp_ns
        return st.encode()

    # -- the step -------------------------------------------------------------------------------
    def step(self, now: float) -> Outputs:
        taken, self._taken = self._taken, []
        while True:
            try:
                taken.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        with self._lock:
            m = self.mission
            for item in taken:
                if item is not None:
                    apply, msg = item
                    apply(m, msg, now)
            m.tick(now)
            if self.state_file is not None:
                self._persist(now)
            events = m.pop_events()
            states = [m.state(now, e) for e in events]
            if not states and now - self._state_t >= self.state_period_s:
                states = [m.state(now)]
            behavior = m.behavior
            if m.status == INTERRUPTED:
                st = m.state(now)
                health = ("degraded", f"interrupted on {st.link} at {st.distance_m:.2f} m: resume, goto NODE or cancel")
            elif m.status == "stopped_unconfirmed":
                health = ("degraded", "stopped: node not confirmed")
            elif m.status == "stalled":
                health = ("degraded", f"stalled: no progress along {m.legs[m.leg].link.name}")
            elif m.status == "paused":
                health = ("ok", f"paused by the operator on {m.legs[m.leg].link.name}")
            elif m.status in ("held", "blocked"):
                health = ("degraded", f"{m.status} by the base: {m.base_hold_detail or m.base_hold}")
            elif m.active and m.localisation == "odometry":
                health = ("degraded", "no place estimates: localised by odometry")
            else:
                health = ("ok", "")
        if states:
            self._state_t = now
        send = None
        if behavior.behavior_id != self._behavior_id or now - self._behavior_t >= self.behavior_period_s:
            send = _fresh(behavior)
            self._behavior_id, self._behavior_t = behavior.behavior_id, now
        warnings, self._warnings = self._warnings, []
        return Outputs(send, states, events, health, warnings)

    def behavior(self) -> Behavior:
        """A copy of the current behavior, to publish (the last one, on the way out)."""
        with self._lock:
            return _fresh(self.mission.behavior)
