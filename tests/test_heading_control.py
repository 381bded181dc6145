"""The heading controller on the kinematic model: the paper's Fig. 5, confidence, timeouts and turns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vnav.common import camera_model as cm
from vnav.common.heading_control import ControlParams, HeadingController, confidence, heading_error

CAM = cm.CameraModel()
DT = 1 / 30


TH0 = math.radians(15)


def drive(xr=0.4, th=TH0, distance=10.0, sigma=0.2, noise_px=0.0, seed=0, **params):
    """A unicycle in a straight corridor, VP measured through eq. (7) and the delta_x closed form each frame.
    Returns the trajectory rows (s, x_r, theta, v)."""
    rng = np.random.default_rng(seed)
    c = HeadingController(ControlParams(**params))
    c.set_behavior("follow_corridor", 1, th)
    t = s = 0.0
    rows = []
    while s < distance and t < 300:
        xv = cm.x_v(CAM, th) + rng.normal(0, noise_px) if noise_px else cm.x_v(CAM, th)
        dx = cm.delta_x_at_pose(CAM, th, xr)
        c.on_vp(t, True, xv, dx, sigma, th)
        cmd = c.command(t, th)
        th += cmd.omega * DT
        s += cmd.v * math.cos(th) * DT
        xr += cmd.v * math.sin(th) * DT
        t += DT
        rows.append((s, xr, th, cmd.v))
    return np.array(rows)


@pytest.mark.parametrize("th0", [15.0, -15.0])
def test_fig5_vp_alone_corrects_heading_but_keeps_the_offset(th0):
    rows = drive(th=math.radians(th0), offset_gain=0.0)
    s, xr, th = rows[:, 0], rows[:, 1], rows[:, 2]
    assert s[-1] >= 10.0
    assert abs(math.degrees(th[-1])) < 1.0  # heading corrected
    assert abs(xr[-1]) > 0.3  # ... the offset is not
    after = xr[s > 3.0]
    assert np.ptp(after) < 0.03  # it stays where the heading transient left it


@pytest.mark.parametrize("th0", [15.0, -15.0])
def test_fig5_with_delta_x_the_robot_is_centred_after_10_m(th0):
    rows = drive(th=math.radians(th0))
    s, xr, th = rows[:, 0], rows[:, 1], rows[:, 2]
    assert s[-1] >= 10.0
    assert abs(xr[-1]) < 0.05
    assert abs(math.degrees(th[-1])) < 3.0
    assert np.abs(xr).max() < 1.0 - 0.3  # never closer than 0.3 m to a wall of the 2 m corridor


def test_the_papers_equal_weights_also_converge_more_slowly():
    paper = drive(offset_gain=1.0)
    ours = drive()
    assert abs(paper[-1, 1]) < 0.15  # eq. (8) as written: 0.4 m -> about 7 cm in 10 m (h / tan p = 5.7 m)
    assert abs(ours[-1, 1]) < abs(paper[-1, 1])


def test_noisy_vp_still_converges():
    rows = drive(noise_px=1.0, sigma=1.0, distance=12.0)
    assert abs(rows[-1, 1]) < 0.1


def test_low_confidence_means_slower_and_gentler():
    assert confidence(0.0, ControlParams()) == 1.0
    assert confidence(1.0, ControlParams()) == pytest.approx(0.5)
    assert confidence(math.inf, ControlParams()) == 0.0
    good = drive(sigma=0.2, distance=3.0)
    poor = drive(sigma=3.0, distance=3.0)
    assert np.median(poor[:, 3]) < 0.5 * np.median(good[:, 3])
    # and it turns more gently at the start
    assert abs(poor[10, 2] - poor[0, 2]) < abs(good[10, 2] - good[0, 2])


@pytest.mark.parametrize("theta,x_r", [(0.2, 0.0), (-0.1, 0.0), (0.0, 0.3), (0.1, -0.4)])
def test_heading_error_is_the_heading_for_a_centred_robot_and_leans_with_the_offset(theta, x_r):
    """eq. (8)'s error as an angle: without delta_x the heading itself (the inverse of eq. 7); with the
    paper's weight (k_o = 1) the angle of the mean guideline crossing; positive when the robot points or
    stands left."""
    p = ControlParams(offset_gain=1.0, s_u=CAM.s_u, pitch=CAM.pitch)
    xv, dx = cm.x_v(CAM, theta), cm.delta_x_at_pose(CAM, theta, x_r)
    assert heading_error(p, xv, 0.0) == pytest.approx(theta, abs=1e-12)
    mean_crossing = (cm.row0_crossing(CAM, theta, x_r, 1.0) + cm.row0_crossing(CAM, theta, x_r, -1.0)) / 2
    assert heading_error(p, xv, dx) == pytest.approx(math.atan(mean_crossing * math.cos(CAM.pitch) / CAM.s_u))
    # pointing straight along the corridor: the error's sign is the side the robot stands on
    assert np.sign(heading_error(p, 0.0, cm.delta_x_at_pose(CAM, 0.0, x_r))) == np.sign(x_r)


def test_no_valid_vp_for_one_second_stops():
    c = HeadingController()
    c.set_behavior("follow_corridor", 1, 0.0)
    assert c.command(0.0, 0.0).v == 0.0  # nothing seen yet: do not move
    c.on_vp(0.0, True, 0.0, 0.0, 0.2, 0.0)
    assert c.command(0.1, 0.0).v > 0.0
    for k in range(1, 40):  # invalid measurements do not keep it alive
        t = k / 30
        c.on_vp(t, False, 0.0, 0.0, 0.2, 0.0)
        cmd = c.command(t, 0.0)
        if t < 1.0:
            assert cmd.v > 0.0
    cmd = c.command(1.05, 0.0)
    assert cmd.v == 0.0 and cmd.omega == 0.0 and "no valid vanishing point" in cmd.stopped_reason


@pytest.mark.parametrize("angle_deg", [-90.0, 90.0, 30.0])
def test_turn_in_place_by_an_angle_with_odometry(angle_deg):
    c = HeadingController()
    heading = 5.0  # odometry is unwrapped: any start works
    c.set_behavior("turn", 7, heading, angle=math.radians(angle_deg))
    t = 0.0
    done_at = None
    for _ in range(600):
        cmd = c.command(t, heading)
        assert cmd.v == 0.0
        assert abs(cmd.omega) <= c.p.turn_rate + 1e-9
        heading += cmd.omega * DT
        t += DT
        if cmd.done:
            done_at = t
            break
    assert done_at is not None
    assert abs(heading - 5.0 - math.radians(angle_deg)) < math.radians(c.p.turn_tol_deg)
    after = c.command(t + 0.1, heading)
    assert after.done and after.v == 0.0 and after.omega == 0.0


def test_stop_and_unknown_behaviors_command_zero():
    c = HeadingController()
    c.set_behavior("stop", 2, 0.0)
    c.on_vp(0.0, True, 10.0, 0.0, 0.1, 0.0)
    cmd = c.command(0.0, 0.0)
    assert (cmd.v, cmd.omega) == (0.0, 0.0)
    c.set_behavior("dance", 3, 0.0)
    assert c.kind == "stop"


def test_enter_door_turns_to_face_the_door_and_reports_done():
    c = HeadingController()
    c.set_behavior("enter_door", 4, 0.0, angle=math.radians(-90))
    heading, t = 0.0, 0.0
    for _ in range(600):
        cmd = c.command(t, heading)
        assert cmd.kind == "enter_door" and cmd.v == 0.0
        heading += cmd.omega * DT
        t += DT
        if cmd.done:
            break
    assert cmd.done and abs(heading + math.pi / 2) < math.radians(c.p.turn_tol_deg)


@pytest.mark.parametrize("blind", [0.0, 2.0])
def test_blind_distance_holds_the_heading_past_the_corridors_end_then_stops(blind):
    """Frames keep coming but the end wall hides the VP: with a blind distance the robot goes on, slowly, on
    its odometry heading for that distance and then stops; without one it stops after 1 s."""
    c = HeadingController(ControlParams(blind_distance_m=blind))
    c.set_behavior("follow_corridor", 1, 0.0)
    heading, dist, t = 0.0, 0.0, 0.0
    for _ in range(60):  # a valid stretch
        c.on_vp(t, True, 0.0, 0.0, 0.2, heading, dist)
        cmd = c.command(t, heading, dist)
        dist += cmd.v * DT
        t += DT
    seen_at = dist
    moved_after, stopped_t = [], None
    for _ in range(3000):
        c.on_vp(t, False, 0.0, 0.0, 0.2, heading, dist)
        cmd = c.command(t, heading, dist)
        if cmd.v == 0.0:
            stopped_t = t
            break
        if t - c.last_valid_t > 1.0:
            moved_after.append(cmd.v)
            assert cmd.v <= c.p.speed * c.p.min_speed_share + 1e-9  # slowly
            assert "odometry" in cmd.stopped_reason
        heading += cmd.omega * DT
        dist += cmd.v * DT
        t += DT
    assert stopped_t is not None
    if blind == 0.0:
        assert not moved_after and stopped_t - c.last_valid_t <= 1.0 + 2 * DT
    else:
        assert moved_after and dist - seen_at == pytest.approx(blind, abs=0.05)
        assert abs(heading) < 0.01  # straight on


def test_a_new_follow_request_keeps_the_reference_and_the_vp():
    c = HeadingController()
    c.set_behavior("follow_corridor", 1, 0.0)
    c.on_vp(0.0, True, 30.0, 0.0, 0.2, 0.0)
    ref = c.heading_ref
    c.set_behavior("follow_corridor", 2, 0.1)  # the mission's next link
    assert c.behavior_id == 2 and c.heading_ref == ref
    assert c.command(0.1, 0.0).v > 0.0  # no stop-and-go waiting for a fresh VP
    c.set_behavior("turn", 3, 0.0, angle=1.0)
    c.set_behavior("follow_corridor", 4, 1.0)  # after a turn: a fresh start from the new heading
    assert c.heading_ref == 1.0 and c.command(0.2, 1.0).v == 0.0


def test_outlier_frames_are_gated_but_a_persistent_change_is_believed():
    def run(outlier_every, params=None):
        c = HeadingController(ControlParams(**(params or {})))
        c.set_behavior("follow_corridor", 1, 0.0)
        th, xr, t, s = math.radians(5), 0.2, 0.0, 0.0
        worst = 0.0
        for k in range(600):
            xv = cm.x_v(CAM, th) + (60.0 if outlier_every and k % outlier_every == 3 else 0.0)
            c.on_vp(t, True, xv, cm.delta_x_at_pose(CAM, th, xr), 0.3, th)
            cmd = c.command(t, th)
            th += cmd.omega * DT
            s += cmd.v * math.cos(th) * DT
            xr += cmd.v * math.sin(th) * DT
            t += DT
            worst = max(worst, abs(th))
        return xr, th, worst, c.rejected_total

    clean = run(0)
    gated = run(4)
    ungated = run(4, {"gate_deg": 0.0})
    assert gated[3] >= 140  # a quarter of 600 frames rejected
    assert abs(gated[2] - clean[2]) < math.radians(1.0)  # the heading never swings more than without them
    assert ungated[2] > clean[2] + math.radians(2.0)  # (they would have made it swing)
    # a real, persistent jump (e.g. after a slip) is accepted after gate_frames
    c = HeadingController()
    c.set_behavior("follow_corridor", 1, 0.0)
    for k in range(3):
        c.on_vp(k / 30, True, 0.0, 0.0, 0.3, 0.0)
    ref0 = c.heading_ref
    for k in range(3, 3 + c.p.gate_frames + 3):
        c.on_vp(k / 30, True, 50.0, 0.0, 0.3, 0.0)
    assert c.heading_ref < ref0 - 0.05


def drive_to_the_end(
    near_end_at=None,
    corrupt_from=None,
    blind_from=None,
    length=14.0,
    xr=0.1,
    drift_deg_m=0.25,
    walk=5e-5,
    seed=1,
    **params,
):
    """A corridor's last metres on the kinematic model, with odometry whose heading drifts by ``drift_deg_m``
    per metre (unequal wheels) plus a random walk. From ``corrupt_from`` metres on the VP is what an end wall
    does to the guidelines (x_v 10 px off, delta_x 15 px off), from ``blind_from`` on there is none; from
    ``near_end_at`` on the mission says the end is near. Returns rows (s, x_r, theta)."""
    rng = np.random.default_rng(seed)
    c = HeadingController(ControlParams(blind_distance_m=6.0, **params))
    c.set_behavior("follow_corridor", 1, 0.0)
    th, s, t, odo_th = 0.0, 0.0, 0.0, 0.0
    rows, near = [], False
    while s < length and t < 300:
        if near_end_at is not None and s >= near_end_at and not near:
            c.set_behavior("follow_corridor", 2, odo_th, near_end=True)
            near = True
        blind = blind_from is not None and s >= blind_from
        xv, dx = cm.x_v(CAM, th), cm.delta_x_at_pose(CAM, th, xr)
        if corrupt_from is not None and s >= corrupt_from:
            xv, dx = xv - 10.0, dx + 15.0
        c.on_vp(t, not blind, xv, dx, 0.2, odo_th, s)
        cmd = c.command(t, odo_th, s)
        dth = cmd.omega * DT
        ds = cmd.v * DT
        th += dth
        odo_th += dth + math.radians(drift_deg_m) * ds + rng.normal(0.0, walk)
        s += ds * math.cos(th)
        xr += ds * math.sin(th)
        t += DT
        rows.append((s, xr, th))
    return np.array(rows)


def test_near_the_end_it_steers_on_the_corridor_track_not_on_the_drifting_guidelines():
    """The end wall bends the guidelines in the last metres (common/heading_control.py, CorridorTrack):
    told that the end is near, the robot keeps to the centre line on odometry; believing them, it would not."""
    told = drive_to_the_end(near_end_at=9.5, corrupt_from=10.5)
    believed = drive_to_the_end(corrupt_from=10.5)
    last = told[:, 0] > 10.5
    assert told[-1, 0] >= 13.9
    assert np.abs(told[last, 1]).max() < 0.03
    assert np.abs(believed[believed[:, 0] > 10.5, 1]).max() > 0.1


def test_where_the_vp_is_gone_it_goes_on_along_the_axis_and_the_drift_odometry_showed():
    """Blind (no VP) for the last 4 m: the track carries the axis on at the rate odometry's heading was seen to
    drift along the corridor, and the dead-reckoned offset keeps converging; with no drift model the
    odometry's drift takes it off the centre line."""
    rows = drive_to_the_end(blind_from=10.0, xr=0.06)
    flat = drive_to_the_end(blind_from=10.0, xr=0.06, max_axis_drift_deg_m=0.0)
    blind = rows[:, 0] > 10.0
    assert rows[-1, 0] >= 13.9
    assert np.abs(rows[blind, 1]).max() < 0.03
    assert np.abs(flat[flat[:, 0] > 10.0, 1]).max() > 2 * np.abs(rows[blind, 1]).max()


