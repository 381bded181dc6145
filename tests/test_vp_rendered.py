"""The one estimator on rendered corridors (common/render.py), scored against the simulator's true pose through
the camera model (common/vp_truth.py): the floor-edge rule, corridor ends, a person hiding a guideline, and
sigma. The estimator knows the camera (``params_for_camera_model``), as the vp process does."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from vnav.common import camera_model as cm
from vnav.common import vanishing_point as vp
from vnav.common import vp_truth
from vnav.common.obstacles import Obstacle
from vnav.common.render import Renderer, world_level
from vnav.common.world import default_floor


def world(level: str, width: int, height: int, seed: int = 1):
    features, settings = world_level(level, seed)
    floor = default_floor(features=features)
    cam = cm.CameraModel().with_size(width, height)
    return floor, cam, Renderer(floor, cam, settings)


@pytest.fixture(scope="module")
def plain640():
    return world("plain", 640, 480)


@pytest.fixture(scope="module")
def realistic640():
    return world("realistic", 640, 480)


def true_crossings(cam, corridor, lateral):
    """The floor-wall boundaries' principal-row crossings (centred, x_v = 0 at heading 0)."""
    return np.array([cm.row0_crossing(cam, 0.0, lateral, w) for w in (corridor.width / 2, -corridor.width / 2)])


@pytest.mark.parametrize("where", [("A", 5.0, 0.0), ("A", 6.0, 0.2), ("C", 5.0, -0.2)])
def test_the_guideline_is_the_floor_edge_below_the_skirting_board(plain640, where):
    """Each wall has a dark skirting board: its top (bright wall against the dark board) is the strongest line
    along the corridor, but the floor-wall boundary is its bottom, lower in the image. The rule (the lowest
    line within the skirting's height of the outermost strong one) finds the floor edge on both sides;
    without it (skirting_max_m 0: the outermost strong line) each side is the board's top, pixels off."""
    floor, cam, ren = plain640
    name, s, lateral = where
    x, y, heading = floor.pose_at(name, s, lateral, 0.0)
    img = ren.render(x, y, heading, 0)
    params = vp.params_for_camera_model(cam)
    truth = true_crossings(cam, floor.corridor(name), lateral)
    r = vp.estimate(img, "consensus", params)
    assert r.valid and r.has_delta_x
    assert np.abs(np.array(r.crossings) - truth).max() < 1.5, (r.crossings, truth)
    top = vp.estimate(img, "consensus", replace(params, skirting_max_m=0.0))
    assert np.abs(np.array(top.crossings) - truth).min() > 5.0, (top.crossings, truth)  # both on the board's top


def test_near_the_end_wall_the_vp_gives_a_reason_or_a_larger_sigma(realistic640):
    """1.5 m before corridor A's end wall (one guideline meets it, the other opens into the next corridor):
    invalid with a reason, or valid with a sigma well above the mid-corridor one; never confidently wrong."""
    floor, cam, ren = realistic640
    params = vp.params_for_camera_model(cam)
    a = floor.corridor("A")
    mid = vp.estimate(ren.render(*floor.pose_at("A", 5.0, 0.0, 0.0), 0), "consensus", params)
    assert mid.valid
    x, y, heading = floor.pose_at("A", a.length - 1.5, 0.0, 0.0)
    end = vp.estimate(ren.render(x, y, heading, 1), "consensus", params)
    if end.valid:
        t = vp_truth.true_vp(cam, floor, x, y, heading)
        assert end.sigma > 1.5 * mid.sigma and abs(end.x_v - t.x) < 3 * end.sigma
    else:
        assert end.reason in ("too_few_points", "off_horizon", "implausible", "sigma_too_large", "parallel_lines")


@pytest.mark.parametrize("ahead,side", [(2.5, 0.8), (2.0, -0.7), (3.5, 0.9)])
def test_a_person_hiding_a_guideline_gives_a_vp_within_3_sigma_or_none(realistic640, ahead, side):
    """A person (common/obstacles.py's Obstacle, drawn by the renderer) standing on a floor edge 2-3.5 m ahead
    hides part of it: the VP is within 3 sigma of the truth, or invalid; never a confident wrong one."""
    floor, cam, ren = realistic640
    params = vp.params_for_camera_model(cam)
    x, y, heading = floor.pose_at("A", 5.0, 0.0, 0.0)
    px, py = floor.corridor("A").to_world(5.0 + ahead, side)
    img = ren.render(x, y, heading, 2, obstacles=[Obstacle("person", px, py, 0.25, 1.75)])
    r = vp.estimate(img, "consensus", params)
    t = vp_truth.true_vp(cam, floor, x, y, heading)
    assert (not r.valid) or abs(r.x_v - t.x) <= 3 * r.sigma, (r.x_v, t.x, r.sigma)


def test_sigma_predicts_the_error_on_rendered_frames():
    """60 frames of hard poses (headings within 14 degrees, offsets within 0.5 m, anywhere along the
    corridors, people in a third of them) at the robot's 192x144: at least 85% of the valid estimates within
    2 sigma of the true VP (the bench's 200 frames: 90% and more) and none more than 5 degrees off."""
    from vnav.bench.vp import rendered_frames

    frames = rendered_frames(192, 144, 60, seed=4, level="realistic")
    cam = cm.CameraModel()
    params = vp.params_for_camera_model(cam)
    z, gross = [], 0
    for img, truth, *_ in frames:
        r = vp.estimate(img, "consensus", params)
        if r.valid:
            z.append(abs(r.x_v - truth[0]) / r.sigma)
            gross += vp.angular_error_deg((r.x_v, r.y_v), truth, cam.s_u, cam.principal_point) > 5
    assert len(z) >= 25
    assert np.mean(np.asarray(z) <= 2) >= 0.85, np.round(sorted(z), 2)
    assert gross == 0


