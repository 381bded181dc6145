"""Matching against a route's references: what the matcher process, ``vnav match`` and ``vnav bench match``
share on top of ``common/appearance.py``.

- ``PlaceMatcher``: the matcher process's step. It loads a route-map folder (``map.json`` and ``refs/``),
  builds the reference database in route order, and turns each thumbnail (with the odometry distance
  since the last one) into a ``PlaceEstimate``; ``map_replies`` are the answers of its ``map/**``
  queryables.
- ``read_images`` and ``match_folders``: folders of image files matched offline (``vnav match``).
- ``synthetic_route``: a long route of overlapping views, for the benchmark and the tests.
- ``single_thread_blas``: matching's many small matrix products run on one BLAS thread.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from vnav.common import refset
from vnav.common.appearance import (
    DEFAULT_REPRESENTATION,
    Database,
    Encoder,
    Estimate,
    PlaceTracker,
    TrackerParams,
    blank_images,
    per_frame_confidence,
    representation,
)
from vnav.common.errors import VnavError
from vnav.common.messages import PROFILE_MAX, PlaceEstimate
from vnav.common.topomap import TopoMap, load_map


def single_thread_blas():
    """One BLAS thread for the matrix-vector work of matching: per frame it is a few small products, and
    on a busy two-core machine a second BLAS thread makes each of them ~5x slower, not faster."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency; degrade to the default
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(1, "blas")


def default_map() -> Path:
    """The shipped office map (``common/data/maps/office``)."""
    return Path(__file__).resolve().parent / "data" / "maps" / "office"


def build_database(
    lib: refset.RefLibrary, rep_name: str = DEFAULT_REPRESENTATION, order: list[str] | None = None
) -> tuple[Encoder, Database]:
    enc = Encoder(representation(rep_name))
    names = order or list(lib.sets)
    db = Database.build(enc, [(n, lib.sets[n].images, lib.sets[n].positions) for n in names])
    return enc, db


def route_order(topo: TopoMap, lib: refset.RefLibrary, where: str = "", partial: bool = False) -> list[str]:
    """The reference sets in the order the database holds them: the tour's links, then the map's other
    links, then sets no link names. Every link of the map must have its set (else a one-line error),
    unless ``partial``: then links without a set are left out (``unmapped_links`` names them)."""
    order = [lk.refs for lk in (topo.tour_links() if len(topo.tour) >= 2 else [])]
    order += [lk.refs for lk in topo.links.values() if lk.refs not in order]
    if partial:
        order = [n for n in order if n in lib.sets]
    else:
        lib.check_links(order, where)
    return order + [n for n in lib.sets if n not in order]


def unmapped_links(topo: TopoMap, set_names) -> list[str]:
    """The map's links (by name) whose reference set is not among ``set_names``: a partial map. They are
    driven on odometry and the vanishing point alone."""
    have = set(set_names)
    return [lk.name for lk in topo.links.values() if lk.refs not in have]


def map_replies(topo: TopoMap, lib: refset.RefLibrary) -> dict[str, bytes]:
    """What the matcher serves under ``map/``: the topology, the reference index, and per set its
    description (JSON) and its ``.npz`` bytes."""
    out = {
        "topology": json.dumps(topo.to_dict()).encode(),
        "refs": json.dumps(lib.index_doc({n: "0" * 64 for n in lib.sets})).encode(),
    }
    for name, s in lib.sets.items():
        meta = {
            "name": name,
            "count": len(s),
            "positions": [float(x) for x in s.positions],
            "length_m": s.length_m,
            "selection": s.selection,
            "width": lib.width,
            "height": lib.height,
        }
        out[f"refs/{name}"] = json.dumps(meta).encode()
        out[f"refs/{name}/images"] = s.to_bytes()
    return out