def test_the_track_rejects_frames_off_it_and_relocks_on_a_persistent_consistent_change():
    c = HeadingController()
    c.set_behavior("follow_corridor", 1, 0.0)
    s = 0.0
    for k in range(40):  # straight, centred: the track settles on axis 0, offset 0
        s += 0.03
        c.on_vp(k / 15, True, 0.0, 0.0, 0.2, 0.0, s)
    assert c.track.ready and abs(c.track.axis(s)) < 1e-6 and abs(c.track.offset) < 1e-6
    before = c.rejected_total
    for k in range(40, 45):  # a door edge taken for a guideline: 8 px of x_v
        s += 0.03
        c.on_vp(k / 15, True, 8.0, 0.0, 0.2, 0.0, s)
    assert c.rejected_total == before + 5 and abs(c.track.axis(s)) < 1e-6
    for k in range(45, 45 + c.p.relock_frames + 2):  # odometry's heading jumped 3 degrees (a slip): believed
        s += 0.03
        c.on_vp(k / 15, True, 0.0, 0.0, 0.2, math.radians(3.0), s)
    assert abs(c.track.axis(s) - math.radians(3.0)) < math.radians(0.2)


def test_a_vp_without_guidelines_steers_on_the_tracks_offset_not_on_zero():
    """A valid VP whose guidelines were dropped (no crossings: delta_x None) says the heading but nothing of
    the offset: eq. (8) takes delta_x from the corridor track's dead-reckoned offset, so a robot 0.2 m off
    keeps converging through a stretch of such frames; taking delta_x = 0 instead, it would think itself
    centred and hold its offset."""

    def run(blank):
        c = HeadingController(ControlParams())
        c.set_behavior("follow_corridor", 1, 0.0)
        th, xr, s, t = 0.0, 0.2, 0.0, 0.0
        while s < 6.0 and t < 100:  # to the end of the stretch without guidelines
            dx = cm.delta_x_at_pose(CAM, th, xr)
            without = 2.0 < s < 6.0
            c.on_vp(t, True, cm.x_v(CAM, th), (None if blank else 0.0) if without else dx, 0.2, th, s)
            cmd = c.command(t, th, s)
            th += cmd.omega * DT
            s += cmd.v * math.cos(th) * DT
            xr += cmd.v * math.sin(th) * DT
            t += DT
        return xr

    tracked, zero = run(blank=True), run(blank=False)
    assert abs(tracked) < 0.6 * abs(zero), (tracked, zero)


