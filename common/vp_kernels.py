"""Compiled inner loops of the consensus vanishing-point estimator (common/vanishing_point.py). Pure.

Why compiled: at 192x144 an estimate is a few thousand pixels and a few dozen segments, so the numpy version
spent its time in the overhead of a few hundred small array calls (2-5 us each), not in arithmetic. These
loops do the same arithmetic in one pass each. They are compiled by numba and cached on disk (beside this
file, or in ``NUMBA_CACHE_DIR`` where the source folder is read-only, as under systemd): ``compile_all``
compiles them all once, about 20 s on two cores, and loads them from the cache in well under a second after
that. ``make venv``, the test session and the vp process call it before any frame arrives.

Each function is the loop form of one step of the estimator, and its docstring says which; the
estimator's module doc says what the steps mean.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def edge_pixels(gx, gy, edge_share, edge_min):
    """The edge pixels of Sobel gradients ``gx, gy`` (int16, H x W), in raster order.

    The L1 magnitude is ``|gx|/8 + |gy|/8``, each rounded half to even and the sum saturated to uint8 (as
    ``cv2.convertScaleAbs`` and ``cv2.add``); the edges are its strongest ``edge_share`` of pixels, but
    never below ``edge_min``. Returns (xs, ys, ex, ey, mag): int32, int32, float32, float32, uint8 arrays."""
    h, w = gx.shape
    mag = np.empty((h, w), np.uint8)
    for y in range(h):  # branch-free
        for x in range(w):
            ax = np.abs(np.int32(gx[y, x]))
            ay = np.abs(np.int32(gy[y, x]))
            # round half to even of a / 8: add 3, and 1 more when a // 8 is odd
            qx = min((ax + 3 + ((ax >> 3) & 1)) >> 3, 255)
            qy = min((ay + 3 + ((ay >> 3) & 1)) >> 3, 255)
            mag[y, x] = min(qx + qy, 255)
    # four interleaved histograms: runs of equal values (flat image areas) would stall one counter
    hist4 = np.zeros((4, 256), np.int64)
    flat = mag.ravel()
    n4 = len(flat) // 4 * 4
    for i in range(0, n4, 4):
        hist4[0, flat[i]] += 1
        hist4[1, flat[i + 1]] += 1
        hist4[2, flat[i + 2]] += 1
        hist4[3, flat[i + 3]] += 1
    for i in range(n4, len(flat)):
        hist4[0, flat[i]] += 1
    # the lowest threshold t with at most edge_share of the pixels at or above it
    limit = edge_share * h * w
    t = 0
    tail = 0
    for v in range(255, -1, -1):
        tail += hist4[0, v] + hist4[1, v] + hist4[2, v] + hist4[3, v]
        if tail > limit:
            t = v + 1 if v < 255 else 255
            break
    t = max(edge_min, t)
    n = 0
    for v in range(t, 256):
        n += hist4[0, v] + hist4[1, v] + hist4[2, v] + hist4[3, v]
    xs = np.empty(n, np.int32)
    ys = np.empty(n, np.int32)
    ex = np.empty(n, np.float32)
    ey = np.empty(n, np.float32)
    mg = np.empty(n, np.uint8)
    k = 0
    for y in range(h):
        for x in range(w):
            if mag[y, x] >= t:
                xs[k] = x
                ys[k] = y
                ex[k] = gx[y, x]
                ey[k] = gy[y, x]
                mg[k] = mag[y, x]
                k += 1
    return xs, ys, ex, ey, mg


_TAN_22_5 = math.tan(math.pi / 8)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _octant_bins(ex, ey):
    """The direction bins of a gradient (ex, ey), not zero: ``floor(angle / 45 deg)`` and
    ``round(angle / 45 deg) mod 8``, angle in [0, 360), by comparisons and selects (no atan2, no division,
    no branch: gradient directions are random, so branches would mispredict)."""
    lower = (ey < 0) | ((ey == 0) & (ex < 0))  # angle in [180, 360): turn by 180 degrees
    sg = np.float32(1 - 2 * lower)
    x1, y1 = ex * sg, ey * sg
    second = x1 <= 0  # angle in [90, 180): turn by -90 degrees
    u = y1 if second else x1
    v = -x1 if second else y1
    o = 4 * lower + 2 * second  # now angle - o * 45 deg is in [0, 90)
    sub = np.int64(v >= _TAN_22_5 * u) + np.int64(u <= _TAN_22_5 * v)
    return o + np.int64(v >= u), (o + sub) & 7


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True, nogil=True, error_model="numpy")
def line_segments(xs, ys, ex, ey, mg, h, w, min_len, max_width, min_elongation):
    """Line supports: connected regions of edge pixels of one gradient-direction bin, as segments.

    Two partitions of the direction circle into 8 polarity-aware bins of 45 degrees, the second shifted by
    half a bin. In each, a pixel is kept only if every edge pixel among its 8 neighbours has its bin; kept pixels
    are grouped by 8-connectivity (one raster pass, Wu's union-find), regions numbered in the raster order
    of their first pixel, partition A's before B's. ``xs, ys`` must be in raster order (``edge_pixels``).
    A region's gradient-weighted moments give its centre, direction (ux, uy), length and width; the
    segments are the regions at least ``min_len`` long, at most ``max_width`` wide and ``min_elongation``
    times longer than wide. Returns rows (x, y, ux, uy, length, width, strength = summed magnitude)."""
    n = len(xs)
    # both partitions' bins in one padded image: A in bits 0-2, B in bits 3-5; -1: no edge
    binimg = np.full((h + 2, w + 2), -1, np.int8)
    for k in range(n):
        b0, b1 = _octant_bins(ex[k], ey[k])
        binimg[ys[k] + 1, xs[k] + 1] = b0 | (b1 << 3)
    keep = np.empty((2, n), np.bool_)
    for k in range(n):
        y, x = ys[k] + 1, xs[k] + 1
        b = np.int32(binimg[y, x])
        bad = np.int32(0)
        for yy in range(y - 1, y + 2):  # branch-free: a neighbour differs if not blank and of another bin
            for xx in range(x - 1, x + 2):
                nb = np.int32(binimg[yy, xx])
                bad |= (nb ^ b) & ~(nb >> 31)
        keep[0, k] = (bad & 7) == 0
        keep[1, k] = (bad & 56) == 0
    # provisional labels in raster order; a region's smallest is its first pixel's, so roots by the
    # smallest label keep the regions in raster order
    labimg = np.full((h + 2, w + 2), -1, np.int32)  # padded, -1: not kept (in this partition)
    parent = np.empty(n + 1, np.int32)
    label = np.empty(n, np.int32)
    parts = []  # per partition, its regions' sums (small: a large fresh array costs page faults)
    for p in range(2):
        nl = 0
        for k in range(n):
            label[k] = -1
            y, x = ys[k] + 1, xs[k] + 1
            labimg[y, x] = -1  # partition A's label, for B (its neighbours above were relabelled first)
            if not keep[p, k]:
                continue
            # the neighbours already seen (Wu's decision tree: N touches W, NW and NE, which were joined to
            # it when they, or it, were labelled; only NE with NW or W can be two regions still)
            nn = labimg[y - 1, x]
            if nn >= 0:
                root = nn
            else:
                ne, nw, ww = labimg[y - 1, x + 1], labimg[y - 1, x - 1], labimg[y, x - 1]
                if ne >= 0:
                    other = nw if nw >= 0 else ww
                    root = ne
                    if other >= 0:
                        ra, rb = _find(parent, ne), _find(parent, other)
                        if ra < rb:
                            parent[rb] = ra
                        elif rb < ra:
                            parent[ra] = rb
                elif nw >= 0:
                    root = nw
                elif ww >= 0:
                    root = ww
                else:
                    parent[nl] = nl
                    root = nl
                    nl += 1
            label[k] = root
            labimg[y, x] = root
        # final numbers: roots in increasing order; a label's root is no larger than the label, so one
        # increasing pass maps every label to its region
        final = np.empty(nl, np.int32)
        nroot = 0
        for r in range(nl):
            if parent[r] == r:
                final[r] = nroot
                nroot += 1
            else:
                final[r] = final[_find(parent, r)]
        sp = np.zeros((nroot, 6), np.float64)
        for k in range(n):
            if label[k] < 0:
                continue
            q = final[label[k]]
            m = np.float64(mg[k])
            x, y = np.float64(xs[k]), np.float64(ys[k])
            sp[q, 0] += m
            sp[q, 1] += m * x
            sp[q, 2] += m * y
            sp[q, 3] += m * x * x
            sp[q, 4] += m * y * y
            sp[q, 5] += m * x * y
        parts.append(sp)
    s = np.concatenate((parts[0], parts[1]))
    nreg = len(s)
    # each region's moments: its centre line, direction, length sqrt(12 l1) and width sqrt(12 l2); only
    # long, thin regions are segments
    out = np.empty((nreg, 7), np.float64)
    m = 0
    for r in range(nreg):
        c = max(s[r, 0], 1e-9)
        mx = s[r, 1] / c
        my = s[r, 2] / c
        cxx = s[r, 3] / c - mx * mx
        cyy = s[r, 4] / c - my * my
        cxy = s[r, 5] / c - mx * my
        tr = cxx + cyy
        dd = math.sqrt((cxx - cyy) ** 2 + 4 * cxy * cxy)
        length = math.sqrt(max(6 * (tr + dd), 0.0))
        width = math.sqrt(max(6 * (tr - dd), 0.0))
        if length >= min_len and width <= max_width and length >= min_elongation * width:
            th = 0.5 * math.atan2(2 * cxy, cxx - cyy)
            out[m, 0], out[m, 1], out[m, 2], out[m, 3] = mx, my, math.cos(th), math.sin(th)
            out[m, 4], out[m, 5], out[m, 6] = length, width, s[r, 0]
            m += 1
    return out[:m].copy()


# ---------------------------------------------------------------------------------------------
# Consensus over segments (vanishing_point.vp_from_segments). Segments: columns of (mx, my, nx, ny, c, ln)
# with (nx, ny) the unit normal and c = -(nx mx + ny my).


@njit(cache=True, nogil=True, error_model="numpy")
def _smallest_eigenvector(a):
    """The unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix (cyclic Jacobi)."""
    m = a.copy()
    v = np.eye(3)
    for _ in range(30):
        off = m[0, 1] ** 2 + m[0, 2] ** 2 + m[1, 2] ** 2
        if off < 1e-30 * (m[0, 0] ** 2 + m[1, 1] ** 2 + m[2, 2] ** 2 + 1e-300):
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if m[p, q] == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * m[p, q])
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            cs = 1.0 / math.sqrt(t * t + 1.0)
            sn = t * cs
            for k in range(3):  # m <- J^T m J
                mkp, mkq = m[k, p], m[k, q]
                m[k, p] = cs * mkp - sn * mkq
                m[k, q] = sn * mkp + cs * mkq
            for k in range(3):
                mpk, mqk = m[p, k], m[q, k]
                m[p, k] = cs * mpk - sn * mqk
                m[q, k] = sn * mpk + cs * mqk
            for k in range(3):
                vkp, vkq = v[k, p], v[k, q]
                v[k, p] = cs * vkp - sn * vkq
                v[k, q] = sn * vkp + cs * vkq
    i = 0
    for k in range(1, 3):
        if m[k, k] < m[i, i]:
            i = k
    out = v[:, i].copy()
    return out / math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)


@njit(cache=True, nogil=True, error_model="numpy")
def vertical_direction(x, y, ux, uy, ln, w, h, f, sin_vertical, sin_inlier, min_segments):
    """The camera-frame direction of the scene's verticals from the segments within ``asin(sin_vertical)``
    of the image vertical: the direction most orthogonal to their interpretation planes' normals, reweighted
    twice to the planes within ``asin(sin_inlier)`` of it. Returns (found, direction)."""
    n = len(x)
    sel = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        if abs(ux[i]) < sin_vertical:
            sel[k] = i
            k += 1
    vdir = np.zeros(3)
    if k < min_segments:
        return False, vdir
    nrm = np.empty((k, 3))
    wt = np.empty(k)
    for a in range(k):
        i = sel[a]
        ax, ay = x[i] - w / 2.0, y[i] - h / 2.0
        n0, n1, n2 = -f * uy[i], f * ux[i], ax * uy[i] - ay * ux[i]
        s = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        nrm[a, 0], nrm[a, 1], nrm[a, 2] = n0 / s, n1 / s, n2 / s
        wt[a] = ln[i]
    for _ in range(2):
        m = np.zeros((3, 3))
        for a in range(k):
            for r in range(3):
                for c in range(3):
                    m[r, c] += wt[a] * nrm[a, r] * nrm[a, c]
        vdir = _smallest_eigenvector(m)
        total = 0.0
        for a in range(k):
            d = abs(nrm[a, 0] * vdir[0] + nrm[a, 1] * vdir[1] + nrm[a, 2] * vdir[2])
            wt[a] = ln[sel[a]] if d < sin_inlier else 0.0
            total += wt[a]
        if total <= 0:
            return False, vdir
    return True, vdir


@njit(cache=True, nogil=True, error_model="numpy")
def scored_hypotheses(
    mx,
    my,
    ux,
    uy,
    ln,
    u,
    k,
    top_pairs,
    min_pair_sin,
    w,
    h,
    has_vert,
    vert,
    focal,
    horizon_sin,
    horizon_keep,
    score_segments,
    angle_sin,
    nbins,
):
    """RANSAC hypotheses of the VP and their scores.

    Hypotheses: ``k`` length-weighted random pairs of segments (inverse CDF on the uniform table ``u``) and
    every pair of the longest ``top_pairs``; pairs closer to parallel than ``asin(min_pair_sin)`` are left
    out, and so are intersections outside the image. Score: over the longest ``score_segments``, the
    segments whose lines pass within ``asin(angle_sin)`` of the hypothesis (seen from the segment), their
    lengths summed per orientation bin (``nbins`` over 180 degrees), summed as square roots. With the
    verticals' direction known, hypotheses off the horizon (by more than ``asin(horizon_sin)``) score 0,
    unless that leaves less than ``horizon_keep`` of the best score. Returns (vx, vy, score, crossing): the
    order is the random pairs' then the top pairs', as drawn; ``crossing`` counts the pairs not parallel."""
    m = len(mx)
    nx, ny = -uy, ux
    c = -(nx * mx + ny * my)
    cdf = np.cumsum(ln)
    cdf /= cdf[-1]
    order = np.argsort(-ln, kind="mergesort")
    nt = min(top_pairs, m) if top_pairs > 1 else 0
    total = k + nt * (nt - 1) // 2
    pi = np.empty(total, np.int64)
    pj = np.empty(total, np.int64)
    for a in range(k):
        pi[a] = min(np.searchsorted(cdf, u[a]), m - 1)
        pj[a] = min(np.searchsorted(cdf, u[k + a]), m - 1)
    q = k
    for a in range(nt):
        for b in range(a + 1, nt):
            pi[q] = order[a]
            pj[q] = order[b]
            q += 1
    vx = np.empty(total)
    vy = np.empty(total)
    pair = np.empty(total, np.int64)  # the unordered pair behind each hypothesis: repeats score the same
    nh = 0
    crossing = 0
    for q in range(total):
        i, j = pi[q], pj[q]
        vz = nx[i] * ny[j] - ny[i] * nx[j]
        if not abs(vz) > min_pair_sin:
            continue
        crossing += 1
        x = (ny[i] * c[j] - c[i] * ny[j]) / vz
        y = (c[i] * nx[j] - nx[i] * c[j]) / vz
        if 0 <= x <= w - 1 and 0 <= y <= h - 1:
            vx[nh] = x
            vy[nh] = y
            pair[nh] = min(i, j) * m + max(i, j)
            nh += 1
    vx, vy = vx[:nh], vy[:nh]
    # length-weighted draws repeat pairs (half of them at 192x144); a repeat takes its first one's score
    first = np.full(m * m if m <= 128 else 0, -1, np.int64)
    ns = min(score_segments, m)
    sc = order[:ns]
    ob = np.empty(ns, np.int64)
    for a in range(ns):
        t = (math.atan2(uy[sc[a]], ux[sc[a]]) + math.pi / 2) % math.pi
        ob[a] = int(t * (nbins / math.pi)) % nbins
    s2 = angle_sin * angle_sin
    smx, smy, snx, sny, sln = np.empty(ns), np.empty(ns), np.empty(ns), np.empty(ns), np.empty(ns)
    for a in range(ns):
        i = sc[a]
        smx[a], smy[a], snx[a], sny[a], sln[a] = mx[i], my[i], nx[i], ny[i], ln[i]
    score = np.empty(nh)
    acc = np.empty(nbins)
    for q in range(nh):
        if len(first):
            f = first[pair[q]]
            if f >= 0:
                score[q] = score[f]
                continue
            first[pair[q]] = q
        acc[:] = 0.0
        for a in range(ns):
            ex, ey = vx[q] - smx[a], vy[q] - smy[a]
            cr = snx[a] * ex + sny[a] * ey
            acc[ob[a]] += sln[a] if cr * cr < (ex * ex + ey * ey) * s2 else 0.0
        s = 0.0
        for b in range(nbins):
            s += math.sqrt(acc[b])
        score[q] = s
    if has_vert and nh > 0:
        # the forward VP of a corridor is horizontal: near the horizon that the verticals define
        best, gated_best = 0.0, 0.0
        gated = np.empty(nh)
        for q in range(nh):
            dx, dy = vx[q] - w / 2.0, vy[q] - h / 2.0
            elev = abs(dx * vert[0] + dy * vert[1] + focal * vert[2]) / math.sqrt(dx * dx + dy * dy + focal * focal)
            gated[q] = score[q] if elev < horizon_sin else 0.0
            best = max(best, score[q])
            gated_best = max(gated_best, gated[q])
        if gated_best > 0 and gated_best >= horizon_keep * best:
            score = gated
    return vx, vy, score, crossing


@njit(cache=True, nogil=True, error_model="numpy")
def refine_many(vx, vy, mx, my, nx, ny, c, ln, sin_tol):
    """One weighted least-squares step for each hypothesis: the lines of the segments pointing at it
    (within ``asin(sin_tol)``), weighted ``length^2 / distance^2``; a singular system keeps the hypothesis."""
    n = len(vx)
    ox, oy = vx.copy(), vy.copy()
    s2 = sin_tol * sin_tol
    for q in range(n):
        s00 = s01 = s11 = b0 = b1 = 0.0
        for i in range(len(mx)):
            ddx, ddy = vx[q] - mx[i], vy[q] - my[i]
            d2 = ddx * ddx + ddy * ddy + 1.0
            rr = nx[i] * ddx + ny[i] * ddy
            if rr * rr < s2 * d2:
                wt = ln[i] * ln[i] / d2
                s00 += wt * nx[i] * nx[i]
                s01 += wt * nx[i] * ny[i]
                s11 += wt * ny[i] * ny[i]
                b0 -= wt * nx[i] * c[i]
                b1 -= wt * ny[i] * c[i]
        det = s00 * s11 - s01 * s01
        if det > 1e-9 * max(s00 * s11, 1e-300):
            ox[q] = (s11 * b0 - s01 * b1) / det
            oy[q] = (s00 * b1 - s01 * b0) / det
    return ox, oy


# reassociation lets the sum over pixels run in vector lanes (2x here); the votes are integer sums anyway
@njit(cache=True, nogil=True, error_model="numpy", fastmath={"reassoc", "contract"})
def pixel_votes(vx, vy, xs, ys, ex, ey, mg, diag_ratio, max_pixels, sin_tol):
    """Per hypothesis, the summed gradient magnitude of the diagonal edge pixels (each gradient component at
    least ``diag_ratio`` of ``|gx|+|gy|``; every ``len // max_pixels``-th of them) whose edge points at it
    within ``asin(sin_tol)``, at least 4 pixels away."""
    n = len(xs)
    idx = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        ax, ay = abs(ex[i]), abs(ey[i])
        lim = (ax + ay) * np.float32(diag_ratio)
        if ax >= lim and ay >= lim:
            idx[k] = i
            k += 1
    step = max(1, k // max_pixels)
    # the chosen pixels gathered into contiguous arrays, so the loop over them below is branch-free
    np_ = (k + step - 1) // step
    px, py, pgx, pgy, plim, pm = (
        np.empty(np_),
        np.empty(np_),
        np.empty(np_),
        np.empty(np_),
        np.empty(np_),
        np.empty(np_),
    )
    s2 = sin_tol * sin_tol
    for b in range(np_):
        i = idx[b * step]
        px[b], py[b] = xs[i], ys[i]
        gx, gy = np.float64(ex[i]), np.float64(ey[i])
        pgx[b], pgy[b] = gx, gy
        plim[b] = s2 * (gx * gx + gy * gy)
        pm[b] = mg[i]
    votes = np.zeros(len(vx))
    for q in range(len(vx)):
        v = 0.0
        for b in range(np_):
            dx, dy = vx[q] - px[b], vy[q] - py[b]
            dot = dx * pgx[b] + dy * pgy[b]  # the gradient is normal to the edge: 0 when the edge points at it
            d2 = dx * dx + dy * dy
            v += pm[b] if (d2 > 16.0) & (dot * dot < d2 * plim[b]) else 0.0
        votes[q] = v
    return votes


@njit(cache=True, nogil=True, error_model="numpy")
def oblique_columns(cols, sin_axis):
    """The columns (7, m) of the segments of ``cols`` (7, n) that are neither near-horizontal nor
    near-vertical: ``|sin 2 theta| > sin_axis`` (the other two Manhattan directions of a forward camera)."""
    n = cols.shape[1]
    keep = np.empty(n, np.bool_)
    m = 0
    for i in range(n):
        keep[i] = abs(2 * cols[2, i] * cols[3, i]) > sin_axis
        m += keep[i]
    out = np.empty((cols.shape[0], m))
    k = 0
    for i in range(n):
        if keep[i]:
            out[:, k] = cols[:, i]
            k += 1
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def reranked_best(
    vx,
    vy,
    score,
    rerank,
    margin,
    near_px,
    mx,
    my,
    ux,
    uy,
    ln,
    sin_tol,
    xs,
    ys,
    ex,
    ey,
    mg,
    diag_ratio,
    max_pixels,
    pixel_sin,
):
    """The winning hypothesis (x, y). The best ``rerank`` (score above 0, ties in drawing order) are, unless
    unambiguous (no hypothesis more than ``near_px`` from the best scores ``margin`` of it), each moved to
    its own least-squares optimum (two ``refine_many`` steps: an intersection of two short segments lands
    pixels off the VP it belongs to) and re-ranked by ``pixel_votes``. Otherwise the best score wins."""
    best = np.argmax(score)
    order = np.argsort(-score, kind="mergesort")
    top = np.empty(min(rerank, len(order)), np.int64)
    nt = 0
    for a in range(len(top)):
        if score[order[a]] > 0:
            top[nt] = order[a]
            nt += 1
    if nt > 1 and margin > 0:
        far, far_best = False, 0.0
        for a in range(nt):
            if math.hypot(vx[top[a]] - vx[top[0]], vy[top[a]] - vy[top[0]]) > near_px:
                far, far_best = True, max(far_best, score[top[a]])
        if not far or far_best < margin * score[top[0]]:
            nt = 1
    if nt <= 1:
        return vx[best], vy[best]
    rx, ry = vx[top[:nt]], vy[top[:nt]]
    nx, ny = -uy, ux
    c = -(nx * mx + ny * my)
    for _ in range(2):
        rx, ry = refine_many(rx, ry, mx, my, nx, ny, c, ln, sin_tol)
    b = np.argmax(pixel_votes(rx, ry, xs, ys, ex, ey, mg, diag_ratio, max_pixels, pixel_sin))
    return rx[b], ry[b]


@njit(cache=True, nogil=True, error_model="numpy")
def pair_support(mx, my, ux, uy, ln, v0, v1, vert, w, h, f, s2, sin_vertical):
    """For the Manhattan check's usual case: over the segments that are not near-vertical, their summed
    length, and the summed length of those pointing (within ``asin(sqrt(s2))``) at the forward VP (v0, v1)
    or at its lateral partner, the image of ``vert x forward``. Returns (total, support, count)."""
    d1x, d1y = v0 - w / 2.0, v1 - h / 2.0
    d3x, d3y = vert[1] * f - vert[2] * d1y, vert[2] * d1x - vert[0] * f
    d3z = vert[0] * d1y - vert[1] * d1x
    x0, x1, x2 = f * d3x + w / 2.0 * d3z, f * d3y + h / 2.0 * d3z, d3z
    total = support = 0.0
    count = 0
    for i in range(len(mx)):
        if abs(ux[i]) < sin_vertical:
            continue
        count += 1
        total += ln[i]
        nx, ny = -uy[i], ux[i]
        ex, ey = v0 - mx[i], v1 - my[i]
        num = nx * ex + ny * ey
        hit = num * num < s2 * (ex * ex + ey * ey)
        if not hit:
            ex, ey = x0 - mx[i] * x2, x1 - my[i] * x2
            num = nx * ex + ny * ey
            hit = num * num < s2 * (ex * ex + ey * ey)
        if hit:
            support += ln[i]
    return total, support, count


@njit(cache=True, nogil=True, error_model="numpy")
def horizon_vote(mx, my, ux, uy, ln, vert, w, h, f, tol_deg, step_deg):
    """The Manhattan check's vote (vanishing_point._manhattan_check): over forward directions on the horizon
    of the verticals ``vert`` (azimuths ``psi`` every ``step_deg``, within the field of view plus 5 degrees,
    in front and imaged inside the image), how much segment length points at the forward VP or at its
    lateral partner. Each segment's line, turned by +-``tol_deg`` about its centre, meets the horizon over
    an interval of azimuths; a forward azimuth and its partner 90 degrees on fall in the same bin modulo 90
    degrees, so one vote per segment counts it for the pair. Returns (found, psi, score, x, y, h1, h2): the
    best azimuth, its score and image point, and the horizon's basis (h1 forward at psi 0, h2 = vert x h1)."""
    h1 = -vert[2] * vert
    h1[2] += 1.0
    h2 = np.zeros(3)
    nh = math.sqrt(h1[0] ** 2 + h1[1] ** 2 + h1[2] ** 2)
    if nh < 0.5:  # verticals pointing along the axis: no horizon in view
        return False, 0.0, 0.0, 0.0, 0.0, h1, h2
    h1 /= nh
    h2[0] = vert[1] * h1[2] - vert[2] * h1[1]
    h2[1] = vert[2] * h1[0] - vert[0] * h1[2]
    h2[2] = vert[0] * h1[1] - vert[1] * h1[0]
    quarter = math.pi / 2
    step = math.radians(step_deg)
    nb = int(round(quarter / step))
    # the horizon line in the image, and each segment's interval of azimuths
    lh0, lh1 = vert[0] / f, vert[1] / f
    lh2 = vert[2] - (vert[0] * w / 2.0 + vert[1] * h / 2.0) / f
    diff = np.zeros(2 * nb + 2)
    tol = math.radians(tol_deg)
    for i in range(len(mx)):
        th = math.atan2(uy[i], ux[i])
        e0 = e1 = 0.0
        for side in range(2):
            a = th + (2 * side - 1) * tol
            lx, ly = -math.sin(a), math.cos(a)
            lc = -(lx * mx[i] + ly * my[i])
            x0, x1, x2 = ly * lh2 - lc * lh1, lc * lh0 - lx * lh2, lx * lh1 - ly * lh0
            dx, dy = (x0 - w / 2.0 * x2) / f, (x1 - h / 2.0 * x2) / f
            e = math.atan2(dx * h2[0] + dy * h2[1] + x2 * h2[2], dx * h1[0] + dy * h1[1] + x2 * h1[2]) % quarter
            if side == 0:
                e0 = e
            else:
                e1 = e
        span = (e1 - e0) % quarter
        lo = e0
        if span > quarter / 2:
            lo, span = e1, quarter - span
        if span < math.radians(30.0):  # a line along the horizon points everywhere on it: no information
            diff[int(lo / step)] += ln[i]
            diff[int((lo + span) / step) + 1] -= ln[i]
    acc = np.cumsum(diff)
    half = math.degrees(math.atan2(w / 2.0, f)) + 5.0
    found, best_psi, best, bx, by = False, 0.0, -1.0, 0.0, 0.0
    for k in range(int(math.ceil(2 * half / step_deg))):
        psi = math.radians(-half + k * step_deg)
        c, sn = math.cos(psi), math.sin(psi)
        d0, d1, d2 = c * h1[0] + sn * h2[0], c * h1[1] + sn * h2[1], c * h1[2] + sn * h2[2]
        if not d2 > 0.1:
            continue
        x, y = f * d0 / d2 + w / 2.0, f * d1 / d2 + h / 2.0
        if not (0 <= x <= w - 1 and 0 <= y <= h - 1):
            continue
        bin_ = min(int(psi % quarter / step), nb - 1)
        sc = acc[bin_] + acc[nb + bin_]
        if sc > best:
            found, best_psi, best, bx, by = True, psi, sc, x, y
    return found, best_psi, best, bx, by, h1, h2


@njit(cache=True, nogil=True, error_model="numpy")
def refine_vp(v0, v1, mx, my, ux, uy, ln, sin_tols):
    """Iterated weighted least squares on the lines of the segments pointing at (v0, v1), one iteration per
    tolerance (``sin_tols``), weights ``length^2 / distance^2``. Returns (v0, v1, var_x, var_y, has_cov,
    inliers, spread): the covariance ``s^2 (A^T W A)^-1``, and the spread of the inliers' directions (the
    sine of the angle between two equal bundles)."""
    m = len(mx)
    nx, ny = -uy, ux
    c = -(nx * mx + ny * my)
    inl = np.zeros(m, np.bool_)
    var_x = var_y = 0.0
    has_cov = False
    for it in range(len(sin_tols)):
        st2 = sin_tols[it] * sin_tols[it]
        s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        n_in = 0
        for i in range(m):
            ddx, ddy = v0 - mx[i], v1 - my[i]
            d2 = ddx * ddx + ddy * ddy + 1.0
            rr = nx[i] * ddx + ny[i] * ddy
            inl[i] = rr * rr < st2 * d2
            if inl[i]:
                n_in += 1
                wt = ln[i] * ln[i] / d2
                s00 += wt * nx[i] * nx[i]
                s01 += wt * nx[i] * ny[i]
                s02 += wt * nx[i] * c[i]
                s11 += wt * ny[i] * ny[i]
                s12 += wt * ny[i] * c[i]
                s22 += wt * c[i] * c[i]
        if n_in < 2:
            break
        det = s00 * s11 - s01 * s01
        if det <= 1e-12 * max(s00 * s11, 1e-300):
            break
        b0, b1 = -s02, -s12
        v0, v1 = (s11 * b0 - s01 * b1) / det, (s00 * b1 - s01 * b0) / det
        ssr = s00 * v0 * v0 + 2 * s01 * v0 * v1 + s11 * v1 * v1 + 2 * (s02 * v0 + s12 * v1) + s22
        s2r = max(ssr, 0.0) / max(n_in - 2, 1)
        var_x, var_y, has_cov = s2r * s11 / det, s2r * s00 / det, True
    sw = sc2 = ss2 = 0.0
    for i in range(m):
        if inl[i]:
            sw += ln[i]
            sc2 += ln[i] * (2 * ux[i] * ux[i] - 1)
            ss2 += ln[i] * (2 * ux[i] * uy[i])
    res = math.sqrt(sc2 * sc2 + ss2 * ss2) / sw if sw > 0 else 1.0
    return v0, v1, var_x, var_y, has_cov, inl, math.sqrt(max(0.0, 1.0 - res * res))


@njit(cache=True, nogil=True, error_model="numpy")
def propagated_vp(v0, v1, mx, my, ux, uy, ln, inl, seg_sigma, same_line_px, uncal_tan2, has_horizon, hx, hy, hb, hvar):
    """The loops of vanishing_point._propagated_sigma (its doc): the supports where ``inl`` grouped into image
    lines (sorted by direction from (v0, v1); a new line where the gap across, at the farther support, exceeds
    ``same_line_px``), each line's edge information (its pieces' summed, scaled by the distinct share of their
    length), normal, residual and variance (plus ``uncal_tan2 d_min^2``, a direction uncertainty), then the
    least-squares step with the horizon ``hx x + hy y = hb`` (variance ``hvar``) if ``has_horizon``. Returns
    (x, y, var_x, var_y, ok) before the floor, var already scaled by chi^2 per degree of freedom (when above 1)."""
    m = len(mx)
    k = np.empty(m, np.int64)
    n = 0
    for i in range(m):
        if inl[i]:
            k[n] = i
            n += 1
    if n == 0:
        return v0, v1, math.inf, math.inf, False
    ang = np.empty(n)
    d = np.empty(n)
    for q in range(n):
        i = k[q]
        ddx, ddy = v0 - mx[i], v1 - my[i]
        ang[q] = math.atan2(-ddy, -ddx)
        d[q] = math.sqrt(ddx * ddx + ddy * ddy)
    order = np.argsort(ang, kind="mergesort")
    i0 = k[order[0]]
    rx, ry = -uy[i0], ux[i0]  # the reference orientation of the normals
    a00 = a01 = a11 = b0 = b1 = chi_a = 0.0
    # per line: accumulate, then close it
    ng = 0
    gi = gnx = gny = gres = 0.0
    glen = 0.0
    gd2 = math.inf
    starts = np.empty(n)
    ends = np.empty(n)
    npieces = 0
    # line sums kept to re-evaluate the residuals after the step: normal, residual, weight
    lnx = np.empty(n)
    lny = np.empty(n)
    lres = np.empty(n)
    lwt = np.empty(n)
    for qq in range(n + 1):
        new_line = qq == n
        if not new_line and qq > 0:
            a, b = order[qq - 1], order[qq]
            new_line = (ang[b] - ang[a]) * max(d[a], d[b]) > same_line_px
        if new_line and npieces > 0:
            # the distinct share of the pieces' extents along the line
            o = np.argsort(starts[:npieces])
            union = 0.0
            end = -math.inf
            for t in range(npieces):
                lo_, hi_ = starts[o[t]], ends[o[t]]
                union += max(0.0, hi_ - max(lo_, end))
                end = max(end, hi_)
            info = gi * union / glen
            norm = math.sqrt(gnx * gnx + gny * gny)
            nx_, ny_ = gnx / norm, gny / norm
            res_ = gres / gi
            var = 1.0 / info + uncal_tan2 * gd2
            wt = 1.0 / var
            a00 += wt * nx_ * nx_
            a01 += wt * nx_ * ny_
            a11 += wt * ny_ * ny_
            b0 -= wt * nx_ * res_
            b1 -= wt * ny_ * res_
            lnx[ng], lny[ng], lres[ng], lwt[ng] = nx_, ny_, res_, wt
            ng += 1
            gi = gnx = gny = gres = glen = 0.0
            gd2 = math.inf
            npieces = 0
        if qq == n:
            break
        q = order[qq]
        i = k[q]
        nx_, ny_ = -uy[i], ux[i]
        sg = 1.0 if nx_ * rx + ny_ * ry >= 0 else -1.0
        lk = max(ln[i], 1.0)
        d2 = d[q] * d[q]
        info = 1.0 / (seg_sigma * seg_sigma * (1.0 / lk + 12.0 * d2 / (lk * lk * lk)))
        res = nx_ * (v0 - mx[i]) + ny_ * (v1 - my[i])
        gi += info
        gnx += info * nx_ * sg
        gny += info * ny_ * sg
        gres += info * res * sg
        glen += lk
        gd2 = min(gd2, d2)
        starts[npieces] = d[q] - lk / 2
        ends[npieces] = d[q] + lk / 2
        npieces += 1
    h_res = 0.0
    if has_horizon:
        h_res = hx * v0 + hy * v1 - hb
        a00 += hx * hx / hvar
        a01 += hx * hy / hvar
        a11 += hy * hy / hvar
        b0 -= hx * h_res / hvar
        b1 -= hy * h_res / hvar
    det = a00 * a11 - a01 * a01
    if not det > 0:
        return v0, v1, math.inf, math.inf, False
    d0, d1 = 0.0, 0.0
    if has_horizon:  # without it the refinement's point stands (vanishing_point._propagated_sigma)
        d0, d1 = (a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det
    for g in range(ng):
        r_ = lres[g] + lnx[g] * d0 + lny[g] * d1
        chi_a += lwt[g] * r_ * r_
    dof = ng - 2
    if has_horizon:
        dof += 1
        r_ = h_res + hx * d0 + hy * d1
        chi_a += r_ * r_ / hvar
    scale = max(1.0, chi_a / dof) if dof > 0 else 1.0
    return v0 + d0, v1 + d1, scale * a11 / det, scale * a00 / det, True


@njit(cache=True, nogil=True, error_model="numpy")
def guideline_angles(v0, v1, mx, my, st, use, share):
    """The guidelines through the VP below it, left and right, among the segments where ``use``: the
    outermost direction (1-degree bins from the VP, 3-degree window, weighted by strength) with at least
    ``share`` of the side's strongest, climbed to its peak; the line is the weighted mean direction of the
    segments within 1.5 degrees of that peak. Returns (found, angle) for left and
    right, and the left's and the right's points (k, 2): those segments' centres."""
    m = len(mx)
    ang = np.zeros(m)
    below = np.zeros(m, np.bool_)
    raw = np.zeros(180)
    for i in range(m):
        if use[i] and my[i] > v1:
            below[i] = True
            ang[i] = math.atan2(my[i] - v1, mx[i] - v0)
            raw[min(int(ang[i] * (180 / math.pi)), 179)] += st[i]
    hist = np.zeros(180)
    for b in range(180):
        hist[b] = raw[b] + (raw[b - 1] if b > 0 else 0.0) + (raw[b + 1] if b < 179 else 0.0)
    found = np.zeros(2, np.bool_)
    angle = np.zeros(2)
    left = right = np.zeros((0, 2))
    for side in range(2):
        lo = 90 if side == 0 else 0  # left (pointing down-left), right
        top = 0.0
        for b in range(lo, lo + 90):
            top = max(top, hist[b])
        if top <= 0:
            continue
        # the outermost strong direction: tile seams lie inside the floor, the wall's lines below the VP
        # (skirting) hug the guideline; a short but contrasted wall boundary must beat long seams
        idx = -1
        for b in range(90):
            if hist[lo + b] >= share * top:
                if side == 0 or idx < 0:
                    idx = b
                    if side == 1:
                        break
        step = 1 if side == 0 else -1
        while 0 < idx < 89 and hist[lo + idx + step] > hist[lo + idx]:
            idx += step  # climb to that peak's top
        peak = (lo + idx + 0.5) * (math.pi / 180)
        sw = sa = 0.0
        near = np.zeros(m, np.bool_)
        count = 0
        for i in range(m):
            if below[i] and abs(ang[i] - peak) < 1.5 * math.pi / 180:
                near[i] = True
                count += 1
                sw += st[i]
                sa += st[i] * ang[i]
        pts = np.empty((count, 2))
        k = 0
        for i in range(m):
            if near[i]:
                pts[k, 0], pts[k, 1] = mx[i], my[i]
                k += 1
        if side == 0:
            left = pts
        else:
            right = pts
        if sw > 0:
            found[side] = True
            angle[side] = sa / sw
    return found, angle, left, right


@njit(cache=True, nogil=True, error_model="numpy")
def floor_edges(
    v0, v1, mx, my, st, use, ratio, share, inner_share, gap, xs, ys, ex, ey, mg, has_pixels, sin_pixel, bin_rad, pshare,
    max_cot,
):  # fmt: skip
    """The floor-edge rule of vanishing_point._floor_edges, both sides (left, right): the lines through the
    VP below it among the segments where ``use`` (grouped by angle from the VP within ``gap``; strength
    ``st``), the outermost strong one (``share`` of the side's strongest), the lowest line within ``ratio``
    inside it (``inner_share``), and, with ``has_pixels``, the lowest line the edge pixels support in that
    wedge (``_lowest_pixel_line``, ``pshare``), when it is lower still; with ``has_pixels`` too, an outer line
    that only the edge pixels support (``_outer_pixel_line``, up to ``max_cot``) outside the outermost strong
    segment line replaces it (a floor edge cut into pieces shorter than a segment). Returns (found (2,), angle (2,),
    left points, right points): each guideline's angle from the VP and its supports (segment centres or
    edge pixels)."""
    m = len(mx)
    found = np.zeros(2, np.bool_)
    angle = np.zeros(2)
    pts_out = [np.zeros((0, 2)), np.zeros((0, 2))]
    sel = np.empty(m, np.int64)
    ang_all = np.empty(m)
    nsel = 0
    for i in range(m):
        if use[i] and my[i] > v1 + 1.0:
            sel[nsel] = i
            ang_all[nsel] = math.atan2(my[i] - v1, mx[i] - v0)
            nsel += 1
    for side in range(2):
        idx = np.empty(nsel, np.int64)
        a = np.empty(nsel)
        n = 0
        for q in range(nsel):
            on = ang_all[q] > math.pi / 2 if side == 0 else ang_all[q] < math.pi / 2
            if on:
                idx[n] = sel[q]
                a[n] = ang_all[q]
                n += 1
        if n == 0:
            continue
        order = np.argsort(a[:n], kind="mergesort")
        a = a[:n][order]
        idx = idx[:n][order]
        # groups
        gstart = np.empty(n, np.int64)
        ng = 0
        gstart[0] = 0
        ng = 1
        for q in range(1, n):
            if a[q] - a[q - 1] > gap:
                gstart[ng] = q
                ng += 1
        sw = np.zeros(ng)
        mean = np.zeros(ng)
        for g in range(ng):
            e = gstart[g + 1] if g + 1 < ng else n
            s_ = 0.0
            sa = 0.0
            for q in range(gstart[g], e):
                w_ = st[idx[q]]
                s_ += w_
                sa += w_ * a[q]
            sw[g] = s_
            mean[g] = sa / max(s_, 1e-12)
        top = sw.max()
        dist = np.abs(1.0 / np.tan(mean))
        outer = -1
        for g in range(ng):
            if sw[g] >= share * top and (outer < 0 or dist[g] > dist[outer]):
                outer = g
        pick = -1
        for g in range(ng):
            if sw[g] >= inner_share * top and dist[g] * ratio >= dist[outer] and dist[g] <= dist[outer]:
                if pick < 0 or dist[g] < dist[pick]:
                    pick = g
        outer_a = mean[outer]
        if has_pixels:
            # the wall's floor edge may be in pieces too short to be segments (door frames, a pillar cut it):
            # the outermost line the edge pixels support strongly, when it lies outside every strong segment
            ok, oa = _outer_pixel_line(v0, v1, xs, ys, ex, ey, mg, side == 0, sin_pixel, bin_rad, share, max_cot)
            if ok and abs(1.0 / math.tan(oa)) > dist[outer] * 1.02:
                outer_a = oa
                pick = -1
                for g in range(ng):
                    if sw[g] >= inner_share * top and dist[g] * ratio >= abs(1.0 / math.tan(oa)):
                        if dist[g] <= abs(1.0 / math.tan(oa)) and (pick < 0 or dist[g] < dist[pick]):
                            pick = g
        line_a = mean[pick] if pick >= 0 else outer_a
        e = (gstart[pick + 1] if pick + 1 < ng else n) if pick >= 0 else 0
        g0 = gstart[pick] if pick >= 0 else 0
        pts = np.empty((e - g0, 2))
        for q in range(g0, e):
            pts[q - g0, 0] = mx[idx[q]]
            pts[q - g0, 1] = my[idx[q]]
        if has_pixels:
            ok, pa, ppts = _lowest_pixel_line(v0, v1, xs, ys, ex, ey, mg, outer_a, ratio, sin_pixel, bin_rad, pshare)
            if ok and (pick < 0 or abs(1.0 / math.tan(pa)) < abs(1.0 / math.tan(line_a))):
                line_a = pa
                pts = ppts
        found[side] = pts.shape[0] > 0
        angle[side] = line_a
        pts_out[side] = pts
    return found, angle, pts_out[0], pts_out[1]


@njit(cache=True, nogil=True, error_model="numpy")
def _angle_votes(v0, v1, xs, ys, ex, ey, mg, left, cot_lo, cot_hi, sin_tol, lo, bin_rad, nb):
    """The edge pixels below the VP (v0, v1) on one side (``left``), with ``|dx / dy|`` within [cot_lo,
    cot_hi], whose edge points at the VP (within ``asin(sin_tol)``), voting by gradient magnitude over their
    angle from the VP (y down) in ``nb`` bins of ``bin_rad`` from ``lo``. Returns (votes, the votes' angle
    sums, each pixel's bin or -1, the votes smoothed over three bins)."""
    n = len(xs)
    hist = np.zeros(nb)
    asum = np.zeros(nb)
    bins = np.full(n, -1, np.int64)
    s2 = sin_tol * sin_tol
    for i in range(n):
        dy = ys[i] - v1
        if dy <= 2.0:
            continue
        dx = xs[i] - v0
        if (dx >= 0) if left else (dx <= 0):
            continue
        c = abs(dx) / dy
        if c > cot_hi or c < cot_lo:
            continue
        gx, gy = np.float64(ex[i]), np.float64(ey[i])
        dot = gx * dx + gy * dy
        if dot * dot >= s2 * (gx * gx + gy * gy) * (dx * dx + dy * dy):
            continue
        aa = math.atan2(dy, dx)
        b = min(max(int((aa - lo) / bin_rad) + 1, 0), nb - 1)
        bins[i] = b
        hist[b] += mg[i]
        asum[b] += mg[i] * aa
    sm = np.empty(nb)
    for b in range(nb):
        sm[b] = hist[b] + (hist[b - 1] if b > 0 else 0.0) + (hist[b + 1] if b + 1 < nb else 0.0)
    return hist, asum, bins, sm


@njit(cache=True, nogil=True, error_model="numpy")
def _voted_angle(hist, asum, sm, share, last):
    """The peak of the smoothed votes ``sm`` reached from the first (or, ``last``, the last) bin with ``share``
    of the best, climbing away from that end; its votes' weighted mean angle over three bins. Returns
    (found, angle, first bin, last bin of the three)."""
    best = sm.max()
    nb = len(sm)
    if not best > 0:
        return False, 0.0, 0, -1
    j = -1
    for b in range(nb):
        if sm[b] >= share * best and (last or j < 0):
            j = b
    step = -1 if last else 1
    while 0 <= j + step < nb and sm[j + step] > sm[j]:
        j += step
    lo_b, hi_b = max(j - 1, 0), min(j + 1, nb - 1)
    wsum = 0.0
    sa = 0.0
    for b in range(lo_b, hi_b + 1):
        wsum += hist[b]
        sa += asum[b]
    if not wsum > 0:
        return False, 0.0, 0, -1
    return True, sa / wsum, lo_b, hi_b


@njit(cache=True, nogil=True, error_model="numpy")
def _outer_pixel_line(v0, v1, xs, ys, ex, ey, mg, left, sin_tol, bin_rad, share, max_cot):
    """The outermost line through the VP (v0, v1) below it on one side (``left``) that the edge pixels support
    strongly (``_angle_votes``): the outermost bin with ``share`` of the side's best (nearest the horizon: the
    largest angle on the left, towards pi, the smallest on the right), climbed to its peak, its weighted mean
    angle over three bins; only lines with ``|dx / dy|`` at most ``max_cot`` (a floor edge no further than
    the widest plausible corridor). Returns (found, angle)."""
    lo = math.pi / 2 if left else 0.0
    nb = int((math.pi / 2) / bin_rad) + 3
    hist, asum, _, sm = _angle_votes(v0, v1, xs, ys, ex, ey, mg, left, 0.0, max_cot, sin_tol, lo, bin_rad, nb)
    ok, angle, _, _ = _voted_angle(hist, asum, sm, share, left)
    return ok, angle


@njit(cache=True, nogil=True, error_model="numpy")
def _lowest_pixel_line(v0, v1, xs, ys, ex, ey, mg, outer, ratio, sin_tol, bin_rad, share):
    """The lowest line through the VP (v0, v1), on the side of the outer line at angle ``outer`` (from the VP,
    y down) and no more than ``ratio`` inside it in lateral distance (``|dx / dy|``), that the edge pixels
    support (``_angle_votes``): the innermost bin with ``share`` of the wedge's best, climbed to its peak,
    its weighted mean angle over three bins. Returns (found, angle, points: the pixels of those bins)."""
    left = outer > math.pi / 2
    cot_outer = abs(1.0 / math.tan(outer))
    inner = math.atan2(1.0, (-1.0 if left else 1.0) * cot_outer / ratio)
    lo, hi = min(outer, inner), max(outer, inner)
    nb = int((hi - lo) / bin_rad) + 3
    hist, asum, bins, sm = _angle_votes(
        v0, v1, xs, ys, ex, ey, mg, left, cot_outer / ratio, cot_outer * 1.02, sin_tol, lo, bin_rad, nb
    )
    ok, angle, lo_b, hi_b = _voted_angle(hist, asum, sm, share, not left)
    if not ok:
        return False, 0.0, np.zeros((0, 2))
    cnt = 0
    for i in range(len(xs)):
        if lo_b <= bins[i] <= hi_b:
            cnt += 1
    pts = np.empty((cnt, 2))
    k = 0
    for i in range(len(xs)):
        if lo_b <= bins[i] <= hi_b:
            pts[k, 0] = xs[i]
            pts[k, 1] = ys[i]
            k += 1
    return True, angle, pts


def compile_all() -> None:
    """Compile (or load from the cache) every kernel for the argument types the estimator passes."""
    f8 = np.linspace(1.0, 8.0, 8)
    i4 = np.arange(8, dtype=np.int32)
    f4 = np.linspace(-4.0, 4.0, 8).astype(np.float32)
    g = np.arange(64, dtype=np.int16).reshape(8, 8)
    xs, ys, ex, ey, mg = edge_pixels(g, g.T.copy(), 0.12, 6)
    line_segments(xs, ys, ex, ey, mg, 8, 8, 8.0, 6.0, 4.0)
    line_segments(i4, i4, f4, f4, i4.astype(np.uint8), 8, 8, 8.0, 6.0, 4.0)
    vert = np.array([0.0, 1.0, 0.0])
    vertical_direction(f8, f8, f8 / 9, f8 / 9, f8, 8, 8, 8.0, 0.3, 0.03, 4)
    scored_hypotheses(
        f8, f8[::-1].copy(), f8 / 9, f8[::-1] / 9, f8, f8 / 9, 4, 4, 0.08, 8, 8, True, vert, 8.0, 0.05, 0.5, 8, 0.03, 12
    )
    cols = np.ascontiguousarray(np.stack([f8, f8, f8 / 9, f8[::-1] / 9, f8, f8, f8]))
    oblique_columns(cols, 0.1)
    reranked_best(
        f8,
        f8[::-1].copy(),
        f8,
        4,
        0.7,
        3.0,
        f8,
        f8,
        f8 / 9,
        f8 / 9,
        f8,
        0.03,
        i4,
        i4,
        f4,
        f4,
        i4.astype(np.uint8),
        0.2,
        1500,
        0.07,
    )
    pair_support(f8, f8, f8 / 9, f8 / 9, f8, 1.0, 2.0, vert, 8, 8, 8.0, 0.0003, 0.3)
    refine_vp(1.0, 2.0, f8, f8[::-1].copy(), f8 / 9, f8 / 9, f8, np.array([0.03, 0.03, 0.02]))
    guideline_angles(1.0, 2.0, f8, f8, f8, np.ones(8, np.bool_), 0.2)
    for has_horizon in (True, False):
        propagated_vp(
            1.0, 2.0, f8, f8[::-1].copy(), f8 / 9, f8 / 9, f8, np.ones(8, np.bool_), 0.5, 3.0, 0.0, has_horizon,
            0.0, 1.0, 2.0, 8.0,
        )  # fmt: skip
    horizon_vote(f8, f8, f8 / 9, f8 / 9, f8, vert, 8, 8, 8.0, 1.0, 0.5)
    for has_pixels in (True, False):
        floor_edges(
            1.0, 0.0, f8, f8, f8, np.ones(8, np.bool_), 1.4, 0.2, 0.05, 0.02, i4, i4, f4, f4, i4.astype(np.uint8),
            has_pixels, 0.07, 0.01, 0.2, 4.0,
        )  # fmt: skip


if __name__ == "__main__":  # python -m vnav.common.vp_kernels: fill the cache (make venv does)
    compile_all()
