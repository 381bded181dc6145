"""The mission state machine: node actions at the right events, fallback to odometry, relocalisation."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import pytest
from conftest import wait_for

from vnav.common import topics
from vnav.common.errors import VnavError
from vnav.common.messages import Behavior, MissionState, Odometry, PlaceEstimate, ServoState
from vnav.common.mission import Mission, MissionConfig
from vnav.common.topomap import parse_map

DT = 0.1  # s, one step of the toy world below


def square_map(**over):
    """The paper's tour in miniature: four links of 10 m, three clockwise corners."""
    d = {
        "format": "vnav-topomap",
        "version": 1,
        "name": "sq",
        "start": "s",
        "tour": ["s", "c1", "c2", "c3", "e"],
        "nodes": [{"name": "s"}]
        + [{"name": f"c{i}", "action": {"kind": "turn", "angle_deg": -90}} for i in (1, 2, 3)]
        + [{"name": "e"}],
        "links": [
            {"name": n, "from": a, "to": b, "length_m": 10.0}
            for n, a, b in (("A", "s", "c1"), ("B", "c1", "c2"), ("C", "c2", "c3"), ("D", "c3", "e"))
        ],
    }
    d.update(over)
    return parse_map(d)


class World:
    """A robot on a route of straight links: the true position along the current link (a node whose action
    is a turn has a wall straight ahead; at the others the robot can drive on), odometry with a scale error,
    a matcher reporting the nearest of 11 references (1 m apart), a servo that finishes a turn in 2 s.
    Everything the mission sees comes from here, through its public inputs."""

    REFS = 11

    def __init__(self, mission: Mission, odom_scale: float = 1.0, matcher: bool = True):
        self.m = mission
        self.t = 0.0
        self.s_true = 0.0  # along the link the robot is physically on
        self.link_i = 0  # which link of the route the robot is physically on
        self.odom_distance = 0.0
        self.odom_scale = odom_scale
        self.matcher = matcher
        self.turn_started: tuple[int, float] | None = None
        self.turns: list[tuple[str, float, float]] = []  # (link before the turn, true s, angle)
        self.log: list[str] = []
        self.max_s_true = 0.0
        self.cap = None  # the highest reference index the matcher ever reports
        mission.on_odom(Odometry(distance=0.0), 0.0)  # the base publishes before any mission starts

    @property
    def route(self):
        return [lg.link for lg in self.m.legs]

    def step(self):
        m, b = self.m, self.m.behavior
        self.t += DT
        if b.kind == "follow_corridor":
            ds = b.speed * DT
            self.s_true += ds
            self.odom_distance += ds * self.odom_scale
            leg = self.m.legs[self.link_i]
            if self.s_true > leg.link.length_m and leg.action.kind in ("pass", "stop") and not leg.final:
                self.link_i, self.s_true = self.link_i + 1, self.s_true - leg.link.length_m  # straight on
        elif b.kind in ("turn", "enter_door"):
            if self.turn_started is None or self.turn_started[0] != b.behavior_id:
                self.turn_started = (b.behavior_id, self.t)
                self.turns.append((self.route[self.link_i].name, self.s_true, b.angle))
            if self.t - self.turn_started[1] >= 2.0:
                if self.link_i + 1 < len(self.route):
                    self.link_i, self.s_true = self.link_i + 1, 0.0
                m.on_servo(ServoState(behavior_id=b.behavior_id, kind=b.kind, done=True), self.t)
        self.max_s_true = max(self.max_s_true, self.s_true)
        m.on_odom(Odometry(distance=self.odom_distance), self.t)
        if self.matcher:
            m.on_place(self.estimate(), self.t)
        m.tick(self.t)
        self.log += m.pop_events()

    def estimate(self, confidence=0.9) -> PlaceEstimate:
        link = self.route[self.link_i]
        idx = min(self.REFS - 1, max(0, round(self.s_true / link.length_m * (self.REFS - 1))))
        if self.cap is not None:
            idx = min(idx, self.cap)
        return PlaceEstimate(
            link=link.refs, ref_index=idx, ref_count=self.REFS, confidence=confidence, state="tracking"
        )

    def hold(self, est: PlaceEstimate, frames: int) -> None:
        """The robot standing still while the matcher says ``est``, for ``frames`` estimates."""
        m = self.m
        for _ in range(frames):
            self.t += DT
            m.on_place(est, self.t)
            m.tick(self.t)

    def run_until(self, pred, seconds=200.0):
        end = self.t + seconds
        while self.t < end:
            self.step()
            if pred():
                return True
        return False


def test_a_tour_turns_at_each_corner_when_its_last_reference_is_matched():
    m = Mission(square_map())
    m.start_tour(0.0)
    w = World(m, odom_scale=1.03)  # odometry reads 3% long: it must not trigger anything
    assert m.behavior.kind == "follow_corridor" and m.behavior.speed == pytest.approx(0.5)
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded", w.log
    assert m.visited == ["s", "c1", "c2", "c3", "e"]
    assert [t[0] for t in w.turns] == ["A", "B", "C"]
    for _, s, angle in w.turns:
        assert angle == pytest.approx(-math.pi / 2)
        # The last reference (at 10 m) becomes the nearest at 9.5 m; two estimates in a row confirm it.
        assert 9.5 <= s <= 10.0
    assert m.behavior.kind == "stop"
    st = m.state(w.t)
    assert st.state == "succeeded" and st.nodes_visited == ["s", "c1", "c2", "c3", "e"]
    assert any("c1 confirmed" in e for e in w.log) and any("succeeded" in e for e in w.log)


def test_the_turn_waits_for_the_servo_to_finish_that_behavior():
    m = Mission(square_map())
    m.start_tour(0.0)
    w = World(m)
    assert w.run_until(lambda: m.behavior.kind == "turn")
    turn_id = m.behavior.behavior_id
    m.on_servo(ServoState(behavior_id=turn_id - 1, kind="follow_corridor", done=True), w.t)  # an older one
    m.on_servo(ServoState(behavior_id=turn_id, kind="turn", done=False), w.t)
    assert m.behavior.kind == "turn" and m.state(w.t).link == "A"
    m.on_servo(ServoState(behavior_id=turn_id, kind="turn", done=True), w.t)
    assert m.behavior.kind == "follow_corridor" and m.behavior.behavior_id > turn_id
    st = m.state(w.t)
    assert (st.link, st.node, st.next_node, st.progress) == ("B", "c1", "c2", 0.0)