def drive_tracked(xr=0.1, th=0.0, distance=6.0, **params):
    """Like ``drive``, with odometry's path length given (so the corridor track steers): rows (s, x_r)."""
    c = HeadingController(ControlParams(speed=0.5, **params))
    c.set_behavior("follow_corridor", 1, th)
    t = s = 0.0
    rows = []
    while s < distance and t < 100:
        c.on_vp(t, True, cm.x_v(CAM, th), cm.delta_x_at_pose(CAM, th, xr), 0.5, th, s)
        cmd = c.command(t, th, s)
        th += cmd.omega * DT
        s += cmd.v * math.cos(th) * DT
        xr += cmd.v * math.sin(th) * DT
        t += DT
        rows.append((s, xr))
    return np.array(rows)


@pytest.mark.parametrize("xr", [0.1, -0.06])
def test_from_a_corridor_start_offset_the_track_centres_the_robot_in_3_m_without_overshoot(xr):
    """The stop at a node leaves the next corridor's start a few cm off the centre line: steering on the
    track (settle_m) the robot is within 1 cm of it after 3 m and never crosses it by more than 5 mm;
    steering on eq. (8) alone (settle_m 0) it is not yet."""
    rows = drive_tracked(xr=xr)
    after = rows[rows[:, 0] > 3.0, 1]
    assert np.abs(after).max() < 0.01
    assert (rows[:, 1] * np.sign(xr)).min() > -0.005
    eq8 = drive_tracked(xr=xr, settle_m=0.0)
    assert abs(eq8[eq8[:, 0] > 3.0, 1][0]) > 0.02


