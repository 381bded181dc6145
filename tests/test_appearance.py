"""Representations, the reference database and the causal tracker, on synthetic routes."""

import numpy as np
import pytest

from vnav.common import appearance as ap
from vnav.common.errors import VnavError
from vnav.common.matching import single_thread_blas, synthetic_route


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with single_thread_blas():
        yield


@pytest.fixture(scope="module")
def route():
    """A 600-reference synthetic route (crops of a textured strip) and a query maker."""
    rng = np.random.default_rng(3)
    _, views = synthetic_route(600, rng)
    return np.ascontiguousarray(views)


def _query(view, rng, gain=0.7, offset=30, shift=0, ramp=0.0):
    """A repeat-run view: other exposure, a lighting ramp from top to bottom, noise, a heading shift."""
    light = gain * (1.0 + ramp * np.linspace(-1, 1, view.shape[0]))[:, None]
    img = view.astype(np.float32) * light + offset + rng.normal(0, 3, view.shape)
    if shift:
        img = np.roll(img, shift, axis=1)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_every_representation_gives_unit_vectors_except_raw_ssd(route):
    for name, rep in ap.REPRESENTATIONS.items():
        enc = ap.Encoder(rep)
        enc.fit(route[:50])
        d = enc.encode(route[:5])
        assert d.shape[0] == 5 and d.dtype == np.float32
        if rep.kind != "ssd":
            np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-4, err_msg=name)
        else:
            assert d.shape[1] == route.shape[1] * route.shape[2]  # the paper's SSD: the whole image


def test_lcn_ignores_global_lighting_ssd_does_not(route):
    rng = np.random.default_rng(0)
    img = route[100]
    darker = _query(img, rng, gain=0.6, offset=10)
    lcn = ap.Encoder(ap.representation("lcn"))
    a, b, other = lcn.encode(np.stack([img, darker, route[300]]))
    assert np.sum((a - b) ** 2) < 0.2 * np.sum((a - other) ** 2)
    raw = ap.Encoder(ap.representation("ssd"))
    ra, rb, ro = raw.encode(np.stack([img, darker, route[300]]))
    assert np.sum((ra - rb) ** 2) > 0.3 * np.sum((ra - ro) ** 2)  # raw SSD is dominated by the lighting


def test_ssd_is_the_sum_of_squared_pixel_differences(route):
    """The SSD on the raw images: the fast form (|r|^2 + |q|^2 - 2 r.q) equals the plain sum."""
    rng = np.random.default_rng(5)
    refs = route[:40].reshape(40, -1).astype(np.float64)
    q = _query(route[17], rng).ravel().astype(np.float64)
    d = ap.ssd(q, refs, np.einsum("ij,ij->i", refs, refs))
    np.testing.assert_allclose(d, ((refs - q) ** 2).sum(axis=1), rtol=1e-9)
    assert int(np.argmin(d)) == 17


def test_causal_search_looks_only_ahead_of_the_last_match(route):
    """The causal search: a run along the route is followed reference by reference, and a reference behind the
    last match (here an exact copy of the query) is never chosen."""
    enc = ap.Encoder(ap.representation("lcn"))
    refs = enc.encode(route[:120])
    sq = ap.sq_norms(refs)
    rng = np.random.default_rng(6)
    k, found = 10, []
    for i in range(10, 110, 2):  # a query every second reference
        k, _ = ap.causal_search(enc.encode_query(_query(route[i], rng)), refs, sq, k, ahead=4)
        found.append(k - i)
    assert max(abs(e) for e in found) <= 1, found
    best, _ = ap.causal_search(enc.encode_query(route[30]), refs, sq, previous=50, ahead=4)
    assert 50 <= best <= 54  # the exact match at 30 lies behind: not a candidate
    assert ap.causal_search(enc.encode_query(route[119]), refs, sq, previous=118, ahead=10)[0] == 119