def test_a_robot_camera_s_vp_must_lie_on_its_horizon():
    """The known pitch puts the horizon at row cy - f tan p: an estimate that leaves it is off_horizon, and
    the same frame without the pitch (a photograph) is judged by the verticals' horizon instead."""
    floor, cam, ren = world("plain", 192, 144)
    x, y, heading = floor.pose_at("A", 5.0, 0.0, 0.0)
    img = ren.render(x, y, heading, 0)
    known = vp.params_for_camera_model(cam)
    r = vp.estimate(img, "consensus", known)
    assert r.valid and abs(r.y_v - (cam.principal_point[1] - cam.s_u * math.tan(cam.pitch))) < 2.0
    wrong = vp.estimate(img, "consensus", replace(known, pitch_deg=25.0))  # a horizon 34 px higher
    assert not wrong.valid and wrong.reason in ("off_horizon", "too_few_points", "implausible")


def skirting_world(skirting, floor_level, width=192, height=144, seed=1):
    """The realistic world with every wall given one skirting board ``(height m, grey)`` and every corridor
    one floor grey (a copy of the floor; the renderer unchanged): its polished floor mirrors the boards."""
    features, settings = world_level("realistic", seed)
    fl = default_floor(seed=seed, features=features)
    corridors = [
        replace(c, skirting=(skirting, skirting), look=replace(c.look, floor_level=floor_level)) for c in fl.corridors
    ]
    fl = replace(fl, corridors=corridors, walls=[])
    cam = cm.CameraModel().with_size(width, height)
    return fl, cam, Renderer(fl, cam, settings)


def crossing_errors(fl, cam, ren, name, s, lateral):
    """Each guideline's principal-row crossing minus the true floor edge's (pixels, relative to x_v)."""
    x, y, heading = fl.pose_at(name, s, lateral, 0.0)
    r = vp.estimate(ren.render(x, y, heading, 0), "consensus", vp.params_for_camera_model(cam))
    t = vp_truth.true_vp(cam, fl, x, y, heading)
    truth = true_crossings(cam, fl.corridor(name), lateral) - (t.x - cam.principal_point[0])
    assert r.valid and r.has_delta_x, r.reason
    return np.array(r.crossings) - truth


def test_a_floor_edge_in_pieces_outside_a_tile_seam_is_the_guideline():
    """The office of `vnav bench mission`'s tour 19 (look seed 890274, realistic): in corridor A the right wall
    has a light board (grey 0.88, on a wall of 0.89) over a floor of 0.36; its floor edge is a strong step, but
    the right doors' frames and the board's reflection cut it into pieces shorter than a segment, so the only
    strong segment on that side was a tile seam half a metre inside it (15-30 px at 192x144: 35 cm of offset
    along the whole corridor, at a sigma of 1 px). The edge pixels that point at the VP find the floor edge
    outside it. (The left guideline is its dark board's top, 6-7 px out: that board's floor edge has no step.)"""
    features, settings = world_level("realistic", 890274)
    fl = default_floor(seed=890274, features=features)
    cam = cm.CameraModel().with_size(192, 144)
    ren = Renderer(fl, cam, settings)
    right = [crossing_errors(fl, cam, ren, "A", s, 0.3)[1] for s in (3.0, 5.0, 8.0)]
    assert np.abs(right).max() < 2.0, np.round(right, 1)


@pytest.mark.xfail(strict=True, reason="open (issue 13): a light board on a polished floor, docs/vanishing-point.md")
def test_a_light_skirting_s_reflection_in_a_polished_floor_is_not_the_floor_edge():
    """A light board (0.18 m, grey 0.92) over a floor of 0.36 that mirrors it, six poses along corridor A at
    192x144: every guideline within 2 px of its floor edge. Today 3 of 12 are 4-9 px inside it (the floor edge,
    smeared by the board's reflection next to it, makes short bent supports; before the floor-edge search
    took every line within 4.5 degrees of the VP, 13-29 px inside on some: a tile seam)."""
    fl, cam, ren = skirting_world((0.18, 0.92), 0.36)
    errors = [crossing_errors(fl, cam, ren, "A", s, lat) for s in (5.0, 6.5, 8.0) for lat in (-0.1, 0.1)]
    assert np.abs(errors).max() < 2.0, np.round(errors, 1)


@pytest.mark.xfail(strict=True, reason="open (issue 13): a dark board on a polished floor, docs/vanishing-point.md")
def test_a_faint_dark_skirting_s_floor_edge_is_found_below_its_top():
    """A dark board (0.22 m, grey 0.28) on a floor of 0.36: both guidelines are the boards' tops, 8-9 px out,
    today (the floor next to the wall mirrors the board, so the floor edge has almost no step)."""
    fl, cam, ren = skirting_world((0.22, 0.28), 0.36)
    assert np.abs(crossing_errors(fl, cam, ren, "A", 5.0, -0.1)).max() < 2.0
