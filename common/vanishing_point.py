"""The corridor vanishing point (VP) and its uncertainty, from one grayscale image. Pure: arrays in, numbers out.

Two estimators share one result type (``VPResult``):

``paper`` (section 2 of Vassallo, Schneebeli and Santos-Victor, step by step)
    1. Sobel gradients ``gx, gy`` (3x3).
    2. Keep points whose gradient is strong and has a significant horizontal *and* vertical component
       (diagonal edges: each component at least ``diag_ratio`` of ``|gx| + |gy|``).
    3. Split them by the sign of the gradient orientation, ``gx*gy > 0`` or ``< 0``: with y down, the left
       guideline (rising from the lower left to the VP) has its gradient along +-(1, 1), the right one along
       +-(1, -1). One set per guideline.
    4. Erode each set with a 3x3 diagonal mask along its guideline's direction: isolated points and edges
       of other directions go, the thick edge band of a guideline survives.
    5. Fit a line to each set by RANSAC (pairs of points, inliers within ``inlier_px``), refit by total
       least squares on the inliers, then localise the edge: see "Uncertainty" below.
    6. Intersect the two lines (``intersect_guidelines``).

``consensus`` (for real scenes, where doors, lockers, lights and posters make diagonal edges too)
    Line supports: edge pixels grouped into connected regions of similar gradient direction (45-degree
    polarity-aware bins, two partitions offset by half a bin, so no line lies on a bin boundary in both);
    each region's first and second moments give a segment (centre, direction, length, width); only long,
    thin regions are kept. Near-horizontal and near-vertical segments are left out (the two other
    Manhattan directions of a forward-looking camera). The VP is found by RANSAC over intersections of
    length-weighted pairs of segments, restricted to the image (the plausible region of a forward VP), and
    scored by the support of segments pointing at it within ``angle_tol_deg``, summed as ``sqrt`` over
    orientation bins, so a bundle of near-parallel lines (a far VP seen at a grazing angle) cannot outvote
    a star of lines from many directions; hypotheses near the horizon that the image's verticals define are
    preferred, and the best ``rerank`` are re-ranked by the gradient of the diagonal edge pixels whose
    edges point at them (docs/vanishing-point.md). The winner is refined by iterated weighted least squares, each
    segment's line weighted by ``length^2 / distance^2`` (its angular precision seen from the VP). The two
    guidelines are then the strongest directions through the VP below it, on its left and on its right.
    Manhattan check (frontal views: a facade, a lobby, where few lines run into the depth): with the
    verticals known, every forward VP on the horizon has a lateral partner, the image of ``vertical x
    forward``; a one-dimensional vote over the horizon's azimuth modulo 90 degrees (each segment's line,
    turned by +-``manhattan_tol_deg``, covers an interval) finds the pair that explains the most
    non-vertical segments, and it replaces the winner when it explains ``manhattan_ratio`` times what the
    winner and its own partner do.

Uncertainty (``sigma``: the 1-sigma error of ``x_v``, pixels), paper mode
    Each line's inlier pixels are projected on the fitted line: ``t`` along it, ``r`` across it. They are
    grouped in bins of ``bin_px`` along ``t``; the gradient-weighted mean ``r_k`` of a bin is one edge
    localisation (the centroid of the edge's gradient profile), independent of its neighbours. A straight
    line ``r = alpha + beta (t - t_c)`` fitted to the ``n`` localisations (``t_c`` their mean) corrects the
    line and gives, from its residuals, the localisation error ``sigma_e^2 = sum e_k^2 / (n - 2)`` and
    ``var(alpha) = sigma_e^2 / n``, ``var(beta) = sigma_e^2 / S_tt``, ``S_tt = sum (t_k - t_c)^2``,
    uncorrelated. Line ``i`` is ``a_i . v = b_i`` with ``a_i = n_i - beta_i u_i`` (``n_i``, ``u_i`` its normal
    and direction). Differentiating ``A v = b`` at the VP ``v``: ``dv/d alpha_i = A^-1 e_i`` and
    ``dv/d beta_i = A^-1 e_i s_i`` with ``s_i = u_i . (v - c_i)``, the distance along line ``i`` from its
    centre to the VP. So ``Cov(v) = sum_i g_i g_i^T sigma_e,i^2 (1/n_i + s_i^2 / S_tt,i)``, ``g_i = A^-1 e_i``:
    the lateral uncertainty of each line where it reaches the VP, magnified by ``1/sin`` of the angle
    between the lines. ``sigma = sqrt(Cov_xx)``. Consensus mode propagates each supporting line's fit the same
    way (``_propagated_sigma``): the pieces of one image line are one measurement, a known horizon is one more,
    and the covariance is scaled by the lines' disagreement (docs/vanishing-point.md, "Uncertainty").

The consensus mode's per-pixel and per-segment loops are compiled (common/vp_kernels.py); this module is
their order and the decisions between them.

Coordinates: pixels of the input image, origin at the top-left pixel's centre, x right, y down. Images
wider than ``work_width`` are first reduced by a power of two (area averaging); results are scaled back.
``crossings`` are the two guidelines' crossings of the principal row ``cy`` relative to ``x_v``; ``delta_x``
is their mean (``camera_model.delta_x``). Invalid results say why (``VP_REASONS`` of common/messages.py).
``measure`` turns an Image message into a VanishingPoint message (the vp process's step).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from vnav.common import camera_model as cm
from vnav.common import vp_kernels
from vnav.common.errors import VnavError
from vnav.common.messages import DecodeError, Image, VanishingPoint

MODES = ("consensus", "paper")
DEFAULT_MODE = "consensus"  # chosen by measurement: docs/vanishing-point.md

_DIAG = np.eye(3, dtype=np.uint8)  # "\" : the right guideline's direction (1, 1), y down
_ANTI = np.ascontiguousarray(np.fliplr(_DIAG))  # "/" : the left guideline's direction (1, -1)
# A fixed table of uniform numbers: RANSAC draws are deterministic and cost nothing to make.
_U = np.random.default_rng(20260101).random(8192)


@dataclass(frozen=True)
class VPParams:
    work_width: int = 320  # wider images are reduced by a power of two to at most this width
    edge_share: float = 0.12  # the strongest share of pixels counts as edges
    edge_min: int = 6  # ... but never a gradient below this (|gx|+|gy| of the 3x3 Sobel, / 8)
    # paper mode
    diag_ratio: float = 0.2  # each gradient component at least this share of |gx|+|gy|
    ransac_iters: int = 64
    ransac_points: int = 400  # hypotheses are scored on at most this many points of a set
    inlier_px: float = 1.5
    min_points: int = 20
    bin_px: float = 2.0  # edge localisations: one per bin of this length along the line
    # consensus mode
    seg_min_len: float = 8.0  # px at the working resolution
    seg_max_width: float = 6.0  # a strong edge's band is wide at a low threshold
    seg_min_elongation: float = 4.0  # length / width: bent or merged regions are wider
    axis_excl_deg: float = 3.0  # segments this close to horizontal or vertical are left out
    angle_tol_deg: float = 1.5
    hypotheses: int = 200  # length-weighted random pairs of segments
    top_pairs: int = 24  # ... and all pairs of the longest this many
    min_pair_angle_deg: float = 5.0  # hypotheses only from pairs of segments at least this far from parallel
    score_segments: int = 120  # hypotheses are scored on the longest this many segments
    rerank: int = 16  # the best this many hypotheses are re-ranked by their edge pixels (0: off)
    rerank_pixels: int = 1500
    rerank_margin: float = 0.7  # re-rank only if one more than rerank_near_px from the best scores this share
    rerank_near_px: float = 3.0
    pixel_tol_deg: float = 4.0
    orient_bins: int = 12
    min_segments: int = 4
    focal_share: float = 1.0  # focal length prior (times the width) for the horizon test; no calibration
    vertical_deg: float = 20.0  # segments this close to the image vertical are taken as scene verticals
    horizon_tol_deg: float = 3.0  # prior: the forward VP lies within this of the horizon of the verticals
    horizon_keep: float = 0.5  # ... unless the best VP off it has more than 1/this times the support
    # Manhattan check: the best forward VP on the horizon, scored with its lateral partner (module doc),
    # replaces the winner if it explains this many times the winner's (0: off)
    manhattan_ratio: float = 2.0
    manhattan_tol_deg: float = 1.0
    manhattan_step_deg: float = 0.5
    # validity
    min_angle_deg: float = 4.0  # guidelines closer to parallel than this: parallel_lines
    region_margin: float = 0.25  # the VP must lie in the image enlarged by this share of its size
    max_sigma_share: float = 0.03  # paper mode: sigma above this share of the width: sigma_too_large
    # consensus mode: sigma above this angle (at the focal length) is sigma_too_large: its 2-sigma bound
    # would reach the 5 degrees of a gross error, so the estimate says nothing a controller could use
    max_sigma_deg: float = 2.5
    # A guideline needs this many inliers; with fewer, one "guideline" is another edge (near a corridor's
    # end wall) and its row crossing, so delta_x, is meaningless: too_few_points.
    min_inliers: int = 12
    # |delta_x| above this share of the width is no corridor seen from inside it (the closed forms give
    # under 0.15 for any offset that fits in a corridor): implausible.
    max_delta_x_share: float = 0.25
    # systematic floors (working pixels) added in quadrature: what edge noise does not explain (module doc)
    sigma_floor_paper: float = 0.08
    sigma_floor_consensus: float = 0.25
    # An uncalibrated camera (a photograph: focal length, principal point and lens distortion unknown)
    # bends every line a little: each supporting line's direction is uncertain by this angle, where the
    # pitch is not known (docs/vanishing-point.md: how it was chosen, leave-one-out).
    sigma_uncalibrated_deg: float = 0.75
    seg_sigma_px: float = 0.5  # edge localisation noise of a segment's pixels (working pixels), for sigma
    # supports this close (working px, across, at the farther one) in direction from the VP are pieces of one
    # image line for sigma: half the widest edge band a support may have (seg_max_width)
    same_line_px: float = 3.0
    # The camera's mounting, when known (a robot's camera; None for a photograph): the horizon row and the
    # verticals' VP follow from the pitch, so the forward VP must lie on that horizon (within
    # horizon_known_tol_deg: what the pitch calibration and the robot's rocking leave) and lines that point
    # at the verticals' VP (door frames, pillars, tilted by the pitch) take no part. The height turns a
    # guideline's slope into a distance, for the floor-edge rule (_floor_edges).
    pitch_deg: float | None = None
    cam_height: float | None = None
    horizon_known_tol_deg: float = 2.0
    # ... and as a measurement of the VP (one sigma; half that gate, as the Manhattan check takes its prior)
    horizon_sigma_deg: float = 1.0
    # ... and lines of one wall (near-parallel from the VP: their own crossing is ill-defined along them) are
    # off that horizon only beyond the gate plus this many of their crossing's own sigmas across it
    horizon_gate_sigmas: float = 2.0
    vertical_known_tol_deg: float = 2.0
    skirting_max_m: float = 0.3  # the highest a skirting board or a wall's lowest stripe is (floor-edge rule)
    # floor edges that put the walls closer together than this are no corridor's (a door's edge and a wall's,
    # a corner): with the camera's height known, their crossings give the width
    min_corridor_m: float = 0.8
    # ... and a floor edge further from the camera than this is no corridor's either (a line near the horizon:
    # a wall's line at about the camera's height); bounds the search for a floor edge in pieces (_floor_edges)
    max_corridor_m: float = 4.0


DEFAULT_PARAMS = VPParams()


def params_for_hfov(hfov_deg: float | None) -> VPParams:
    """Estimator parameters for a camera of known field of view (None: the uncalibrated prior f = width)."""
    return params_for_camera(hfov_deg)


def params_for_camera(
    hfov_deg: float | None, pitch_deg: float | None = None, cam_height: float | None = None
) -> VPParams:
    """Estimator parameters for what is known of the camera: its field of view (None: the prior f = width),
    its pitch and its height above the floor (None: unknown, as for a photograph). The estimator and its
    thresholds are the same; a known camera only replaces priors by facts."""
    if hfov_deg is None and pitch_deg is None and cam_height is None:
        return DEFAULT_PARAMS
    kw: dict = {}
    if hfov_deg is not None:
        if not (5.0 <= hfov_deg <= 150.0):
            raise VnavError(f"--hfov-deg {hfov_deg}: use 5..150 degrees")
        kw["focal_share"] = 0.5 / math.tan(math.radians(hfov_deg) / 2)
    if pitch_deg is not None:
        if not (-45.0 <= pitch_deg <= 60.0):
            raise VnavError(f"--pitch-deg {pitch_deg}: use -45..60 degrees")
        kw["pitch_deg"] = float(pitch_deg)
    if cam_height is not None:
        if not (0.05 <= cam_height <= 5.0):
            raise VnavError(f"--cam-height {cam_height}: use 0.05..5 m")
        kw["cam_height"] = float(cam_height)
    return replace(DEFAULT_PARAMS, **kw)


def params_for_camera_model(cam) -> VPParams:
    """Parameters for a ``camera_model.CameraModel`` (a robot's camera: field of view, pitch and height known)."""
    return params_for_camera(cam.hfov_deg, cam.pitch_deg, cam.cam_height)


@dataclass
class GuideLine:
    """A guideline ``a x + b y + c = 0`` (``(a, b)`` unit), its inlier points (N, 2) and its edge noise."""

    line: np.ndarray
    points: np.ndarray
    sigma_e: float = 0.0

    def x_at(self, y: float) -> float:
        a, b, c = self.line
        return float(-(b * y + c) / a) if abs(a) > 1e-12 else math.nan


@dataclass
class VPResult:
    valid: bool
    reason: str
    mode: str
    width: int
    height: int
    cx: float
    cy: float
    x_v: float = math.nan
    y_v: float = math.nan
    sigma: float = math.inf  # 1-sigma of x_v, pixels
    sigma_y: float = math.inf
    delta_x: float = 0.0
    left: GuideLine | None = None
    right: GuideLine | None = None
    support: int = 0  # points (paper) or segments (consensus) behind the estimate
    # (left, right): each guideline's crossing of the principal row minus x_v, pixels; None without both
    # lines (then delta_x is 0: no lateral information)
    crossings: tuple[float, float] | None = None
    extra: dict = field(default_factory=dict)

    @property
    def has_delta_x(self) -> bool:
        return self.crossings is not None

    def message_fields(self) -> dict:
        """The fields of a ``VanishingPoint`` message (finite numbers only)."""

        def fin(v, default=0.0, lim=1e6):  # the message's ranges: a far intersection is clamped, not lost
            return max(-lim, min(lim, float(v))) if v is not None and math.isfinite(v) else default

        def line(g):
            return [float(x) for x in g.line] if g is not None else [0.0, 0.0, 0.0]

        return dict(
            width=self.width,
            height=self.height,
            cx=self.cx,
            cy=self.cy,
            x_v=fin(self.x_v),
            y_v=fin(self.y_v),
            sigma=fin(self.sigma, 1e9, 1e9),
            delta_x=fin(self.delta_x),
            crossings=[] if self.crossings is None else [fin(c) for c in self.crossings],
            line_left=line(self.left),
            line_right=line(self.right),
            inliers_left=0 if self.left is None else len(self.left.points),
            inliers_right=0 if self.right is None else len(self.right.points),
            valid=self.valid,
            reason=self.reason,
            mode=self.mode,
        )


def estimate(
    img: np.ndarray,
    mode: str = DEFAULT_MODE,
    params: VPParams = DEFAULT_PARAMS,
    principal: tuple[float, float] | None = None,
) -> VPResult:
    """The VP of a grayscale (H, W) uint8 image (colour is converted). ``principal`` defaults to (W/2, H/2)."""
    if mode not in MODES:
        raise ValueError(f"unknown vanishing-point mode {mode!r} (use one of {', '.join(MODES)})")
    img = as_gray(img)
    h, w = img.shape
    cx, cy = principal if principal is not None else (w / 2.0, h / 2.0)
    s = 1
    while w // (2 * s) >= params.work_width and h // (2 * s) >= 8:
        s *= 2
    g = img if s == 1 else cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)
    # working pixel centre i is at input coordinate s*i + (s-1)/2
    off = (s - 1) / 2.0
    wcx, wcy = (cx - off) / s, (cy - off) / s
    fn = _paper if mode == "paper" else _consensus
    r = fn(g, params, wcx, wcy)
    r.mode, r.width, r.height, r.cx, r.cy = mode, w, h, float(cx), float(cy)
    if s != 1:
        _rescale(r, s, off)
    return r