def successor_links(topo: TopoMap, names: list[str]) -> list[list[int]]:
    """Per reference set (in ``names`` order): the indexes of the sets of the links that start at the node
    where its link ends."""
    by_refs = {lk.refs: lk for lk in topo.links.values()}
    out = []
    for n in names:
        lk = by_refs.get(n)
        nxt = [m.refs for m in topo.out_links(lk.dst)] if lk is not None else []
        out.append([names.index(r) for r in nxt if r in names and r != n])
    return out


def build_layers(
    lib: refset.RefLibrary, rep_name: str = DEFAULT_REPRESENTATION, order: list[str] | None = None
) -> tuple[Encoder, list[tuple[str, Database, dict[str, str]]]]:
    """One database per experience of a multi-experience library (issue 14): layer ``x`` holds, for every
    link, its experience ``x``, or its first where it has no ``x``. One encoder (its PCA fitted on every
    experience's references) serves them all. Returns (encoder, [(experience, database, {link: the
    experience its rows hold})])."""
    enc = Encoder(representation(rep_name))
    names = order or list(lib.sets)
    every = [e for n in names for e in lib.experiences_of(n)]
    enc.fit_raw(np.concatenate([enc.raw(e.images) for e in every]))
    layers = []
    for x in lib.experience_names():
        used, links = {}, []
        for n in names:
            by_name = {refset.experience_name(e): e for e in lib.experiences_of(n)}
            e = by_name.get(x, lib.sets[n])
            used[n] = refset.experience_name(e)
            links.append((n, e.images, e.positions))
        layers.append((x, Database.build(enc, links, fit=False), used))
    return enc, layers


class ExperienceTracker:
    """One causal tracker per experience (layer), the best answering: the experience whose matches have
    been best lately (lowest z, smoothed over ~5 frames: lighting does not change from one frame to the
    next, so neither should the choice), a tracking one before a lost one.

    ``primary`` (link -> positions of its first experience, the map's references): answers of another
    experience are given in the first experience's index space (the reference nearest in position), so that
    ``index`` and ``count`` mean the same references whichever experience matched: the mission and the
    tour's figures read them against the map's positions (issue 14)."""

    SMOOTH = 0.3  # weight of the newest frame's z in the running mean
    LOST_Z = 5.0  # a lost layer's z in that mean: worse than any match

    def __init__(
        self,
        layers: list[tuple[str, Database, dict[str, str]]],
        params: TrackerParams | None = None,
        primary: dict[str, np.ndarray] | None = None,
    ):
        self.layers = [(x, db, PlaceTracker(db, params), used) for x, db, used in layers]
        self.zbar = np.zeros(len(self.layers))
        self.chosen = self.layers[0]
        self.primary = {n: np.asarray(p, float) for n, p in (primary or {}).items()}

    def start_at(self, row: int = 0) -> None:
        for _, _, tr, _ in self.layers:
            tr.start_at(row)

    def update(
        self, query: np.ndarray, odom_m: float | None = None, blank: bool = False, turn_rad: float = 0.0
    ) -> Estimate:
        ests = [tr.update(query, odom_m, blank, turn_rad) for _, _, tr, _ in self.layers]
        if len(ests) == 1:
            return ests[0]
        z = np.array([self.LOST_Z if e.state == "lost" else e.z for e in ests])
        self.zbar = (1 - self.SMOOTH) * self.zbar + self.SMOOTH * z
        lost = np.array([e.state == "lost" for e in ests])
        i = int(np.argmin(self.zbar + 1e6 * (lost & ~lost.all())))
        self.chosen, est = self.layers[i], ests[i]
        est.experience = self.chosen[3].get(est.link, self.chosen[0])
        if self.primary and self.chosen[3].get(est.link, self.chosen[0]) != self.layers[0][3].get(est.link):
            db = self.chosen[1]
            # where the chosen experience's belief puts the robot (its mean, finer than its references)
            at = self.chosen[2].mean_position() if est.state != "lost" else None
            at = float(db.positions[est.row]) if at is None else at
            est.index, est.count = self.in_primary(est.link, at, est.index, est.count)
            top = []
            for name, k, d in est.top_k:
                li = db.names.index(name)
                top.append((name, self.in_primary(name, float(db.positions[db.starts[li] + k]), k, 0)[0], d))
            est.top_k = top
        return est

    def in_primary(self, link: str, position: float, index: int, count: int) -> tuple[int, int]:
        """(index, count) of the first experience's reference nearest ``position`` along ``link``."""
        p = self.primary.get(link)
        if p is None or not len(p):
            return index, count
        return int(np.argmin(np.abs(p - position))), len(p)


