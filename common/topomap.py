"""The topological map: nodes where something is decided, links where corridor following works.

A *node* is a place where the robot must decide something (a corner, a door, the end of the route); a
*link* is a directed corridor segment from one node to another along which the servo loop follows the
corridor and the matcher tracks the link's ordered reference set. A node carries an *action* that the
mission performs on arriving there: turn in place by an angle (counter-clockwise positive, so the paper's
clockwise corners are -pi/2), enter a door, stop (and optionally wait), or pass straight on. A
*transition* can override a node's action for one (incoming link, outgoing link) pair, which is how a
junction with several exits says "turn left to go to B, right to go to C".

A node can *expand* into a sub-graph (a floor, an office) as the paper proposes: its nodes and links are
named ``<node>/<name>`` in the flattened graph, a link of the parent that names the expanded node attaches
to the sub-graph's ``entry`` node, and a link may name a node inside it directly (``office12/desk``).
Routing runs on the flattened graph, so a shortest path goes through sub-graphs.

The file format (``map.json``) is documented in ``docs/map-format.md``. ``parse_map`` takes the decoded
JSON and returns a ``TopoMap`` or raises a one-line ``VnavError`` naming the file and the field;
``load_map`` reads a folder or file (sub-graphs may live in files of their own).
"""

from __future__ import annotations

import heapq
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vnav.common import bounded_load
from vnav.common.errors import VnavError

FORMAT = "vnav-topomap"
VERSION = 1
MAP_FILE = "map.json"
SEP = "/"  # separates a sub-graph's name from its members in the flattened graph

ACTION_KINDS = ("turn", "enter_door", "stop", "pass")
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_QNAME_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}(/[A-Za-z0-9_\-]{1,64})*$")


@dataclass(frozen=True)
class Action:
    """What the mission does on arriving at a node. ``angle`` in radians, counter-clockwise positive."""

    kind: str = "pass"
    angle: float = 0.0  # turn: the turn; enter_door: the door's bearing from the corridor's axis
    wait_s: float = 0.0  # stop: how long to wait before going on (at an intermediate node)

    def describe(self) -> str:
        if self.kind == "turn":
            return f"turn {math.degrees(self.angle):+.0f} deg"
        if self.kind == "enter_door":
            return f"enter door at {math.degrees(self.angle):+.0f} deg"
        if self.kind == "stop":
            return f"stop {self.wait_s:g} s" if self.wait_s else "stop"
        return "pass"


PASS = Action("pass")
STOP = Action("stop")


@dataclass(frozen=True)
class Node:
    name: str  # qualified name in the flattened graph
    action: Action = PASS
    label: str = ""


@dataclass(frozen=True)
class Link:
    name: str  # qualified name
    src: str  # qualified node names
    dst: str
    length_m: float
    refs: str  # the reference set's name: what the matcher reports as PlaceEstimate.link
    speed_m_s: float | None = None  # None: the mission's default speed
    back_of: str = ""  # the link this one runs back along (same corridor, the other way, its own refs)


@dataclass(frozen=True)
class Leg:
    """One step of a route: follow ``link`` to its end node, then perform ``action`` there."""

    link: Link
    action: Action
    final: bool = False  # the last leg: the action is the route's end (stop)


