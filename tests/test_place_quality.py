"""The place estimate's quality (issue 14): a calibrated confidence, and a mission that slows when it is low."""

from __future__ import annotations

import numpy as np
import pytest
from test_mission import World, square_map

from vnav.common import appearance as ap
from vnav.common.mission import Mission, MissionConfig


def test_the_calibration_is_monotone_and_fits_what_it_was_given():
    x, y = zip(*ap.CONFIDENCE_CALIBRATION, strict=True)
    assert x[0] == 0.0 and x[-1] == 1.0 and all(np.diff(x) >= 0) and all(np.diff(y) >= 0)
    rng = np.random.default_rng(0)
    mass = rng.uniform(0, 1, 20000)
    ok = rng.uniform(0, 1, 20000) < mass**2  # right with probability mass^2
    table = ap.fit_calibration(mass, ok)
    probe = np.array([0.3, 0.5, 0.7, 0.9])
    assert np.allclose(ap.calibrate(probe, table), probe**2, atol=0.06)


def test_estimates_carry_the_raw_mass_and_its_calibrated_confidence():
    rng = np.random.default_rng(1)
    imgs = rng.integers(0, 255, (30, 48, 64), dtype=np.uint8)
    enc = ap.Encoder(ap.representation("lcn"))
    db = ap.Database.build(enc, [("L", imgs, None)])
    tr = ap.PlaceTracker(db)
    tr.start_at(0)
    for i in range(5):
        e = tr.update(enc.encode_query(imgs[i]))
        assert e.index == i and e.confidence == pytest.approx(float(ap.calibrate(e.mass)))


def test_a_blank_reference_is_no_evidence():
    """Black frames (a tunnel, a dark stretch) carry no evidence of place: through a stretch of them the
    tracker goes on by its motion prior, where matching the sensor noise of one black frame against
    another's would jump about."""
    rng = np.random.default_rng(2)
    imgs = rng.integers(0, 255, (40, 48, 64), dtype=np.uint8)
    imgs[10:20] = rng.integers(0, 4, (10, 48, 64), dtype=np.uint8)  # black, with sensor noise
    enc = ap.Encoder(ap.representation("lcn"))
    db = ap.Database.build(enc, [("L", imgs, None)])
    assert list(np.flatnonzero(db.blank)) == list(range(10, 20))
    queries = imgs.copy()
    queries[10:20] = rng.integers(0, 4, (10, 48, 64), dtype=np.uint8)  # dark again, other noise

    def rows(**kw):
        tr = ap.PlaceTracker(db, ap.TrackerParams(advance=1.0, **kw))
        tr.start_at(0)
        blank = ap.blank_images(queries)
        return [tr.update(q, blank=bool(b)).row for q, b in zip(enc.encode_queries(queries), blank, strict=True)]

    assert all(abs(r - i) <= 1 for i, r in enumerate(rows())), rows()
    assert not all(abs(r - i) <= 1 for i, r in enumerate(rows(blank_rule=False)))


def test_a_mission_slows_down_while_the_place_is_unsure():
    cfg = MissionConfig()
    m = Mission(square_map(), cfg)
    m.start_tour(0.0)
    w = World(m)
    assert w.run_until(lambda: w.s_true > 3.0)
    assert m.behavior.speed == pytest.approx(cfg.speed_m_s)
    sure = w.estimate
    w.estimate = lambda confidence=0.9: sure(confidence=0.6)  # usable (>= min_confidence) but unsure
    w.step()
    assert m.behavior.kind == "follow_corridor" and m.behavior.speed == pytest.approx(cfg.low_confidence_speed_m_s)
    w.estimate = sure
    w.step()
    assert m.behavior.speed == pytest.approx(cfg.speed_m_s)


def test_the_tracker_knows_where_the_robot_can_drive_next():
    from vnav.common.matching import PlaceMatcher, default_map

    m = PlaceMatcher(default_map())
    names = m.db.names
    assert [[names[j] for j in nxt] for nxt in m.db.successors] == [["B"], ["C"], ["D"], []]
    first_b = int(m.db.starts[names.index("B")])
    assert list(m.db.next_rows(names.index("A"), 3)) == [first_b, first_b + 1, first_b + 2]
    assert len(m.db.next_rows(names.index("D"), 3)) == 0
    # a mission starts at its route's first node: the matcher tracks from the tour's first reference
    assert not m.tracker.lost and m.tracker.lo == int(m.db.starts[names.index("A")])
    assert PlaceMatcher(default_map(), tour_start=False).tracker.lost


def test_the_place_figure_leaves_out_frames_turning_at_a_node():
    """A frame taken while turning in place at corner1 (heading 40 deg off corridor A) is on no link; the
    same place heading down A counts against A's last reference."""
    import math

    from vnav.common.map_source import folder_positions
    from vnav.common.matching import default_map
    from vnav.common.messages import PlaceEstimate, TruePose
    from vnav.common.topomap import load_map
    from vnav.common.tour_metrics import place_correct_ratio
    from vnav.common.world import default_floor

    floor, topo = default_floor(), load_map(default_map())
    pos = folder_positions(default_map(), topo)
    x, y = floor.corridor("A").to_world(15.9, 0.0)
    n = len(pos["A"])
    wrong = PlaceEstimate(image_seq=1, link="B", ref_index=0, ref_count=len(pos["B"]), state="tracking")
    right = PlaceEstimate(image_seq=1, link="A", ref_index=n - 1, ref_count=n, state="tracking")
    turning = [TruePose(x=x, y=y, theta=math.radians(-40), corridor="A", frame_seq=1)]
    straight = [TruePose(x=x, y=y, theta=0.0, corridor="A", frame_seq=1)]
    assert place_correct_ratio([wrong], turning, topo, floor, pos) is None
    assert place_correct_ratio([wrong], straight, topo, floor, pos) == 0.0
    assert place_correct_ratio([right], straight, topo, floor, pos) == 1.0
