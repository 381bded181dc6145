"""The vanishing-point estimators on drawn and rendered corridors: accuracy against eq. (7), delta_x,
distractors, the reasons for invalid results, and whether sigma means what it says."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from vnav.common import camera_model as cm
from vnav.common import vanishing_point as vp


def draw_corridor(
    v=(100.3, 50.7), xl=-40.0, xr=240.0, size=(192, 144), noise=4.0, rng=None, ceiling=True, doors=True, ss=8, blur=0.8
):
    """A corridor drawn with sub-pixel accuracy (supersampled, area-averaged): floor between the lines from
    the VP ``v`` to (xl, bottom) and (xr, bottom), optionally ceiling lines and doors. Pixel centres at
    integers, like the estimators."""
    w, h = size
    big_w, big_h = w * ss, h * ss

    def up(x, y):  # pixel coordinates -> supersampled coordinates
        return ((x + 0.5) * ss - 0.5, (y + 0.5) * ss - 0.5)

    def through(p, q, y):  # the point at row y of the line p-q
        t = (y - p[1]) / (q[1] - p[1])
        return (p[0] + t * (q[0] - p[0]), y)

    img = np.full((big_h, big_w), 170, np.uint8)
    vv = up(*v)
    far = 3 * big_h
    floor = [vv, through(vv, up(xl, h - 1), far), through(vv, up(xr, h - 1), far)]
    polys = [(floor, 70)]
    if ceiling:
        ceil = [vv, through(vv, up(xl, 0), -far), through(vv, up(xr, 0), -far)]
        polys.append((ceil, 215))
    for pts, level in polys:
        cv2.fillPoly(img, [np.round(np.array(pts) * 16).astype(np.int32)], level, cv2.LINE_AA, shift=4)
    if doors:
        # door leaves on the left wall: vertical sides, top edge on a line through the VP (80% of the wall)
        def wall_rows(x):
            f = (x - v[0]) / (xl - v[0])
            y_floor, y_ceil = v[1] + (h - 1 - v[1]) * f, v[1] - v[1] * f
            return y_floor, y_floor + 0.8 * (y_ceil - y_floor)

        for f0 in (0.3, 0.6):
            xa, xb = v[0] + (xl - v[0]) * f0, v[0] + (xl - v[0]) * (f0 + 0.12)
            (fa, ta), (fb, tb) = wall_rows(xa), wall_rows(xb)
            p = np.array([up(xa, fa), up(xb, fb), up(xb, tb), up(xa, ta)])
            cv2.fillPoly(img, [np.round(p * 16).astype(np.int32)], 120, cv2.LINE_AA, shift=4)
    out = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    if blur:
        out = cv2.GaussianBlur(out, (0, 0), blur)
    rng = rng if rng is not None else np.random.default_rng(0)
    out += rng.normal(0.0, noise, out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("mode", vp.MODES)
def test_drawn_corridor_vp_to_a_fraction_of_a_pixel(mode):
    errs = []
    rng = np.random.default_rng(3)
    for _ in range(10):
        v = (rng.uniform(70, 120), rng.uniform(40, 60))
        r = vp.estimate(draw_corridor(v=v, rng=rng), mode)
        assert r.valid, r.reason
        assert r.mode == mode
        errs.append(math.hypot(r.x_v - v[0], r.y_v - v[1]))
    assert np.median(errs) < 0.5


@pytest.mark.parametrize("mode", vp.MODES)
def test_any_image_size_gives_the_same_vp_in_its_own_pixels(mode):
    v = (97.2, 48.4)
    small = vp.estimate(draw_corridor(v=v, noise=2.0), mode)
    s = 640 / 192
    big_img = draw_corridor(
        v=((v[0] + 0.5) * s - 0.5, (v[1] + 0.5) * s - 0.5),
        xl=-40 * s,
        xr=240 * s,
        size=(640, 480),
        noise=2.0,
        ss=3,
        blur=0.8 * s,
    )
    big = vp.estimate(big_img, mode)
    assert small.valid and big.valid, (small.reason, big.reason)
    assert (big.width, big.height) == (640, 480)
    assert abs(big.x_v - ((small.x_v + 0.5) * s - 0.5)) < 2.0
    assert abs(big.y_v - ((small.y_v + 0.5) * s - 0.5)) < 2.0
    # the guidelines are returned in the input's pixels: they pass through the VP
    for g in (big.left, big.right):
        a, b, c = g.line
        assert abs(a * big.x_v + b * big.y_v + c) < 2.0
        assert len(g.points) > 0


def test_colour_input_is_accepted_and_bad_input_is_refused():
    img = draw_corridor()
    r = vp.estimate(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), "paper")
    assert r.valid
    with pytest.raises(ValueError, match="8x8"):
        vp.estimate(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="mode"):
        vp.estimate(img, "nonsense")


@pytest.mark.parametrize("mode", vp.MODES)
def test_blank_image_is_invalid_with_too_few_points(mode):
    r = vp.estimate(np.full((144, 192), 128, np.uint8), mode)
    assert not r.valid and r.reason == "too_few_points"
    fields = r.message_fields()  # a VanishingPoint can always be made from it
    from vnav.common.messages import VanishingPoint

    msg = VanishingPoint.decode(VanishingPoint(**fields).encode())
    assert msg.valid is False and msg.reason == "too_few_points"


def test_vp_far_above_the_image_is_implausible():
    r = vp.estimate(draw_corridor(v=(96.0, -150.0), xl=-20, xr=210, ceiling=False, doors=False), "paper")
    assert not r.valid and r.reason == "implausible"
    assert r.y_v < -100  # it was measured, just not believed


def test_large_sigma_is_refused():
    img = draw_corridor(noise=4.0)
    assert vp.estimate(img, "paper").valid
    strict = vp.VPParams(max_sigma_share=1e-4)
    r = vp.estimate(img, "paper", strict)
    assert not r.valid and r.reason == "sigma_too_large"


def test_delta_x_no_corridor_could_give_is_not_believed():
    """Guidelines whose row crossings lie far to one side (delta_x ~ 0.5 of the width, as an end wall's edge
    taken for a guideline gives): consensus keeps the VP (many lines meet there) but drops the guidelines, so
    the message carries no crossings and no delta_x; paper mode finds too few points on the short side.
    Neither steers the robot with it."""
    img = draw_corridor(v=(40.0, 40.0), xl=-20.0, xr=700.0, ceiling=False, doors=False)
    r = vp.estimate(img, "consensus")
    assert r.extra.get("guidelines_dropped") and not r.has_delta_x and r.delta_x == 0.0, (r.reason, r.delta_x)
    assert r.message_fields()["crossings"] == []
    assert not vp.estimate(img, "paper").valid
    relaxed = vp.VPParams(max_delta_x_share=10.0)
    kept = vp.estimate(img, "consensus", relaxed)
    assert kept.has_delta_x and kept.delta_x > 0.25 * 192  # the check is what drops them
    for mode in vp.MODES:
        assert vp.estimate(draw_corridor(), mode).valid  # a corridor seen from inside still is


def test_a_guideline_with_few_inliers_is_too_few_points():
    img = draw_corridor(noise=4.0)
    assert vp.estimate(img, "paper").valid
    r = vp.estimate(img, "paper", vp.VPParams(min_inliers=10**6))
    assert not r.valid and r.reason == "too_few_points"


def test_near_parallel_support_is_refused():
    # segments that meet inside the image but all within 2 degrees of one direction: no reliable VP
    rng = np.random.default_rng(0)
    v = np.array([96.0, 60.0])
    segs = []
    for k in range(12):
        ang = math.radians(30 + rng.uniform(-1, 1))
        d = np.array([math.cos(ang), math.sin(ang)])
        c = v + d * rng.uniform(20, 60) * (1 if k % 2 else -1)
        segs.append([c[0], c[1], d[0], d[1], 20.0, 1.0, 20.0])
    r = vp.vp_from_segments(np.array(segs), 192, 144)
    assert not r.valid and r.reason == "parallel_lines"


def frontal_segments(fwd=(120.0, 72.0), star=(45.0, 74.0), w=192, h=144):
    """A frontal view as segments (x, y, ux, uy, length, width, strength): a facade's horizontals running to
    the lateral VP (far left, outside the image), three lines into the depth to the forward VP ``fwd``, a
    stronger star of unrelated lines (an awning, a sign) meeting at ``star`` on the horizon, and verticals
    along the image's y axis. The lateral VP is the one a focal length of one width (the uncalibrated prior)
    and the verticals give to ``fwd``: the image of ``vertical x forward``."""
    f = float(w)
    d1 = np.array([fwd[0] - w / 2, fwd[1] - h / 2, f])
    d3 = np.cross([0.0, 1.0, 0.0], d1)
    lat = (f * d3[0] / d3[2] + w / 2, f * d3[1] / d3[2] + h / 2)
    segs = []

    def toward(vp_, q, length):
        d = np.array([vp_[0] - q[0], vp_[1] - q[1]])
        d /= np.hypot(*d)
        segs.append([q[0], q[1], d[0], d[1], length, 1.0, length])

    for k in range(14):
        toward(lat, (40 + 9 * k, 15 + 8 * k), 40.0)
    for q in ((150, 120), (165, 30), (140, 40)):
        toward(fwd, q, 25.0)
    for q in ((10, 40), (80, 30), (90, 120), (10, 125), (60, 140), (30, 10)):
        toward(star, q, 30.0)
    for xq in (10, 50, 90, 130, 170, 185):
        segs.append([xq, 70.0, 0.0, 1.0, 40.0, 1.0, 40.0])
    return np.array(segs), lat


def test_frontal_view_takes_the_forward_vp_whose_lateral_partner_explains_the_facade():
    segs, lat = frontal_segments()
    assert lat[0] < -1000  # the facade's lines meet far outside the image
    r = vp.vp_from_segments(segs, 192, 144)
    assert r.valid, r.reason
    assert r.extra.get("manhattan") is True
    assert abs(r.x_v - 120.0) < 2.0 and abs(r.y_v - 72.0) < 2.0, (r.x_v, r.y_v)
    # without the check the star of unrelated lines wins: the check is what finds the forward VP
    off = vp.vp_from_segments(segs, 192, 144, vp.VPParams(manhattan_ratio=0.0))
    assert math.hypot(off.x_v - 45.0, off.y_v - 74.0) < 2.0
    assert "manhattan" not in off.extra


def test_a_corridor_with_a_strong_forward_vp_keeps_it():
    """The check must not take over where the forward VP is well supported: drawn corridors (no facade)."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        v = (rng.uniform(70, 120), rng.uniform(40, 60))
        r = vp.estimate(draw_corridor(v=v, rng=rng))
        assert r.valid and "manhattan" not in r.extra
        assert math.hypot(r.x_v - v[0], r.y_v - v[1]) < 1.0