@dataclass
class TopoMap:
    name: str
    nodes: dict[str, Node]
    links: dict[str, Link]
    start: str
    tour: list[str] = field(default_factory=list)
    transitions: dict[tuple[str, str], Action] = field(default_factory=dict)  # (in link, out link)
    floor: str = ""  # the simulator floor this map was taught on, if any
    aliases: dict[str, str] = field(default_factory=dict)  # expanded node -> its entry node
    source: str = ""

    # -- lookups --------------------------------------------------------------------------------
    def resolve(self, name: str) -> str:
        """A node name as a user writes it (an expanded node means its entry) -> its qualified name."""
        seen = 0
        while name in self.aliases and seen < 64:
            name, seen = self.aliases[name], seen + 1
        if name not in self.nodes:
            raise VnavError(f"map {self.name!r}: no node {name!r} (nodes: {', '.join(sorted(self.nodes))})")
        return name

    def link_by_refs(self, refs: str) -> Link | None:
        for link in self.links.values():
            if link.refs == refs:
                return link
        return None

    def out_links(self, node: str) -> list[Link]:
        return [lk for lk in self.links.values() if lk.src == node]

    # -- routing --------------------------------------------------------------------------------
    def shortest_path(self, src: str, dst: str) -> list[Link]:
        """The shortest sequence of links from ``src`` to ``dst`` by nominal length (Dijkstra).

        Ties are broken by link name, so a route is the same on every run. ``src == dst`` is the
        empty route. Raises VnavError when ``dst`` cannot be reached.
        """
        src, dst = self.resolve(src), self.resolve(dst)
        if src == dst:
            return []
        out: dict[str, list[Link]] = {}
        for lk in sorted(self.links.values(), key=lambda lk: lk.name):
            out.setdefault(lk.src, []).append(lk)
        best = {src: 0.0}
        back: dict[str, Link] = {}
        heap: list[tuple[float, str]] = [(0.0, src)]
        while heap:
            d, n = heapq.heappop(heap)
            if n == dst:
                break
            if d > best.get(n, math.inf):
                continue
            for lk in out.get(n, []):
                nd = d + lk.length_m
                if nd < best.get(lk.dst, math.inf):
                    best[lk.dst] = nd
                    back[lk.dst] = lk
                    heapq.heappush(heap, (nd, lk.dst))
        if dst not in back:
            raise VnavError(f"map {self.name!r}: no route from {src!r} to {dst!r} over the links")
        path = []
        n = dst
        while n != src:
            lk = back[n]
            path.append(lk)
            n = lk.src
        return path[::-1]

    def route_through(self, stops: list[str]) -> list[Link]:
        """The links of the shortest route visiting ``stops`` in order."""
        links: list[Link] = []
        for a, b in zip(stops, stops[1:], strict=False):
            links += self.shortest_path(a, b)
        return links

    def tour_links(self) -> list[Link]:
        if len(self.tour) < 2:
            raise VnavError(f"map {self.name!r}: has no tour (the 'tour' field lists at least two nodes)")
        return self.route_through(self.tour)

    def action_at(self, arriving: Link, leaving: Link | None) -> Action:
        """The action at ``arriving.dst``: the end of the route is a stop; a transition overrides."""
        if leaving is None:
            return STOP
        given = self.transitions.get((arriving.name, leaving.name))
        if given is None:
            given = self.back_action(arriving, leaving)
        return given if given is not None else self.nodes[arriving.dst].action

    def back_action(self, arriving: Link, leaving: Link) -> Action | None:
        """The action at a node between links that run back along others (``back_of``), where the node's
        own action (written for the links it was taught on) does not apply: turning back along the link
        just followed is a half turn; arriving back along F2 to leave back along F1 is the forward turn F1 ->
        F2 mirrored (a door entered going forward is a turn by the opposite angle coming out). None: the
        node's action holds."""
        if leaving.back_of == arriving.name or arriving.back_of == leaving.name:
            return Action("turn", math.pi)
        f2, f1 = self.links.get(arriving.back_of), self.links.get(leaving.back_of)
        if f1 is None or f2 is None or f1.dst != arriving.dst or f2.src != arriving.dst:
            return None
        fwd = self.action_at(f1, f2)
        return Action("turn", -fwd.angle) if fwd.kind in ("turn", "enter_door") else fwd

    def legs(self, links: list[Link]) -> list[Leg]:
        """A route as legs: each link with the action at its end node."""
        for a, b in zip(links, links[1:], strict=False):
            if a.dst != b.src:
                raise VnavError(f"map {self.name!r}: links {a.name!r} and {b.name!r} do not join")
        return [
            Leg(lk, self.action_at(lk, links[i + 1] if i + 1 < len(links) else None), i + 1 == len(links))
            for i, lk in enumerate(links)
        ]

    def route_length(self, links: list[Link]) -> float:
        return sum(lk.length_m for lk in links)

    def to_dict(self) -> dict:
        """A flattened, valid map document (sub-graphs inlined as qualified names)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "floor": self.floor,
            "start": self.start,
            "tour": list(self.tour),
            "nodes": [_node_doc(n) for n in self.nodes.values()],
            "links": [
                {
                    "name": lk.name,
                    "from": lk.src,
                    "to": lk.dst,
                    "length_m": lk.length_m,
                    "refs": lk.refs,
                    **({"speed_m_s": lk.speed_m_s} if lk.speed_m_s is not None else {}),
                    **({"back_of": lk.back_of} if lk.back_of else {}),
                }
                for lk in self.links.values()
            ],
            "transitions": [
                {"at": self.links[a].dst, "from_link": a, "to_link": b, "action": _action_doc(act)}
                for (a, b), act in self.transitions.items()
            ],
            "aliases": dict(self.aliases),
        }


def _action_doc(a: Action) -> dict:
    d: dict[str, Any] = {"kind": a.kind}
    if a.kind in ("turn", "enter_door"):
        d["angle_deg"] = round(math.degrees(a.angle), 9)
    if a.kind == "stop" and a.wait_s:
        d["wait_s"] = a.wait_s
    return d


def _node_doc(n: Node) -> dict:
    d: dict[str, Any] = {"name": n.name, "action": _action_doc(n.action)}
    if n.label:
        d["label"] = n.label
    return d


# ---------------------------------------------------------------------------------------------
# Parsing with validation. Every error is one line: "<source>: <field path>: <problem>".

Loader = Callable[[str, str], tuple[Any, str]]  # (relative file name, from source) -> (document, its source)


class _Ctx:
    def __init__(self, source: str, loader: Loader | None, depth: int = 0):
        self.source, self.loader, self.depth = source, loader, depth

    def fail(self, where: str, problem: str):
        raise VnavError(f"{self.source}: {where}: {problem}")


def _obj(ctx: _Ctx, where: str, v: Any, required: tuple[str, ...], optional: tuple[str, ...]) -> dict:
    if not isinstance(v, dict):
        ctx.fail(where, f"expected an object, got {_tname(v)}")
    for k in required:
        if k not in v:
            ctx.fail(f"{where}.{k}" if where else k, "missing")
    for k in v:
        if k not in required and k not in optional:
            allowed = ", ".join(required + optional)
            ctx.fail(f"{where}.{k}" if where else str(k), f"unknown field (allowed: {allowed})")
    return v


def _tname(v: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), type(v).__name__
    )


def _num(ctx: _Ctx, where: str, v: Any, lo: float, hi: float, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        ctx.fail(where, f"expected a finite number, got {v!r}")
    if v < lo or v > hi or (lo_open and v == lo):
        ctx.fail(where, f"{v!r} outside {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return float(v)


def _name(ctx: _Ctx, where: str, v: Any, qualified: bool = False) -> str:
    rx = _QNAME_RE if qualified else _NAME_RE
    if not isinstance(v, str) or not rx.match(v):
        what = (
            "names of 1-64 letters, digits, '_' or '-' joined by '/'"
            if qualified
            else "1-64 letters, digits, '_' or '-'"
        )
        ctx.fail(where, f"bad name {v!r}: use {what}")
    return v


def _action(ctx: _Ctx, where: str, v: Any) -> Action:
    d = _obj(ctx, where, v, ("kind",), ("angle_deg", "wait_s"))
    kind = d["kind"]
    if kind not in ACTION_KINDS:
        ctx.fail(f"{where}.kind", f"{kind!r} is not one of {', '.join(ACTION_KINDS)}")
    angle, wait = 0.0, 0.0
    if kind in ("turn", "enter_door"):
        if "angle_deg" not in d:
            ctx.fail(f"{where}.angle_deg", f"missing (a {kind} needs an angle, degrees, ccw positive)")
        deg = _num(ctx, f"{where}.angle_deg", d["angle_deg"], -360.0, 360.0)
        if kind == "turn" and deg == 0:
            ctx.fail(f"{where}.angle_deg", "a turn of 0 degrees: use kind 'pass'")
        angle = math.radians(deg)
    elif "angle_deg" in d:
        ctx.fail(f"{where}.angle_deg", f"only a turn or enter_door has an angle, not a {kind}")
    if "wait_s" in d:
        if kind != "stop":
            ctx.fail(f"{where}.wait_s", f"only a stop has wait_s, not a {kind}")
        wait = _num(ctx, f"{where}.wait_s", d["wait_s"], 0.0, 3600.0)
    return Action(kind, angle, wait)


@dataclass
class _Graph:
    nodes: dict[str, Node] = field(default_factory=dict)
    links: dict[str, Link] = field(default_factory=dict)
    aliases: dict[str, str] = field(default_factory=dict)
    transitions: dict[tuple[str, str], Action] = field(default_factory=dict)


def _graph(ctx: _Ctx, where: str, doc: dict, prefix: str, g: _Graph) -> dict[str, str]:
    """Parse the nodes, links and transitions of one (sub-)graph into the flattened graph ``g``.

    Returns the graph's local node names -> qualified names. Names may themselves be qualified
    (``office12/desk``), which is how a flattened map (``TopoMap.to_dict``) reads back.
    """
    pre = f"{where}." if where else ""
    nodes = doc.get("nodes")
    if not isinstance(nodes, list) or not nodes:
        ctx.fail(f"{pre}nodes", "expected a non-empty list of nodes")
    local: dict[str, str] = {}  # local node name -> qualified name (an expanded node: its alias)
    for i, nd in enumerate(nodes):
        w = f"{pre}nodes[{i}]"
        d = _obj(ctx, w, nd, ("name",), ("action", "label", "subgraph"))
        name = _name(ctx, f"{w}.name", d["name"], qualified=True)
        q = prefix + name
        if name in local or q in g.nodes or q in g.aliases:
            ctx.fail(f"{w}.name", f"node {name!r} defined twice")
        label = d.get("label", "")
        if not isinstance(label, str):
            ctx.fail(f"{w}.label", f"expected a string, got {_tname(label)}")
        local[name] = q
        if "subgraph" in d:
            if "action" in d:
                ctx.fail(f"{w}.action", "an expanded node has no action of its own (its entry node has)")
            _subgraph(ctx, f"{w}.subgraph", d["subgraph"], q, g)
        else:
            act = _action(ctx, f"{w}.action", d["action"]) if "action" in d else PASS
            g.nodes[q] = Node(q, act, label)

    def node_ref(w: str, v: Any) -> str:
        _name(ctx, w, v, qualified=True)
        head, _, rest = v.partition(SEP)
        if v in local:
            q = local[v]
        elif head in local:
            q = local[head] + SEP + rest
        else:
            ctx.fail(w, f"no node {head!r} in this graph (nodes: {', '.join(local)})")
        while q in g.aliases:
            q = g.aliases[q]
        if q not in g.nodes:
            ctx.fail(w, f"no node {v!r} inside {head!r}")
        return q

    links = doc.get("links", [])
    if not isinstance(links, list):
        ctx.fail(f"{pre}links", f"expected a list of links, got {_tname(links)}")
    local_links: dict[str, str] = {}
    for i, lk in enumerate(links):
        w = f"{pre}links[{i}]"
        d = _obj(ctx, w, lk, ("name", "from", "to", "length_m"), ("refs", "speed_m_s", "back_of"))
        name = _name(ctx, f"{w}.name", d["name"], qualified=True)
        if name in local_links or prefix + name in g.links:
            ctx.fail(f"{w}.name", f"link {name!r} defined twice")
        q = prefix + name
        src, dst = node_ref(f"{w}.from", d["from"]), node_ref(f"{w}.to", d["to"])
        if src == dst:
            ctx.fail(f"{w}.to", f"a link from {d['from']!r} to itself")
        length = _num(ctx, f"{w}.length_m", d["length_m"], 0.0, 1e6, lo_open=True)
        refs = d.get("refs", q)
        _name(ctx, f"{w}.refs", refs, qualified=True)
        speed = _num(ctx, f"{w}.speed_m_s", d["speed_m_s"], 0.0, 2.0, lo_open=True) if "speed_m_s" in d else None
        if any(other.refs == refs for other in g.links.values()):
            ctx.fail(f"{w}.refs", f"reference set {refs!r} is used by another link")
        local_links[name] = q
        g.links[q] = Link(q, src, dst, length, refs, speed, _back_of(ctx, w, d, local_links, g, src, dst))

    trans = doc.get("transitions", [])
    if not isinstance(trans, list):
        ctx.fail(f"{pre}transitions", f"expected a list, got {_tname(trans)}")
    for i, tr in enumerate(trans):
        w = f"{pre}transitions[{i}]"
        d = _obj(ctx, w, tr, ("at", "from_link", "to_link", "action"), ())
        at = node_ref(f"{w}.at", d["at"])
        ends = []
        for k in ("from_link", "to_link"):
            v = d[k]
            if not isinstance(v, str) or v not in local_links:
                ctx.fail(f"{w}.{k}", f"no link {v!r} in this graph")
            ends.append(g.links[local_links[v]])
        a, b = ends
        if a.dst != at:
            ctx.fail(f"{w}.from_link", f"link {a.name!r} does not end at {d['at']!r}")
        if b.src != at:
            ctx.fail(f"{w}.to_link", f"link {b.name!r} does not start at {d['at']!r}")
        g.transitions[(a.name, b.name)] = _action(ctx, f"{w}.action", d["action"])
    return local


def _back_of(ctx: _Ctx, w: str, d: dict, local_links: dict, g: _Graph, src: str, dst: str) -> str:
    """A link's ``back_of``: a link defined before it, between the same nodes the other way."""
    if "back_of" not in d:
        return ""
    v = d["back_of"]
    if not isinstance(v, str) or v not in local_links:
        ctx.fail(f"{w}.back_of", f"no link {v!r} defined before it in this graph")
    fwd = g.links[local_links[v]]
    if (fwd.src, fwd.dst) != (dst, src):
        ctx.fail(f"{w}.back_of", f"link {v!r} runs {fwd.src} -> {fwd.dst}, not {dst} -> {src}")
    return fwd.name