def measure(
    image: Image, mode: str, params: VPParams = DEFAULT_PARAMS, cx: float | None = None, cy: float | None = None
) -> VanishingPoint:
    """One frame -> one VanishingPoint message, invalid with a reason when the frame is unusable (the vp
    process's step). ``cx, cy``: the principal point in pixels of this frame (None: its centre)."""
    t0 = time.perf_counter()
    principal = (image.width / 2.0 if cx is None else cx, image.height / 2.0 if cy is None else cy)
    try:
        fields = estimate(image.array(), mode, params, principal).message_fields()
    except (DecodeError, ValueError):
        fields = dict(
            width=image.width,
            height=image.height,
            cx=principal[0],
            cy=principal[1],
            valid=False,
            reason="no_image",
            mode=mode,
        )
    ms = (time.perf_counter() - t0) * 1e3
    return VanishingPoint(stamp_ns=image.stamp_ns, image_seq=image.seq, proc_ms=ms, **fields)


def as_gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or img.shape[0] < 8 or img.shape[1] < 8:
        raise ValueError(f"expected a grayscale image of at least 8x8, got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _rescale(r: VPResult, s: int, off: float) -> None:
    r.x_v, r.y_v = r.x_v * s + off, r.y_v * s + off
    r.sigma, r.sigma_y, r.delta_x = r.sigma * s, r.sigma_y * s, r.delta_x * s
    if r.crossings is not None:
        r.crossings = (r.crossings[0] * s, r.crossings[1] * s)
    for g in (r.left, r.right):
        if g is not None:
            a, b, c = g.line
            # a(x'-off)/s + b(y'-off)/s + c = 0  ->  a x' + b y' + (c s - off (a + b)) = 0
            g.line = np.array([a, b, c * s - off * (a + b)])
            g.points = g.points * s + off
            g.sigma_e *= s


# ---------------------------------------------------------------------------------------------
# Shared steps


def _gradients(g: np.ndarray, p: VPParams):
    """Sobel gradients, the L1 magnitude (/8, uint8) and the edge threshold (strongest ``edge_share``)."""
    gx, gy = cv2.spatialGradient(g)
    ax = cv2.convertScaleAbs(gx, alpha=0.125)
    ay = cv2.convertScaleAbs(gy, alpha=0.125)
    mag = cv2.add(ax, ay)
    hist = cv2.calcHist([mag], [0], None, [256], [0, 256]).ravel()
    tail = np.cumsum(hist[::-1])[::-1]  # tail[t]: pixels with magnitude >= t
    over = tail <= p.edge_share * mag.size
    t = int(np.argmax(over)) if over.any() else 255
    return gx, gy, ax, ay, mag, max(p.edge_min, t)


def _invalid(reason: str, **kw) -> VPResult:
    return VPResult(valid=False, reason=reason, mode="", width=0, height=0, cx=0.0, cy=0.0, **kw)


def _check(r: VPResult, gw: int, gh: int, p: VPParams, sin_angle: float) -> VPResult:
    """Validity of an estimate at the working resolution."""
    if sin_angle < math.sin(math.radians(p.min_angle_deg)) or not math.isfinite(r.x_v):
        r.valid, r.reason = False, "parallel_lines"
        return r
    mx, my = p.region_margin * gw, p.region_margin * gh
    if not (-mx <= r.x_v <= gw - 1 + mx and -my <= r.y_v <= gh - 1 + my):
        r.valid, r.reason = False, "implausible"
        return r
    limit = (
        p.max_sigma_share * gw if r.mode == "paper" else p.focal_share * gw * math.tan(math.radians(p.max_sigma_deg))
    )
    if not (r.sigma <= limit):
        r.valid, r.reason = False, "sigma_too_large"
        return r
    r.valid, r.reason = True, "ok"
    return r


def intersect_guidelines(left, right) -> tuple[float, float] | None:
    """The vanishing point: where the guidelines ``a x + b y + c = 0`` (``(a, b)`` unit) meet; None if parallel."""
    (a0, b0, c0), (a1, b1, c1) = left, right
    det = a0 * b1 - b0 * a1  # the sine of the angle between the lines
    if abs(det) < 1e-12:
        return None
    return (-c0 * b1 + c1 * b0) / det, (-c1 * a0 + c0 * a1) / det  # eq. (7): the VP, both lines' common point


def _crossings(r: VPResult, cy: float) -> float:
    """Sets ``r.crossings`` (each line's crossing of row ``cy`` minus x_v) and returns delta_x; 0 (and
    crossings None) without both lines."""
    r.crossings = None
    if r.left is None or r.right is None:
        return 0.0
    xl, xr = r.left.x_at(cy), r.right.x_at(cy)
    if not (math.isfinite(xl) and math.isfinite(xr)):
        return 0.0
    r.crossings = (xl - r.x_v, xr - r.x_v)
    return cm.delta_x(xl, xr, r.x_v)


# ---------------------------------------------------------------------------------------------
# Paper mode


def _paper_lines(g: np.ndarray, p: VPParams):
    """Steps 1-5 of the paper mode: the two guideline fits (None where a set is too small), mag, counts."""
    gx, gy, ax, ay, mag, t = _gradients(g, p)
    strong = cv2.compare(mag, t, cv2.CMP_GE)
    rmin = cv2.convertScaleAbs(mag, alpha=p.diag_ratio)
    diag = cv2.bitwise_and(cv2.compare(ax, rmin, cv2.CMP_GE), cv2.compare(ay, rmin, cv2.CMP_GE))
    cand = cv2.bitwise_and(strong, diag)
    same = cv2.compare(cv2.bitwise_xor(gx, gy), 0, cv2.CMP_GE)  # gx*gy >= 0: equal sign bits
    left = cv2.erode(cv2.bitwise_and(cand, same), _ANTI)
    right = cv2.erode(cv2.bitwise_and(cand, cv2.bitwise_not(same)), _DIAG)
    fits, counts = [], []
    for k, m in enumerate((left, right)):
        pts = cv2.findNonZero(m)
        counts.append(0 if pts is None else len(pts))
        if pts is None or len(pts) < p.min_points:
            fits.append(None)
            continue
        pts = pts.reshape(-1, 2)
        x = pts[:, 0].astype(np.float64)
        y = pts[:, 1].astype(np.float64)
        w = mag.ravel().take(pts[:, 1] * mag.shape[1] + pts[:, 0]).astype(np.float64)
        fits.append(_ransac_line(x, y, w, p, k * 2 * p.ransac_iters))
    return fits, counts


def _paper(g: np.ndarray, p: VPParams, cx: float, cy: float) -> VPResult:
    fits, counts = _paper_lines(g, p)
    for fit, n in zip(fits, counts, strict=True):
        if fit is None:
            return _invalid("too_few_points", support=n)
    lines = fits
    (l1, c1, u1, var1, in1, se1), (l2, c2, u2, var2, in2, se2) = lines
    r = VPResult(
        valid=False,
        reason="parallel_lines",
        mode="paper",
        width=0,
        height=0,
        cx=cx,
        cy=cy,
        left=GuideLine(l1, in1, se1),
        right=GuideLine(l2, in2, se2),
        support=len(in1) + len(in2),
    )
    vp = intersect_guidelines(l1, l2)
    if vp is None:
        return r
    vx, vy = vp
    r.x_v, r.y_v = float(vx), float(vy)
    # its covariance (module doc): A v = b with rows a_i = normal_i
    a00, a01, a10, a11 = l1[0], l1[1], l2[0], l2[1]
    det = a00 * a11 - a01 * a10
    sin_angle = abs(det)
    # g_i = A^-1 e_i: columns of the inverse
    g1 = (a11 / det, -a10 / det)
    g2 = (-a01 / det, a00 / det)
    cxx = cyy = 0.0
    for (gx_, gy_), c0, u, (va, vb) in ((g1, c1, u1, var1), (g2, c2, u2, var2)):
        s_along = u[0] * (vx - c0[0]) + u[1] * (vy - c0[1])
        lat = va + s_along * s_along * vb
        cxx += gx_ * gx_ * lat
        cyy += gy_ * gy_ * lat
    f2 = p.sigma_floor_paper**2
    r.sigma, r.sigma_y = math.sqrt(cxx + f2), math.sqrt(cyy + f2)
    r.delta_x = _crossings(r, cy)
    if min(len(in1), len(in2)) < p.min_inliers:
        r.reason = "too_few_points"
        return r
    return _check_delta_x(_check(r, g.shape[1], g.shape[0], p, sin_angle), g.shape[1], p)


def _check_delta_x(r: VPResult, gw: int, p: VPParams) -> VPResult:
    """A valid VP whose delta_x no corridor could give is implausible (see VPParams.max_delta_x_share)."""
    if r.valid and r.has_delta_x and abs(r.delta_x) > p.max_delta_x_share * gw:
        r.valid, r.reason = False, "implausible"
    return r


def _tls(x: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Weighted total least squares: centre (cx, cy) and direction angle."""
    sw = float(w.sum())
    cx, cy = float(w @ x) / sw, float(w @ y) / sw
    dx, dy = x - cx, y - cy
    wdx = w * dx
    sxx, sxy, syy = float(wdx @ dx), float(wdx @ dy), float((w * dy) @ dy)
    return cx, cy, 0.5 * math.atan2(2 * sxy, sxx - syy)


def _ransac_line(x: np.ndarray, y: np.ndarray, w: np.ndarray, p: VPParams, u0: int):
    """RANSAC line, TLS refit, then edge localisation per bin along the line (see the module doc).

    Returns (line (a, b, c), centre, direction, (var_alpha, var_beta), inlier points (N, 2), sigma_e)."""
    n = len(x)
    k = p.ransac_iters
    i = (_U[u0 : u0 + k] * n).astype(np.intp)
    j = (_U[u0 + k : u0 + 2 * k] * n).astype(np.intp)
    dx, dy = x[j] - x[i], y[j] - y[i]
    norm = np.sqrt(dx * dx + dy * dy)
    ok = norm > 3.0
    if not ok.any():
        return None
    i, dx, dy, norm = i[ok], dx[ok], dy[ok], norm[ok]
    hnx, hny = -dy / norm, dx / norm
    hc = -(hnx * x[i] + hny * y[i])
    step = max(1, n // p.ransac_points)
    f32 = np.float32
    res = x[::step].astype(f32)[:, None] * hnx.astype(f32)  # (points, hypotheses), float32, in place
    res += y[::step].astype(f32)[:, None] * hny.astype(f32)
    res += hc.astype(f32)
    np.abs(res, out=res)
    b = int(np.argmax(np.count_nonzero(res < f32(p.inlier_px), axis=0)))
    nx_, ny_, c_ = float(hnx[b]), float(hny[b]), float(hc[b])
    inl = np.abs(x * nx_ + y * ny_ + c_) < p.inlier_px
    for _ in range(2):
        if inl.sum() < p.min_points:
            return None
        cx, cy, th = _tls(x[inl], y[inl], w[inl])
        nx_, ny_ = -math.sin(th), math.cos(th)
        inl = np.abs((x - cx) * nx_ + (y - cy) * ny_) < p.inlier_px
    if inl.sum() < p.min_points:
        return None
    xi, yi, wi = x[inl], y[inl], w[inl]
    cx, cy, th = _tls(xi, yi, wi)
    ux, uy = math.cos(th), math.sin(th)
    t = (xi - cx) * ux + (yi - cy) * uy
    r = (xi - cx) * -uy + (yi - cy) * ux
    # one edge localisation per bin along the line: the gradient-weighted mean offset across it
    kb = ((t - t.min()) * (1.0 / p.bin_px)).astype(np.intp)
    nbins = int(kb.max()) + 1
    sw = np.bincount(kb, wi, nbins)
    has = sw > 0
    swh = sw[has]
    tk = np.bincount(kb, wi * t, nbins)[has] / swh
    rk = np.bincount(kb, wi * r, nbins)[has] / swh
    m = len(tk)
    if m < 4:
        return None
    tc = float(tk.mean())
    dt = tk - tc
    stt = float(dt @ dt)
    if stt <= 0:
        return None
    beta = float(dt @ rk) / stt
    alpha = float(rk.mean())
    e = rk - alpha - beta * dt
    sigma_e = math.sqrt(float(e @ e) / (m - 2))
    # corrected line: through centre + tc u + alpha n, direction u + beta n
    nx0, ny0 = -uy, ux
    c0 = np.array([cx + tc * ux + alpha * nx0, cy + tc * uy + alpha * ny0])
    u2 = np.array([ux + beta * nx0, uy + beta * ny0])
    u2 /= math.hypot(u2[0], u2[1])
    n2 = (-u2[1], u2[0])
    line = np.array([n2[0], n2[1], -(n2[0] * c0[0] + n2[1] * c0[1])])
    var = (sigma_e**2 / m, sigma_e**2 / stt)
    return line, c0, u2, var, np.stack([xi, yi], 1), sigma_e


# ---------------------------------------------------------------------------------------------
# Consensus mode


def line_supports(g: np.ndarray, p: VPParams = DEFAULT_PARAMS, pixels: list | None = None) -> np.ndarray:
    """Line supports of a grayscale image: rows (x, y, ux, uy, length, width, strength), working pixels.

    Edge pixels are binned by gradient direction (8 bins of 45 degrees, polarity kept), once with bins
    starting at 0 and once shifted by half a bin, so no line lies on a bin boundary in both. In each
    partition a pixel is kept only if none of its 8 neighbours is an edge pixel of another bin, so
    8-connected regions of kept pixels are regions of one bin. Each region's gradient-weighted moments give
    its centre, direction, length sqrt(12 l1) and width sqrt(12 l2) (the loops: common/vp_kernels.py)."""
    h, w = g.shape
    gx, gy = cv2.spatialGradient(g)
    xs, ys, ex, ey, mg = vp_kernels.edge_pixels(gx, gy, p.edge_share, p.edge_min)
    if pixels is not None:  # the edge pixels themselves, for the consensus mode's pixel check
        pixels.append((xs, ys, ex, ey, mg))
    if len(xs) == 0:
        return np.zeros((0, 7))
    return vp_kernels.line_segments(xs, ys, ex, ey, mg, h, w, p.seg_min_len, p.seg_max_width, p.seg_min_elongation)


def _consensus(g: np.ndarray, p: VPParams, cx: float, cy: float) -> VPResult:
    h, w = g.shape
    pixels: list = []
    segs = line_supports(g, p, pixels)
    r = vp_from_segments(segs, w, h, p, pixels[0] if pixels and p.rerank > 1 else None)
    r.cx, r.cy = cx, cy
    if r.valid or r.reason in ("sigma_too_large", "implausible"):
        r.delta_x = _crossings(r, cy)
    narrow = r.valid and r.has_delta_x and _floor_width(r, w, p) < p.min_corridor_m
    if narrow and r.support < p.min_segments:
        r.valid, r.reason = False, "implausible"  # two or three lines that are no corridor's floor edges
        return r
    if r.valid and r.has_delta_x and (narrow or abs(r.delta_x) > p.max_delta_x_share * w):
        # the VP stands (many lines meet there) but one guideline is something else (an open door's floor,
        # a person): no lateral information from this frame rather than none at all
        r.crossings, r.delta_x = None, 0.0
        r.extra["guidelines_dropped"] = True
    return r


def vp_from_segments(segs: np.ndarray, w: int, h: int, p: VPParams = DEFAULT_PARAMS, pixels=None) -> VPResult:
    """Consensus VP from segments (rows x, y, ux, uy, length[, width, strength]) of a w x h image;
    ``pixels`` (x, y, gx, gy, magnitude of the edge pixels) re-ranks the best hypotheses. The loops are in
    common/vp_kernels.py; this function is their order and the decisions between them."""
    segs = np.asarray(segs, float)
    if segs.ndim != 2 or len(segs) == 0:
        return _invalid("too_few_points", support=0)
    if segs.shape[1] < 7:  # no strength column: strength = length
        segs = np.column_stack([segs[:, :5], np.zeros(len(segs)), segs[:, 4]])
    cols = np.ascontiguousarray(segs.T)  # (7, n): each column of the segments contiguous, for the kernels
    q = _sines(p)
    known = p.pitch_deg is not None
    vert = _known_vertical(p) if known else _vertical_direction(cols, w, h, p)
    sel = vp_kernels.oblique_columns(cols, q.axis_excl)
    if known:  # lines to the verticals' VP (door frames, tilted by the pitch) are no corridor lines
        sel = sel[:, ~_pointing_at_vertical(sel, vert, w, h, p.focal_share * w, q.vertical_known)]
    mx, my, ux, uy, ln, _, st = sel
    m = sel.shape[1]
    if m < (2 if known else p.min_segments):  # a known horizon: two lines can fix the VP (below)
        return _invalid("too_few_points", support=m)
    vx, vy, score, crossing = vp_kernels.scored_hypotheses(
        mx,
        my,
        ux,
        uy,
        ln,
        _U,
        p.hypotheses,
        p.top_pairs,
        q.min_pair,
        w,
        h,
        vert is not None,
        _NO_VERT if vert is None else vert,
        p.focal_share * w,
        q.horizon_known if known else q.horizon,
        0.0 if known else p.horizon_keep,  # a known horizon is a fact, not a preference
        p.score_segments,
        q.angle,
        p.orient_bins,
    )
    if crossing == 0:  # near-parallel pairs meet anywhere
        return _invalid("parallel_lines", support=m)
    if len(vx) == 0:
        return _invalid("implausible", support=m)
    if pixels is not None and len(vx) > 1:  # the best few re-ranked by the edge pixels, if ambiguous
        xs, ys, ex, ey, mg = pixels
        v0, v1 = vp_kernels.reranked_best(
            vx,
            vy,
            score,
            p.rerank,
            p.rerank_margin,
            p.rerank_near_px,
            mx,
            my,
            ux,
            uy,
            ln,
            q.angle,
            xs,
            ys,
            ex,
            ey,
            mg,
            p.diag_ratio,
            p.rerank_pixels,
            q.pixel,
        )
    else:
        best = int(np.argmax(score))
        v0, v1 = float(vx[best]), float(vy[best])
    if vert is not None and p.manhattan_ratio > 0 and not known:
        alt = _manhattan_check(cols, vert, (v0, v1), w, h, p)
        if alt is not None:
            return alt
    # refinement: weighted least squares on the lines of the supporting segments, weights length^2/dist^2
    v0, v1, var_x, var_y, has_cov, inl, spread = vp_kernels.refine_vp(v0, v1, mx, my, ux, uy, ln, q.refine)
    r = VPResult(
        valid=False,
        reason="too_few_points",
        mode="consensus",
        width=w,
        height=h,
        cx=0.0,
        cy=0.0,
        x_v=v0,
        y_v=v1,
        support=int(np.count_nonzero(inl)),
    )
    # a known horizon is one more constraint: two lines that meet on it, one on each side, are a corridor's VP
    if r.support < (2 if known else p.min_segments) or not has_cov:
        return r
    horizon = _known_horizon(vert, w, h, p) if known else None
    lines_vp = (v0, v1)  # the lines' own VP, for the horizon test below
    v0, v1, r.sigma, r.sigma_y = _propagated_sigma(v0, v1, mx, my, ux, uy, ln, inl, p, horizon)
    r.x_v, r.y_v = v0, v1
    # spread: the sine of the angle between two equal bundles of the support's directions; a VP seen
    # through near-parallel lines only is ill-posed
    wide = _pointing_at(v0, v1, mx, my, ux, uy, 3 * p.angle_tol_deg)
    r.left, r.right = _floor_edges(v0, v1, mx, my, st, wide, p, pixels)
    if r.support < p.min_segments and (r.left is None or r.right is None):
        if not (known and _one_wall(r, v0, v1, mx, my, inl, p)):
            return r  # too_few_points: a few lines of different things meet anywhere on the horizon
    r = _check(r, w, h, p, spread)
    if r.valid and known and _horizon_sine(*lines_vp, vert, w, h, p.focal_share * w) > q.horizon_known:
        # the refinement left the horizon: lines of something else; unless they are one wall's, whose crossing
        # lies along them as far as its own uncertainty allows
        if _one_wall(r, v0, v1, mx, my, inl, p) and _near_horizon(
            lines_vp, mx, my, ux, uy, ln, inl, p, horizon, p.focal_share * w
        ):
            # the fused VP came from the lines' crossing, far along them (each line's distance to the VP, so
            # its weight, and which supports are one line were taken there): once more from the fused VP
            r.x_v, r.y_v, r.sigma, r.sigma_y = _propagated_sigma(v0, v1, mx, my, ux, uy, ln, inl, p, horizon)
            r = _check(r, w, h, p, spread)
        else:
            r.valid, r.reason = False, "off_horizon"
    return r


def _one_wall(r: VPResult, v0: float, v1: float, mx, my, inl, p: VPParams) -> bool:
    """Whether the supporting lines (centres ``mx, my`` where ``inl``) of a VP with one guideline are lines of that
    guideline's wall below the camera, the one structure a known horizon lets a VP rest on: its floor edge
    and the wall's lines between it and the horizon (a wall line at height ``z`` images as a floor line at
    ``D h / (h - z)``: flatter than the floor edge, on its side). The horizon, a measurement of its own,
    fixes x_v where such near-parallel lines cross it, and the propagated sigma says how well (the horizon's
    sigma over the tangent of their angle). Lines of different things (a line above the horizon, one on the
    other side, one steeper than the floor edge: a near-vertical edge) meet somewhere on the horizon only by
    the coincidence that the horizon-bound search selects for."""
    g = r.right if r.left is None else r.left
    if g is None or (r.left is not None and r.right is not None):
        return False
    a, b, _ = g.line  # the guideline's normal; its angle below the horizontal is atan(|a| / |b|)
    steepest = math.atan2(abs(a), abs(b)) + math.radians(3 * p.angle_tol_deg)  # the floor-edge search's tolerance
    right = r.right is not None
    for i in np.flatnonzero(inl):  # a few lines: a loop costs less than array operations
        dx, dy = mx[i] - v0, my[i] - v1
        if dy <= 0 or (dx <= 0 if right else dx >= 0) or math.atan2(dy, abs(dx)) > steepest:
            return False
    return True


def _near_horizon(lines_vp, mx, my, ux, uy, ln, inl, p: VPParams, horizon, f: float) -> bool:
    """Whether the lines' own VP ``lines_vp`` lies within the horizon gate (``horizon_known_tol_deg`` at the
    focal length) plus ``horizon_gate_sigmas`` of its own sigma across the horizon (the lines alone, no
    horizon): one wall's near-parallel lines fix their crossing well across them but hardly along them, so
    a point 2 degrees off the horizon may be a point on it."""
    hx, hy, hb, _ = horizon
    _, _, _, sy = _propagated_sigma(lines_vp[0], lines_vp[1], mx, my, ux, uy, ln, inl, p, None)
    gate = f * math.tan(math.radians(p.horizon_known_tol_deg))
    return abs(hx * lines_vp[0] + hy * lines_vp[1] - hb) <= gate + p.horizon_gate_sigmas * sy


_NO_VERT = np.zeros(3)
_SIN_2DEG = math.sin(math.radians(2.0))


@dataclass(frozen=True)
class _Sines:
    """The sines of VPParams' angles, worked out once per parameter set."""

    axis_excl: float
    min_pair: float
    horizon: float
    angle: float
    vertical: float
    manhattan: float
    pixel: float
    horizon_known: float
    vertical_known: float
    refine: np.ndarray  # the refinement's tolerances: two passes at angle_tol_deg, a last at 3/4 of it