def test_no_action_before_the_last_references_nor_with_low_confidence():
    m = Mission(square_map())
    m.start_tour(0.0)
    for i in range(10):  # every reference but the last, many times over
        for _ in range(5):
            m.on_place(PlaceEstimate(link="A", ref_index=i, ref_count=11, confidence=0.9, state="tracking"), 1.0)
    m.on_place(PlaceEstimate(link="A", ref_index=10, ref_count=11, confidence=0.3, state="tracking"), 1.0)
    m.on_place(PlaceEstimate(link="A", ref_index=10, ref_count=11, confidence=0.3, state="tracking"), 1.0)
    m.on_place(PlaceEstimate(link="A", ref_index=10, ref_count=11, confidence=0.9, state="lost"), 1.0)
    m.on_place(PlaceEstimate(link="B", ref_index=10, ref_count=11, confidence=0.9, state="tracking"), 1.0)
    assert m.behavior.kind == "follow_corridor" and m.state().link == "A"
    m.on_place(PlaceEstimate(link="A", ref_index=10, ref_count=11, confidence=0.9, state="tracking"), 1.1)
    assert m.behavior.kind == "follow_corridor"  # one is not enough (confirm_count = 2)
    m.on_place(PlaceEstimate(link="A", ref_index=10, ref_count=11, confidence=0.9, state="tracking"), 1.2)
    assert m.behavior.kind == "turn" and m.node == "c1"


def test_near_a_turning_nodes_end_the_servo_is_told_to_steer_on_odometry_but_not_at_a_pass():
    """Within end_zone_m of a node where the corridor ends (a turn, a door, a stop, the route's end) the
    follow request carries near_end: the guidelines meet the end wall there. A node driven straight
    through (pass) does not end the corridor."""
    topo = parse_map(
        {
            "format": "vnav-topomap",
            "version": 1,
            "name": "p",
            "start": "a",
            "tour": ["a", "b", "c", "d"],
            "nodes": [
                {"name": "a"},
                {"name": "b"},
                {"name": "c", "action": {"kind": "turn", "angle_deg": -90}},
                {"name": "d"},
            ],
            "links": [
                {"name": n, "from": x, "to": y, "length_m": 10.0}
                for n, x, y in (("ab", "a", "b"), ("bc", "b", "c"), ("cd", "c", "d"))
            ],
        }
    )
    m = Mission(topo, MissionConfig(end_zone_m=4.0))
    m.start_tour(0.0)
    w = World(m)
    seen = []  # (link, true s, near_end) of each follow request
    last_id = None
    while m.status == "running" and w.t < 300:
        b = m.behavior
        if b.behavior_id != last_id and b.kind == "follow_corridor":
            seen.append((m.state().link, w.s_true, b.near_end))
        last_id = b.behavior_id
        w.step()
    assert m.status == "succeeded", w.log
    assert not any(near for link, _, near in seen if link == "ab")  # b is passed: no end there
    for link in ("bc", "cd"):
        first = [s for lk, s, near in seen if lk == link and near]
        assert first, f"no near_end request on {link}: {seen}"
        # from end_zone_m before the node on (the toy matcher starts a link up to 0.5 m early)
        assert 10.0 - 4.0 - 0.6 <= first[0] <= 10.0 - 4.0 + 0.2
        assert not any(near for lk, s, near in seen if lk == link and s < 10.0 - 4.0 - 0.6)
    m2 = Mission(topo, MissionConfig(end_zone_m=0.0))  # off
    m2.start_tour(0.0)
    w2 = World(m2)
    flags = set()
    while m2.status == "running" and w2.t < 300:
        flags.add(m2.behavior.near_end)
        w2.step()
    assert flags == {False}


def test_door_stop_and_pass_actions():
    topo = parse_map(
        {
            "format": "vnav-topomap",
            "version": 1,
            "name": "d",
            "start": "a",
            "tour": ["a", "b", "c", "d", "e"],
            "nodes": [
                {"name": "a"},
                {"name": "b", "action": {"kind": "enter_door", "angle_deg": 90}},
                {"name": "c", "action": {"kind": "stop", "wait_s": 3}},
                {"name": "d"},
                {"name": "e"},
            ],
            "links": [
                {"name": n, "from": x, "to": y, "length_m": 5.0}
                for n, x, y in (("ab", "a", "b"), ("bc", "b", "c"), ("cd", "c", "d"), ("de", "d", "e"))
            ],
        }
    )
    m = Mission(topo)
    m.start_tour(0.0)
    w = World(m)
    kinds = []
    while m.status == "running" and w.t < 200:
        w.step()
        if not kinds or kinds[-1] != (m.behavior.kind, m.state().link):
            kinds.append((m.behavior.kind, m.state().link))
    assert m.status == "succeeded", w.log
    assert [k for k, _ in kinds if k != "follow_corridor"] == ["enter_door", "stop", "stop"]
    assert w.turns[0][2] == pytest.approx(math.pi / 2)
    # The stop at c lasts its wait_s, then the mission goes on along cd; d is passed without stopping.
    waits = [e for e in w.log if "stop at c for 3 s" in e]
    assert len(waits) == 1
    assert m.visited == ["a", "b", "c", "d", "e"]


def test_without_place_estimates_it_slows_down_and_stops_at_the_nominal_end():
    cfg = MissionConfig()
    m = Mission(square_map(), cfg)
    m.start_tour(0.0)
    w = World(m, odom_scale=1.02)
    assert w.run_until(lambda: w.s_true > 4.0)
    assert m.localisation == "appearance"
    w.matcher = False  # the workstation is gone
    assert w.run_until(lambda: m.localisation == "odometry", seconds=cfg.place_timeout_s + 0.5)
    assert any("going on by odometry" in e for e in w.log)
    speeds = []
    assert w.run_until(
        lambda: speeds.append((w.s_true, m.behavior.speed, m.behavior.kind)) or m.status != "running", seconds=60
    )
    assert m.status == "stopped_unconfirmed" and m.behavior.kind == "stop"
    # Stopped where odometry puts the nominal end (10 m, odometry 2 % long), not beyond it.
    assert w.s_true == pytest.approx(10.0 / 1.02, abs=0.05)
    assert all(v <= cfg.slow_speed_m_s for s, v, k in speeds if k == "follow_corridor" and s * 1.02 > 8.05)
    assert any(v == cfg.speed_m_s for s, v, k in speeds if s < 7.0)
    st = m.state(w.t)
    assert st.state == "stopped_unconfirmed" and st.node == "s" and st.next_node == "c1"
    for _ in range(50):  # it stays stopped
        w.step()
    assert m.behavior.kind == "stop" and w.s_true == pytest.approx(10.0 / 1.02, abs=0.05)
    # The matcher comes back: it sees the last references of A, so the node is confirmed; turn, go on.
    w.matcher = True
    assert w.run_until(lambda: m.status != "running" and m.status != "stopped_unconfirmed")
    assert m.status == "succeeded", w.log
    assert any("relocalised" in e or "c1 confirmed" in e for e in w.log)