# ---------------------------------------------------------------------------------------------
# Rendered frames of the simulated corridor against eq. (7)


@pytest.fixture(scope="module")
def renderer():
    from vnav.common.render import Renderer, RenderSettings
    from vnav.common.world import default_floor

    floor = default_floor()
    return floor, Renderer(floor, cm.CameraModel(), RenderSettings(seed=2))


GRID = [(th, xr) for th in (-0.2, -0.1, 0.0, 0.1, 0.2) for xr in (-0.4, 0.0, 0.4)]


@pytest.mark.parametrize("mode", vp.MODES)
def test_rendered_grid_matches_eq7_and_delta_x(renderer, mode):
    floor, ren = renderer
    cam = ren.cam
    x_err, dx_ratio, signs, known = [], [], [], []
    for k, (th, xr) in enumerate(GRID):
        for s in (2.0, 6.0):
            x, y, heading = floor.pose_at("A", s, xr, th)
            r = vp.estimate(ren.render(x, y, heading, k), mode)
            xv_true = cam.to_pixel(cm.x_v(cam, th), 0.0)[0]
            dx_true = cm.delta_x_at_pose(cam, th, xr)
            x_err.append(abs(r.x_v - float(xv_true)) if r.valid else math.inf)
            if r.valid:
                known.append(r.has_delta_x)
            if abs(dx_true) > 5.0 and r.valid and r.has_delta_x:
                signs.append(np.sign(r.delta_x) == np.sign(dx_true))
                dx_ratio.append(r.delta_x / dx_true)
    assert np.median(x_err) <= 1.0, np.round(x_err, 2)
    assert np.mean(known) >= 0.85  # both guidelines seen in most frames (not near the corridor's end)
    assert np.mean(signs) >= 0.9
    # the guidelines found are the skirting's edges (0.1 m up), so |delta_x| reads up to ~15% high
    assert 0.8 <= np.median(dx_ratio) <= 1.3, np.round(dx_ratio, 2)