_SINES: dict[int, tuple[VPParams, _Sines]] = {}


def _sines(p: VPParams) -> _Sines:
    hit = _SINES.get(id(p))  # by identity: hashing a VPParams (45 fields) costs more than the lookup saves
    if hit is not None and hit[0] is p:
        return hit[1]

    def s(deg):
        return math.sin(math.radians(deg))

    _SINES[id(p)] = (
        p,
        _Sines(
            s(2 * p.axis_excl_deg),
            s(p.min_pair_angle_deg),
            s(p.horizon_tol_deg),
            s(p.angle_tol_deg),
            s(p.vertical_deg),
            s(p.manhattan_tol_deg),
            s(p.pixel_tol_deg),
            s(p.horizon_known_tol_deg),
            s(p.vertical_known_tol_deg),
            np.sin(np.radians(p.angle_tol_deg * np.array([1.0, 1.0, 0.75]))),
        ),
    )
    return _SINES[id(p)][1]


def _known_horizon(vert: np.ndarray, w: int, h: int, p: VPParams) -> tuple[float, float, float, float]:
    """The horizon of a camera of known pitch as a measurement of the VP: ``(nx, ny, b, var)``, the line
    ``nx x + ny y = b`` (working pixels, principal point at the centre, as the horizon test) and its variance
    across: ``horizon_sigma_deg`` at the focal length."""
    f = p.focal_share * w
    norm = math.hypot(vert[0], vert[1])
    nx, ny = vert[0] / norm, vert[1] / norm
    b = nx * w / 2.0 + ny * h / 2.0 - f * vert[2] / norm
    return nx, ny, b, (f * math.tan(math.radians(p.horizon_sigma_deg))) ** 2