def _subgraph(ctx: _Ctx, where: str, v: Any, q: str, g: _Graph) -> None:
    sub_ctx = ctx
    if isinstance(v, str):  # a file of its own, relative to the file that names it
        if ctx.loader is None:
            ctx.fail(where, f"sub-graph file {v!r} cannot be read here (no folder to read it from)")
        if ctx.depth >= 16:
            ctx.fail(where, "sub-graphs nested more than 16 deep (a file that includes itself?)")
        v, src = ctx.loader(v, ctx.source)
        sub_ctx = _Ctx(src, ctx.loader, ctx.depth + 1)
        where = ""
        d = _obj(
            sub_ctx,
            where,
            v,
            ("format", "version", "nodes", "entry"),
            ("name", "links", "transitions", "floor", "start", "tour"),
        )
        _header(sub_ctx, d)
    else:
        d = _obj(ctx, where, v, ("entry", "nodes"), ("links", "transitions"))
    local = _graph(sub_ctx, where, d, q + SEP, g)
    entry = d["entry"]
    w = f"{where}.entry" if where else "entry"
    if not isinstance(entry, str) or entry not in local:
        sub_ctx.fail(w, f"no node {entry!r} in this sub-graph")
    target = local[entry]
    while target in g.aliases:
        target = g.aliases[target]
    g.aliases[q] = target


