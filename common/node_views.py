"""Node views: is this image the view of node N, just before its turn or just after it? (issue 14)

A corridor's end is a place too. The map stores, for each node, a few views of its own (``NodeViews``,
written beside the map by ``vnav map build``, read and written by ``common/topomap.py``): the views of the
last ``VIEW_SPAN_M`` before the node along each link that arrives there (the end wall, the side openings:
the view at the stop before the turn) and of the first ``VIEW_SPAN_M`` along each link that leaves it (the
first views of the outgoing corridor: the view just after the turn), every ``VIEW_STEP_M``, each with its
distance from the node.

``NodeViewMatcher.match(image)`` compares an image with every stored view (``common/appearance.py``'s
``lcn`` representation and SSD, with its shift search, read-only use) and returns, for each node and side,
its nearest view (``NodeViewScore``): the distance (SSD), the view's offset from the node, and ``z``: how
many robust standard deviations nearer than the views of the *other* places the image is (the tracker's
standardisation against unrelated references, here against the views of every other node and side).

``NodeViewMatch.decide(node, side, link)`` is the mission's question, "is this node N's before-view (or
after-view) of link L?": accepted when the expected view stands out from the background (``z >= z_min``)
and no other node's view of that side is nearer by more than the factor ``1 + tie``. Look-alike end walls
(two nodes whose before-views are nearly as near) are a *tie*: the view is accepted for the node the route expects (the
map's topology decides) and the decision says which node it could also be; the view after the turn, which
differs where the end walls do not, then tells them apart. Everything here is pure: arrays in, numbers out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vnav.common.appearance import Encoder, Representation, sq_norms, ssd
from vnav.common.errors import VnavError

BEFORE, AFTER = "before", "after"
SIDES = (BEFORE, AFTER)
VIEW_SPAN_M = 1.0  # views of the last metre before the node and of the first metre after it
VIEW_STEP_M = 0.1  # one view every this far (the end wall's scale changes fast this close)
# The matcher's lcn with its shift search (heading and lateral error): lighting-robust, no PCA (a few
# hundred views at most need no projection).
NODE_VIEW_REPRESENTATION = Representation("lcn", dims=0)
Z_MIN = 2.5  # the expected view must be this many robust deviations nearer than the other places' views
# Another node's view nearer than the expected one by less than this factor (SSD ratio 1 + TIE) is a
# look-alike, not evidence against: a lighting change alone moves the right view's SSD from 0 to 0.3-0.5
# in the lcn space, and the office's end walls differ from one another by less than that.
TIE = 0.3


@dataclass
class NodeViews:
    """The stored views of one node: ``images[i]`` taken on ``links[i]``, ``offsets_m[i]`` metres from the
    node along it, before the node (arriving by that link) or after it (leaving by it): ``sides[i]``."""

    node: str
    images: np.ndarray  # (n, h, w) uint8
    sides: list[str]
    links: list[str]
    offsets_m: np.ndarray  # (n,) >= 0

    def __post_init__(self):
        n = len(self.images)
        if self.images.ndim != 3 or not (len(self.sides) == len(self.links) == len(self.offsets_m) == n):
            raise VnavError(f"node {self.node!r}: views, sides, links and offsets do not agree")
        bad = [s for s in self.sides if s not in SIDES]
        if bad:
            raise VnavError(f"node {self.node!r}: side {bad[0]!r} is not one of {', '.join(SIDES)}")

    def __len__(self) -> int:
        return len(self.images)


def pick_views(positions: np.ndarray, side: str, span_m: float = VIEW_SPAN_M, step_m: float = VIEW_STEP_M):
    """Indices of a link's frames kept as a node's views, and their offsets from the node: the frames of
    the last ``span_m`` of the link (``side`` before: the node is its end) or of its first ``span_m`` (after:
    the node is its start), the nearest frame to every ``step_m`` from the node. The node is where the teach
    run turned: its last frame on the link arriving (not the link's nominal length, which odometry's scale
    error would move off the node), its first on the link leaving."""
    pos = np.asarray(positions, np.float64)
    if len(pos) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    end = float(pos[-1]) if side == BEFORE else 0.0
    off = (end - pos) if side == BEFORE else pos
    idx, offs = [], []
    for target in np.arange(0.0, span_m + 1e-9, step_m):
        i = int(np.argmin(np.abs(off - target)))
        if abs(off[i] - target) <= step_m / 2 and i not in idx:
            idx.append(i)
            offs.append(float(off[i]))
    return np.array(idx, np.int64), np.array(offs)


@dataclass(frozen=True)
class NodeViewScore:
    """A node's nearest view of one side (and link) for an image."""

    node: str
    side: str
    link: str
    offset_m: float  # the nearest view's distance from the node
    distance: float  # SSD in the lcn space
    z: float  # robust deviations nearer than the other places' views


@dataclass(frozen=True)
class NodeViewDecision:
    ok: bool
    why: str
    z: float = 0.0
    offset_m: float = 0.0
    look_alike: str = ""  # another node whose view of this side is as near (a tie the topology decided)
    other: str = ""  # not accepted because the view is clearly this other node's