def test_stopped_at_an_end_a_restarted_matcher_naming_another_end_confirms_the_node():
    """The end walls look alike: a matcher restarted with no track may name another corridor's end while the
    robot stands at this one's. Stopped there by odometry, a confident view of *an* end confirms the node;
    a view of another corridor's middle does not."""
    m = Mission(square_map())
    m.start_tour(0.0)
    w = World(m, matcher=False)
    assert w.run_until(lambda: m.status == "stopped_unconfirmed")
    other_middle = PlaceEstimate(link="C", ref_index=5, ref_count=11, confidence=0.95, state="relocalised")
    other_end = PlaceEstimate(link="C", ref_index=10, ref_count=11, confidence=0.95, state="relocalised")
    w.hold(other_middle, 20)
    assert m.status == "stopped_unconfirmed" and m.behavior.kind == "stop"
    w.hold(other_end, m.config.confirm_count)
    w.log += m.pop_events()
    assert m.behavior.kind == "turn", w.log
    assert any("c1 confirmed" in e and "end walls look alike" in e for e in w.log)
    w.matcher = True
    assert w.run_until(lambda: m.status == "succeeded"), w.log


def test_stopped_at_an_end_a_matcher_lost_between_look_alike_ends_confirms_the_node():
    """Standing still, a restarted matcher can stay lost between two look-alike ends (no motion, no new
    evidence). This link's last references among its best three candidates confirm the node; a lost
    matcher whose candidates are elsewhere confirms nothing."""
    m = Mission(square_map())
    m.start_tour(0.0)
    w = World(m)
    assert w.run_until(lambda: w.s_true > 3.0)
    w.matcher = False
    assert w.run_until(lambda: m.status == "stopped_unconfirmed")
    elsewhere = PlaceEstimate(
        link="C",
        ref_index=4,
        ref_count=11,
        confidence=0.2,
        state="lost",
        top_k=[["C", 4, 1.0], ["B", 3, 1.1], ["D", 6, 1.2], ["A", 10, 1.3]],
    )
    torn = PlaceEstimate(
        link="C",
        ref_index=10,
        ref_count=11,
        confidence=0.3,
        state="lost",
        top_k=[["C", 10, 1.0], ["A", 10, 1.01], ["C", 9, 1.1]],
    )
    w.hold(elsewhere, 20)
    assert m.status == "stopped_unconfirmed" and m.behavior.kind == "stop"
    w.hold(torn, m.config.confirm_count)
    w.log += m.pop_events()
    assert m.behavior.kind == "turn", w.log
    assert any("c1 confirmed" in e and "lost" in e for e in w.log)


def test_when_odometry_stopped_it_short_appearance_sends_it_on():
    m = Mission(square_map())
    m.start_tour(0.0)
    w = World(m, odom_scale=1.06, matcher=False)  # odometry 6 % long: it stops 0.57 m short of the end
    w.REFS = 21  # references every 0.5 m
    assert w.run_until(lambda: m.status == "stopped_unconfirmed")
    assert w.s_true == pytest.approx(10.0 / 1.06, abs=0.05)
    w.matcher = True
    assert w.run_until(lambda: w.turns)
    assert any("going on to c1" in e for e in w.log)
    assert 9.75 <= w.turns[0][1] <= 10.0


def test_a_matcher_that_never_confirms_cannot_drive_it_into_the_end_wall():
    cfg = MissionConfig(overrun_m=0.5)
    m = Mission(square_map(), cfg)
    m.start_tour(0.0)
    w = World(m)
    w.cap = 8  # the estimates never get past reference 9 of 11
    assert w.run_until(lambda: m.status != "running", seconds=60)
    assert m.status == "stopped_unconfirmed"
    assert w.max_s_true == pytest.approx(10.5, abs=0.06)
    for _ in range(100):  # estimates keep saying "not the end yet": it stays where it is
        w.step()
    assert m.status == "stopped_unconfirmed" and w.max_s_true == pytest.approx(10.5, abs=0.06)


@pytest.mark.parametrize("odom_scale", [1.06, 0.96])
def test_known_reference_positions_put_the_turn_at_the_last_reference(odom_scale):
    positions = {n: [0.0, 1.0, 2.0, 3.5, 5.0, 6.0, 7.0, 8.0, 9.0, 9.6] for n in "ABCD"}  # last one short of 10 m
    m = Mission(square_map(), positions=positions)
    m.start_tour(0.0)
    w = World(m, odom_scale=odom_scale)
    pos = positions["A"]

    def nearest():
        link = w.route[w.link_i]
        k = min(range(len(pos)), key=lambda i: abs(pos[i] - w.s_true))
        return PlaceEstimate(link=link.refs, ref_index=k, ref_count=len(pos), confidence=0.9, state="tracking")

    w.estimate = nearest
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded", w.log
    assert len(w.turns) == 3
    for _, s, _ in w.turns:
        # Odometry alone (6 % long, 4 % short) would turn 0.54 m short or 0.4 m past the last reference
        # (9.6 m); the switches of the match anchor s, so the turn comes within centimetres of it.
        assert s == pytest.approx(9.6, abs=0.1)


def test_a_matcher_that_switches_late_is_compensated_by_the_switch_lag():
    """A matcher that names the next reference 0.15 m past the cells' boundary puts s that far behind the
    robot, which then turns past the last reference; with switch_lag_m = 0.15 the turn is on it again."""
    positions = {n: [float(i) for i in range(11)] for n in "ABCD"}

    def turns(lag):
        m = Mission(square_map(), MissionConfig(switch_lag_m=lag), positions=positions)
        m.start_tour(0.0)
        w = World(m)

        def late():
            link = w.route[w.link_i]
            k = min(10, max(0, round(w.s_true - 0.15)))  # switches at k - 0.5 + 0.15
            return PlaceEstimate(link=link.refs, ref_index=k, ref_count=11, confidence=0.9, state="tracking")

        w.estimate = late
        assert w.run_until(lambda: m.status != "running")
        assert m.status == "succeeded", w.log
        return [s for _, s, _ in w.turns]

    late, fixed = turns(0.0), turns(0.15)
    assert all(s > 10.08 for s in late)
    assert all(s == pytest.approx(10.0, abs=0.06) for s in fixed)


@pytest.mark.parametrize("speed", [0.5, 0.2])
def test_a_matcher_that_switches_frames_late_is_compensated_at_any_speed_by_the_lag_in_seconds(speed):
    """The tracker moves over a cells' boundary a few frames after the robot crossed it, so its lag in
    metres grows with the speed: switch_lag_s (4 frames of 0.1 s here) puts the turn on the last reference
    whether the robot drove fast or crept; a lag in metres tuned for one speed would not."""
    positions = {n: [float(i) for i in range(11)] for n in "ABCD"}

    def turns(lag_s):
        cfg = MissionConfig(speed_m_s=speed, approach_speed_m_s=min(0.3, speed), switch_lag_s=lag_s)
        m = Mission(square_map(), cfg, positions=positions)
        m.start_tour(0.0)
        w = World(m)
        seen: list[tuple[int, float]] = []  # (link, true s) of every frame, for a matcher 4 frames late

        def late():
            seen.append((w.link_i, w.s_true))
            i, s = seen[-5] if len(seen) >= 5 else (w.link_i, 0.0)
            k = min(10, max(0, round(s if i == w.link_i else 0.0)))
            return PlaceEstimate(
                link=w.route[w.link_i].refs, ref_index=k, ref_count=11, confidence=0.9, state="tracking"
            )

        w.estimate = late
        assert w.run_until(lambda: m.status != "running", seconds=600)
        assert m.status == "succeeded", w.log
        return [s for _, s, _ in w.turns]

    late, fixed = turns(0.0), turns(0.4)
    assert all(s > 10.04 for s in late), late
    assert all(s == pytest.approx(10.0, abs=0.07) for s in fixed), fixed  # (a step of the world: 0.03-0.05 m)