def _header(ctx: _Ctx, d: dict) -> None:
    if d["format"] != FORMAT:
        ctx.fail("format", f"{d['format']!r} is not {FORMAT!r}")
    if d["version"] != VERSION:
        ctx.fail("version", f"{d['version']!r}: this build reads version {VERSION}")


def parse_map(doc: Any, source: str = MAP_FILE, loader: Loader | None = None) -> TopoMap:
    """A validated TopoMap from a decoded map document; one-line VnavError otherwise.

    ``loader(name, source)`` reads a sub-graph file named relative to ``source``; without it, sub-graphs
    must be inline (a map fetched over the bus is always flattened, see ``TopoMap.to_dict``).
    """
    ctx = _Ctx(source, loader)
    d = _obj(
        ctx,
        "",
        doc,
        ("format", "version", "name", "nodes", "start"),
        ("links", "tour", "transitions", "floor", "aliases"),
    )
    _header(ctx, d)
    name = _name(ctx, "name", d["name"])
    floor = d.get("floor", "")
    if not isinstance(floor, str):
        ctx.fail("floor", f"expected a string, got {_tname(floor)}")
    g = _Graph()
    local = _graph(ctx, "", d, "", g)
    aliases = d.get("aliases", {})
    if not isinstance(aliases, dict):
        ctx.fail("aliases", f"expected an object, got {_tname(aliases)}")
    for k, v in aliases.items():
        _name(ctx, f"aliases.{k}", k, qualified=True)
        if not isinstance(v, str) or v not in g.nodes:
            ctx.fail(f"aliases.{k}", f"no node {v!r}")
        if k in g.nodes:
            ctx.fail(f"aliases.{k}", "is a node's own name")
        g.aliases[k] = v
        local.setdefault(k, k)
    m = TopoMap(name, g.nodes, g.links, "", [], g.transitions, floor, g.aliases, source)

    def top_ref(where: str, v: Any) -> str:
        _name(ctx, where, v, qualified=True)
        head, _, rest = v.partition(SEP)
        if v in local:
            q = local[v]
        elif head in local:
            q = local[head] + SEP + rest
        else:
            ctx.fail(where, f"no node {v!r}")
        try:
            return m.resolve(q)
        except VnavError:
            ctx.fail(where, f"no node {v!r}")
        raise AssertionError  # unreachable

    m.start = top_ref("start", d["start"])
    tour = d.get("tour", [])
    if not isinstance(tour, list) or len(tour) == 1:
        ctx.fail("tour", "expected a list of at least two nodes")
    m.tour = [top_ref(f"tour[{i}]", v) for i, v in enumerate(tour)]
    for i, (a, b) in enumerate(zip(m.tour, m.tour[1:], strict=False)):
        try:
            m.shortest_path(a, b)
        except VnavError:
            ctx.fail(f"tour[{i + 1}]", f"no route from {a!r} to {b!r} over the links")
    return m


