"""Nodes confirmed by their own stored views (issue 14, common/node_views.py): the view before the turn
confirms the node the route expects, look-alike end walls are told apart by the view after the turn (and
the topology), and a map without node views still runs, on the links' last references, and says so."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_mission import World, square_map

from vnav.common import node_views as nv
from vnav.common.errors import VnavError
from vnav.common.messages import NodeView
from vnav.common.mission import Mission
from vnav.common.topomap import load_node_views, save_node_views

SIZE = (48, 64)  # the thumbnails' (height, width)


def texture(seed: int) -> np.ndarray:
    """A view: blobs of a few pixels (what lcn keeps), the same for the same seed."""
    r = np.random.default_rng(seed)
    coarse = r.uniform(40, 215, (SIZE[0] // 4, SIZE[1] // 4))
    return np.kron(coarse, np.ones((4, 4))).astype(np.uint8)


def noisy(img: np.ndarray, seed: int, sigma: float = 6.0) -> np.ndarray:
    r = np.random.default_rng(seed)
    return np.clip(img + r.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)


OFFSETS = np.round(np.arange(0.0, 1.0 + 1e-9, 0.1), 2)
# c1 and c2 end alike (the same end wall: the same before-views); every view after a turn is its own.
BEFORE_SEED = {"c1": 100, "c2": 100, "c3": 300, "e": 400}
AFTER_SEED = {"s": 1000, "c1": 1100, "c2": 1200, "c3": 1300}
IN = {"c1": "A", "c2": "B", "c3": "C", "e": "D"}
OUT = {"s": "A", "c1": "B", "c2": "C", "c3": "D"}


def view(node: str, side: str, offset: float) -> np.ndarray:
    seed = (BEFORE_SEED if side == nv.BEFORE else AFTER_SEED)[node]
    return texture(seed * 100 + int(round(offset * 10)))


def square_views() -> list[nv.NodeViews]:
    out = []
    for node in ("s", "c1", "c2", "c3", "e"):
        sides = [(nv.BEFORE, IN[node])] if node in IN else []
        sides += [(nv.AFTER, OUT[node])] if node in OUT else []
        imgs = [view(node, side, o) for side, _ in sides for o in OFFSETS]
        out.append(
            nv.NodeViews(
                node,
                np.stack(imgs),
                [side for side, _ in sides for _ in OFFSETS],
                [lk for _, lk in sides for _ in OFFSETS],
                np.concatenate([OFFSETS for _ in sides]),
            )
        )
    return out


def test_look_alike_end_walls_are_told_apart_by_the_view_after_the_turn_and_the_topology():
    m = nv.NodeViewMatcher(square_views())
    at_c1 = m.match(noisy(view("c1", nv.BEFORE, 0.2), 1))
    mine = at_c1.decide("c1", nv.BEFORE, "A")
    assert mine.ok and mine.look_alike == "c2" and abs(mine.offset_m - 0.2) < 1e-9, mine
    # The same end wall is c2's too: before the turn only the route (topology) says which it is.
    assert at_c1.decide("c2", nv.BEFORE, "B").look_alike == "c1"
    assert not at_c1.decide("c3", nv.BEFORE, "C").ok  # a different end wall is not c3's
    after_c1 = m.match(noisy(view("c1", nv.AFTER, 0.0), 2))
    assert after_c1.decide("c1", nv.AFTER, "B").ok
    wrong = after_c1.decide("c2", nv.AFTER, "C")
    assert not wrong.ok and wrong.other == "c1", wrong
    corridor = m.match(noisy(texture(77), 3))  # mid-corridor: nobody's view
    assert not corridor.decide("c1", nv.BEFORE, "A").ok
    # On the bus and back, the same decision.
    back = nv.match_from_message(NodeView.decode(nv.node_view_message(at_c1, 5).encode()))
    assert back.decide("c1", nv.BEFORE, "A") == mine


class ViewWorld(World):
    """The toy world, and a matcher that compares the robot's view with the nodes' stored views: the last
    metre of a link shows its end node's before-view, the first metre its start node's after-view."""

    def __init__(self, mission, views, after_of=None):
        super().__init__(mission)
        self.views = nv.NodeViewMatcher(views)
        self.after_of = after_of or {}  # node -> the node whose after-view the robot sees there instead
        self.frame = 0

    def step(self):
        super().step()
        if self.m.behavior.kind != "follow_corridor":
            return
        link = self.route[self.link_i]
        to_end = link.length_m - self.s_true
        if to_end <= 1.0:
            img = view(link.dst, nv.BEFORE, round(max(0.0, to_end), 1))
        elif self.s_true <= 1.0:
            src = self.after_of.get(link.src, link.src)
            img = view(src, nv.AFTER, round(self.s_true, 1))
        else:
            img = texture(5000 + int(self.s_true))
        self.frame += 1
        msg = nv.node_view_message(self.views.match(noisy(img, self.frame)), self.frame)
        self.m.on_node_view(msg, self.t)
        self.log += self.m.pop_events()


POSITIONS = {n: [float(x) for x in range(11)] for n in "ABCD"}


def test_a_tour_confirms_each_node_by_its_view_and_look_alikes_by_the_view_after_the_turn():
    m = Mission(square_map(), positions=POSITIONS)
    m.start_tour(0.0)
    w = ViewWorld(m, square_views())
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded", w.log
    assert m.state(w.t).confirmed_by == ["image"] * 4
    # c1 and c2 end alike: the view after each turn told them apart; c3 and e have end walls of their own.
    assert m.state(w.t).confirmed_how == ["after-view", "after-view", "node-view", "node-view"], w.log
    told = "c1 confirmed by image: its stored view after the turn, told apart from the look-alike c2"
    assert any(told in e for e in w.log), w.log
    assert any("node c3: its stored view after the turn agrees" in e for e in w.log), w.log
    for _, s, _ in w.turns:  # the view confirmed the node; the robot still turned at the last reference
        assert 9.9 <= s <= 10.2


def test_a_view_after_the_turn_that_is_another_nodes_is_said():
    m = Mission(square_map(), positions=POSITIONS)
    m.start_tour(0.0)
    w = ViewWorld(m, square_views(), after_of={"c1": "c3"})  # after c1, what c3's after-view shows
    assert w.run_until(lambda: m.status != "running")
    assert any("node c1: the view after the turn does not agree (the view is c3's" in e for e in w.log), w.log
    assert m.state(w.t).confirmed_how[0] == "node-view"  # not upgraded by a view that is not c1's


def test_a_map_without_node_views_runs_on_the_last_references_and_says_so(tmp_path):
    matcher, note = nv.node_view_matcher(tmp_path)  # no nodes/ folder: no node views
    assert matcher is None and "no node views" in note and "last references" in note
    m = Mission(square_map())
    m.start_tour(0.0)
    w = World(m)
    assert w.run_until(lambda: m.status != "running")
    assert m.status == "succeeded", w.log
    assert m.state(w.t).confirmed_how == ["reference"] * 4
    assert any("c1 confirmed by image" in e and "the map has no node views" in e for e in w.log), w.log


def test_node_views_are_stored_beside_the_map_and_a_newer_format_is_a_clear_error(tmp_path):
    views = square_views()
    d = save_node_views(tmp_path, views, "test")
    back = load_node_views(tmp_path, square_map())
    assert [v.node for v in back] == [v.node for v in views]
    assert np.array_equal(back[1].images, views[1].images) and back[1].sides == views[1].sides
    assert back[1].links == views[1].links and np.allclose(back[1].offsets_m, views[1].offsets_m)
    with pytest.raises(VnavError, match="no node 'c1'"):
        other = square_map(nodes=[{"name": n} for n in ("s", "x1", "c2", "c3", "e")], tour=[], links=[])
        load_node_views(tmp_path, other)
    doc = json.loads((d / "index.json").read_text())
    (d / "index.json").write_text(json.dumps({**doc, "version": 2}))
    with pytest.raises(VnavError, match="version 2 is not one this vnav reads.*update vnav"):
        load_node_views(tmp_path)
    matcher, note = nv.node_view_matcher(tmp_path)  # the matcher goes on without them, and says why
    assert matcher is None and "not used" in note


def test_a_teach_runs_node_views_are_the_last_metre_before_each_node_and_the_first_after_it():
    from vnav.common.teach_run import TeachLink, node_views_from_links

    pos = np.arange(0.0, 10.0 + 1e-9, 0.05)
    images = np.stack([texture(i) for i in range(len(pos))])
    links = [TeachLink(n, images, pos, 10.0) for n in "ABC"]  # D not taught: its nodes get no views of it
    views = {v.node: v for v in node_views_from_links(square_map(), links)}
    c1 = views["c1"]
    assert c1.sides == [nv.BEFORE] * 11 + [nv.AFTER] * 11 and c1.links == ["A"] * 11 + ["B"] * 11
    assert np.allclose(c1.offsets_m, np.r_[OFFSETS, OFFSETS])
    assert np.array_equal(c1.images[0], images[-1]) and np.array_equal(c1.images[11], images[0])  # at the node
    assert views["c3"].sides == [nv.BEFORE] * 11 and views["s"].sides == [nv.AFTER] * 11 and "e" not in views