def test_a_matcher_lost_in_the_last_metre_still_confirms_the_node_by_dead_reckoning():
    positions = {n: [float(x) for x in range(11)] for n in "ABCD"}
    m = Mission(square_map(), positions=positions)
    m.start_tour(0.0)
    w = World(m, odom_scale=1.02)

    def until_9_then_lost():  # tracking to 9 m, then "lost" (the end wall fills the view)
        est = World.estimate(w)
        if w.s_true > 9.0:
            est.state, est.link = "lost", "D"
        return est

    w.estimate = until_9_then_lost
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded", w.log
    assert all(abs(s - 10.0) <= 0.1 for _, s, _ in w.turns), w.turns
    assert any("odometry covered the rest" in e for e in w.log)


def test_a_matcher_lost_early_is_like_a_silent_one_it_stops_at_the_end():
    positions = {n: [float(x) for x in range(11)] for n in "ABCD"}
    m = Mission(square_map(), positions=positions)
    m.start_tour(0.0)
    w = World(m, odom_scale=1.02)

    def lost_after_5():
        est = World.estimate(w)
        if w.s_true > 5.0:
            est.state = "lost"
        return est

    w.estimate = lost_after_5
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "stopped_unconfirmed" and not w.turns
    assert any("the matcher is lost" in e for e in w.log)
    assert w.max_s_true <= 10.05


def test_a_switch_far_from_the_others_is_rejected():
    positions = {"A": [float(x) for x in range(11)]}
    m = Mission(square_map(), MissionConfig(confirm_count=1), positions=positions)
    m.start_tour(0.0)
    d = 0.0
    m.on_odom(Odometry(distance=d), 0.0)
    for k in range(1, 6):  # switches exactly where odometry says, 1 m apart
        d = k - 0.5
        m.on_odom(Odometry(distance=d), 0.0)
        m.on_place(PlaceEstimate(link="A", ref_index=k, ref_count=11, confidence=0.9, state="tracking"), 0.0)
    assert m.state().distance_m == pytest.approx(4.5, abs=0.02)
    m.on_place(PlaceEstimate(link="A", ref_index=8, ref_count=11, confidence=0.9, state="tracking"), 0.0)
    assert m.state().distance_m == pytest.approx(4.5, abs=0.02)  # 7.5 m by that switch: rejected
    assert m.track.rejected == 1


def test_estimates_naming_a_link_further_on_relocalise_there_only_past_straight_nodes():
    straight = square_map(nodes=[{"name": n} for n in ("s", "c1", "c2", "c3", "e")])  # every node: pass
    m = Mission(straight)
    m.start_tour(0.0)
    est = PlaceEstimate(link="C", ref_index=3, ref_count=11, confidence=0.9, state="relocalised")
    for _ in range(m.config.relocalise_count - 1):
        m.on_place(est, 1.0)
    assert m.state().link == "A"
    m.on_place(est, 1.0)
    st = m.state()
    assert st.link == "C" and st.distance_m == pytest.approx(3.0) and st.nodes_visited == ["s", "c1", "c2"]
    # Past a turn the mission has not commanded, the robot cannot be: such estimates are ignored.
    m = Mission(square_map())
    m.start_tour(0.0)
    for _ in range(5 * m.config.relocalise_count):
        m.on_place(est, 1.0)
    assert m.state().link == "A" and m.behavior.kind == "follow_corridor"


def test_commands_goto_cancel_and_errors():
    m = Mission(square_map())
    with pytest.raises(VnavError, match="no mission to cancel"):
        m.cancel(0.0)
    with pytest.raises(VnavError, match="already at node 's'"):
        m.goto("s", 0.0)
    with pytest.raises(VnavError, match="no node 'x'"):
        m.goto("x", 0.0)
    m.goto("c2", 0.0)
    assert m.state().route == ["s", "c1", "c2"] and m.goal == "goto c2"
    with pytest.raises(VnavError, match="cancel it first"):
        m.start_tour(0.0)
    w = World(m)
    assert w.run_until(lambda: w.s_true > 3.0)
    m.cancel(w.t)
    assert m.status == "cancelled" and m.behavior.kind == "stop"
    # A new goal from the middle of A keeps the position along A.
    m.goto("c1", w.t)
    assert m.state().distance_m == pytest.approx(3.0, abs=0.1) and m.state().route == ["s", "c1"]
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded" and m.node == "c1"
    with pytest.raises(VnavError, match="no route from 'c1' to 's'"):
        m.start_tour(w.t)


def test_an_unfinished_turn_fails_the_mission():
    m = Mission(square_map(), MissionConfig(action_timeout_s=5.0))
    m.start_tour(0.0)
    for i in (9, 10, 10):
        m.on_place(PlaceEstimate(link="A", ref_index=i, ref_count=11, confidence=0.9, state="tracking"), 1.0)
    assert m.behavior.kind == "turn"
    m.tick(5.9)
    assert m.status == "running"
    m.tick(6.1)
    assert m.status == "failed" and m.behavior.kind == "stop"
    assert "not done after 5 s" in m.pop_events()[-1]


def test_odometry_restart_is_not_motion():
    m = Mission(square_map())
    m.start_tour(0.0)
    m.on_odom(Odometry(distance=100.0), 0.0)
    m.on_odom(Odometry(distance=100.5), 0.1)
    assert m.state().distance_m == pytest.approx(0.5)
    m.on_odom(Odometry(distance=0.0), 0.2)  # the base restarted
    m.on_odom(Odometry(distance=0.25), 0.3)
    assert m.state().distance_m == pytest.approx(0.75)
    assert any("jumped" in e for e in m.pop_events())


def test_bad_config_is_a_one_line_error():
    with pytest.raises(VnavError, match="speed_m_s must be a positive number"):
        Mission(square_map(), MissionConfig(speed_m_s=0.0))


# ---------------------------------------------------------------------------------------------
# The executive: the mission process's step, frame by frame.