def test_sigma_weights_a_frames_offset_and_near_the_end_delta_x_does_not_move_it():
    """The offset's filter takes each frame's delta_x with the variance its sigma gives: frames with a large
    sigma move it less than confident ones saying the same; near the end (strict) they do not move it."""

    def offset_after(sigma, strict=False):
        tr = HeadingController().track
        s = 0.0
        for _ in range(30):  # centred, confident
            s += 0.03
            tr.offer(s, 0.0, 0.0, 0.0, sigma=0.5)
        dx = cm.delta_x_closed(CAM, 0.0, 0.08)  # then 8 cm to the left, 10 frames
        for _ in range(10):
            s += 0.03
            tr.offer(s, 0.0, 0.0, dx, strict=strict, sigma=sigma)
        return tr.offset

    sure, unsure = offset_after(0.5), offset_after(4.0)
    assert 0.02 < sure < 0.08 and 0.0 < unsure < 0.3 * sure
    assert offset_after(0.5, strict=True) == pytest.approx(0.0, abs=1e-9)


def test_a_guideline_off_for_metres_moves_the_offset_less_when_the_two_disagree_on_the_width():
    """One guideline that is not the floor edge (a skirting board's top, a door's foot) moves delta_x by half
    its own error; the two guidelines then imply another corridor width than the one learnt from the first
    frames, and the frame's delta_x weighs less in the offset, by the width's error."""

    def crossings(xr, left_off_px=0.0):
        xv = cm.x_v(CAM, 0.0)
        return cm.row0_crossing(CAM, 0.0, xr, 1.0) - xv + left_off_px, cm.row0_crossing(CAM, 0.0, xr, -1.0) - xv

    def offset_after(**params):
        tr = HeadingController(ControlParams(**params)).track
        s = 0.0
        for _ in range(40):  # centred, both guidelines right: the width is learnt (2 m)
            s += 0.03
            cr = crossings(0.0)
            tr.offer(s, 0.0, 0.0, (cr[0] + cr[1]) / 2, sigma=0.5, crossings=cr)
        for _ in range(60):  # still centred, the left guideline 8 px off (2 m of it)
            s += 0.03
            cr = crossings(0.0, left_off_px=-8.0)
            tr.offer(s, 0.0, 0.0, (cr[0] + cr[1]) / 2, sigma=0.5, crossings=cr)
        return tr

    checked, unchecked = offset_after(), offset_after(width_rate=0.0)
    assert checked.width == pytest.approx(2.0, abs=0.05)
    assert abs(unchecked.offset) > 0.08  # delta_x alone: 4 px, some 14 cm, mostly believed
    assert abs(checked.offset) < 0.7 * abs(unchecked.offset)  # (the rest: it has nothing better to go on)