def _file_loader(root: Path) -> Loader:
    def load(name: str, source: str) -> tuple[Any, str]:
        base = Path(source).parent if source else root
        path = base / name
        return _read_json(path), str(path)

    return load


def _read_json(path: Path) -> Any:
    if not path.exists():
        raise VnavError(f"{path}: no such map file")
    return bounded_load.loads_json(bounded_load.read_text(path, "map"), str(path))


def map_path(path: str | Path) -> Path:
    """A map folder (holding ``map.json``) or a map file -> the map file's path."""
    p = Path(path)
    return p / MAP_FILE if p.is_dir() else p


def load_map(path: str | Path) -> TopoMap:
    """Read and validate a map from a folder holding ``map.json``, or from a map file."""
    p = map_path(path)
    return parse_map(_read_json(p), str(p), _file_loader(p.parent))


def parse_map_bytes(data: bytes, source: str) -> TopoMap:
    """A map sent over the bus (flattened JSON bytes, as ``TopoMap.to_dict`` writes)."""
    doc = bounded_load.loads_json(data, source)
    return parse_map(doc, source)


# ---------------------------------------------------------------------------------------------
# Node views (issue 14): each node's own stored views (common/node_views.py), beside map.json in
# FOLDER/nodes/: index.json (format NODE_VIEWS_FORMAT, version NODE_VIEWS_VERSION) and one .npz per node.
# map.json is unchanged by them, so a reader that predates them reads the map as before; a map without
# them still runs (the mission confirms nodes by the links' last references, and says so).