def test_the_executive_publishes_a_new_behavior_at_once_and_repeats_it_twice_a_second():
    from vnav.common.messages import MissionCommand, decode_any
    from vnav.common.mission import Executive

    ex = Executive(Mission(square_map()))
    first = ex.step(0.0)
    assert first.behavior.kind == "stop" and first.behavior.stamp_ns == 0 and len(first.states) == 1
    assert first.health == ("ok", "")
    quiet = ex.step(0.1)
    assert quiet.behavior is None and quiet.states == [] and quiet.events == []
    assert len(ex.step(0.2).states) == 1  # the state five times a second
    again = ex.step(0.5)
    assert again.behavior.behavior_id == first.behavior.behavior_id  # the same request, repeated
    reply = decode_any(ex.answer(MissionCommand(action="tour").encode(), 0.6, stamp_ns=123))
    assert isinstance(reply, MissionState) and reply.state == "running" and reply.stamp_ns == 123
    ex.wait(5.0)  # the command woke the loop: no 5 s wait
    out = ex.step(0.6)
    assert out.behavior.kind == "follow_corridor" and out.behavior.behavior_id != first.behavior.behavior_id
    assert out.events[0].startswith("mission 1 started") and [s.event for s in out.states] == out.events
    assert ex.behavior().kind == "follow_corridor"


def test_the_executive_applies_inputs_in_arrival_order_and_says_when_it_is_degraded():
    from vnav.common.mission import Executive

    ex = Executive(Mission(square_map(), MissionConfig(place_timeout_s=1.0)))
    ex.start("tour", 0.0)
    for d in (0.0, 0.4, 1.0):
        ex.on_odom(Odometry(distance=d))
    ex.wait(5.0)
    assert ex.step(0.5).states[-1].distance_m == pytest.approx(1.0)
    ex.on_place(PlaceEstimate(link="A", ref_index=1, ref_count=11, confidence=0.9, state="tracking"))
    assert ex.step(0.6).health == ("ok", "")
    assert ex.step(2.0).health == ("degraded", "no place estimates: localised by odometry")


def test_the_executive_answers_bad_commands_with_a_one_line_reply():
    from vnav.common.messages import MissionCommand, Reply, decode_any
    from vnav.common.mission import Executive

    ex = Executive(Mission(square_map()))
    bad = decode_any(ex.answer(b"not a command", 0.0, 0))
    assert isinstance(bad, Reply) and not bad.ok and bad.error.startswith("bad mission command")
    nowhere = decode_any(ex.answer(MissionCommand(action="goto", node="x").encode(), 0.0, 0))
    assert isinstance(nowhere, Reply) and "no node 'x'" in nowhere.error
    with pytest.raises(VnavError, match="no node 'x'"):
        ex.start("x", 0.0)


# ---------------------------------------------------------------------------------------------
# The process over a real Zenoh router: the test plays matcher, base and servo.

SQUARE = {
    "format": "vnav-topomap",
    "version": 1,
    "name": "sq",
    "start": "s",
    "tour": ["s", "c1", "e"],
    "nodes": [{"name": "s"}, {"name": "c1", "action": {"kind": "turn", "angle_deg": -90}}, {"name": "e"}],
    "links": [
        {"name": "A", "from": "s", "to": "c1", "length_m": 3.0},
        {"name": "B", "from": "c1", "to": "e", "length_m": 3.0},
    ],
}


@pytest.mark.integration
def test_mission_process_drives_a_tour_through_its_queryable(bus, tmp_path):
    (tmp_path / "map").mkdir()
    (tmp_path / "map" / "map.json").write_text(json.dumps(SQUARE))
    proc = bus.spawn("run", "mission", "--map", str(tmp_path / "map"))
    node = bus.node("fake")
    behaviors: list[Behavior] = []
    states: list[MissionState] = []
    node.subscribe(topics.BEHAVIOR, behaviors.append)
    node.subscribe(topics.MISSION_STATE, states.append)
    assert wait_for(lambda: behaviors, 15.0), proc.log()
    assert behaviors[-1].kind == "stop"

    client = [sys.executable, "-m", "vnav.tools.cli", "mission"]
    bad = subprocess.run(client + ["goto", "nowhere", *bus.args()], capture_output=True, text=True, timeout=20)
    assert bad.returncode != 0 and "no node 'nowhere'" in bad.stderr and bad.stderr.count("\n") == 1
    out = subprocess.run(
        client + ["start", "--tour", "--json", *bus.args()], capture_output=True, text=True, timeout=20
    )
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["state"] == "running"
    assert wait_for(lambda: behaviors[-1].kind == "follow_corridor", 5.0)

    odom = node.publisher(topics.ODOM)
    place = node.publisher(topics.PLACE)
    servo = node.publisher(topics.CONTROL_STATE)
    stop = threading.Event()
    world = {"link": "A", "s": 0.0, "distance": 0.0}

    def play():  # base and matcher at 20 Hz, the servo finishing each turn after 0.5 s
        turn_since = None
        while not stop.wait(0.05):
            b = behaviors[-1]
            if b.kind == "follow_corridor":
                world["s"] += b.speed * 0.05
                world["distance"] += b.speed * 0.05
            elif b.kind == "turn":
                turn_since = turn_since or time.monotonic()
                if time.monotonic() - turn_since > 0.5:
                    world["link"], world["s"], turn_since = "B", 0.0, None
                    servo.put(ServoState(behavior_id=b.behavior_id, kind="turn", done=True))
            odom.put(Odometry(distance=world["distance"]))
            idx = min(6, round(world["s"] / 3.0 * 6))
            place.put(PlaceEstimate(link=world["link"], ref_index=idx, ref_count=7, confidence=0.9, state="tracking"))

    t = threading.Thread(target=play, daemon=True)
    t.start()
    try:
        assert wait_for(lambda: states and states[-1].state == "succeeded", 40.0), proc.log()
    finally:
        stop.set()
        t.join()
    final = states[-1]
    assert final.nodes_visited == ["s", "c1", "e"]
    kinds = [b.kind for b in behaviors]
    assert "turn" in kinds and kinds[-1] == "stop"
    events = [s.event for s in states if s.event]
    assert any("c1 confirmed" in e for e in events) and any("succeeded" in e for e in events)
    status = subprocess.run(client + ["status", *bus.args()], capture_output=True, text=True, timeout=20)
    assert status.returncode == 0 and "succeeded" in status.stdout


@pytest.mark.integration
def test_mission_process_fetches_its_map_from_the_matcher_queryable(bus):
    from vnav.common.messages import MissionCommand, Reply, decode_any

    node = bus.node("fake-matcher")
    node.queryable(node.keys.map_item("topology"), lambda _p: json.dumps(SQUARE).encode())
    node.queryable(
        node.keys.map_item("refs/A"), lambda _p: json.dumps({"name": "A", "positions": [0.0, 1.0, 2.0, 3.0]}).encode()
    )
    proc = bus.spawn("run", "mission")  # no --map: it asks map/topology
    goto = MissionCommand(action="goto", node="e").encode()
    replies = wait_for(lambda: node.query(node.keys.key(topics.MISSION_GOAL), goto, timeout=1.0), 20.0)
    assert replies, proc.log()
    st = decode_any(replies[0])
    assert isinstance(st, MissionState) and st.route == ["s", "c1", "e"] and st.state == "running"
    again = decode_any(node.query(node.keys.key(topics.MISSION_GOAL), goto, timeout=2.0)[0])
    assert isinstance(again, Reply) and not again.ok and "cancel it first" in again.error
    assert wait_for(lambda: "reference positions for 1 links" in proc.log(), 5.0), proc.log()