def _edges(img):
    p = vp.DEFAULT_PARAMS
    *_, mag, t = vp._gradients(img, p)
    return mag >= t


def test_default_mode_holds_with_30_percent_distractor_edges():
    """Posters and door frames at random angles on the walls (their edges point anywhere) make >= 30%
    of the edge points; the default estimator stays within 2 px at the median."""
    rng = np.random.default_rng(7)
    errs, shares = [], []
    for _ in range(12):
        v = (rng.uniform(75, 115), rng.uniform(40, 60))
        clean = draw_corridor(v=v, rng=rng, noise=3.0)
        img = clean.copy()
        share = 0.0
        while share < 0.3:
            cx, cy = rng.uniform(5, 187), rng.uniform(5, 139)
            w, h, a = rng.uniform(8, 30), rng.uniform(8, 30), rng.uniform(0, 180)
            box = cv2.boxPoints(((cx, cy), (w, h), a))
            cv2.fillPoly(img, [np.round(box * 16).astype(np.int32)], int(rng.integers(0, 255)), cv2.LINE_AA, shift=4)
            e_all = _edges(img)
            distract = e_all & ~cv2.dilate(_edges(clean).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            share = distract.sum() / max(e_all.sum(), 1)
        shares.append(share)
        r = vp.estimate(img)
        errs.append(abs(r.x_v - v[0]) if r.valid else math.inf)
    assert min(shares) >= 0.3
    assert np.median(errs) <= 2.0, np.round(errs, 2)


def test_sigma_is_calibrated_on_noisy_frames():
    """sigma (paper mode: edge localisation propagated through the line fits): the share of frames whose
    x_v error is within 2 sigma lies between 90% and 99% (95% for a Gaussian), over noise levels and
    geometries."""
    rng = np.random.default_rng(11)
    z = []
    for k in range(240):
        v = (rng.uniform(70, 120), rng.uniform(40, 60))
        img = draw_corridor(
            v=v,
            xl=rng.uniform(-80, 20),
            xr=rng.uniform(170, 270),
            noise=(3.0, 8.0, 15.0)[k % 3],
            rng=rng,
            ceiling=False,
            doors=False,
        )
        r = vp.estimate(img, "paper")
        assert r.valid, r.reason
        z.append(abs(r.x_v - v[0]) / r.sigma)
    share = float(np.mean(np.array(z) < 2.0))
    assert 0.90 <= share <= 0.99, share


def test_sigma_grows_with_noise():
    rng = np.random.default_rng(5)
    lo = np.median([vp.estimate(draw_corridor(noise=2.0, rng=rng, ceiling=False), "paper").sigma for _ in range(8)])
    hi = np.median([vp.estimate(draw_corridor(noise=25.0, rng=rng, ceiling=False), "paper").sigma for _ in range(8)])
    assert hi > 1.3 * lo


def test_angular_error_measure():
    assert vp.angular_error_deg((300, 250), (300, 250), 600, (300, 250)) == pytest.approx(0.0, abs=1e-9)
    # a point f * tan(10 deg) to the right of the principal point is 10 degrees off axis
    assert vp.angular_error_deg(
        (300 + 600 * math.tan(math.radians(10)), 250), (300, 250), 600, (300, 250)
    ) == pytest.approx(10.0, abs=1e-6)


def test_a_far_or_missing_vp_still_makes_a_valid_message():
    from vnav.common.messages import VanishingPoint

    r = vp.VPResult(
        valid=False,
        reason="implausible",
        mode="paper",
        width=192,
        height=144,
        cx=96.0,
        cy=72.0,
        x_v=3e9,
        y_v=-float("inf"),
        sigma=float("inf"),
        delta_x=float("nan"),
    )
    msg = VanishingPoint.decode(VanishingPoint(**r.message_fields()).encode())
    assert msg.x_v == 1e6 and msg.y_v == 0.0 and msg.sigma == 1e9 and msg.delta_x == 0.0


# ---------------------------------------------------------------------------------------------
# The paper's equations as functions: the VP as the guidelines' intersection, delta_x from their crossings


def _line(p, q):
    """a x + b y + c = 0 through p and q, (a, b) unit."""
    d = np.subtract(q, p) / math.dist(p, q)
    n = (-d[1], d[0])
    return (n[0], n[1], -(n[0] * p[0] + n[1] * p[1]))


def test_intersect_guidelines_is_the_point_both_lines_pass_through():
    rng = np.random.default_rng(8)
    for _ in range(20):
        v = rng.uniform(-50, 250, 2)
        left, right = _line(v, (rng.uniform(-100, 50), 143.0)), _line(v, (rng.uniform(150, 300), 143.0))
        assert vp.intersect_guidelines(left, right) == pytest.approx(tuple(v), abs=1e-9)
    assert vp.intersect_guidelines(_line((0, 0), (1, 1)), _line((0, 5), (1, 6))) is None  # parallel


@pytest.mark.parametrize("mode", vp.MODES)
def test_the_estimator_reports_the_intersection_and_delta_x_of_its_own_guidelines(mode):
    """The paper mode's VP is intersect_guidelines of its two lines; in both modes delta_x is
    camera_model.delta_x of the lines' principal-row crossings, and the message carries those crossings."""
    from vnav.common.messages import VanishingPoint

    s = 640 / 192  # a reduced image too: the crossings are scaled back with the lines
    for img in (draw_corridor(v=(101.0, 52.0)), draw_corridor(v=(336.0, 173.0), xl=-133, xr=800, size=(640, 480))):
        r = vp.estimate(img, mode)
        assert r.valid and r.has_delta_x, r.reason
        if mode == "paper":
            assert vp.intersect_guidelines(r.left.line, r.right.line) == pytest.approx((r.x_v, r.y_v), abs=1e-6)
        xl, xr = r.left.x_at(r.cy), r.right.x_at(r.cy)
        assert r.delta_x == pytest.approx(cm.delta_x(xl, xr, r.x_v), abs=1e-6 * s)
        assert r.crossings == pytest.approx((xl - r.x_v, xr - r.x_v), abs=1e-6 * s)
        assert sum(r.crossings) / 2 == pytest.approx(r.delta_x, abs=1e-9)
        msg = VanishingPoint.decode(VanishingPoint(**r.message_fields()).encode())
        assert msg.crossings == pytest.approx(list(r.crossings)) and msg.delta_x == pytest.approx(r.delta_x)


def test_without_both_guidelines_there_are_no_crossings():
    r = vp.estimate(np.full((144, 192), 128, np.uint8), "consensus")
    assert r.crossings is None and not r.has_delta_x and r.message_fields()["crossings"] == []


def test_measure_turns_a_frame_into_its_message():
    from vnav.common.messages import Image

    img = Image.from_array(draw_corridor(v=(90.5, 47.0)), stamp_ns=123, seq=9)
    msg = vp.measure(img, "consensus", vp.params_for_hfov(60.0))
    assert (msg.stamp_ns, msg.image_seq) == (123, 9) and msg.valid and abs(msg.x_v - 90.5) < 1.0
    assert (msg.cx, msg.cy) == (96.0, 72.0) and len(msg.crossings) == 2 and msg.proc_ms > 0
    moved = vp.measure(img, "consensus", cx=100.0, cy=70.0)  # the principal point given
    assert (moved.cx, moved.cy) == (100.0, 70.0)
    junk = Image(stamp_ns=5, seq=10, width=192, height=144, encoding="jpeg", data=b"\xff\xd8junk")
    bad = vp.measure(junk, "paper")
    assert not bad.valid and bad.reason == "no_image" and bad.image_seq == 10 and bad.mode == "paper"


def test_params_for_a_field_of_view():
    assert vp.params_for_hfov(None) is vp.DEFAULT_PARAMS
    assert vp.params_for_hfov(90.0).focal_share == pytest.approx(0.5)
    from vnav.common.errors import VnavError

    with pytest.raises(VnavError, match="--hfov-deg 200"):
        vp.params_for_hfov(200.0)


def _segments_through(v, specs):
    """Segments (rows x, y, ux, uy, length) on lines through the point ``v``: each spec (angle deg, distance of
    the centre from v, length), the angle from v (y down)."""
    rows = []
    for ang, dist, length in specs:
        a = math.radians(ang)
        u = (math.cos(a), math.sin(a))
        rows.append([v[0] + dist * u[0], v[1] + dist * u[1], u[0], u[1], length])
    return np.array(rows)


def _sigma_of(segs, p, v):
    inl = np.ones(len(segs), bool)
    mx, my, ux, uy, ln = (np.ascontiguousarray(c) for c in segs.T)
    return vp._propagated_sigma(v[0], v[1], mx, my, ux, uy, ln, inl, p)


def test_the_pieces_of_one_image_line_are_one_measurement_for_sigma():
    """The same edge found twice (both direction partitions find it) or broken into pieces along its line
    carries one line's direction error, not several: sigma (uncalibrated, where a line's direction is
    uncertain by an angle) does not shrink when each line is counted twice; distinct lines do shrink it."""
    v = (100.0, 50.0)
    specs = [(30, 60, 20), (150, 60, 20), (-20, 70, 15), (-160, 70, 15), (45, 90, 12)]
    segs = _segments_through(v, specs)
    p = vp.DEFAULT_PARAMS  # an uncalibrated camera
    once = _sigma_of(segs, p, v)[2]
    twice = _sigma_of(np.vstack([segs, segs + [0.3, 0.2, 0, 0, 0]]), p, v)[2]  # each edge found again
    assert twice == pytest.approx(once, rel=0.05)
    more = _segments_through(v, specs + [(60, 50, 20), (120, 50, 20), (-40, 60, 15), (-140, 60, 15), (135, 90, 12)])
    assert _sigma_of(more, p, v)[2] < 0.85 * once  # lines of other directions are new measurements


def test_a_known_horizon_is_a_measurement_of_the_vp():
    """With the camera's pitch known, the horizon is fused with the lines: two lines that meet 3 px below
    it give a VP pulled towards it (the least-squares point of lines and horizon, which sigma describes) and
    a smaller sigma_y than the lines alone."""
    cam = cm.CameraModel()
    p = vp.params_for_camera_model(cam)
    w, h = cam.width, cam.height
    hx, hy, hb, hvar = vp._known_horizon(vp._known_vertical(p), w, h, p)
    y_h = hb / hy  # the horizon row (no roll)
    v = (96.0, y_h + 3.0)
    segs = _segments_through(v, [(35, 50, 25), (145, 50, 25)])
    x0, y0, sx0, sy0 = _sigma_of(segs, p, v)  # no horizon: p has the pitch but _sigma_of passes none
    assert (x0, y0) == pytest.approx(v)
    mx, my, ux, uy, ln = (np.ascontiguousarray(c) for c in segs.T)
    inl = np.ones(2, bool)
    x1, y1, sx1, sy1 = vp._propagated_sigma(v[0], v[1], mx, my, ux, uy, ln, inl, p, (hx, hy, hb, hvar))
    assert y_h < y1 < v[1] and sy1 < sy0
    assert abs(x1 - v[0]) < 3.0


def test_with_a_known_horizon_the_lines_of_one_wall_fix_the_vp_and_lines_of_different_things_do_not():
    """A known camera, three lines: one wall's floor edge and its skirting's top, 7 degrees apart as seen from
    the VP (issue 13's corridor B: the other wall's floor edge of no contrast), cross the horizon at the
    VP: valid, with a sigma that the horizon's uncertainty over their grazing angle makes a few pixels, and
    no delta_x (one guideline). The same count of lines from different things meeting on the horizon (one
    above it on the other side, one steeper than the floor edge) is no VP."""
    cam = cm.CameraModel().with_size(192, 144)
    p = vp.params_for_camera_model(cam)
    hx, hy, hb, _ = vp._known_horizon(vp._known_vertical(p), 192, 144, p)
    v = (98.0, hb / hy)
    wall = vp.vp_from_segments(_segments_through(v, [(46.9, 85, 20), (39.8, 75, 19), (44.0, 60, 15)]), 192, 144, p)
    assert wall.valid and wall.support == 3 and wall.left is None and wall.right is not None
    assert 1.0 < wall.sigma < 5.0 and abs(wall.x_v - v[0]) < 2 * wall.sigma
    vp._crossings(wall, 72.0)
    assert not wall.has_delta_x
    for specs in ([(46.9, 85, 20), (-100.0, 25, 20), (39.8, 75, 19)], [(46.9, 85, 20), (82.0, 30, 20), (39.8, 75, 19)]):
        r = vp.vp_from_segments(_segments_through(v, specs), 192, 144, p)
        assert not r.valid and r.reason == "too_few_points", specs


def test_one_wall_s_lines_are_off_the_horizon_only_beyond_their_own_uncertainty():
    """The 2-degree horizon gate tests the lines' own crossing. One wall's near-parallel lines fix it well
    across them and hardly along them: a crossing 4 degrees below the horizon is within 2 of its own sigmas
    of it, so the VP is valid (on the horizon, where the lines cross it); lines of both walls meeting there
    fix their crossing, and it is off the horizon."""
    cam = cm.CameraModel().with_size(192, 144)
    p = vp.params_for_camera_model(cam)
    hx, hy, hb, _ = vp._known_horizon(vp._known_vertical(p), 192, 144, p)
    v = (98.0, hb / hy + p.focal_share * 192 * math.tan(math.radians(4.0)))
    wall = vp.vp_from_segments(_segments_through(v, [(46.9, 85, 20), (39.8, 75, 19), (44.0, 60, 15)]), 192, 144, p)
    assert wall.valid and abs(wall.y_v - hb / hy) < 1.0
    both = vp.vp_from_segments(_segments_through(v, [(46.9, 85, 20), (39.8, 75, 19), (140.0, 70, 20)]), 192, 144, p)
    assert not both.valid and both.reason == "off_horizon"
    strict = vp.vp_from_segments(
        _segments_through(v, [(46.9, 85, 20), (39.8, 75, 19), (44.0, 60, 15)]),
        192,
        144,
        replace(p, horizon_gate_sigmas=0.0),
    )
    assert not strict.valid and strict.reason == "off_horizon"
