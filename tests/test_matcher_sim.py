"""The shipped office map against simulated repeat runs: other lighting, a weaving robot, odometry error."""

import numpy as np
import pytest

from vnav.common import appearance as ap
from vnav.common import refset, teach_run
from vnav.common.matching import (
    PlaceMatcher,
    build_database,
    default_map,
    map_replies,
    place_message,
    single_thread_blas,
)
from vnav.common.render import RenderSettings
from vnav.common.topomap import load_map
from vnav.common.world import default_floor

# The repeat run's lighting differs from the teach run's (seed 0): other lamps off and dimmer, darker
# exposure, more sensor noise.
REPEAT_LIGHT = RenderSettings(seed=5, exposure=0.8, lights_off=0.15, noise_sigma=3.0)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    with single_thread_blas():
        yield


@pytest.fixture(scope="module")
def office():
    folder = default_map()
    topo = load_map(folder)
    lib = refset.load(folder)
    lib.check_links([lk.refs for lk in topo.links.values()])
    return topo, lib


def _truth_index(lib, f):
    return int(np.argmin(np.abs(lib.sets[f.link].positions - f.s)))


def test_repeat_run_under_other_lighting_stays_within_one_reference(office):
    topo, lib = office
    enc, db = build_database(lib, order=[lk.refs for lk in topo.tour_links()])
    tracker = ap.PlaceTracker(db, ap.TrackerParams(advance=0.0))
    good = total = 0
    misses = []
    for k, f in enumerate(teach_run.render_route_run(topo, default_floor(), REPEAT_LIGHT, seed=1, wobble_m=0.1)):
        est = tracker.update(enc.encode_query(f.image), f.odom_m, turn_rad=f.turn_rad)
        if not f.link:  # turning in place at a node: on no link
            continue
        total += 1
        true = _truth_index(lib, f)
        if est.link == f.link and abs(est.index - true) <= 1:
            good += 1
        else:
            misses.append((k, f.link, true, est.link, est.index, est.state))
    assert total > 1000
    assert good / total >= 0.99, f"{good}/{total} within one reference; first misses {misses[:5]}"


def test_kidnapped_in_the_simulator_relocalises_within_two_seconds(office):
    topo, lib = office
    enc, db = build_database(lib)
    floor = default_floor()
    import cv2

    from vnav.common.render import Renderer

    r = Renderer(floor, settings=REPEAT_LIGHT)

    def frame(corridor, s, k):
        x, y, th = floor.pose_at(corridor, s)
        return cv2.resize(r.render(x, y, th, k), teach_run.THUMB, interpolation=cv2.INTER_AREA)

    geo = teach_run.link_corridors(topo, floor)
    tracker = ap.PlaceTracker(db, ap.TrackerParams(advance=0.0))
    fps, step = 10, 0.03
    s0 = geo["A"][1]
    for k in range(60):  # along A at 0.3 m/s
        est = tracker.update(enc.encode_query(frame("A", s0 + 1.0 + k * step, k)), step)
    assert est.state == "tracking" and est.link == "A"
    states = []
    c0 = geo["C"][1]
    for k in range(2 * fps):  # carried to the middle of C: 2 s of frames to notice and relocalise
        s = 7.0 + k * step
        est = tracker.update(enc.encode_query(frame("C", c0 + s, 100 + k)), step)
        states.append(est.state)
        if est.state == "relocalised":
            break
    assert "lost" in states, states
    assert states[-1] == "relocalised", states
    true = int(np.argmin(np.abs(lib.sets["C"].positions - s)))
    assert est.link == "C" and abs(est.index - true) <= 1


def test_the_matcher_step_tracks_a_repeat_run_from_its_odometry():
    """``PlaceMatcher``, the matcher process's step, fed as the process feeds it: the newest odometry
    distance (possibly from another thread) and a thumbnail per step; its map replies are what it serves."""
    import itertools
    import json

    m = PlaceMatcher(default_map(), params=ap.TrackerParams(advance=0.05))
    replies = map_replies(m.topo, m.lib)
    assert set(replies) == {"topology", "refs"} | {f"refs/{n}" for n in m.lib.sets} | {
        f"refs/{n}/images" for n in m.lib.sets
    }
    assert json.loads(replies["refs/A"])["count"] == len(m.lib.sets["A"])
    distance, est = 0.0, None
    run = teach_run.render_route_run(m.topo, default_floor(), REPEAT_LIGHT, seed=1, wobble_m=0.1)
    for f in itertools.islice(run, 60):  # the first 1.8 m of corridor A
        distance += f.odom_m
        m.odometry(distance)
        est = m.step(f.image)
    assert est.state == "tracking" and est.link == "A"
    assert abs(est.index - _truth_index(m.lib, f)) <= 1
    msg = place_message(est, stamp_ns=123, image_seq=60)
    assert (msg.link, msg.ref_index, msg.stamp_ns, msg.image_seq) == ("A", est.index, 123, 60)