@dataclass
class NodeViewMatch:
    """What the node views say of one image: every (node, side, link)'s nearest view, nearest first."""

    scores: list[NodeViewScore] = field(default_factory=list)

    @property
    def best(self) -> NodeViewScore | None:
        return self.scores[0] if self.scores else None

    def get(self, node: str, side: str, link: str = "") -> NodeViewScore | None:
        for s in self.scores:
            if s.node == node and s.side == side and (not link or s.link == link):
                return s
        return None

    def decide(self, node: str, side: str, link: str = "", z_min: float = Z_MIN, tie: float = TIE) -> NodeViewDecision:
        """Is the image ``node``'s ``side`` view (of ``link``, if given)? See the module's docstring."""
        mine = self.get(node, side, link)
        if mine is None:
            return NodeViewDecision(False, f"no {side}-view of {node}" + (f" on {link}" if link else ""))
        rivals = [s for s in self.scores if s.side == side and s.node != node]
        # Between nodes, the distances decide (the z of each is against its own background): a rival nearer
        # by more than the factor ``1 + tie`` says another node; one within it is a look-alike.
        better = [s for s in rivals if s.distance * (1.0 + tie) < mine.distance and s.z >= z_min]
        if better:
            b = better[0]
            return NodeViewDecision(
                False,
                f"the view is {b.node}'s, not {node}'s (SSD {b.distance:.2f} vs {mine.distance:.2f})",
                mine.z,
                other=b.node,
            )
        if mine.z < z_min:
            return NodeViewDecision(False, f"{node}'s {side}-view not distinctive (z {mine.z:.1f})", mine.z)
        alike = [s for s in rivals if s.distance <= mine.distance * (1.0 + tie)]
        why = f"{node}'s {side}-view on {mine.link} {mine.offset_m:.1f} m from it"
        why += f" (SSD {mine.distance:.2f}, z {mine.z:.1f})"
        if alike:
            why += f"; {alike[0].node}'s looks alike (SSD {alike[0].distance:.2f}): the route expects {node}"
        return NodeViewDecision(True, why, mine.z, mine.offset_m, alike[0].node if alike else "")


class NodeViewMatcher:
    """Compares images with every node's stored views (``common/appearance.py``'s lcn and SSD)."""

    def __init__(self, views: list[NodeViews], rep: Representation = NODE_VIEW_REPRESENTATION):
        views = [v for v in views if len(v)]
        if not views:
            raise VnavError("no node views to match against")
        self.enc = Encoder(rep)
        shapes = {v.images.shape[1:] for v in views}
        if len(shapes) != 1:
            raise VnavError(f"node views of different sizes: {sorted(shapes)}")
        self.size = shapes.pop()
        self.desc = self.enc.encode(np.concatenate([v.images for v in views]))
        self.sq = sq_norms(self.desc)
        self.keys: list[tuple[str, str, str]] = []
        self.offsets: list[float] = []
        for v in views:
            self.keys += [(v.node, s, lk) for s, lk in zip(v.sides, v.links, strict=True)]
            self.offsets += [float(o) for o in v.offsets_m]
        self.nodes = sorted({k[0] for k in self.keys})
        groups: dict[tuple[str, str, str], list[int]] = {}
        for i, k in enumerate(self.keys):
            groups.setdefault(k, []).append(i)
        self.groups = {k: np.array(r) for k, r in groups.items()}
        # Each (node, side)'s background: the views of every other place (other nodes, its other side).
        self.background = {
            k: np.array([i for i, o in enumerate(self.keys) if o[0] != k[0] or o[1] != k[1]], np.int64) for k in groups
        }

    def __len__(self) -> int:
        return len(self.keys)

    def match(self, image: np.ndarray) -> NodeViewMatch:
        image = np.asarray(image)
        if image.shape != self.size:
            raise VnavError(f"image of shape {image.shape}, the node views are {self.size}")
        d = ssd(self.enc.encode_query(image), self.desc, self.sq)
        out = []
        for key, rows in self.groups.items():
            j = rows[int(np.argmin(d[rows]))]
            others = d[self.background[key]]
            if len(others) >= 2:
                med = float(np.median(others))
                mad = float(np.median(np.abs(others - med))) * 1.4826
                z = (med - float(d[j])) / max(mad, 1e-3)
            else:
                z = 0.0
            out.append(NodeViewScore(key[0], key[1], key[2], self.offsets[j], float(d[j]), z))
        out.sort(key=lambda s: s.distance)
        return NodeViewMatch(out)


# ---------------------------------------------------------------------------------------------
# On the bus (topic place/node, message NodeView): the matcher publishes, the mission decides.


def node_view_message(match: NodeViewMatch, image_seq: int):
    from vnav.common.messages import NodeView

    rows = [[s.node, s.side, s.link, max(0.0, s.offset_m), max(0.0, s.distance), s.z] for s in match.scores[:512]]
    return NodeView(image_seq=image_seq, scores=rows)


def match_from_message(msg) -> NodeViewMatch:
    scores = [NodeViewScore(n, side, lk, float(o), float(d), float(z)) for n, side, lk, o, d, z in msg.scores]
    scores.sort(key=lambda s: s.distance)
    return NodeViewMatch(scores)


def node_view_matcher(folder, topo=None) -> tuple[NodeViewMatcher | None, str]:
    """The matcher of a map folder's node views, and a line saying what it has (or that the map has none:
    then the mission confirms nodes by the links' last references)."""
    from vnav.common.topomap import load_node_views

    try:
        views = load_node_views(folder, topo)
    except VnavError as e:  # the matcher goes on without them (and says so), as on a map that has none
        return None, f"node views not used ({e}): nodes are confirmed by the links' last references"
    if not views:
        return None, "no node views in the map: nodes are confirmed by the links' last references"
    m = NodeViewMatcher(views)
    return m, f"node views: {len(m)} views of {len(m.nodes)} nodes ({', '.join(m.nodes[:8])})"