def _propagated_sigma(v0, v1, mx, my, ux, uy, ln, inl, p: VPParams, horizon=None) -> tuple[float, float, float, float]:
    """The VP and its (sigma_x, sigma_y) from its supporting segments (``inl``) near (v0, v1), each a line fit to
    about ``length`` edge localisations of noise ``seg_sigma_px``: its lateral uncertainty where it reaches
    the VP, at distance ``d`` from its centre, is ``s_e^2 (1/L + 12 d^2 / L^3)`` (a line fit's offset and
    slope). The VP's covariance is the inverse of the summed information ``n n^T / s_i^2`` of the lines,
    scaled up by their disagreement (chi^2 per degree of freedom, when above 1: clutter among the support,
    a line that is not quite the corridor's), plus a floor in quadrature. With a known ``horizon``
    (``_known_horizon``) the VP is also a point of that line, a measurement of its own variance: the VP
    returned is the least-squares point of the lines and the horizon under these variances (the estimate
    whose error sigma describes), one step from (v0, v1), where the lines are linear; without it (v0, v1)
    stands."""
    # One image line is often several supports: pieces broken by a door or a light, and the same edge found
    # in both direction partitions. Their edge noise is independent, but what makes a line miss the VP (its
    # scene line not quite along the corridor, a lens's bending) is the line's, shared by its pieces: so the
    # pieces of one line (the same direction from the VP, within same_line_px at the farther one) are one
    # measurement, their edge information summed (once for pixels found twice: scaled by the distinct share
    # of their length), one residual, one direction uncertainty (at the piece nearest the VP).
    uncal = math.tan(math.radians(p.sigma_uncalibrated_deg)) ** 2 if p.pitch_deg is None else 0.0
    hx, hy, hb, hvar = horizon if horizon is not None else (0.0, 1.0, 0.0, 1.0)
    x, y, var_x, var_y, ok = vp_kernels.propagated_vp(
        v0, v1, mx, my, ux, uy, ln, inl, p.seg_sigma_px, p.same_line_px, uncal, horizon is not None, hx, hy, hb, hvar
    )
    if not ok:
        return v0, v1, math.inf, math.inf
    f2 = p.sigma_floor_consensus**2
    return x, y, math.sqrt(var_x + f2), math.sqrt(var_y + f2)


