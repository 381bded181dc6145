"""Partial maps (issue 14): a link without references is driven on odometry and the VP alone; the matcher
matches the links it has, says once that the map is partial, and does not exit (it used to exit with
"no reference set 'C'", and its supervisor restarted it in a loop)."""

from __future__ import annotations

import shutil

import numpy as np
from conftest import wait_for
from test_mission import World, square_map

from vnav.common import refset, teach_run, topics
from vnav.common.map_source import folder_unmapped, unmapped_from_reply
from vnav.common.matching import PlaceMatcher, default_map, map_replies
from vnav.common.messages import Image, PlaceEstimate
from vnav.common.mission import Mission
from vnav.common.topomap import load_map


def _partial_office(tmp_path, drop=("C",)):
    folder = tmp_path / "office"
    shutil.copytree(default_map(), folder)
    lib = refset.load(folder)
    shutil.rmtree(folder / "refs")
    refset.save(folder, refset.RefLibrary.of([s for n, s in lib.sets.items() if n not in drop], lib.source))
    return folder


def test_a_partial_map_is_matched_on_the_links_it_has_and_says_which_it_lacks(tmp_path):
    folder = _partial_office(tmp_path)
    m = PlaceMatcher(folder)  # before issue 14: VnavError "no reference set 'C' for a link of ..."
    assert m.unmapped == ["C"] and "partial map" in m.describe() and "C" in m.unmapped_note()
    assert set(m.db.names) == {"A", "B", "D"}
    replies = map_replies(m.topo, m.lib)
    topo = load_map(folder)
    assert unmapped_from_reply(replies["refs"], topo) == frozenset({"C"}) == folder_unmapped(folder, topo)
    est = m.step(np.full(teach_run.THUMB[::-1], 128, np.uint8))  # nothing like any reference
    assert est.state in ("unmapped", "tracking", "relocalised")


def test_a_link_without_references_is_driven_by_odometry_and_its_node_reached_by_odometry():
    m = Mission(square_map(), unmapped=frozenset({"C"}))
    m.start_tour(0.0)
    w = World(m)
    real_estimate = w.estimate

    def estimate(confidence=0.9):
        est = real_estimate(confidence)
        if est.link == "C":  # the matcher has nothing for C: it is lost there, and says why
            return PlaceEstimate(link="", state="unmapped", confidence=0.0)
        return est

    w.estimate = estimate
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded", w.log
    assert m.visited == ["s", "c1", "c2", "c3", "e"]
    assert any("c3 confirmed by odometry" in e and "no references" in e for e in w.log), w.log
    # ... and then the view after it (D's first references) confirmed by image that it was c3
    assert any("c3 confirmed by image: the view after it" in e for e in w.log), w.log
    assert m.confirmations == [("c1", "image"), ("c2", "image"), ("c3", "image"), ("e", "image")]
    assert m.state(w.t).confirmed_by == ["image"] * 4
    # On C the robot slowed for the end it could only reckon, and turned at its nominal length.
    assert [round(s, 1) for name, s, _ in w.turns if name == "C"] == [10.0]


def test_the_matcher_process_stays_up_on_a_partial_map_and_says_so_in_health(bus, tmp_path):
    folder = _partial_office(tmp_path)
    proc = bus.spawn("run", "matcher", "--map", str(folder))
    node = bus.node("feeder")
    health, places, views = [], [], []
    node.subscribe(topics.HEALTH.at("matcher"), health.append)
    node.subscribe(topics.PLACE, places.append)
    node.subscribe(topics.PLACE_NODE, views.append)  # the map's node views (issue 14), for the mission
    thumbs = node.publisher(topics.CAMERA_THUMB)

    def answered():
        thumbs.put(Image.from_array(np.full(teach_run.THUMB[::-1], 128, np.uint8), 0, 0))
        return places and views and any("partial map" in h.detail for h in health)

    assert wait_for(answered, timeout=20.0, interval=0.2), proc.log()
    assert proc.alive()
    assert {s[0] for s in views[-1].scores} == {"start", "corner1", "corner2", "corner3", "end"}
    assert "node views: 88 views of 5 nodes" in proc.log(), proc.log()
    assert proc.log().count("driven on odometry and the VP alone") == 1, proc.log()  # said once