# ---------------------------------------------------------------------------------------------
# Issue 15: a map may not set the robot's speed, turns or blind distances beyond the mission's bounds.


def _square_doc(speed=None, angle=-90, length=3.0):
    doc = json.loads(json.dumps(SQUARE))
    doc["nodes"][1]["action"]["angle_deg"] = angle
    doc["links"][0]["length_m"] = length
    if speed is not None:
        doc["links"][0]["speed_m_s"] = speed
    return doc


@pytest.mark.parametrize(
    "doc, error",
    [
        (_square_doc(speed=2.0), "link 'A': speed_m_s 2 is above the mission's bound 0.5 m/s (--max-speed)"),
        (_square_doc(angle=270), "node 'c1': turn of 270 deg is beyond the mission's bound 180 deg (--max-turn)"),
        (_square_doc(length=5000.0), "link 'A': length_m 5000 is above the mission's bound 100 m (--max-link)"),
    ],
)
def test_a_map_beyond_the_missions_bounds_is_refused_in_one_line(doc, error):
    with pytest.raises(VnavError) as e:
        Mission(parse_map(doc, "m.json"))
    assert str(e.value) == f"map 'sq' (m.json): {error}"
    Mission(parse_map(doc), MissionConfig(max_speed_m_s=2.0, max_turn_deg=270.0, max_link_m=5000.0))  # if allowed


def test_the_missions_own_speeds_keep_within_its_bound():
    with pytest.raises(VnavError, match="speed_m_s 0.6 is above max_speed_m_s 0.5"):
        MissionConfig(speed_m_s=0.6).check()