class PlaceMatcher:
    """The matcher process's step: a thumbnail and the odometry distance in, a place estimate out.

    ``odometry(distance, theta)`` may be called from a bus thread (it only stores floats); ``step`` runs
    in the process's loop and feeds the tracker the distance travelled and the turn since the previous
    frame."""

    def __init__(
        self,
        folder: Path,
        rep_name: str = DEFAULT_REPRESENTATION,
        params: TrackerParams | None = None,
        tour_start: bool = True,
    ):
        self.folder = Path(folder)
        self.topo = load_map(self.folder)
        self.lib = refset.load(self.folder)
        # A partial map (some links not taught yet) is matched on the links that have references; the
        # others are the mission's to drive by odometry and the VP (said once, in health).
        self.unmapped = unmapped_links(self.topo, self.lib.sets)
        order = route_order(self.topo, self.lib, str(self.folder / "map.json"), partial=True)
        if self.lib.extra:  # several experiences: one tracker each, the best match answers
            self.encoder, layers = build_layers(self.lib, rep_name, order)
        else:
            self.encoder, db = build_database(self.lib, rep_name, order)
            layers = [(refset.experience_name(next(iter(self.lib.sets.values()))), db, {})]
        for _, db, _ in layers:  # the map's topology: where the robot can drive next from each link's end
            db.successors = successor_links(self.topo, db.names)
        primary = {n: self.lib.sets[n].positions for n in order} if self.lib.extra else None
        self.experiences = ExperienceTracker(layers, params, primary)
        # A mission starts at its route's first node: track from the tour's first reference (``tour_start``),
        # as a robot that knows where it was put. A wrong start (a matcher restarted mid-tour) is found by
        # the lost test like any other wrong track; without it the first frames are a global search, where
        # a start with a heading error of 10-15 deg (beyond the shift search) fits a look-alike elsewhere.
        first = self.topo.tour_links()[0].refs if len(self.topo.tour) >= 2 else None
        if tour_start and first in layers[0][1].names:
            self.experiences.start_at(int(layers[0][1].starts[layers[0][1].names.index(first)]))
        self.layers = self.experiences.layers
        self.db, self.tracker = self.layers[0][1], self.layers[0][2]
        self.profile = True  # fill Estimate.profile (the distances along the link, for the paper's Fig. 8)
        self.distance: float | None = None  # the newest odometry path length (None: no odometry)
        self.expects_odometry = False  # the process subscribes base/odom: until it comes, nothing moved
        self._last_distance: float | None = None
        self.theta: float | None = None  # the newest odometry heading, unwrapped (None: not given)
        self._last_theta: float | None = None

    def describe(self) -> str:
        return (
            f"map {self.folder}: {len(self.lib.sets)} links, {len(self.db)} references, {self.encoder.rep.describe()}"
            + (f"; {self.unmapped_note()}" if self.unmapped else "")
        )

    def unmapped_note(self) -> str:
        names = ", ".join(self.unmapped[:8]) + (" ..." if len(self.unmapped) > 8 else "")
        return f"partial map: no references for link(s) {names} (driven on odometry and the VP alone)"

    def odometry(self, distance: float, theta: float | None = None) -> None:
        self.distance, self.theta = distance, theta

    def step(self, image: np.ndarray) -> Estimate:
        dist = self.distance
        if dist is None and self.expects_odometry:
            moved = 0.0  # the base has not said it moved yet: a robot at rest at its start
        elif dist is None:
            moved = None
        else:  # the first odometry reading is where the robot stood: nothing moved yet
            moved = max(0.0, dist - (dist if self._last_distance is None else self._last_distance))
        self._last_distance = dist
        theta, turned = self.theta, 0.0
        if theta is not None and self._last_theta is not None:
            turned = theta - self._last_theta  # unwrapped: a difference is the turn
        self._last_theta = theta
        query = self.encoder.encode_query(image)
        blank = bool(blank_images(image[None])[0])
        est = self.experiences.update(query, moved, blank, turned)
        db = self.experiences.chosen[1]
        if self.profile and est.state != "lost":
            est.profile = [float(v) for v in db.profile(query, int(db.link_of[est.row]), PROFILE_MAX)]
        if est.state == "lost" and self.unmapped:
            est.state = "unmapped"  # nothing fits: on a partial map, most likely a link without references
        return est