def test_a_run_of_guidelines_implying_a_far_wider_corridor_neither_pulls_nor_relocks_the_offset():
    """A side opening's floor line taken as the left guideline for seconds (the two imply a corridor twice as
    wide): consistent among themselves, such frames once relocked the track onto their offset and the servo
    steered the robot into the right wall; now they give the axis only, and the offset stays."""

    def crossings(left_off_px=0.0):
        xv = cm.x_v(CAM, 0.0)
        return cm.row0_crossing(CAM, 0.0, 0.0, 1.0) - xv + left_off_px, cm.row0_crossing(CAM, 0.0, 0.0, -1.0) - xv

    def offset_after(**params):
        tr = HeadingController(ControlParams(**params)).track
        s = 0.0
        for _ in range(40):  # centred, both guidelines right: the width is learnt (2 m)
            s += 0.03
            cr = crossings()
            tr.offer(s, 0.0, 0.0, (cr[0] + cr[1]) / 2, sigma=0.5, crossings=cr)
        cr = crossings(left_off_px=-50.0)  # the left guideline far out, for 90 frames
        for _ in range(90):
            s += 0.03
            tr.offer(s, 0.0, 0.0, (cr[0] + cr[1]) / 2, sigma=0.5, crossings=cr)
        return tr

    kept, taken = offset_after(), offset_after(width_reject=0.0)
    assert abs(taken.offset) > 0.3  # without the rule the wrong offset is believed (relocked onto)
    assert abs(kept.offset) < 0.02 and kept.width == pytest.approx(2.0, abs=0.05)
