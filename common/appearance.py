"""Appearance: image representations, comparison, and causal tracking of the place along a route.

Representations (``REPRESENTATIONS``), each a function from grey images to float32 vectors compared by
squared Euclidean distance (SSD in that space), so one code path serves them all:

- ``ssd``: the paper's comparison, the raw image as it is stored (no normalisation at all).
- ``norm``: downsampled (area) to ``width x height``, zero mean, unit norm (SSD = 2 - 2 NCC).
- ``patch``: downsampled, then every ``patch x patch`` block normalised to zero mean, unit variance
  (SeqSLAM's patch normalisation), then unit norm.
- ``lcn``: downsampled, then local contrast normalisation: subtract a Gaussian-weighted local mean and
  divide by the local standard deviation (scale ``sigma`` pixels), clip at +-``clip`` (a saturated lamp
  or a specular spot cannot dominate), then unit norm. Robust to global and slowly varying lighting,
  which is what changes between a teach run and a repeat run.
- ``lcn-pca`` (the default): ``lcn`` projected on the first ``dims`` (128) principal components of the
  references themselves (fitted when the map is loaded) and renormalised: 6x shorter vectors, so a global
  search over 100,000 references is a 128-float dot product each. The projection costs a little accuracy,
  so it is applied only to maps of at least ``pca_min_refs`` references, where speed needs it.

``docs/appearance.md`` has the measurements behind the choice.

The paper's matching is two functions: ``ssd`` (the sum of squared differences, in any of these
spaces) and ``causal_search`` (only the last recognised reference and those after it are candidates).

Causal tracking (``PlaceTracker``), that search grown into a filter: a discrete Bayes filter (an HMM)
over the reference index of the links. Prediction moves the belief forward by the motion prior (odometry
distance mapped through the references' positions along the link, or a default advance per frame), with
diffusion; the update uses a likelihood from the query's distances standardised against a fixed background
sample of the map (``z``: how many standard deviations better than an unrelated reference a candidate is).
While tracking, only a window of references around the belief is compared; when the best candidate in the window stops
being distinctive for a few frames the tracker reports ``lost`` and runs the same filter over every
reference of every link until its belief concentrates again (``relocalised``).

Everything here is pure: arrays and numbers in and out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vnav.common.errors import VnavError

# ---------------------------------------------------------------------------------------------
# Representations


@dataclass(frozen=True)
class Representation:
    """How an image becomes a vector. ``dims`` > 0 adds a PCA projection (fitted on the references)."""

    kind: str = "lcn"  # ssd | norm | patch | lcn
    width: int = 32
    height: int = 24
    sigma: float = 2.0  # lcn: scale of the local mean and deviation, pixels of the downsampled image
    patch: int = 4  # patch: block side, pixels of the downsampled image
    clip: float = 1.5  # lcn: normalised values are clipped here, so a saturated light cannot dominate
    floor_std: float = 16.0  # lcn: grey levels added to the local deviation, so flat areas stay flat
    norm_floor: float = 0.0  # lcn: vectors shorter than this (per sqrt(dims)) are not scaled up to unit
    #                          length, so featureless views stay alike (used to measure change for selection)
    shift: float = 0.1  # horizontal shift searched each way, fraction of the width (heading/lateral error)
    shift_steps: int = 2  # offsets each side of zero within ``shift`` (2: -s, -s/2, 0, s/2, s)
    dims: int = 128  # PCA components; 0 = none
    pca_min_refs: int = 4096  # smaller maps keep the full vector (more accurate, and fast enough there)

    def describe(self) -> str:
        if self.kind == "ssd":
            return "ssd (raw image)"
        s = f"{self.kind} {self.width}x{self.height}"
        if self.kind == "lcn":
            s += f" sigma {self.sigma:g}"
        if self.kind == "patch":
            s += f" patch {self.patch}"
        return s + (f" pca {self.dims}" if self.dims else "")


REPRESENTATIONS: dict[str, Representation] = {
    "ssd": Representation("ssd", dims=0, shift=0.0),
    "norm": Representation("norm", dims=0),
    "patch": Representation("patch", dims=0),
    "lcn": Representation("lcn", dims=0),
    "lcn-pca": Representation("lcn", dims=128),
    "lcn-ms": Representation("lcn-ms", dims=0),
    "hog": Representation("hog", dims=0),
}
# What reference selection measures appearance change with: the matcher's lcn, except that a featureless
# view is not blown up to full contrast (its sensor noise would look like change at every frame).
SELECTION_REPRESENTATION = Representation("lcn", dims=0, norm_floor=0.15)
DEFAULT_REPRESENTATION = "lcn-pca"


def representation(name: str) -> Representation:
    try:
        return REPRESENTATIONS[name]
    except KeyError:
        raise VnavError(f"unknown representation {name!r} (one of: {', '.join(REPRESENTATIONS)})") from None


def area_matrix(n_out: int, n_in: int) -> np.ndarray:
    """(n_out, n_in) weights that average input cells onto output cells by overlap (area resampling)."""
    edges = np.linspace(0.0, n_in, n_out + 1)
    m = np.zeros((n_out, n_in), np.float32)
    for i in range(n_out):
        a, b = edges[i], edges[i + 1]
        for j in range(int(math.floor(a)), min(n_in, int(math.ceil(b)))):
            m[i, j] = min(b, j + 1) - max(a, j)
        m[i] /= m[i].sum()
    return m


def gauss_matrix(n: int, sigma: float) -> np.ndarray:
    """(n, n) Gaussian smoothing with rows renormalised at the borders (no dark halo)."""
    x = np.arange(n, dtype=np.float32)
    g = np.exp(-0.5 * ((x[:, None] - x[None, :]) / sigma) ** 2)
    return (g / g.sum(1, keepdims=True)).astype(np.float32)


def _as_batch(images) -> np.ndarray:
    """A list of equal-sized 2-D images or an (n, h, w) array -> float32 (n, h, w)."""
    if isinstance(images, np.ndarray) and images.ndim == 3:
        arr = images
    else:
        images = list(images)
        if not images:
            raise VnavError("no images to describe")
        shapes = {np.shape(im) for im in images}
        if len(shapes) != 1:
            raise VnavError(f"images of different sizes: {sorted(shapes)[:3]}")
        arr = np.stack(images)
    if arr.ndim != 3 or arr.shape[1] < 2 or arr.shape[2] < 2:
        raise VnavError(f"expected grey images (n, height, width), got shape {arr.shape}")
    return arr.astype(np.float32, copy=False)


def _unit(v: np.ndarray, floor: float = 0.0) -> np.ndarray:
    v = v - v.mean(axis=1, keepdims=True)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.maximum(n, max(1e-9, floor * math.sqrt(v.shape[1])))


class Encoder:
    """Turns images into descriptors for one representation; ``fit`` learns the PCA from references."""

    def __init__(self, rep: Representation):
        if rep.kind not in ("ssd", "norm", "patch", "lcn", "lcn-ms", "hog"):
            raise VnavError(f"unknown representation kind {rep.kind!r}")
        if rep.kind == "patch" and (rep.width % rep.patch or rep.height % rep.patch):
            raise VnavError(f"patch {rep.patch} does not divide {rep.width}x{rep.height}")
        self.rep = rep
        self.mean: np.ndarray | None = None
        self.basis: np.ndarray | None = None  # (dims, raw dims)
        self.identity = False  # fitted on a map too small to need the projection
        self._mats: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._gy2: np.ndarray | None = None  # lcn-ms: the coarser octave's smoothing, made on first use
        self._gx2: np.ndarray | None = None
        self._gy = gauss_matrix(rep.height, rep.sigma)
        self._gx = gauss_matrix(rep.width, rep.sigma)

    @property
    def fitted(self) -> bool:
        return self.rep.dims == 0 or self.basis is not None or self.identity

    @property
    def projected(self) -> bool:
        return self.basis is not None

    def _resample(self, x: np.ndarray) -> np.ndarray:
        n, h, w = x.shape
        key = (h, w)
        if key not in self._mats:
            self._mats[key] = (area_matrix(self.rep.height, h), area_matrix(self.rep.width, w).T.copy())
        ry, rxt = self._mats[key]
        return ry @ x @ rxt

    def offsets(self, width: int) -> list[int]:
        """Column offsets of the query crops searched for an image ``width`` wide (references: 0)."""
        m = self.margin(width)
        k = self.rep.shift_steps
        if m == 0 or k == 0:
            return [0]
        return sorted({int(round(m * i / k)) for i in range(-k, k + 1)})

    def margin(self, width: int) -> int:
        return int(round(self.rep.shift * width)) if self.rep.shift > 0 and width >= 8 else 0

    def raw(self, images, offset: int = 0) -> np.ndarray:
        """Descriptors before the projection, (n, raw dims) float32, of the central crop (moved
        ``offset`` columns) that leaves room for the shift search."""
        x = _as_batch(images)
        m = self.margin(x.shape[2])
        if m:
            x = x[:, :, m + offset : x.shape[2] - m + offset]
        return self._describe(x)

    def _describe(self, x: np.ndarray) -> np.ndarray:
        if self.rep.kind == "ssd":
            return x.reshape(len(x), -1)
        x = self._resample(x)
        if self.rep.kind == "norm":
            return _unit(x.reshape(len(x), -1))
        if self.rep.kind == "patch":
            p, (n, h, w) = self.rep.patch, x.shape
            b = x.reshape(n, h // p, p, w // p, p).transpose(0, 1, 3, 2, 4).reshape(n, -1, p * p)
            b = (b - b.mean(-1, keepdims=True)) / (b.std(-1, keepdims=True) + 1.0)
            return _unit(b.reshape(n, -1))
        if self.rep.kind == "hog":
            return _unit(self._hog(x))
        y = self._lcn(x, self._gy, self._gx)
        if self.rep.kind == "lcn-ms":
            # The same normalisation one octave coarser (2x2 area means): larger structures (a door frame,
            # the end wall's edges) weigh beside the fine texture, and a small misalignment costs less.
            n, h, w = x.shape
            x2 = x[:, : h // 2 * 2, : w // 2 * 2].reshape(n, h // 2, 2, w // 2, 2).mean((2, 4))
            if self._gy2 is None:
                self._gy2, self._gx2 = gauss_matrix(h // 2, self.rep.sigma), gauss_matrix(w // 2, self.rep.sigma)
            y2 = self._lcn(x2, self._gy2, self._gx2)
            a = _unit(y.reshape(n, -1), self.rep.norm_floor)
            b = _unit(y2.reshape(n, -1), self.rep.norm_floor)
            return np.concatenate([a, b], axis=1) / math.sqrt(2.0)
        return _unit(y.reshape(len(x), -1), self.rep.norm_floor)

    def _lcn(self, x: np.ndarray, gy: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """Local contrast normalisation: minus the Gaussian local mean, over the local deviation (floored)."""
        m = gy @ x @ gx.T
        d = x - m
        v = gy @ (d * d) @ gx.T
        return np.clip(d / np.sqrt(v + self.rep.floor_std**2), -self.rep.clip, self.rep.clip)

    def _hog(self, x: np.ndarray) -> np.ndarray:
        """Histograms of oriented gradients over ``patch`` x ``patch`` cells (HOG/CoHOG-style regions):
        unsigned orientation in 8 bins, magnitude-weighted, each cell normalised by its 3x3 neighbourhood
        (so a region's lighting does not matter, only the layout of its edges)."""
        n, h, w = x.shape
        p = self.rep.patch
        gx = np.zeros_like(x)
        gy = np.zeros_like(x)
        gx[:, :, 1:-1] = x[:, :, 2:] - x[:, :, :-2]
        gy[:, 1:-1, :] = x[:, 2:, :] - x[:, :-2, :]
        mag = np.sqrt(gx * gx + gy * gy)
        ang = np.mod(np.arctan2(gy, gx), math.pi) * (8 / math.pi)
        b0 = np.floor(ang).astype(np.int64) % 8
        frac = ang - np.floor(ang)
        ch, cw = h // p, w // p
        hist = np.zeros((n, ch, cw, 8), np.float32)
        for bins, wgt in ((b0, 1 - frac), ((b0 + 1) % 8, frac)):
            v = (mag * wgt)[:, : ch * p, : cw * p]
            bb = bins[:, : ch * p, : cw * p]
            for k in range(8):
                hist[..., k] += (v * (bb == k)).reshape(n, ch, p, cw, p).sum((2, 4))
        e = np.sqrt((hist * hist).sum(-1))  # cell energy
        pad = np.pad(e * e, ((0, 0), (1, 1), (1, 1)))
        nb = sum(pad[:, i : i + ch, j : j + cw] for i in range(3) for j in range(3))
        hist = hist / np.sqrt(nb / 9 + (self.rep.floor_std * p) ** 2)[..., None]
        return np.sqrt(np.minimum(hist, 1.0)).reshape(n, -1)

    def fit(self, images, max_samples: int = 20000) -> Encoder:
        """Learn the PCA basis from (a sample of) the reference images; no-op without ``dims``."""
        if self.rep.dims == 0:
            return self
        x = self.raw(images) if not (isinstance(images, np.ndarray) and images.ndim == 2) else images
        return self.fit_raw(x, max_samples)

    def fit_raw(self, x: np.ndarray, max_samples: int = 20000) -> Encoder:
        self.mean, self.basis, self.identity = None, None, False
        if self.rep.dims == 0:
            return self
        if len(x) < self.rep.pca_min_refs or x.shape[1] <= self.rep.dims:
            self.identity = True
            return self
        if len(x) > max_samples:
            x = x[np.linspace(0, len(x) - 1, max_samples).astype(int)]
        self.mean = x.mean(0)
        c = x - self.mean
        cov = (c.T @ c).astype(np.float64) / max(1, len(c) - 1)
        w, v = np.linalg.eigh(cov)
        order = np.argsort(w)[::-1][: min(self.rep.dims, len(w))]
        self.basis = v[:, order].T.astype(np.float32)
        return self

    def project(self, raw: np.ndarray) -> np.ndarray:
        if self.rep.dims == 0 or self.identity:
            return raw.astype(np.float32, copy=False)
        if self.basis is None:
            raise VnavError("the PCA projection is not fitted (load references first)")
        y = (raw - self.mean) @ self.basis.T
        return (y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-9)).astype(np.float32)

    def encode(self, images) -> np.ndarray:
        """Reference descriptors (n, D)."""
        return self.project(self.raw(images))

    def encode_query(self, image: np.ndarray) -> np.ndarray:
        """One query's descriptors at every searched shift, (shifts, D)."""
        image = np.asarray(image)
        if image.ndim != 2:
            raise VnavError(f"expected one grey image (height, width), got shape {image.shape}")
        offs = self.offsets(image.shape[1])
        if len(offs) == 1:
            return self.project(self.raw(image[None]))
        m, w = self.margin(image.shape[1]), image.shape[1]
        crops = np.stack([image[:, m + o : w - m + o] for o in offs]).astype(np.float32)
        return self.project(self._describe(crops))

    def encode_queries(self, images) -> list[np.ndarray]:
        """Many queries (of one size) at once: a list of (shifts, D) arrays."""
        x = _as_batch(images)
        per = np.stack([self.project(self.raw(x, o)) for o in self.offsets(x.shape[2])], axis=1)
        return list(per)