def _known_vertical(p: VPParams) -> np.ndarray:
    """The scene's up direction in camera coordinates (x right, y down, z forward) for a camera pitched down
    by ``pitch_deg``: ``(0, -cos p, -sin p)``; the horizon is the row ``-f tan p`` (centred)."""
    pr = math.radians(p.pitch_deg)
    return np.array([0.0, -math.cos(pr), -math.sin(pr)])


def _pointing_at_vertical(cols: np.ndarray, vert: np.ndarray, w: int, h: int, f: float, sin_tol: float) -> np.ndarray:
    """Mask of the segments (columns (7, n)) whose interpretation plane contains the vertical direction within
    ``asin(sin_tol)``: images of vertical edges."""
    ax, ay = cols[0] - w / 2.0, cols[1] - h / 2.0
    ux, uy = cols[2], cols[3]
    n0, n1, n2 = -f * uy, f * ux, ax * uy - ay * ux
    return np.abs(n0 * vert[0] + n1 * vert[1] + n2 * vert[2]) < sin_tol * np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)


def _horizon_sine(v0: float, v1: float, vert: np.ndarray, w: int, h: int, f: float) -> float:
    """The sine of the elevation of the image point (v0, v1) above the horizon of ``vert``."""
    dx, dy = v0 - w / 2.0, v1 - h / 2.0
    return abs(dx * vert[0] + dy * vert[1] + f * vert[2]) / math.sqrt(dx * dx + dy * dy + f * f)