def _run_mission(*argv, timeout=30):
    return subprocess.run(
        [sys.executable, "-m", "vnav.tools.cli", "run", "mission", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_map_file_beyond_the_bounds_or_unreadable_is_refused_before_the_router(tmp_path):
    """The map file is read before the bus is opened: nothing listens on port 9, yet the error is the map's."""
    (tmp_path / "fast.json").write_text(json.dumps(_square_doc(speed=2.0)))
    (tmp_path / "sq.json").write_text(json.dumps(_square_doc()))
    for argv, error in (
        ([tmp_path / "fast.json"], "speed_m_s 2 is above the mission's bound 0.5 m/s"),
        ([tmp_path / "none.json"], "no such map file"),
        ([tmp_path / "sq.json", "--start", "nowhere"], "--start nowhere: map 'sq': no node 'nowhere'"),
        ([tmp_path / "sq.json", "--map-timeout", "0"], "--map-timeout: must be a positive number"),
        ([tmp_path / "sq.json", "--progress-timeout", "-1"], "progress_timeout_s must be a positive number"),
    ):
        out = _run_mission("--map", *map(str, argv), "--connect", "tcp/127.0.0.1:9", "--robot", "r", timeout=20)
        assert out.returncode == 2 and error in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.integration
def test_a_map_served_beyond_the_bounds_is_refused_in_one_line(bus):
    node = bus.node("fake-matcher")
    node.queryable(node.keys.map_item("topology"), lambda _p: json.dumps(_square_doc(speed=2.0)).encode())
    behaviors: list[Behavior] = []
    node.subscribe(topics.BEHAVIOR, behaviors.append)
    proc = bus.spawn("run", "mission", "--map-timeout", "3", "--start", "tour")
    assert wait_for(lambda: not proc.alive(), 25.0), proc.log()
    assert proc.popen.returncode == 2
    assert "speed_m_s 2 is above the mission's bound 0.5 m/s" in proc.log(), proc.log()
    assert all(b.speed <= 0.5 for b in behaviors)


def test_odometry_that_jumps_on_every_message_is_said_once_then_counted():
    """Issue 15 (smaller): two bases on one key, or a base that restarts on every message, made one log line
    and one MissionState per message. The first jump is said; then only the count, at 10, 100, 1000 jumps."""
    from vnav.common.mission import Executive

    ex = Executive(Mission(square_map()))
    events, states = [], 0
    for k in range(1200):
        ex.on_odom(Odometry(distance=5.0 if k % 2 else 0.0))  # +5 m, -5 m, ...
        out = ex.step(0.001 * k)
        events += [e for e in out.events if "jumped" in e]
        states += sum(1 for s in out.states if "jumped" in s.event)
    assert len(events) == 4 == states
    assert "jumped by +5.00 m" in events[0] and events[-1].endswith("(1000 jumps so far)")
    assert ex.mission.odom_jumps == 1199


@pytest.mark.integration
def test_mission_process_logs_an_odometry_jump_once_then_counts(bus, tmp_path):
    (tmp_path / "map.json").write_text(json.dumps(SQUARE))
    proc = bus.spawn("run", "mission", "--map", str(tmp_path / "map.json"))
    node = bus.node("fake-base")
    states: list[MissionState] = []
    node.subscribe(topics.MISSION_STATE, states.append)
    assert wait_for(lambda: states, 15.0), proc.log()
    odom = node.publisher(topics.ODOM)
    for k in range(300):
        odom.put(Odometry(distance=5.0 if k % 2 else 0.0))
        time.sleep(0.002)
    assert wait_for(lambda: "100 jumps so far" in proc.log(), 5.0), proc.log()
    time.sleep(0.3)
    assert proc.log().count("jumped") == 3, proc.log()
    assert sum(1 for s in states if "jumped" in s.event) == 3


def test_a_robot_that_makes_no_progress_along_a_link_is_said_stalled_and_resumes():
    """Issue 15 (smaller): the servo stopped at a corridor's start waiting for a first VP, the mission said
    "running" for ever. No progress along the link (0.1 m of odometry) for progress_timeout_s: state
    ``stalled``, an event with the servo's reason, health degraded; moving again: running."""
    from vnav.common.mission import Executive

    ex = Executive(Mission(square_map(), MissionConfig(progress_timeout_s=10.0)))
    m = ex.mission
    ex.on_odom(Odometry(distance=3.0))
    ex.step(0.0)
    ex.start("tour", 0.0)
    t, events = 0.0, []
    while t < 9.9:  # the servo waits for a VP: odometry stays, the servo says why
        t += 0.1
        ex.on_odom(Odometry(distance=3.0 + 0.0005 * t))  # encoder jitter, no motion
        ex.on_servo(
            ServoState(
                behavior_id=m.behavior.behavior_id,
                kind="follow_corridor",
                stopped_reason="no valid vanishing point yet",
            )
        )
        events += ex.step(t).events
        assert m.status == "running"
    for _ in range(3):
        t += 0.1
        ex.on_odom(Odometry(distance=3.005))
        out = ex.step(t)
        events += out.events
    assert m.status == "stalled" and m.state(t).state == "stalled" and m.behavior.kind == "follow_corridor"
    assert out.health == ("degraded", "stalled: no progress along A")
    said = [e for e in events if "no progress" in e]
    assert said == ["no progress along A for 10 s (servo: no valid vanishing point yet): stalled"]
    with pytest.raises(VnavError, match="cancel it first"):
        ex.start("tour", t)  # still the active mission
    for k in range(10):  # the VP comes: it moves
        t += 0.1
        ex.on_odom(Odometry(distance=3.005 + 0.05 * k))
        events += ex.step(t).events
    assert m.status == "running" and any("moving again along A" in e for e in events)


@pytest.mark.integration
def test_mission_process_says_stalled_when_the_robot_makes_no_progress(bus, tmp_path):
    (tmp_path / "map.json").write_text(json.dumps(SQUARE))
    proc = bus.spawn(
        "run", "mission", "--map", str(tmp_path / "map.json"), "--progress-timeout", "2", "--start", "tour"
    )
    node = bus.node("fake-base")
    states: list[MissionState] = []
    behaviors: list[Behavior] = []
    node.subscribe(topics.MISSION_STATE, states.append)
    node.subscribe(topics.BEHAVIOR, behaviors.append)
    odom, servo = node.publisher(topics.ODOM), node.publisher(topics.CONTROL_STATE)
    assert wait_for(lambda: behaviors and behaviors[-1].kind == "follow_corridor", 15.0), proc.log()
    start = time.monotonic()
    while time.monotonic() - start < 4.0:
        odom.put(Odometry(distance=0.0))
        servo.put(
            ServoState(
                behavior_id=behaviors[-1].behavior_id,
                kind="follow_corridor",
                stopped_reason="no valid vanishing point yet",
            )
        )
        time.sleep(0.05)
    assert states[-1].state == "stalled", proc.log()
    assert any("no progress along A for 2 s (servo: no valid vanishing point yet)" in s.event for s in states)


# ---------------------------------------------------------------------------------------------
# Issue 15 (smaller): a killed mission restarted idle, and a new tour counted from the start node with the
# robot mid-corridor. The mission persists its state (--state-file); a restart finds an interrupted mission
# and waits for the operator: resume, a new goal, or cancel.


def _executive(path, **cfg):
    from vnav.common.mission import Executive

    return Executive(Mission(square_map(), MissionConfig(**cfg)), state_path=path)


def _drive(ex, t, start, end, step=0.05, dt=0.05):
    """Odometry from ``start`` to ``end`` metres, one step per ``dt`` seconds; the time after it."""
    d = start
    while d < end - 1e-9:
        d = min(end, d + step)
        t += dt
        ex.on_odom(Odometry(distance=d))
        ex.step(t)
    return t


def test_a_mission_persists_its_route_link_distance_and_status_at_a_bounded_rate(tmp_path):
    path = tmp_path / "mission" / "state.json"
    ex = _executive(path)
    ex.on_odom(Odometry(distance=10.0))
    ex.step(0.0)
    assert not path.exists()  # nothing under way: nothing to persist
    ex.start("tour", 0.0)
    ex.step(0.0)
    saved = json.loads(path.read_text())
    assert saved["status"] == "running" and saved["link"] == "A" and saved["distance_m"] == 0.0
    assert saved["route"] == ["A", "B", "C", "D"] and saved["goal"] == "tour s -> c1 -> c2 -> c3 -> e"
    assert saved["node"] == "s" and saved["mission_id"] == 1
    writes = ex.state_file.writes
    t = _drive(ex, 0.0, 10.0, 14.0, step=0.01, dt=0.02)  # 4 m in 8 s, a step every 20 ms
    assert ex.state_file.writes - writes <= 8 / 0.5 + 1  # at most twice a second while only s changes
    saved = json.loads(path.read_text())
    assert saved["distance_m"] == pytest.approx(4.0, abs=0.5 * 0.5 + 0.01)  # at most 0.5 s behind
    ex.step(t + 0.5)
    assert json.loads(path.read_text())["distance_m"] == pytest.approx(4.0)
    assert [p.name for p in path.parent.iterdir()] == ["state.json"]  # no temporary file left behind


def test_a_restarted_mission_comes_up_interrupted_and_resumes_from_the_persisted_distance(tmp_path):
    path = tmp_path / "state.json"
    ex = _executive(path)
    ex.on_odom(Odometry(distance=0.0))
    ex.start("tour", 0.0)
    t = _drive(ex, 0.0, 0.0, 2.5)
    ex.step(t + 1.0)
    # SIGKILL: the process is gone; a new one, whose base says another distance (it restarted, or the
    # robot was pushed: the persisted position is what counts, and the operator says whether it holds).
    (tmp_path / ".state.json.999.tmp").write_text("{")  # a write the kill interrupted
    ex2 = _executive(path)
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]
    out = ex2.step(0.0)
    m = ex2.mission
    st = m.state(0.0)
    assert st.state == "interrupted" and st.link == "A" and st.distance_m == pytest.approx(2.5)
    assert st.goal.startswith("tour") and st.next_node == "c1" and st.node == "s" and st.mission_id == 1
    assert out.behavior.kind == "stop" and out.health[0] == "degraded" and "interrupted" in out.health[1]
    assert out.behavior.reason == "mission 1 interrupted: waiting for the operator"
    assert any("mission 1 was interrupted on A at 2.50 m" in e for e in out.events), out.events
    for k in range(200):  # odometry goes on arriving, time passes: it does not drive on by itself
        ex2.on_odom(Odometry(distance=40.0 + 0.01 * k))
        o = ex2.step(0.1 * (k + 1))
        assert m.behavior.kind == "stop" and m.status == "interrupted"
        assert o.behavior is None or o.behavior.kind == "stop"
    assert json.loads(path.read_text())["status"] == "running"  # still what was interrupted
    from vnav.common.messages import MissionCommand

    st = ex2.command(MissionCommand(action="resume"), 20.0)
    assert st.state == "running" and st.link == "A" and st.distance_m == pytest.approx(2.5)
    assert m.behavior.kind == "follow_corridor" and st.mission_id == 1
    _drive(ex2, 20.0, 41.99, 42.49)  # odometry re-anchored where it reads at the resume
    assert m.state().link == "A" and m.state().distance_m == pytest.approx(3.0)
    with pytest.raises(VnavError, match="nothing to resume"):
        ex2.command(MissionCommand(action="resume"), 30.0)


def test_an_interrupted_mission_takes_a_new_goal_from_where_it_was_or_is_cancelled(tmp_path):
    from vnav.common.messages import MissionCommand

    path = tmp_path / "state.json"
    ex = _executive(path)
    ex.on_odom(Odometry(distance=0.0))
    ex.start("tour", 0.0)
    _drive(ex, 0.0, 0.0, 2.0)
    ex.step(10.0)
    ex2 = _executive(path)
    ex2.step(0.0)
    st = ex2.command(MissionCommand(action="goto", node="c2"), 1.0)  # a new goal: along A from 2 m, on
    assert st.state == "running" and st.link == "A" and st.distance_m == pytest.approx(2.0)
    assert st.route == ["s", "c1", "c2"] and st.mission_id == 2
    ex3 = _executive(path)
    ex3.step(0.0)
    assert ex3.mission.status == "interrupted" and ex3.mission.goal == "goto c2"
    st = ex3.command(MissionCommand(action="cancel"), 1.0)
    assert st.state == "cancelled" and not path.exists()  # the operator's word: the file is cleared
    ex4 = _executive(path)
    assert ex4.step(0.0).states[-1].state == "idle"


def test_a_mission_interrupted_during_a_turn_is_not_resumed_blindly(tmp_path):
    from vnav.common.messages import MissionCommand

    path = tmp_path / "state.json"
    ex = _executive(path)
    ex.start("tour", 0.0)
    for i in (9, 10, 10):
        ex.on_place(PlaceEstimate(link="A", ref_index=i, ref_count=11, confidence=0.9, state="tracking"))
    ex.step(1.0)
    assert ex.mission.behavior.kind == "turn"
    ex2 = _executive(path)
    out = ex2.step(0.0)
    assert ex2.mission.status == "interrupted" and any("during the turn -90 deg at c1" in e for e in out.events)
    with pytest.raises(VnavError, match="may be half done"):
        ex2.command(MissionCommand(action="resume"), 1.0)
    assert ex2.mission.behavior.kind == "stop"


@pytest.mark.parametrize(
    "content, why",
    [
        (b"{not json", "not valid JSON"),
        (b"\xff\xfe\x00", "not valid JSON"),
        (b"[" * 50000, "not valid JSON"),
        (
            json.dumps({"format": "vnav-mission-state", "version": 1, "map": "sq", "status": "running"}).encode(),
            "mission_id: missing",
        ),
        (
            json.dumps(
                {
                    "format": "vnav-mission-state",
                    "version": 1,
                    "map": "sq",
                    "mission_id": 1,
                    "status": "running",
                    "goal": "tour",
                    "route": ["A", "Z"],
                    "leg": 0,
                    "phase": "follow",
                    "link": "A",
                    "distance_m": 1.0,
                    "node": "s",
                    "visited": ["s"],
                }
            ).encode(),
            "no link 'Z'",
        ),
    ],
)
def test_a_corrupt_state_file_is_a_one_line_warning_kept_aside_and_the_mission_starts_idle(tmp_path, content, why):
    path = tmp_path / "state.json"
    path.write_bytes(content)
    ex = _executive(path)
    out = ex.step(0.0)
    assert ex.mission.status == "idle" and out.behavior.kind == "stop"
    assert len(out.warnings) == 1 and "\n" not in out.warnings[0], out.warnings
    assert str(path) in out.warnings[0] and why in out.warnings[0] and "kept as" in out.warnings[0]
    assert not path.exists() and (tmp_path / "state.json.bad").read_bytes() == content
    ex.start("tour", 1.0)  # and it works on: a new mission persists over the same path
    ex.step(1.0)
    assert json.loads(path.read_text())["status"] == "running"


@pytest.mark.integration
def test_a_mission_process_killed_mid_link_comes_up_interrupted_and_resumes_on_that_link(bus, tmp_path):
    """SIGKILL in the middle of link A, restart over the same --state-file: state interrupted with the link and
    the distance, no moving behavior for 3 s, then `vnav mission resume` goes on along A from that distance."""
    (tmp_path / "map.json").write_text(json.dumps(SQUARE))
    state_file = tmp_path / "var" / "state.json"
    argv = ("run", "mission", "--map", str(tmp_path / "map.json"), "--state-file", str(state_file))
    proc = bus.spawn(*argv, "--start", "tour")
    node = bus.node("fake-base")
    states: list[MissionState] = []
    behaviors: list[Behavior] = []
    node.subscribe(topics.MISSION_STATE, states.append)
    node.subscribe(topics.BEHAVIOR, behaviors.append)
    odom = node.publisher(topics.ODOM)
    assert wait_for(lambda: behaviors and behaviors[-1].kind == "follow_corridor", 15.0), proc.log()
    for k in range(31):  # 1.5 m along A, no place estimates (a slow zone starts at 1 m from the end: 2 m)
        odom.put(Odometry(distance=0.05 * k))
        time.sleep(0.03)
    assert wait_for(lambda: abs(states[-1].distance_m - 1.5) < 1e-6, 5.0), proc.log()
    time.sleep(0.8)  # the file follows within 0.5 s
    proc.popen.kill()
    proc.popen.wait(10)
    states.clear()
    behaviors.clear()
    proc2 = bus.spawn(*argv)
    assert wait_for(lambda: states, 15.0), proc2.log()
    st = states[-1]
    assert st.state == "interrupted", (st, proc2.log())
    assert st.link == "A" and st.distance_m == pytest.approx(1.5, abs=0.01) and st.goal.startswith("tour")
    assert any("interrupted on A at 1.50 m" in s.event for s in states) or "interrupted on A at 1.50 m" in proc2.log()
    end = time.monotonic() + 3.0
    while time.monotonic() < end:  # the base goes on publishing; nothing moves
        odom.put(Odometry(distance=1.5))
        time.sleep(0.05)
    assert behaviors and all(b.kind == "stop" for b in behaviors), behaviors
    assert all(s.state == "interrupted" for s in states)
    client = [sys.executable, "-m", "vnav.tools.cli", "mission"]
    out = subprocess.run(client + ["resume", "--json", *bus.args()], capture_output=True, text=True, timeout=20)
    assert out.returncode == 0, out.stderr
    resumed = json.loads(out.stdout)
    assert resumed["state"] == "running" and resumed["link"] == "A"
    assert resumed["distance_m"] == pytest.approx(1.5, abs=0.01)
    assert wait_for(lambda: behaviors[-1].kind == "follow_corridor", 5.0), proc2.log()
    for k in range(1, 6):
        odom.put(Odometry(distance=1.5 + 0.05 * k))
        time.sleep(0.03)
    assert wait_for(lambda: abs(states[-1].distance_m - 1.75) < 1e-6 and states[-1].link == "A", 5.0), states[-1]
    out = subprocess.run(client + ["cancel", *bus.args()], capture_output=True, text=True, timeout=20)
    assert out.returncode == 0 and wait_for(lambda: not state_file.exists(), 2.0)
