"""Teach runs: the frames of a route's links, on disk and rendered, and the reference sets built from them.

**A teach run** is a folder: ``run.json`` (what was recorded: the route, the links' frame ranges) and
``frames.npz`` (``images`` (n, h, w) uint8 thumbnails, ``stamp_ns`` (n,), ``distance`` (n,) odometry path
length in metres at each frame, ``link`` (n,) index into ``run.json``'s ``links``, -1 between links).
``save_run`` and ``load_run`` write and read it; ``links_from_frames`` segments recorded frames into links
(``vnav teach``, ``tools/teach.py``).

**Without the control stack**, ``render_teach_run`` makes a teach run by rendering frames along each
link's corridor centre line with the simulator's renderer; ``render_route_run`` renders a repeat run as
the matcher would see it. The shipped map ``common/data/maps/office`` was built that way (see
``docs/appearance.md``).

``select`` and ``build_library`` choose each link's references (``common/reference_selection.py``) and
make the reference sets (``common/refset.py``) that ``vnav map build`` writes.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vnav.common import bounded_load, refset
from vnav.common import reference_selection as rs
from vnav.common.appearance import SELECTION_REPRESENTATION, Encoder
from vnav.common.errors import VnavError
from vnav.common.topomap import TopoMap

THUMB = (64, 48)  # what the camera publishes on camera/thumb, and what the references are stored at
RUN_FORMAT = "vnav-teach-run"
DEFAULT_THRESHOLD = 0.6  # appearance change (lcn distance, 2 - 2 cos) every frame must stay within
DEFAULT_MIN_SPACING = 0.25
DEFAULT_MAX_SPACING = 3.0


@dataclass
class TeachLink:
    """The frames of one link of a teach run."""

    name: str  # the reference set's name (the map link's ``refs``)
    images: np.ndarray  # (n, h, w) uint8
    positions: np.ndarray  # (n,) metres from the link's start
    length_m: float


# ---------------------------------------------------------------------------------------------
# Teach runs on disk


def save_run(folder: str | Path, links: list[TeachLink], source: str, stamps: np.ndarray | None = None) -> Path:
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    images = np.concatenate([lk.images for lk in links])
    offsets = np.cumsum([0] + [lk.length_m for lk in links[:-1]])
    distance = np.concatenate([lk.positions + off for lk, off in zip(links, offsets, strict=True)])
    link = np.concatenate([np.full(len(lk.images), i) for i, lk in enumerate(links)])
    stamps = np.zeros(len(images), np.int64) if stamps is None else stamps
    np.savez_compressed(d / "frames.npz", images=images, stamp_ns=stamps, distance=distance, link=link)
    doc = {
        "format": RUN_FORMAT,
        "version": 1,
        "source": source,
        "links": [
            {"name": lk.name, "length_m": lk.length_m, "start_m": float(off)}
            for lk, off in zip(links, offsets, strict=True)
        ],
    }
    (d / "run.json").write_text(json.dumps(doc, indent=1) + "\n")
    return d


def load_run(folder: str | Path) -> tuple[dict, list[TeachLink]]:
    d = Path(folder)
    if not (d / "run.json").exists():
        raise VnavError(f"{d / 'run.json'}: no teach run here (record one with 'vnav teach')")
    doc = bounded_load.loads_json(bounded_load.read_text(d / "run.json", "teach run"), str(d / "run.json"))
    if not isinstance(doc, dict) or doc.get("format") != RUN_FORMAT or not isinstance(doc.get("links"), list):
        raise VnavError(f"{d / 'run.json'}: not a teach run (format {RUN_FORMAT!r} with a links list)")
    path = d / "frames.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            images, distance, link = z["images"], z["distance"].astype(np.float64), z["link"].astype(np.int64)
    except FileNotFoundError:
        raise VnavError(f"{path}: missing") from None
    except (ValueError, OSError, KeyError, EOFError) as e:
        raise VnavError(f"{path}: not a readable teach run ({type(e).__name__}: {e})") from None
    if images.dtype != np.uint8 or images.ndim != 3 or distance.shape != (len(images),) or link.shape != (len(images),):
        raise VnavError(f"{path}: images, distance and link arrays do not agree")
    out = []
    for i, e in enumerate(doc["links"]):
        sel = link == i
        if not sel.any():
            raise VnavError(f"{path}: no frames for link {e.get('name')!r}")
        pos = distance[sel] - float(e.get("start_m", distance[sel][0]))
        out.append(TeachLink(str(e["name"]), images[sel], np.maximum.accumulate(pos), float(e["length_m"])))
    return doc, out


def links_from_frames(frames: list[tuple[np.ndarray, int, float, int]], legs) -> tuple[list[TeachLink], np.ndarray]:
    """Recorded frames (image, stamp_ns, odometry distance, index of the leg they were taken on or -1
    while turning) -> one ``TeachLink`` per leg (positions from the first frame of its link) and the
    stamps of the frames kept."""
    links = []
    for i, leg in enumerate(legs):
        f = [x for x in frames if x[3] == i]
        if not f:
            raise VnavError(f"no frames recorded on link {leg.link.name}: is the camera (camera/thumb) running?")
        d0 = f[0][2]
        pos = np.maximum.accumulate(np.array([x[2] - d0 for x in f]))
        links.append(TeachLink(leg.link.refs, np.stack([x[0] for x in f]), pos, leg.link.length_m))
    return links, np.array([x[1] for x in frames if x[3] >= 0], np.int64)


# ---------------------------------------------------------------------------------------------
# A teach run made by rendering (no control stack needed)


def link_corridors(topo: TopoMap, floor) -> dict[str, tuple[str, float, float]]:
    """For each link: (floor corridor, s at the link's start, s at its end). A link runs along the
    corridor joining the same two nodes and ends at the corridor's end node. A link that runs back along
    another (``back_of``) runs along that one's corridor the other way: its s at the start is the larger."""
    out = {}
    for lk in topo.links.values():
        if lk.back_of:
            continue
        for c in floor.corridors:
            if c.end.name == lk.dst.split("/")[-1] and (c.start.name == lk.src.split("/")[-1] or lk.src == topo.start):
                out[lk.name] = (c.name, max(0.0, c.length - lk.length_m), c.length)
                break
        else:
            raise VnavError(
                f"map {topo.name!r}: link {lk.name!r} ({lk.src} -> {lk.dst}) has no corridor on floor {floor.name!r}"
            )
    for lk in topo.links.values():
        if lk.back_of:
            corridor, s0, s1 = out[lk.back_of]
            out[lk.name] = (corridor, s1, s0)
    return out


def along_link(floor, corridor: str, s0: float, s1: float, p: float, lateral: float = 0.0, heading: float = 0.0):
    """The pose ``p`` metres along a link from ``s0`` to ``s1`` on ``corridor`` (backwards when s1 < s0: the
    robot faces the other way, its left is the corridor's right)."""
    if s1 >= s0:
        return floor.pose_at(corridor, s0 + p, lateral, heading)
    return floor.pose_at(corridor, s0 - p, -lateral, heading + math.pi)


def render_teach_run(
    topo: TopoMap,
    floor,
    settings=None,
    step_m: float = 0.05,
    lateral=None,
    heading=None,
    size: tuple[int, int] = THUMB,
    progress=None,
) -> list[TeachLink]:
    """Frames every ``step_m`` along each tour link's corridor, rendered and downscaled to ``size``.

    ``lateral(s)`` and ``heading(s)`` (metres, radians; functions of the distance along the link) let a
    caller make a run that wanders like a servoed robot; default: the centre line, straight.
    ``progress(text)``, if given, hears of each link.
    """
    import cv2

    from vnav.common.render import Renderer

    r = Renderer(floor, settings=settings)
    geo = link_corridors(topo, floor)
    links = topo.tour_links() if len(topo.tour) >= 2 else []
    links += [lk for lk in topo.links.values() if lk not in links]  # and the links off the tour (the way back)
    out = []
    frame = 0
    for lk in links:
        corridor, s0, s1 = geo[lk.name]
        pos = np.arange(0.0, abs(s1 - s0) + 1e-9, step_m)
        if progress is not None:
            progress(f"rendering link {lk.name}: {len(pos)} frames along corridor {corridor}")
        imgs = []
        for p in pos:
            lat = float(lateral(p)) if lateral else 0.0
            hd = float(heading(p)) if heading else 0.0
            x, y, th = along_link(floor, corridor, s0, s1, p, lat, hd)
            img = r.render(x, y, th, frame)
            frame += 1
            imgs.append(cv2.resize(img, size, interpolation=cv2.INTER_AREA))
        out.append(TeachLink(lk.refs, np.stack(imgs), pos, lk.length_m))
    return out


@dataclass
class RunFrame:
    """One frame of a rendered repeat run, with the truth (``link`` "" while turning at a node)."""

    image: np.ndarray
    link: str
    s: float  # metres from the link's start (truth)
    odom_m: float  # distance the odometry reports since the previous frame
    turn_rad: float = 0.0  # heading change odometry reports since the previous frame


def render_route_run(
    topo: TopoMap,
    floor,
    settings=None,
    speed: float = 0.3,
    fps: float = 10.0,
    seed: int = 0,
    wobble_m: float = 0.15,
    odom_scale_error: float = 0.03,
    turn_rate: float = 0.6,
    size: tuple[int, int] = THUMB,
):
    """A repeat run of the tour as the matcher would see it: thumbnails at ``fps`` while driving each link
    at ``speed`` with a lateral wobble of ``wobble_m`` and a matching heading error (a servoed robot
    weaving), odometry with a scale error, and in-place turns at the nodes (frames with ``link`` "")."""
    import cv2

    from vnav.common.render import Renderer

    rng = np.random.default_rng(seed)
    r = Renderer(floor, settings=settings)
    geo = link_corridors(topo, floor)
    links = topo.tour_links()
    legs = topo.legs(links)
    step = speed / fps
    scale = 1.0 + odom_scale_error * rng.uniform(-1, 1)
    phase, wavelength = rng.uniform(0, 2 * np.pi), 6.0
    frame = 0

    def shot(x, y, th):
        nonlocal frame
        frame += 1
        return cv2.resize(r.render(x, y, th, frame), size, interpolation=cv2.INTER_AREA)

    for leg in legs:
        corridor, s0, s1 = geo[leg.link.name]
        length = abs(s1 - s0)
        for p in np.arange(0.0, length + 1e-9, step):
            k = 2 * np.pi / wavelength
            lat = wobble_m * math.sin(k * p + phase)
            hd = math.atan(wobble_m * k * math.cos(k * p + phase))
            x, y, th = along_link(floor, corridor, s0, s1, p, lat, hd)
            yield RunFrame(shot(x, y, th), leg.link.refs, float(p), step * scale if p > 0 else 0.0)
        if leg.final or leg.action.kind != "turn":
            continue
        x, y, th0 = along_link(floor, corridor, s0, s1, length)
        n = max(1, int(abs(leg.action.angle) / turn_rate * fps))
        for i in range(1, n + 1):
            yield RunFrame(shot(x, y, th0 + leg.action.angle * i / n), "", 0.0, 0.0, leg.action.angle / n)


# ---------------------------------------------------------------------------------------------
# Building reference sets


def select(
    link: TeachLink,
    encoder: Encoder,
    method: str = "appearance",
    threshold: float = DEFAULT_THRESHOLD,
    spacing_m: float = 1.0,
    min_spacing_m: float = DEFAULT_MIN_SPACING,
    max_spacing_m: float = DEFAULT_MAX_SPACING,
) -> tuple[np.ndarray, str]:
    """Indices of the frames of ``link`` kept as references, and a description of the rule."""
    if method == "spacing":
        return rs.by_spacing(link.positions, spacing_m), f"spacing {spacing_m:g} m"
    if method != "appearance":
        raise VnavError(f"unknown selection {method!r} (appearance or spacing)")
    desc = encoder.encode(link.images)
    shifted = np.stack(encoder.encode_queries(link.images))  # compared as the matcher compares
    idx = rs.by_appearance(desc, link.positions, threshold, min_spacing_m, max_spacing_m, shifted)
    return idx, f"appearance {threshold:g} (min {min_spacing_m:g} m, max {max_spacing_m:g} m)"


def build_library(
    links: list[TeachLink], method: str = "appearance", source: str = "", progress=None, **kw
) -> refset.RefLibrary:
    """One reference set per link, selected by ``method``; ``progress(text)``, if given, hears of each link."""
    enc = Encoder(SELECTION_REPRESENTATION)
    sets = []
    for lk in links:
        if progress is not None:
            progress(f"selecting the references of link {lk.name} from {len(lk.images)} frames")
        idx, how = select(lk, enc, method, **kw)
        sets.append(refset.RefSet(lk.name, lk.images[idx], lk.positions[idx], idx, lk.length_m, how))
    return refset.RefLibrary.of(sets, source)


# ---------------------------------------------------------------------------------------------
# Node views (issue 14)


def node_views_from_links(topo: TopoMap, links: list[TeachLink]) -> list:
    """Each node's own views (``common/node_views.py``) from a teach run: the last ``VIEW_SPAN_M`` of every
    link arriving at it (the end wall: the view at the stop before the turn) and the first of every link
    leaving it (the view just after the turn), a view every ``VIEW_STEP_M``. A link the run lacks gives none."""
    from vnav.common import node_views as nv

    by_refs = {lk.name: lk for lk in links}
    out = []
    for node in topo.nodes:
        images, sides, names, offsets = [], [], [], []
        for lk in topo.links.values():
            run = by_refs.get(lk.refs)
            if run is None:
                continue
            for side, here in ((nv.BEFORE, lk.dst == node), (nv.AFTER, lk.src == node)):
                if not here:
                    continue
                idx, off = nv.pick_views(run.positions, side)
                images.append(run.images[idx])
                sides += [side] * len(idx)
                names += [lk.name] * len(idx)
                offsets.append(off)
        if sides:
            out.append(nv.NodeViews(node, np.concatenate(images), sides, names, np.concatenate(offsets)))
    return out