NODE_VIEWS_DIR = "nodes"
NODE_VIEWS_FORMAT = "vnav-node-views"
NODE_VIEWS_VERSION = 1
_SIDE_CODES = ("before", "after")


def _node_file(node: str) -> str:
    return node.replace(SEP, ".") + ".npz"  # names are letters, digits, '_' and '-': '.' is free


def save_node_views(folder: str | Path, views, source: str = "") -> Path:
    """Write ``views`` (a list of ``node_views.NodeViews``) into ``folder/nodes/``, replacing what was there."""
    import numpy as np

    d = Path(folder) / NODE_VIEWS_DIR
    d.mkdir(parents=True, exist_ok=True)
    for old in d.glob("*.npz"):
        old.unlink()
    entries = []
    for v in views:
        if not len(v):
            continue
        name = _node_file(v.node)
        np.savez_compressed(
            d / name,
            images=np.asarray(v.images, np.uint8),
            side=np.array([_SIDE_CODES.index(s) for s in v.sides], np.uint8),
            link=np.array(v.links, dtype=str),
            offset_m=np.asarray(v.offsets_m, np.float64),
        )
        entries.append({"node": v.node, "file": name, "views": len(v), "links": sorted(set(v.links))})
    doc = {"format": NODE_VIEWS_FORMAT, "version": NODE_VIEWS_VERSION, "source": source, "nodes": entries}
    (d / "index.json").write_text(json.dumps(doc, indent=1) + "\n")
    return d