def _pointing_at(v0, v1, mx, my, ux, uy, tol_deg: float) -> np.ndarray:
    """Mask of the segments whose lines pass within ``tol_deg`` of (v0, v1), seen from the segment."""
    ddx, ddy = v0 - mx, v1 - my
    return (uy * ddx - ux * ddy) ** 2 < math.sin(math.radians(tol_deg)) ** 2 * (ddx * ddx + ddy * ddy)


def _manhattan_support(mx, my, nx, ny, c, ln, pts, vert, w, h, f, tol_deg):
    """Summed length of the segments pointing (within ``tol_deg``) at the forward VP ``pts`` (K, 2) or at
    its lateral partner, the image of ``vert x d1`` (K,) and the inlier mask (K, segments)."""
    d1x, d1y = pts[:, 0] - w / 2.0, pts[:, 1] - h / 2.0
    d3x = vert[1] * f - vert[2] * d1y  # vert x (d1x, d1y, f)
    d3y = vert[2] * d1x - vert[0] * f
    d3z = vert[0] * d1y - vert[1] * d1x
    s2 = math.sin(math.radians(tol_deg)) ** 2
    inl = None
    # homogeneous image points: d1 -> (px, py, 1); d3 -> (f d3x + cx d3z, f d3y + cy d3z, d3z)
    for x0, x1, x2 in (
        (pts[:, 0], pts[:, 1], np.ones(len(pts))),
        (f * d3x + w / 2.0 * d3z, f * d3y + h / 2.0 * d3z, d3z),
    ):
        x0, x1, x2 = x0[:, None], x1[:, None], x2[:, None]
        num = nx * x0 + ny * x1 + c * x2
        ex, ey = x0 - mx * x2, x1 - my * x2
        k = num * num < s2 * (ex * ex + ey * ey)
        inl = k if inl is None else inl | k
    return inl.astype(np.float64) @ ln, inl


