"""Automatic reference selection against a fixed spacing."""

import cv2
import numpy as np
import pytest

from vnav.common import appearance as ap
from vnav.common import reference_selection as rs
from vnav.common import refset, teach_run
from vnav.common.errors import VnavError
from vnav.common.matching import default_map, single_thread_blas
from vnav.common.render import RenderSettings
from vnav.common.topomap import load_map
from vnav.common.world import default_floor


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with single_thread_blas():
        yield


def test_by_spacing_keeps_every_metre_and_both_ends():
    pos = np.arange(0, 10.26, 0.05)
    idx = rs.by_spacing(pos, 1.0)
    np.testing.assert_allclose(pos[idx][:-1], np.arange(0, 10.01, 1.0), atol=1e-9)
    assert idx[0] == 0 and idx[-1] == len(pos) - 1
    with pytest.raises(VnavError):
        rs.by_spacing(pos, 0.0)
    with pytest.raises(VnavError, match="never decrease"):
        rs.by_spacing(pos[::-1], 1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_frame_is_within_threshold_of_a_neighbouring_reference(seed):
    rng = np.random.default_rng(seed)
    desc = np.cumsum(rng.normal(0, 0.1, (200, 8)), axis=0).astype(np.float32)
    pos = np.cumsum(rng.uniform(0.01, 0.1, 200))
    th = 0.5
    idx = rs.by_appearance(desc, pos, th, min_spacing_m=0.0)
    assert idx[0] == 0 and idx[-1] == 199 and np.all(np.diff(idx) > 0)
    for a, b in zip(idx, idx[1:], strict=False):
        for f in range(a + 1, b):
            near = min(np.sum((desc[f] - desc[a]) ** 2), np.sum((desc[f] - desc[b]) ** 2))
            assert near <= th + 1e-6
    # A higher threshold keeps fewer; the budget search finds a threshold for a given count.
    assert len(rs.by_appearance(desc, pos, 2 * th, min_spacing_m=0.0)) <= len(idx)
    t = rs.threshold_for_count(desc, pos, 10, min_spacing_m=0.0)
    assert len(rs.by_appearance(desc, pos, t, min_spacing_m=0.0)) <= 10


def test_spacing_limits_are_respected():
    rng = np.random.default_rng(5)
    desc = rng.normal(0, 1, (300, 8)).astype(np.float32)  # changes completely every frame
    pos = np.arange(300) * 0.05
    idx = rs.by_appearance(desc, pos, 0.01, min_spacing_m=0.5)
    assert np.all(np.diff(pos[idx])[:-1] >= 0.5 - 1e-9)
    flat = np.zeros((300, 8), np.float32)  # never changes
    idx = rs.by_appearance(flat, pos, 0.5, min_spacing_m=0.0, max_spacing_m=2.0)
    assert np.all(np.diff(pos[idx]) <= 2.0 + 1e-9)


def test_dense_where_appearance_changes_fast_sparse_where_it_does_not():
    """A route whose first half is busy (fine texture: every step looks different) and whose second
    half is a plain wall (coarse, faint texture)."""
    rng = np.random.default_rng(7)
    h, w, n = 48, 64, 400
    width = n * 4 + w
    busy = cv2.resize(rng.standard_normal((h // 3, width // 3)).astype(np.float32), (width, h)) * 60
    plain = cv2.resize(rng.standard_normal((2, width // 120)).astype(np.float32), (width, h)) * 15
    pano = np.where(np.arange(width)[None, :] < width // 2, busy, plain) + 128
    pano = np.clip(pano, 0, 255).astype(np.uint8)
    frames = np.stack([pano[:, 4 * i : 4 * i + w] for i in range(n)])
    pos = np.arange(n) * 0.05
    enc = ap.Encoder(ap.SELECTION_REPRESENTATION)
    idx = rs.by_appearance(enc.encode(frames), pos, 0.6, min_spacing_m=0.0, max_spacing_m=100.0)
    first = np.sum(pos[idx] < pos[n // 2 - 8])
    second = np.sum(pos[idx] > pos[n // 2])
    assert first >= 4 * max(1, second), (first, second)
    rate = rs.change_rate(enc.encode(frames), pos)
    assert np.median(rate[: n // 2 - 20]) > 3 * np.median(rate[n // 2 : -30])


@pytest.fixture(scope="module")
def sim_runs():
    topo = load_map(default_map())
    floor = default_floor()
    links = teach_run.render_teach_run(topo, floor, RenderSettings(seed=0), step_m=0.05)
    light = RenderSettings(seed=5, exposure=0.8, lights_off=0.15, noise_sigma=3.0)
    run = list(teach_run.render_route_run(topo, floor, light, fps=5.0, seed=1, wobble_m=0.1))
    return topo, links, run


def _localise(lib, run, **params):
    enc = ap.Encoder(ap.representation(ap.DEFAULT_REPRESENTATION))
    db = ap.Database.build(enc, [(n, s.images, s.positions) for n, s in lib.sets.items()])
    tr = ap.PlaceTracker(db, ap.TrackerParams(advance=0.0, **params))
    good = total = 0
    for f in run:
        est = tr.update(enc.encode_query(f.image), f.odom_m, turn_rad=f.turn_rad)
        if f.link:
            true = int(np.argmin(np.abs(lib.sets[f.link].positions - f.s)))
            good += est.link == f.link and abs(est.index - true) <= 1
            total += 1
    return good / total


def test_appearance_selection_localises_at_least_as_well_as_one_metre_spacing(sim_runs):
    topo, links, run = sim_runs
    fixed = teach_run.build_library(links, "spacing", spacing_m=1.0)
    enc = ap.Encoder(ap.SELECTION_REPRESENTATION)
    sets = []
    for lk in links:
        budget = len(fixed.sets[lk.name])
        desc, shifted = enc.encode(lk.images), np.stack(enc.encode_queries(lk.images))
        th = rs.threshold_for_count(
            desc, lk.positions, budget, teach_run.DEFAULT_MIN_SPACING, teach_run.DEFAULT_MAX_SPACING, shifted
        )
        spacing = (teach_run.DEFAULT_MIN_SPACING, teach_run.DEFAULT_MAX_SPACING)
        idx = rs.by_appearance(desc, lk.positions, th, *spacing, shifted)
        sets.append(refset.RefSet(lk.name, lk.images[idx], lk.positions[idx], idx, lk.length_m))
    auto = refset.RefLibrary.of(sets)
    assert auto.total() <= fixed.total()
    # the selection is compared on a tracker that counts every frame as a full observation: the default's
    # evidence-per-distance rule is the regression the test below keeps open
    acc_auto, acc_fixed = _localise(auto, run, evidence_m=0.0), _localise(fixed, run, evidence_m=0.0)
    assert acc_auto >= acc_fixed, (acc_auto, acc_fixed)


def test_the_default_tracker_localises_a_sparse_map_at_a_low_frame_rate_as_well_as_without_the_evidence_rule(sim_runs):
    """One-metre references, 5 frames/s under other lighting: the default tracker counts a frame's likelihood
    for the distance it moved and the angle it turned (common/appearance.py's ``evidence_m``,
    ``evidence_rad``). Counted in the map's reference spacing instead, every frame here was worth the floor's
    0.1 of an observation, the turns at the nodes too, and the tracker held on to the last link past the
    turn (0.76-0.83 of frames within one reference, against 0.89 with every frame a full observation)."""
    topo, links, run = sim_runs
    fixed = teach_run.build_library(links, "spacing", spacing_m=1.0)
    assert _localise(fixed, run) >= _localise(fixed, run, evidence_m=0.0) - 0.02