def load_node_views(folder: str | Path, topo: TopoMap | None = None):
    """The node views stored in ``folder/nodes/`` (a list of ``node_views.NodeViews``), or None when the map
    has none. A newer format, a missing or unreadable file, or a node ``topo`` lacks: a one-line VnavError."""
    import numpy as np

    from vnav.common.node_views import NodeViews

    d = Path(folder) / NODE_VIEWS_DIR
    index = d / "index.json"
    if not index.exists():
        return None
    doc = bounded_load.loads_json(bounded_load.read_text(index, "node views"), str(index))
    if not isinstance(doc, dict) or doc.get("format") != NODE_VIEWS_FORMAT or not isinstance(doc.get("nodes"), list):
        raise VnavError(f"{index}: not a node-view index (format {NODE_VIEWS_FORMAT!r} with a nodes list)")
    version = doc.get("version")
    if not isinstance(version, int) or version > NODE_VIEWS_VERSION or version < 1:
        raise VnavError(
            f"{index}: version {version!r} is not one this vnav reads (up to {NODE_VIEWS_VERSION}): update vnav, "
            f"or remove {d} to confirm nodes by the links' last references"
        )
    out = []
    for i, e in enumerate(doc["nodes"]):
        if not isinstance(e, dict) or not isinstance(e.get("node"), str) or not isinstance(e.get("file"), str):
            raise VnavError(f"{index}: nodes[{i}]: needs a node name and a file")
        if topo is not None and e["node"] not in topo.nodes:
            raise VnavError(f"{index}: nodes[{i}]: map {topo.name!r} has no node {e['node']!r}")
        path = d / Path(e["file"]).name
        try:
            with np.load(path, allow_pickle=False) as z:
                images, side, link, off = z["images"], z["side"], z["link"], z["offset_m"]
        except FileNotFoundError:
            raise VnavError(f"{path}: missing (named by {index})") from None
        except (ValueError, OSError, KeyError, EOFError) as err:
            raise VnavError(f"{path}: not readable node views ({type(err).__name__}: {err})") from None
        if images.dtype != np.uint8 or side.max(initial=0) >= len(_SIDE_CODES):
            raise VnavError(f"{path}: images must be uint8 and sides 0 (before) or 1 (after)")
        sides = [_SIDE_CODES[int(s)] for s in side]
        out.append(NodeViews(e["node"], images, sides, [str(x) for x in link], off.astype(np.float64)))
    return out