def _manhattan_check(cols, vert, v, w, h, p: VPParams) -> VPResult | None:
    """Frontal views (a facade, a lobby) show few lines to the forward VP but many to the lateral one. Given
    the verticals, each forward direction on the horizon has a lateral partner (orthogonal to both); the
    forward VP whose pair explains the most segments (excluding the verticals) replaces the winner ``v``
    when it explains ``manhattan_ratio`` times what the winner and its partner do. Returns that result, or
    None to keep the winner. ``cols``: the segments' columns (7, n)."""
    f = p.focal_share * w
    tol = p.manhattan_tol_deg  # vert: a unit vector (_vertical_direction)
    q = _sines(p)
    total, mine, count = vp_kernels.pair_support(
        cols[0], cols[1], cols[2], cols[3], cols[4], float(v[0]), float(v[1]), vert, w, h, f, q.manhattan**2, q.vertical
    )
    if count < p.min_segments or total <= p.manhattan_ratio * mine:  # nothing could explain enough more
        return None
    sel = np.abs(cols[2]) >= q.vertical
    mx, my, ux, uy, ln = np.ascontiguousarray(cols[:5, sel])
    nx, ny = -uy, ux
    c = -(nx * mx + ny * my)
    found, psi_b, score_b, xb, yb, h1, h2 = vp_kernels.horizon_vote(
        mx, my, ux, uy, ln, vert, w, h, f, tol, p.manhattan_step_deg
    )
    if not found or not score_b > p.manhattan_ratio * mine:
        return None
    best, _ = _manhattan_support(mx, my, nx, ny, c, ln, np.array([[xb, yb]]), vert, w, h, f, tol)
    if not float(best[0]) > p.manhattan_ratio * mine:
        return None
    # finer steps around the best, at half the tolerance
    fine = psi_b + np.radians(np.arange(-1.0, 1.0001, 0.1) * p.manhattan_step_deg)
    d = np.cos(fine)[:, None] * h1 + np.sin(fine)[:, None] * h2
    pf = np.stack([f * d[:, 0] / d[:, 2] + w / 2.0, f * d[:, 1] / d[:, 2] + h / 2.0], 1)
    sf, _ = _manhattan_support(mx, my, nx, ny, c, ln, pf, vert, w, h, f, tol / 2)
    top = sf >= sf.max() - 1e-9
    k = int(np.nonzero(top)[0][len(np.nonzero(top)[0]) // 2])  # the middle of the best plateau
    v0, v1 = float(pf[k, 0]), float(pf[k, 1])
    _, inl = _manhattan_support(mx, my, nx, ny, c, ln, pf[k : k + 1], vert, w, h, f, tol)
    inl = inl[0]
    r = VPResult(
        valid=False,
        reason="too_few_points",
        mode="consensus",
        width=w,
        height=h,
        cx=0.0,
        cy=0.0,
        x_v=v0,
        y_v=v1,
        support=int(inl.sum()),
        extra={"manhattan": True},
    )
    if r.support < p.min_segments:
        return r
    # sigma: the half-width of the peak (score at least half the best) within the fine window, in pixels
    # along the horizon; a confidence, not a calibrated error (the focal length and the horizon are priors)
    good = np.nonzero(sf >= 0.5 * sf.max())[0]
    dpsi = 0.5 * (fine[good[-1]] - fine[good[0]]) + math.radians(0.1 * p.manhattan_step_deg)
    sig = f * dpsi / max(d[k, 2] ** 2, 1e-3)
    # ... and the prior itself: the VP lies where the focal length prior puts the lateral partner and the
    # horizon, whose accuracy is the horizon test's tolerance (half of it, as one sigma)
    prior = f * math.tan(math.radians(p.horizon_tol_deg / 2))
    r.sigma = r.sigma_y = math.sqrt(sig * sig + prior * prior + p.sigma_floor_consensus**2)
    loose = _pointing_at(v0, v1, mx, my, ux, uy, 3 * p.angle_tol_deg)
    r.left, r.right = _guidelines(v0, v1, mx, my, cols[6, sel], loose)
    return _check(r, w, h, p, 1.0)


def _vertical_direction(cols: np.ndarray, w: int, h: int, p: VPParams) -> np.ndarray | None:
    """The camera-frame direction of the scene's verticals (unit 3-vector), from the segments (``cols``: their
    columns, (7, n)) within ``vertical_deg`` of the image's vertical, with a focal length of ``focal_share``
    times the width and the principal point at the centre; None if fewer than ``min_segments`` such
    segments. Each segment's interpretation plane through the camera centre has a normal; the verticals are
    the direction most orthogonal to them, reweighted to the planes within 2 degrees of it."""
    q = _sines(p)
    found, vdir = vp_kernels.vertical_direction(
        cols[0], cols[1], cols[2], cols[3], cols[4], w, h, p.focal_share * w, q.vertical, _SIN_2DEG, p.min_segments
    )
    return vdir if found else None


def _floor_edges(
    v0, v1, mx, my, st, use, p: VPParams, pixels=None, share=0.2, inner_share=0.05, group_deg: float = 1.5
):
    """The guidelines, left and right: each side's floor-wall boundary among the lines through the VP below
    it (the segments where ``use``, grouped by direction from the VP within ``group_deg``; a line is strong
    with at least ``share`` of its side's strongest summed gradient).

    The rule (geometry, not a tuned factor): every line along the corridor images through the VP, and at
    any row below the VP its distance from the VP's column is proportional to its lateral distance from the
    camera ``D`` for a line on the floor; a line on the wall at height ``z`` images as a floor line at
    ``D h / (h - z)``, further out. So on a wall with a skirting board, the board's top (the strongest
    edge: wall against a dark board) lies outside its floor edge, by at most ``h / (h - skirting_max_m)``.
    Start from the outermost strong line (the wall's side: tile seams, inside the floor, are nearer and
    fainter than the walls' lines) and take the lowest line within that ratio inside it (with at least
    ``inner_share`` of the strongest: a dark board on a darker floor has a faint lower edge): the floor
    edge; or, lower still, the lowest line the edge pixels (``pixels``) support in that wedge, a floor edge
    too faint to make a segment. ``h``: ``cam_height``, or 1 m (a robot's camera) when unknown. The loops:
    ``vp_kernels.floor_edges``."""
    hgt = p.cam_height if p.cam_height is not None else 1.0
    ratio = hgt / max(hgt - p.skirting_max_m, 1e-3)
    # a floor line D metres to the side has |dx / dy| = D cos(pitch) / h from the VP
    max_cot = p.max_corridor_m * math.cos(math.radians(p.pitch_deg or 0.0)) / hgt
    xs, ys, ex, ey, mg = pixels if pixels is not None else _NO_PIXELS
    found, angle, *points = vp_kernels.floor_edges(
        v0, v1, mx, my, st, use, ratio, share, inner_share, math.radians(group_deg),
        xs, ys, ex, ey, mg, pixels is not None, _sines(p).pixel, math.radians(0.5), 0.2, max_cot,
    )  # fmt: skip
    out: list = [None, None]
    for side in range(2):
        if found[side]:
            a = float(angle[side])
            nx, ny = -math.sin(a), math.cos(a)
            out[side] = GuideLine(np.array([nx, ny, -(nx * v0 + ny * v1)]), points[side], 0.0)
    return out[0], out[1]


_NO_PIXELS = (
    np.zeros(0, np.int32),
    np.zeros(0, np.int32),
    np.zeros(0, np.float32),
    np.zeros(0, np.float32),
    np.zeros(0, np.uint8),
)


def _floor_width(r: VPResult, w: int, p: VPParams) -> float:
    """The corridor's width (metres) that the two guidelines imply if they are its floor edges, for a camera
    of known height and pitch (inf when either is unknown): each crossing ``c`` of the principal row
    relative to x_v is ``S_u sin p D / (h cos theta)`` minus the heading term (camera_model.b_over_m)."""
    if p.pitch_deg is None or p.cam_height is None or r.crossings is None:
        return math.inf
    f = p.focal_share * w
    pr = math.radians(p.pitch_deg)
    th = math.atan((r.x_v - r.cx) * math.cos(pr) / f)
    corr = (r.x_v - r.cx) * math.sin(pr) ** 2
    k = p.cam_height * math.cos(th) / (f * math.sin(pr))
    left, right = -(r.crossings[0] + corr) * k, (r.crossings[1] + corr) * k
    return left + right if min(left, right) > 0 else 0.0


def _guidelines(v0, v1, mx, my, st, use, share: float = 0.2):
    """The guidelines through the VP below it, left and right, from the segments where ``use``: the
    outermost direction whose summed gradient (length times contrast of its supports, 3-degree window) is
    at least ``share`` of the side's strongest (common/vp_kernels.guideline_angles)."""
    found, angle, *points = vp_kernels.guideline_angles(v0, v1, mx, my, st, use, share)
    out = []
    for side in range(2):
        if not found[side]:
            out.append(None)
            continue
        a = float(angle[side])
        nx, ny = -math.sin(a), math.cos(a)
        out.append(GuideLine(np.array([nx, ny, -(nx * v0 + ny * v1)]), points[side], 0.0))
    return out[0], out[1]


# ---------------------------------------------------------------------------------------------
# Baseline (for the benchmark): OpenCV's line segment detector and a least-squares intersection


_LSD = None


def baseline_lsd(img: np.ndarray, params: VPParams = DEFAULT_PARAMS) -> tuple[float, float]:
    """LSD segments, RANSAC over pairs (count of segments within 2 degrees), weighted least squares."""
    global _LSD
    if _LSD is None:
        _LSD = cv2.createLineSegmentDetector()
    img = as_gray(img)
    h, w = img.shape
    s = 1
    while w // (2 * s) >= params.work_width:
        s *= 2
    g = img if s == 1 else cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)
    found = _LSD.detect(g)[0]
    if found is None or len(found) < 2:
        return math.nan, math.nan
    x1, y1, x2, y2 = found.reshape(-1, 4).astype(np.float64).T
    ln = np.hypot(x2 - x1, y2 - y1)
    ux, uy = (x2 - x1) / ln, (y2 - y1) / ln
    segs = np.stack([(x1 + x2) / 2, (y1 + y2) / 2, ux, uy, ln], 1)
    segs = segs[ln >= params.seg_min_len]
    m = len(segs)
    if m < 2:
        return math.nan, math.nan
    mx, my, ux, uy, ln = segs.T
    nx, ny = -uy, ux
    c = -(nx * mx + ny * my)
    k = params.hypotheses
    i = (_U[:k] * m).astype(np.intp)
    j = (_U[k : 2 * k] * m).astype(np.intp)
    vz = nx[i] * ny[j] - ny[i] * nx[j]
    ok = np.abs(vz) > 1e-6
    vx = (ny[i] * c[j] - c[i] * ny[j])[ok] / vz[ok]
    vy = (c[i] * nx[j] - nx[i] * c[j])[ok] / vz[ok]
    inside = (vx >= 0) & (vx <= g.shape[1] - 1) & (vy >= 0) & (vy <= g.shape[0] - 1)  # same region as ours
    vx, vy = vx[inside], vy[inside]
    if len(vx) == 0:
        return math.nan, math.nan
    dist = np.hypot(vx[:, None] - mx, vy[:, None] - my) + 1e-9
    inl = np.abs(nx * (vx[:, None] - mx) + ny * (vy[:, None] - my)) < math.sin(math.radians(2.0)) * dist
    b = int(np.argmax((inl * ln).sum(1)))
    v = np.array([vx[b], vy[b]])
    for _ in range(2):
        d = np.hypot(v[0] - mx, v[1] - my) + 1.0
        sel = np.abs(nx * (v[0] - mx) + ny * (v[1] - my)) < math.sin(math.radians(2.0)) * d
        if sel.sum() < 2:
            break
        a = np.stack([nx[sel], ny[sel]], 1)
        wt = ln[sel] ** 2 / d[sel] ** 2
        try:
            v = np.linalg.solve((a * wt[:, None]).T @ a, (a * wt[:, None]).T @ (-c[sel]))
        except np.linalg.LinAlgError:
            break
    off = (s - 1) / 2.0
    return float(v[0] * s + off), float(v[1] * s + off)


def angular_error_deg(p, q, focal: float, principal: tuple[float, float]) -> float:
    """Angle between the rays of pixels p and q through K (the data README's accuracy measure)."""
    cx, cy = principal
    a = np.array([p[0] - cx, p[1] - cy, focal], float)
    b = np.array([q[0] - cx, q[1] - cy, focal], float)
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return 180.0
    cosang = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cosang))))