def place_message(est: Estimate, stamp_ns: int, image_seq: int) -> PlaceEstimate:
    """The ``place`` message of an estimate, stamped with the frame it was made from."""
    return PlaceEstimate(
        stamp_ns=stamp_ns,
        image_seq=image_seq,
        link=est.link,
        ref_index=est.index,
        ref_count=est.count,
        score=est.score,
        confidence=est.confidence,
        state=est.state,
        top_k=[[n, i, s] for n, i, s in est.top_k],
        experience=est.experience,
        profile=[round(v, 5) for v in est.profile[:PROFILE_MAX]],
    )


# ---------------------------------------------------------------------------------------------
# Folders of image files, matched offline

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff"}
WORK_WIDTH = 64  # larger images are shrunk to this width first, the size of the camera's thumbnails


def read_images(folder: str | Path) -> tuple[list[str], np.ndarray]:
    """Grey images of a folder in name order, all brought to the first one's size (at most WORK_WIDTH wide)."""
    import cv2

    d = Path(folder)
    if not d.is_dir():
        raise VnavError(f"{d}: not a folder of images")
    files = sorted(f for f in d.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise VnavError(f"{d}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))})")
    out = []
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise VnavError(f"{f}: cannot be read as an image")
        if not out and img.shape[1] > WORK_WIDTH:
            h = max(8, round(img.shape[0] * WORK_WIDTH / img.shape[1]))
            img = cv2.resize(img, (WORK_WIDTH, h), interpolation=cv2.INTER_AREA)
        if out and img.shape != out[0].shape:
            img = cv2.resize(img, (out[0].shape[1], out[0].shape[0]), interpolation=cv2.INTER_AREA)
        out.append(img)
    return [f.name for f in files], np.stack(out)


def match_folders(
    refs_dir,
    queries_dir,
    causal: bool,
    rep_name: str = DEFAULT_REPRESENTATION,
    advance: float = 1.0,
    from_start: bool = True,
) -> list[dict]:
    """Each query's best reference: per frame, or (``causal``) tracked along the references in order,
    from the first reference (a run along them starts there) or, without ``from_start``, from a global
    search (the robot could be anywhere)."""
    ref_names, refs = read_images(refs_dir)
    q_names, queries = read_images(queries_dir)
    enc = Encoder(representation(rep_name))
    db = Database.build(enc, [("refs", refs, None)])
    qd = enc.encode_queries(queries)
    out = []
    tracker = PlaceTracker(db, TrackerParams(advance=advance)) if causal else None
    if tracker is not None and from_start:
        tracker.start_at(0)
    blank = blank_images(queries)
    for name, q, b in zip(q_names, qd, blank, strict=True):
        if tracker is not None:
            est = tracker.update(q, blank=bool(b))
            row, score, conf = est.row, est.score, est.confidence
        else:
            d, z = db.standardised(q)
            row = int(np.argmin(d))
            others = np.abs(np.arange(len(d)) - row) > 1
            z2 = float(z[others].min()) if others.any() else math.inf
            score, conf = float(d[row]), per_frame_confidence(float(z[row]), z2)
        out.append({"query": name, "ref": ref_names[row], "score": round(score, 6), "confidence": round(conf, 4)})
    return out


def synthetic_route(n_refs: int, rng: np.random.Generator, size=(64, 48), step_px: int = 4):
    """A long route as a strip panorama: reference i is the crop at column i * step_px (views, no copy)."""
    import cv2

    w, h = size
    width = n_refs * step_px + w
    pano = np.zeros((h, width), np.float32)
    for cell, amp in ((3, 40.0), (9, 50.0), (27, 40.0)):
        small = rng.standard_normal((h // cell + 2, width // cell + 2)).astype(np.float32)
        pano += amp * cv2.resize(small, (width, h), interpolation=cv2.INTER_LINEAR)[:h, :width]
    pano = np.clip(pano + 128, 0, 255).astype(np.uint8)
    views = np.lib.stride_tricks.sliding_window_view(pano, (h, w))[0, ::step_px]
    return pano, views[:n_refs]


# ---------------------------------------------------------------------------------------------
# A repeat run checked against the map before it becomes a new experience (vnav map update)

ALIGN_SHIFT = 0.2  # a repeat run's references are re-centred on the map's over +-20% of the width


def align_views(first: refset.RefSet, new: refset.RefSet) -> refset.RefSet:
    """``new`` (a further experience) with each reference re-centred on the first experience's reference
    nearest in position: a driven repeat run weaves (a few degrees of heading, which moves the whole image
    sideways), and the matcher's shift search only covers the query's error against a reference straight
    down the corridor, not both errors at once. Also scales the positions (``refset.align_positions``)."""
    import dataclasses

    new = refset.align_positions(first, new)
    enc = Encoder(dataclasses.replace(representation("lcn"), shift=ALIGN_SHIFT, shift_steps=8))
    w = new.images.shape[2]
    offs = enc.offsets(w)
    out = new.images.copy()
    nearest = np.clip(np.searchsorted(first.positions, new.positions), 0, len(first) - 1)
    prev = np.clip(nearest - 1, 0, len(first) - 1)
    closer = np.abs(first.positions[prev] - new.positions) < np.abs(first.positions[nearest] - new.positions)
    nearest = np.where(closer, prev, nearest)
    target = enc.raw(first.images[nearest])  # (n, D) the map's views, central crop
    for i, img in enumerate(new.images):
        d = [float(np.sum((enc.raw(img[None], o)[0] - target[i]) ** 2)) for o in offs]
        o = offs[int(np.argmin(d))]
        cols = np.clip(np.arange(w) + o, 0, w - 1)
        out[i] = img[:, cols]
    return refset.RefSet(**{**new.__dict__, "images": out})


MIN_MATCHED = 0.5  # the share of a link's frames that must match it (a majority)
MATCH_Z = -2.0  # a frame matches when its reference beats an unrelated one by this many deviations


def run_matches(lib: refset.RefLibrary, links, rep_name: str = DEFAULT_REPRESENTATION) -> dict[str, float]:
    """For each link of a run (``TeachLink``s: name, images, positions in metres), the share of its frames
    that the map's references (every link, every experience) place on that link with a distinctive match
    (z at most ``MATCH_Z``), tracked causally from the link's first reference with the run's odometry."""
    enc, layers = build_layers(lib, rep_name)
    out = {}
    for lk in links:
        names = layers[0][1].names
        if lk.name not in names:
            out[lk.name] = 0.0
            continue
        tracker = ExperienceTracker(layers, TrackerParams(advance=0.0), {n: lib.sets[n].positions for n in names})
        tracker.start_at(int(layers[0][1].starts[names.index(lk.name)]))
        queries = enc.encode_queries(lk.images)
        steps = np.diff(np.asarray(lk.positions, float), prepend=float(lk.positions[0]))
        good = 0
        for q, step in zip(queries, steps, strict=True):
            e = tracker.update(q, max(0.0, float(step)))
            good += e.state != "lost" and e.link == lk.name and e.z <= MATCH_Z
        out[lk.name] = good / max(1, len(queries))
    return out