def test_shift_search_takes_the_best_offset(route):
    enc = ap.Encoder(ap.representation("lcn"))
    refs = enc.encode(route[200:201])
    shifted = np.roll(route[200], 6, axis=1)  # as if the heading were off by ~10% of the field of view
    q = enc.encode_query(shifted)
    assert q.shape[0] == len(enc.offsets(64)) == 5
    d_all = ap.ssd(q, refs, ap.sq_norms(refs))
    d_centre = ap.ssd(q[len(q) // 2], refs, ap.sq_norms(refs))
    singles = [float(ap.ssd(qi, refs, ap.sq_norms(refs))[0]) for qi in q]
    # The batched and the single distance round differently in float32: compare at float32's precision of
    # the terms a distance is made of (|q|^2 + |r|^2), not of the small difference that remains.
    eps = 8 * float(np.finfo(np.float32).eps) * float(np.sum(q[0] ** 2) + np.sum(refs[0] ** 2))
    assert d_all[0] == pytest.approx(min(singles), abs=eps)
    assert singles[int(np.argmin(singles))] < singles[len(q) // 2] - 10 * eps  # a shifted offset won, clearly
    assert d_all[0] < 0.5 * d_centre[0]


def test_pca_only_for_large_maps(route):
    enc = ap.Encoder(ap.Representation("lcn", dims=16, pca_min_refs=100))
    enc.fit(route)
    assert enc.projected
    d = enc.encode(route[:10])
    assert d.shape == (10, 16)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-4)
    small = ap.Encoder(ap.Representation("lcn", dims=16, pca_min_refs=1000)).fit(route)
    assert not small.projected and small.encode(route[:2]).shape[1] == 32 * 24


def test_database_validates():
    desc = np.eye(4, dtype=np.float32)
    with pytest.raises(VnavError, match="decrease"):
        ap.Database(["a"], desc, np.array([0.0, 2.0, 1.0, 3.0]), np.array([0, 4]))
    with pytest.raises(VnavError, match="at least one"):
        ap.Database(["a", "b"], desc, np.arange(4.0), np.array([0, 4, 4]))
    db = ap.Database(["a", "b"], desc, np.array([0.0, 1.0, 0.0, 1.0]), np.array([0, 2, 4]))
    assert db.locate(3) == ("b", 1) and db.count(0) == 2


def _db(route, links=(("L", 0, 600),)):
    enc = ap.Encoder(ap.representation(ap.DEFAULT_REPRESENTATION))
    db = ap.Database.build(enc, [(n, route[a:b], np.arange(b - a) * 0.5) for n, a, b in links])
    return enc, db


def test_the_motion_prior_moves_the_belief_as_far_as_odometry_says_with_dense_frames(route):
    """References 0.5 m apart, frames 1.5 cm apart (0.03 reference each): after 200 frames, 3 m of
    odometry, the predicted belief's mean has moved 6 references. A Gaussian sampled at the integers around
    each frame's fractional advance rounded it towards the nearer one: the belief moved at a tenth of that
    rate, and the tracker named each reference late (docs/mission.md's switch lag)."""
    enc, db = _db(route, (("A", 0, 60),))

    def moved(**params):
        tr = ap.PlaceTracker(db, ap.TrackerParams(**params))
        lo, belief = 0, np.zeros(60)
        belief[10] = 1.0
        for _ in range(200):
            lo, belief = tr._predict(lo, belief, 0.015)
        return float(np.sum((lo + np.arange(len(belief))) * belief)) - 10.0

    assert moved() == pytest.approx(6.0, abs=0.05)
    assert moved(exact_advance=False) < 1.5, moved(exact_advance=False)


def test_prediction_conserves_mass_and_stays_in_its_link(route):
    enc, db = _db(route, (("A", 0, 20), ("B", 20, 40)))
    tr = ap.PlaceTracker(db, ap.TrackerParams(advance=2.0))
    belief = np.zeros(40)
    belief[17:20] = 1 / 3  # near the end of A
    lo, out = tr._predict(0, belief, None)
    assert out.sum() == pytest.approx(1.0)
    assert out[lo + 20 :].sum() == pytest.approx(0.0)  # nothing leaks into B
    lo, out = tr._predict(0, belief, 1.0)  # 1 m of odometry = 2 references at 0.5 m spacing
    assert out.sum() == pytest.approx(1.0)
    assert np.argmax(out) + lo == 19


def test_causal_tracking_beats_per_frame_matching_under_lighting_change(route):
    rng = np.random.default_rng(1)
    enc, db = _db(route)
    truth = np.arange(50, 450)
    queries = [_query(route[i], rng, gain=0.5, offset=60, shift=int(rng.integers(-3, 4)), ramp=0.8) for i in truth]
    tr = ap.PlaceTracker(db, ap.TrackerParams(advance=1.0))
    est = [tr.update(enc.encode_query(q)) for q in queries]
    idx = np.array([e.row for e in est])
    assert np.mean(np.abs(idx - truth) <= 1) >= 0.98
    assert all(0.0 <= e.confidence <= 1.0 for e in est)
    assert [e.state for e in est[-50:]].count("tracking") == 50
    e = est[-1]
    assert len(e.top_k) == 5 and [s for _, _, s in e.top_k] == sorted(s for _, _, s in e.top_k)
    # The paper's comparison on the same frames: raw SSD, each frame on its own.
    raw = ap.Encoder(ap.representation("ssd"))
    rdb = ap.Database.build(raw, [("L", route, None)])
    per_frame = np.array([ap.match_each(rdb, raw.encode_query(q))[0] for q in queries])
    assert np.mean(np.abs(per_frame - truth) <= 1) < np.mean(np.abs(idx - truth) <= 1)


def test_kidnapped_reports_lost_then_relocalises(route):
    rng = np.random.default_rng(2)
    enc, db = _db(route, (("A", 0, 300), ("B", 300, 600)))
    tr = ap.PlaceTracker(db, ap.TrackerParams(advance=1.0))
    for i in range(40, 80):
        e = tr.update(enc.encode_query(_query(route[i], rng)))
    assert e.state == "tracking" and e.link == "A"
    states = []
    for i in range(450, 500):  # carried to link B
        e = tr.update(enc.encode_query(_query(route[i], rng)))
        states.append(e.state)
        if e.state == "relocalised":
            break
    assert "lost" in states
    assert states[-1] == "relocalised" and len(states) <= 20
    assert e.link == "B" and abs(e.row - i) <= 1
    e = tr.update(enc.encode_query(_query(route[i + 1], rng)))
    assert e.state == "tracking"


def test_odometry_carries_the_belief_over_featureless_frames(route):
    enc, db = _db(route)
    rng = np.random.default_rng(4)
    tr = ap.PlaceTracker(db, ap.TrackerParams(advance=0.0))
    for i in range(100, 130):
        e = tr.update(enc.encode_query(_query(route[i], rng)), 0.5)
    assert abs(e.row - 129) <= 1
    blank = np.full_like(route[0], 128)
    for _ in range(6):  # 3 m of blank frames (a light failed): only odometry tells how far
        e = tr.update(enc.encode_query(blank), 0.5)
    e = tr.update(enc.encode_query(_query(route[136], rng)), 0.5)
    assert abs(e.row - 136) <= 1


def test_per_frame_confidence():
    assert ap.per_frame_confidence(-3.0, -3.0) == 0.0
    assert 0.9 < ap.per_frame_confidence(-5.0, -1.0) <= 1.0


def test_a_look_alike_on_another_link_is_no_evidence_of_being_there(route):
    """Issue 14: the end walls of an office look alike. Link B ends in copies of A's last views taken under
    the repeat run's lighting; at A's end the repeat run sees those very images, so B's end fits better than
    A's own references. A tracker at A's end stays there (the alias rule); without the rule it is lost."""
    rng = np.random.default_rng(5)
    enc = ap.Encoder(ap.representation(ap.DEFAULT_REPRESENTATION))
    light = dict(gain=0.4, offset=90, ramp=0.5)  # the repeat run's lighting, far from the teach run's
    b_end = np.stack([_query(v, rng, **light) for v in route[280:300]])
    links = [("A", route[0:300], None), ("B", np.concatenate([route[300:500], b_end]), None)]
    db = ap.Database.build(enc, links)
    assert len(db.aliases(290, -2.0)) > 0 and all(db.link_of[db.aliases(290, -2.0)] == 1)
    for rule in (True, False):
        # a lost test on a hair trigger (no margin, a low threshold): only the alias rule can hold the track
        tr = ap.PlaceTracker(db, ap.TrackerParams(advance=1.0, alias_rule=rule, lost_margin=0.0, lost_cusum=2.0))
        tr.start_at(250)
        states = []
        for i in range(251, 300):
            q = b_end[i - 280] if i >= 280 else _query(route[i], rng, **light)  # at A's end: B's very views
            e = tr.update(enc.encode_query(q))
            states.append(e.state)
        if rule:
            assert "lost" not in states and e.link == "A" and abs(e.index - 299) <= 1, (states, e.link, e.index)
        else:
            assert "lost" in states, states