def sq_norms(desc: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", desc, desc).astype(np.float32)


def ssd(query: np.ndarray, refs: np.ndarray, ref_sq: np.ndarray) -> np.ndarray:
    """The paper's comparison, the sum of squared differences between the query and each reference, in a
    representation's space (with ``ssd``, the raw images): |r|^2 + |q|^2 - 2 r.q, at least 0.

    ``query`` is one descriptor (D,) or one per searched shift (S, D); with shifts, each reference's
    distance is the smallest over them. ``ref_sq`` is ``sq_norms(refs)``."""
    # the paper's SSD (section 3, unnumbered): SSD(I, R_k) = sum over pixels (I - R_k)^2
    if query.ndim == 1:
        d = ref_sq - 2.0 * (refs @ query) + float(query @ query)
    else:
        dots = refs @ query.T  # (N, S): the references' layout makes this the fast product
        dots *= -2.0
        dots += sq_norms(query)[None, :]
        d = dots.min(axis=1)
        d += ref_sq
    return np.maximum(d, 0.0, out=d)


ALIAS_MAX_REFS = 4096  # maps up to this size get their look-alikes (``Database.aliases``) computed at load
ALIAS_STEPS = 2  # look-alikes of look-alikes too: end walls are alike in chains (D's end ~ C's ~ B's)
ALIAS_NEAR = 2  # the believed place whose look-alikes are set aside: its reference and two either side
BLANK_STD = 8.0  # grey levels: an image with less contrast than this shows nothing to recognise


def blank_images(images) -> np.ndarray:
    """Featureless images (black, as in a tunnel or with the lens covered, or uniform): their pixels'
    standard deviation is under ``BLANK_STD`` grey levels, a few times the sensor noise. Normalisation
    would blow their noise up to full contrast; as references they are no evidence of where the robot is."""
    x = np.asarray(images)
    return x.reshape(len(x), -1).std(axis=1) < BLANK_STD


def blank_rows(desc: np.ndarray) -> np.ndarray:
    """Descriptors with (almost) no spread: the blank references of a database built from descriptors."""
    sd = desc.std(axis=1)
    return sd < 0.1 * (float(np.median(sd)) + 1e-12)


def causal_search(
    query: np.ndarray, refs: np.ndarray, ref_sq: np.ndarray, previous: int, ahead: int
) -> tuple[int, float]:
    """The paper's causal search: references are ordered in the direction of motion, so the current
    image is compared only with the one recognised last and the ``ahead`` after it. Returns (index of the
    best, its SSD). ``PlaceTracker`` is this rule grown into a filter (a window around its belief)."""
    # the paper's causal search (section 3, unnumbered): k(t) = argmin, k(t-1) <= k <= k(t-1) + ahead, of SSD(I_t, R_k)
    lo = min(max(0, previous), len(refs) - 1)
    hi = min(len(refs), lo + ahead + 1)
    d = ssd(query, refs[lo:hi], ref_sq[lo:hi])
    best = int(np.argmin(d))
    return lo + best, float(d[best])


# ---------------------------------------------------------------------------------------------
# The reference database: every link's descriptors, concatenated in a fixed order.


@dataclass
class Database:
    """Descriptors of all references of all links, concatenated; ``starts[i]`` is link i's first row."""

    names: list[str]
    desc: np.ndarray  # (N, D) float32
    positions: np.ndarray  # (N,) metres along its link (or the index, when unknown)
    starts: np.ndarray  # (L + 1,) int: link i occupies rows starts[i]:starts[i+1]
    sq: np.ndarray = field(init=False)
    link_of: np.ndarray = field(init=False)
    first: np.ndarray = field(init=False)  # per row: the first and last row of its link
    last: np.ndarray = field(init=False)
    key: np.ndarray = field(init=False)  # per row: a globally sorted key (link, position) for lookups
    background: np.ndarray = field(init=False)
    blank: np.ndarray | None = None  # per row: a featureless reference (a black frame), no evidence of place
    successors: list | None = None  # per link: the links that start where it ends (None: topology unknown)
    _aliases: list | None = field(default=None, init=False, repr=False)
    _bg_desc: np.ndarray = field(init=False, repr=False)
    _bg_sq: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.desc = np.ascontiguousarray(self.desc, np.float32)
        self.sq = sq_norms(self.desc)
        counts = np.diff(self.starts)
        if len(self.names) != len(counts) or (counts <= 0).any() or self.starts[-1] != len(self.desc):
            raise VnavError("reference database: every link needs at least one reference")
        self.link_of = np.repeat(np.arange(len(self.names)), counts)
        self.first = self.starts[:-1][self.link_of].astype(np.int64)
        self.last = (self.starts[1:][self.link_of] - 1).astype(np.int64)
        self.positions = np.asarray(self.positions, np.float64)
        if len(self.positions) != len(self.desc) or not np.all(np.isfinite(self.positions)):
            raise VnavError("reference database: one finite position per reference")
        if np.any((np.diff(self.positions) < 0) & (np.diff(self.link_of) == 0)):
            raise VnavError("reference database: positions must not decrease along a link")
        span = float(np.abs(self.positions).max()) * 2 + 1e6
        self.key = self.link_of * span + self.positions
        if self.blank is None:
            self.blank = blank_rows(self.desc)
        self.blank = np.asarray(self.blank, bool)
        n_bg = min(len(self.desc), 512)
        self.background = np.unique(np.linspace(0, len(self.desc) - 1, n_bg).astype(int))
        self._bg_desc = np.ascontiguousarray(self.desc[self.background])
        self._bg_sq = self.sq[self.background]

    @classmethod
    def build(
        cls, encoder: Encoder, links: Sequence[tuple[str, np.ndarray, np.ndarray | None]], fit: bool = True
    ) -> Database:
        """From (name, images (n, h, w), positions or None) per link; fits the encoder's PCA on them
        (unless ``fit`` is False: the encoder was fitted already, on several experiences' references)."""
        raws = [
            np.concatenate([encoder.raw(imgs[a : a + 8192]) for a in range(0, len(imgs), 8192)]) for _, imgs, _ in links
        ]
        if fit:
            encoder.fit_raw(np.concatenate(raws))
        descs = [encoder.project(r) for r in raws]
        pos = [
            np.arange(len(d), dtype=np.float64) if p is None else np.asarray(p, np.float64)
            for d, (_, _, p) in zip(descs, links, strict=True)
        ]
        starts = np.concatenate([[0], np.cumsum([len(d) for d in descs])])
        blank = np.concatenate([blank_images(imgs) for _, imgs, _ in links])
        return cls([n for n, _, _ in links], np.concatenate(descs), np.concatenate(pos), starts, blank=blank)

    def __len__(self) -> int:
        return len(self.desc)

    def count(self, link: int) -> int:
        return int(self.starts[link + 1] - self.starts[link])

    def locate(self, row: int) -> tuple[str, int]:
        li = int(self.link_of[row])
        return self.names[li], int(row - self.starts[li])

    def next_rows(self, link: int, k: int) -> np.ndarray:
        """The first ``k`` rows of every link that starts where ``link`` ends (empty: unknown or none)."""
        if not self.successors or link >= len(self.successors):
            return np.zeros(0, np.int64)
        rows = [np.arange(self.starts[j], min(self.starts[j] + k, self.starts[j + 1])) for j in self.successors[link]]
        return np.concatenate(rows).astype(np.int64) if rows else np.zeros(0, np.int64)

    def aliases(self, row: int, z_max: float) -> np.ndarray:
        """The rows of other links that look like ``row`` (issue 14): the distance between the two, standardised
        against either one's distances to the background sample, is at most ``z_max`` (a distinctive match,
        as a query's would be). The end walls of an office are the typical case: a query that fits another
        link's look-alike better than its own is no evidence of being there. Computed once (with the first
        ``z_max`` asked), on maps of at most ``ALIAS_MAX_REFS`` references (larger maps: none)."""
        if len(self.desc) > ALIAS_MAX_REFS:
            return np.zeros(0, np.int64)
        if self._aliases is None:
            out = []
            bg = self._bg_desc
            for a in range(0, len(self.desc), 512):
                x = self.desc[a : a + 512]
                dbg = self.sq[a : a + 512, None] + self._bg_sq[None, :] - 2.0 * (x @ bg.T)
                mu, sd = dbg.mean(1, keepdims=True), dbg.std(1, keepdims=True) + 1e-9
                z = (self.sq[a : a + 512, None] + self.sq[None, :] - 2.0 * (x @ self.desc.T) - mu) / sd
                z[self.link_of[a : a + 512, None] == self.link_of[None, :]] = np.inf
                out.append(z <= z_max)
            alike = np.concatenate(out)
            alike |= alike.T  # either one fits the other distinctively
            self._aliases = [np.flatnonzero(r) for r in alike]
        return self._aliases[row]

    def profile(self, query: np.ndarray, link: int, max_n: int = 512) -> np.ndarray:
        """The distance of the query to every reference of ``link`` (with the shift search), in order;
        at most ``max_n`` of them, evenly spaced along the link when it has more (the paper's Fig. 8)."""
        a, b = int(self.starts[link]), int(self.starts[link + 1])
        rows = np.unique(np.linspace(a, b - 1, min(max_n, b - a)).round().astype(np.int64))
        return ssd(query, self.desc[rows], self.sq[rows])

    def standardised(self, query: np.ndarray, rows: np.ndarray | slice | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(raw distances, z) for the given rows (all if None), z against the background sample."""
        bg = ssd(query, self._bg_desc, self._bg_sq)
        mu, sd = float(bg.mean()), float(bg.std()) + 1e-9
        if rows is None and query.ndim == 2 and len(self.desc) > 4096:
            # A large map: every reference at the centre shift, then the shift search for the best 1%
            # (the others keep the centre distance, an upper bound of their best over shifts).
            d = ssd(query[len(query) // 2], self.desc, self.sq)
            k = max(256, len(d) // 100)
            cand = np.argpartition(d, k)[:k]
            d[cand] = ssd(query, self.desc[cand], self.sq[cand])
        elif rows is None:
            d = ssd(query, self.desc, self.sq)
        else:
            d = ssd(query, self.desc[rows], self.sq[rows])
        return d, (d - mu) / sd


# ---------------------------------------------------------------------------------------------
# Causal tracking


@dataclass(frozen=True)
class TrackerParams:
    """The filter's knobs. Advances are in references per frame; odometry overrides ``advance``."""

    advance: float = 1.0  # expected advance per frame without odometry (offline runs: a query per ref)
    spread: float = 0.6  # std of that advance, references
    odom_spread: float = 0.15  # std of the advance with odometry, as a fraction of the distance + 0.3 ref
    temperature: float = 1.0  # likelihood exp(-z / T)
    window: int = 24  # references compared beyond the belief's support while tracking
    lost_z: float = -2.0  # a match is distinctive when its z is below this
    lost_margin: float = 1.0  # evidence of being lost: a reference outside the window beats the window's
    lost_cusum: float = 10.0  # best by more than this (z units); lost when the running sum (CUSUM) of
    #                          the excess exceeds ``lost_cusum``
    far_margin: float = 1.5  # topology known: the margin for places the robot cannot drive to next (issue 14)
    check_every: int = 0  # frames between those checks against every reference; 0: one per 2,000 refs
    reloc_mass: float = 0.6  # relocalised when the global belief holds this mass within one reference
    reloc_frames: int = 3  # ...for this many frames in a row, with a distinctive match
    top_k: int = 5
    # The window ahead grows with the advance since the last confident match (issue 14): 3 sigma of
    # where the robot can be, sigma = 1 reference + ``window_growth`` of that advance (odometry's and the
    # references' spacing error), never less than ``window``.
    window_growth: float = 0.15
    confident: float = 0.5  # posterior mass within one reference that counts as a confident match
    # Parts that can be switched off, to measure what each earns (``vnav bench place``):
    sequence: bool = True  # the belief carries over frames (off: each frame alone within the window)
    motion: bool = True  # the motion prior advances the belief (off: diffusion only, no expected advance)
    blank_rule: bool = True  # featureless references are no evidence (off: matched like any other)
    alias_rule: bool = True  # the believed place's look-alikes elsewhere are no evidence against it
    handover: bool = True  # at a link's end, a distinctive next link's start is tracked on at once
    # With odometry, a frame's likelihood counts for how far the view moved since the last frame: a frame
    # that moved ``evidence_m`` or turned ``evidence_rad`` is one full observation, one that moved less that
    # share of one, at least ``evidence_min``. Frames 3 cm apart see the same view under the same light, so
    # their errors are not independent, and counted in full a look-alike that fits a little better for a
    # metre pinned the belief against odometry (issue 14). The units are what makes a view new to the
    # descriptor, not the map's reference spacing (a sparse map made every frame count as little as a
    # stationary one, and the turns at nodes too, whose frames hand the belief over to the next link).
    # Travel: the local normalisation's scale, 2 cells of 32 over 60 degrees, is 3.75 degrees, which the
    # walls 2 m ahead and 1 m to the side sweep after ``dz = angle (X^2 + Z^2) / X``, 0.33 m. Turn: the
    # matcher searches horizontal shifts of +-0.1 of the width (+-6 degrees), so a turn within that span
    # matches the same references at another shift; a view turned by the whole span (0.21 rad) is new.
    # (Measured, a turn unit of 0.065 rad counted a servoed robot's weave as new views and delayed one
    # handover by 2.4 m.) 0: every frame in full.
    evidence_m: float = 0.3
    evidence_rad: float = 0.21
    exact_advance: bool = True  # the motion prior's kernel keeps odometry's advance (``_advance_kernel``)
    evidence_min: float = 0.1


def _advance_kernel(offsets: np.ndarray, shift: np.ndarray, spread: float, exact: bool = True) -> np.ndarray:
    """(len(shift), len(offsets)) weights over integer offsets for rows advancing by ``shift`` (fractional
    references) with std ``spread``. ``exact``: the advance is split between the two integers around it,
    then spread by a discrete Gaussian centred on each, so the kernel's mean is the advance itself; a
    Gaussian sampled at the integers around a fraction instead rounds it towards the nearer one, which for
    dense frames (0.03 reference a frame, spread 0.3) moved the belief at a tenth of odometry's rate."""
    if not exact:
        w = np.exp(-0.5 * ((offsets[None, :] - shift[:, None]) / spread) ** 2)
        return w / w.sum(1, keepdims=True)
    base = np.floor(shift)
    frac = (shift - base)[:, None]
    g0 = np.exp(-0.5 * ((offsets[None, :] - base[:, None]) / spread) ** 2)
    g1 = np.exp(-0.5 * ((offsets[None, :] - base[:, None] - 1.0) / spread) ** 2)
    w = (1.0 - frac) * g0 / g0.sum(1, keepdims=True) + frac * g1 / g1.sum(1, keepdims=True)
    return w


@dataclass
class Estimate:
    """One frame's answer. ``row`` indexes the database; ``index`` is within ``link``."""

    link: str
    index: int
    count: int
    row: int
    score: float  # distance of the reference to the query in the representation's space
    z: float  # that distance standardised against the background sample (negative = better)
    confidence: float  # posterior mass within one reference of ``index``
    state: str  # tracking | lost | relocalised
    top_k: list[tuple[str, int, float]]
    mass: float = 0.0  # the raw posterior mass within one reference; ``confidence`` is it calibrated
    experience: str = ""  # which experience of the link matched (set by the matcher on multi-experience maps)
    profile: list = field(default_factory=list)  # distances to the link's references (the matcher fills it)


# The confidence's calibration (issue 14): the posterior mass within one reference of the answer (x),
# mapped to how often an answer with that mass was right (y) on the development sets pooled (Nordland
# within 2, Gardens Point within 1, simulated repeat runs within 1 reference; ``vnav bench place``
# measures it, and leave-one-out). Piecewise linear between the points, monotone.
CONFIDENCE_CALIBRATION: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (0.136, 0.0),
    (0.346, 0.851),
    (0.505, 0.962),
    (0.693, 0.974),
    (0.854, 1.0),
    (1.0, 1.0),
)


def calibrate(mass, table=None):
    """The calibrated confidence of a raw posterior mass (scalar or array)."""
    table = CONFIDENCE_CALIBRATION if table is None else table
    x, y = zip(*table, strict=True)
    return np.interp(mass, x, y)


def fit_calibration(
    mass: np.ndarray, ok: np.ndarray, edges=(0.0, 0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 0.99, 1.0)
) -> list[tuple[float, float]]:
    """Points (mean mass, accuracy) of the bins of mass between ``edges`` (empty ones left out), made
    monotone by pooling adjacent violators (accuracy never falls as mass grows)."""
    m, k = np.asarray(mass, float), np.asarray(ok, float)
    idx = np.clip(np.searchsorted(edges, m, side="right") - 1, 0, len(edges) - 2)
    blocks = [[float(m[idx == b].mean()), float(k[idx == b].sum()), int((idx == b).sum())] for b in np.unique(idx)]
    i = 0
    while i < len(blocks) - 1:
        a, b = blocks[i], blocks[i + 1]
        if a[1] / a[2] > b[1] / b[2]:
            n = a[2] + b[2]
            blocks[i : i + 2] = [[(a[0] * a[2] + b[0] * b[2]) / n, a[1] + b[1], n]]
            i = max(0, i - 1)
        else:
            i += 1
    pts = [(x, h / n) for x, h, n in blocks]
    return [(0.0, min(y for _, y in pts))] * (pts[0][0] > 0) + pts + [(1.0, pts[-1][1])] * (pts[-1][0] < 1)


class PlaceTracker:
    """The causal filter of the module docstring. Call ``update`` once per frame, in order."""

    def __init__(self, db: Database, params: TrackerParams | None = None):
        self.db = db
        self.p = params or TrackerParams()
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next frames are searched globally."""
        self.lost = True
        self.lo = 0  # tracking window: belief over rows lo:lo+len(belief), all in one link
        self.belief = np.full(len(self.db), 1.0 / len(self.db))
        self.bad = 0.0  # the CUSUM of poor evidence while tracking
        self.good = 0
        self.frames = 0
        self.since = 0.0  # references advanced since the last confident match (the window grows with it)
        self._blank_query = False

    def start_at(self, row: int) -> None:
        """The robot is known to be at ``row`` (a mission starts at its route's first node, an offline run
        at its first reference): track from there instead of searching globally."""
        self.reset()
        self.lost = False
        self.lo = int(row)
        self.belief = np.ones(1)

    def mean_position(self) -> float | None:
        """The belief's mean position (metres along the link of its peak) while tracking, else None."""
        if self.lost or not len(self.belief):
            return None
        rows = np.arange(self.lo, self.lo + len(self.belief))
        link = self.db.link_of[self.lo + int(np.argmax(self.belief))]
        w = self.belief * (self.db.link_of[rows] == link)
        return float(np.sum(w * self.db.positions[rows]) / max(float(w.sum()), 1e-12))

    # -- motion -------------------------------------------------------------------------------
    def _shift(self, rows: np.ndarray, odom_m: float | None) -> np.ndarray:
        """Expected advance (references, fractional) of each row for this frame."""
        if not self.p.motion:
            return np.zeros(len(rows))
        if odom_m is None:
            return np.full(len(rows), self.p.advance)
        db = self.db
        t = db.key[rows] + odom_m
        j = np.searchsorted(db.key, t, side="right")  # key[j-1] <= t < key[j]
        first, last = db.first[rows], db.last[rows]
        j = np.clip(j, first + 1, last)
        k0, k1 = db.key[j - 1], db.key[np.minimum(j, len(db) - 1)]
        frac = np.where(k1 > k0, (t - k0) / np.where(k1 > k0, k1 - k0, 1.0), 0.0)
        target = np.clip(j - 1 + np.clip(frac, 0.0, 1.0), first, last)
        target = np.where(t < db.key[first], first, target)  # moved back past the link's first ref
        return target - rows

    def _predict(self, lo: int, belief: np.ndarray, odom_m: float | None) -> tuple[int, np.ndarray]:
        """Move the belief over rows lo:lo+n forward by the motion prior -> (lo', belief over rows lo':).

        Each row's mass spreads over integer offsets by a discretised Gaussian around its expected
        advance; mass never leaves its link (it piles up at the link's last reference).
        """
        n = len(belief)
        rows = np.arange(lo, lo + n)
        shift = self._shift(rows, odom_m)
        if odom_m is None:
            spread = self.p.spread
        else:
            spread = self.p.odom_spread * float(np.max(np.abs(shift))) + 0.3
        reach = int(math.ceil(float(np.max(np.abs(shift))) + 3 * spread))
        offsets = np.arange(-reach, reach + 1)
        if n == len(self.db) and n > 4096 and np.all(shift == shift[0]):
            # The global search over a large map, one kernel for all: shift whole arrays (mass at a
            # link's end flows on into the next link in route order, which is where the robot goes next).
            w = _advance_kernel(offsets, shift[:1], spread, self.p.exact_advance)[0]
            out = np.zeros(n)
            for wk, k in zip(w, offsets, strict=True):
                if k >= 0:
                    out[k:] += wk * belief[: n - k]
                    out[-1] += wk * belief[n - k :].sum()
                else:
                    out[: n + k] += wk * belief[-k:]
                    out[0] += wk * belief[:-k].sum()
            return 0, out
        first, last = self.db.first[rows], self.db.last[rows]
        out_lo = int(max(int(first.min()), lo - reach))
        out_hi = int(min(int(last.max()) + 1, lo + n + reach))
        if np.all(shift == shift[0]):  # one kernel for all rows: cheap
            w = np.broadcast_to(_advance_kernel(offsets, shift[:1], spread, self.p.exact_advance), (n, len(offsets)))
        else:
            w = _advance_kernel(offsets, shift, spread, self.p.exact_advance)
        out = np.zeros(out_hi - out_lo)
        for j, k in enumerate(offsets):
            tgt = np.clip(rows + k, first, last) - out_lo
            out += np.bincount(tgt, belief * w[:, j], minlength=len(out))
        return out_lo, out

    # -- update -------------------------------------------------------------------------------
    def update(
        self, query: np.ndarray, odom_m: float | None = None, blank: bool = False, turn_rad: float = 0.0
    ) -> Estimate:
        """One frame: ``query`` is its descriptor, ``odom_m`` the distance travelled since the last frame and
        ``turn_rad`` the heading change (odometry); ``blank``: the frame is featureless (``blank_images``),
        no evidence: the motion prior alone."""
        self.frames += 1
        self._blank_query = blank and self.p.blank_rule
        if self.lost:
            return self._global(query, odom_m)
        return self._track(query, odom_m, turn_rad)

    def _likelihood(self, z: np.ndarray, rows: slice | None = None, weight: float = 1.0) -> np.ndarray:
        if self._blank_query:
            return np.ones(len(z))
        blank = self.db.blank if rows is None else self.db.blank[rows]
        if self.p.blank_rule and blank.any():
            z = np.where(blank, 0.0, z)  # a featureless reference: as likely as an unrelated one, no more
        return np.exp(-(z - z.min()) * weight / self.p.temperature)

    def _global(self, query: np.ndarray, odom_m: float | None) -> Estimate:
        db = self.db
        d, z = db.standardised(query)
        if self.frames > 1:
            _, self.belief = self._predict(0, self.belief, odom_m)
            self.belief = 0.98 * self.belief + 0.02 / len(db)  # the robot may have been carried anywhere
        post = self.belief * self._likelihood(z)
        post /= post.sum()
        self.belief = post
        best = int(np.argmax(post))
        a, b = int(db.first[best]), int(db.last[best]) + 1
        mass = float(post[max(a, best - 1) : min(b, best + 2)].sum())
        if mass >= self.p.reloc_mass and z[best] <= self.p.lost_z:
            self.good += 1
        else:
            self.good = 0
        state = "lost"
        if self.good >= self.p.reloc_frames:
            state = "relocalised"
            self.lost, self.bad, self.good = False, 0.0, 0
            self.lo = int(max(a, best - self.p.window))
            hi_w = int(min(b, best + self.p.window + 1))
            self.belief = post[self.lo : hi_w] / post[self.lo : hi_w].sum()
        return self._estimate(best, d[best], z[best], mass, state, None, d)

    def _track(self, query: np.ndarray, odom_m: float | None, turn_rad: float = 0.0) -> Estimate:
        db = self.db
        peak = np.array([self.lo + int(np.argmax(self.belief))])
        advance = abs(float(self._shift(peak, odom_m)[0]))  # this frame's expected advance, references
        weight = 1.0
        if odom_m is not None and self.p.evidence_m > 0:
            moved = abs(odom_m) / self.p.evidence_m
            turned = abs(turn_rad) / self.p.evidence_rad if self.p.evidence_rad > 0 else 0.0
            weight = float(np.clip(max(moved, turned), self.p.evidence_min, 1.0))
        plo, pred = self._predict(self.lo, self.belief, odom_m)
        a, b = int(db.first[self.lo]), int(db.last[self.lo]) + 1
        # The window: the predicted belief's support, a margin ahead and a small one behind.
        nz = np.flatnonzero(pred > pred.max() * 1e-6)
        lo = max(a, plo + int(nz[0]) - 2)
        ahead = max(self.p.window, int(math.ceil(3 * (1.0 + self.p.window_growth * self.since))))
        hi = min(b, plo + int(nz[-1]) + ahead + 1)
        prior = np.full(hi - lo, 1e-6 / (hi - lo))
        src = np.arange(plo, plo + len(pred))
        keep = (src >= lo) & (src < hi)
        prior[src[keep] - lo] += pred[keep]
        if not self.p.sequence:
            prior = np.full(hi - lo, 1.0 / (hi - lo))  # ablation: no memory beyond the window's place
        every = self.p.check_every or max(1, len(db) // 2000)
        check = self.frames % every == 0
        d_all, z_all = db.standardised(query) if check else db.standardised(query, slice(lo, hi))
        d, z = (d_all[lo:hi], z_all[lo:hi]) if check else (d_all, z_all)
        post = prior * self._likelihood(z, slice(lo, hi), weight)
        post /= post.sum()
        best = int(np.argmax(post))
        mass = float(post[max(0, best - 1) : best + 2].sum())
        self.lo, self.belief = lo, post
        # advance since the last confident match, in references (what the window's width grows with)
        self.since = 0.0 if mass >= self.p.confident else self.since + advance
        if check:
            # CUSUM of how much better the best reference elsewhere fits than the window's best: a
            # stretch between sparse references (everything fits poorly) is not evidence of being lost,
            # a run of frames that fit another place much better is.
            far = np.ones(len(db), bool)
            far[lo:hi] = False
            near = db.next_rows(int(db.link_of[lo]), self.p.window)  # where the robot can drive next
            if self.p.alias_rule:
                # The believed place's look-alikes on other links are no evidence against it (issue 14).
                around = range(max(lo, lo + best - ALIAS_NEAR), min(hi, lo + best + ALIAS_NEAR + 1))
                alike = np.concatenate([db.aliases(r, self.p.lost_z) for r in around])
                if ALIAS_STEPS > 1 and len(alike):  # and what looks like those (look-alike end walls, transitively)
                    alike = np.concatenate([alike, *[db.aliases(int(r), self.p.lost_z) for r in np.unique(alike)]])
                    alike = alike[db.link_of[alike] != db.link_of[lo]]
                far[alike] = False
                near = np.setdiff1d(near, alike)
            excess = -np.inf
            if len(near):
                far[near] = False
                excess = float(z.min()) - float(z_all[near].min()) - self.p.lost_margin
            # Anywhere else it can only have been carried: that takes stronger evidence when the map's
            # topology is known (end walls look alike; a look-alike is not a reason to jump there).
            margin = self.p.far_margin if db.successors is not None else self.p.lost_margin
            if far.any():
                excess = max(excess, float(z.min()) - float(z_all[far].min()) - margin)
            if (self.p.blank_rule and db.blank[lo + best]) or self._blank_query:
                excess = 0.0  # the believed place is featureless: no evidence against it either
            self.bad = max(0.0, self.bad + excess)
        state = "tracking"
        if self.bad > self.p.lost_cusum and check and self.p.handover:
            # The map's topology says where the robot drives from here: when what beat the window is the
            # start of a next link (a distinctive match there), that is the handover at a node, not being
            # lost: track on from there at once instead of searching everywhere (issue 14).
            start = db.next_rows(int(db.link_of[lo]), 3)
            if len(start):
                k = int(start[int(np.argmin(z_all[start]))])
                if z_all[k] <= self.p.lost_z and z_all[k] <= float(z_all.min()) + self.p.lost_margin:
                    self.start_at(k)
                    return self._estimate(k, d_all[k], z_all[k], 1.0, "relocalised", None, d_all)
        if self.bad > self.p.lost_cusum:
            # Lost: search everywhere, but keep what the window believed as half the prior, so that a
            # stretch of poor evidence at the right place is re-acquired at once.
            self.lost, self.bad, self.good = True, 0.0, 0
            self.belief = np.full(len(db), 0.5 / len(db))
            self.belief[lo:hi] += 0.5 * post
            near = db.next_rows(int(db.link_of[lo]), 3)
            if len(near):  # the topology is known: the next links' starts are where it most likely is
                self.belief *= 0.7
                self.belief[near] += 0.3 / len(near)
            state = "lost"
        if check:
            return self._estimate(lo + best, d[best], z[best], mass, state, None, d_all)
        return self._estimate(lo + best, d[best], z[best], mass, state, lo, d)

    def _estimate(self, row, dist, z, mass, state, lo, d) -> Estimate:
        """``d``: distances of the rows compared this frame, from row ``lo`` (None: all rows)."""
        k = min(self.p.top_k, len(d))
        top = np.argpartition(d, k - 1)[:k] if k < len(d) else np.arange(len(d))
        top = top[np.argsort(d[top])]
        top_k = [(*self.db.locate(int(i) + (lo or 0)), float(d[i])) for i in top]
        link, index = self.db.locate(int(row))
        return Estimate(
            link,
            index,
            self.db.count(int(self.db.link_of[row])),
            int(row),
            float(dist),
            float(z),
            float(calibrate(min(1.0, max(0.0, mass)))),
            state,
            top_k,
            float(min(1.0, max(0.0, mass))),
        )


def match_each(db: Database, query: np.ndarray) -> tuple[int, float, float]:
    """Per-frame (non-causal) match: (best row, distance, z)."""
    d, z = db.standardised(query)
    best = int(np.argmin(d))
    return best, float(d[best]), float(z[best])


def per_frame_confidence(z_best: float, z_second: float) -> float:
    """A per-frame confidence in [0, 1] from how much the best beats the runner-up (in z units)."""
    return float(1.0 - math.exp(-max(0.0, z_second - z_best)))
