"""``vnav teach --map FOLDER --out RUN``: record a teach run (thumbnails and odometry) along a route.

**How the robot is driven while teaching.** It reads the route map's tour and drives it through the
real control stack: for each link it publishes the behavior ``follow_corridor`` (the servo loop holds
the corridor on the vanishing point) until odometry says the link's ``length_m`` has been covered, then
the node's action (``turn`` by its angle, waiting for the servo's ``done``). Frames seen while following
a link belong to that link; frames during a turn belong to none, so links are segmented at the turns.
In the simulator this needs ``sim``, ``base``, ``vp`` and ``servo`` running (``vnav up`` with the sim
profile); on the robot, the same processes on the robot. ``--manual`` records without publishing
behaviors (a person drives): a link ends when odometry has covered its length, and the next one starts
once odometry has turned through 80% of the node's turn.

**Teaching by driving** (``vnav teach --drive --out MAPFOLDER [--map MAPFOLDER]``): the operator drives (the
console's keys or ``vnav teleop``; no servo, no mission) and marks each node where the robot is, with its
action, over the ``teach/command`` queryable (TeachCommand: the console's "node here" button). The links'
lengths and the topology come from the drive (common/teach_drive.py); "finish" (or Ctrl-C, with two nodes
or more) selects each new link's references and writes ``MAPFOLDER/map.json``, ``MAPFOLDER/refs/`` and the
run in ``MAPFOLDER/run-N/``. With ``--map`` the drive is added to that map (it starts at one of its nodes):
links outside a tour taught later.

The run's format and the library pieces are ``common/teach_run.py``; ``vnav map build`` (``tools/map_build.py``)
turns the run into reference sets. Progress goes to stderr once a second; stdout gets one JSON line.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from vnav.common import topics
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.errors import VnavError
from vnav.common.messages import Behavior
from vnav.common.teach_run import links_from_frames, save_run
from vnav.common.topomap import load_map
from vnav.tools.cli import progress


def add_arguments(p) -> None:
    add_bus_arguments(p)
    p.add_argument(
        "--map", help="route map folder (map.json): its tour is the route to teach; --drive: the map to add to"
    )
    p.add_argument("--out", required=True, help="teach-run folder to write; --drive: the map folder to write")
    p.add_argument(
        "--drive",
        action="store_true",
        help="teach by driving: the operator drives and marks the nodes (teach/command: the console's "
        "'node here'); the map comes from the drive",
    )
    p.add_argument("--speed", type=float, default=0.3, help="forward speed while following, m/s")
    p.add_argument("--floor", help="--drive: the simulator floor driven on (recorded as the map's floor)")
    p.add_argument(
        "--manual",
        action="store_true",
        help="do not publish behaviors: someone else drives; a link ends after its length by "
        "odometry, and the next starts once odometry has turned 80%% of the node's turn",
    )
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this many seconds")


class _Recording:
    """What the bus callbacks hand over: frames tagged with the link being taught, the newest odometry
    and servo state."""

    def __init__(self):
        self.lock = threading.Lock()
        self.frames: list[tuple[np.ndarray, int, float, int]] = []  # image, stamp, distance, link index
        self.odom = None
        self.servo = None
        self.link = -1

    def on_thumb(self, msg) -> None:
        with self.lock:
            if self.odom is not None:
                self.frames.append((msg.array().copy(), msg.stamp_ns, self.odom.distance, self.link))

    def on_odom(self, msg) -> None:
        with self.lock:
            self.odom = msg

    def on_servo(self, msg) -> None:
        with self.lock:
            self.servo = msg

    def newest(self):
        with self.lock:
            return self.odom, self.servo, len(self.frames)


def run(args) -> int:
    """Drive (or watch) the tour and record thumbnails and odometry, segmented into links."""
    if args.drive:
        return run_drive(args)
    if not args.map:
        raise VnavError("--map is needed (the route to teach), or --drive to teach by driving")
    topo = load_map(args.map)
    legs = topo.legs(topo.tour_links())
    rec = _Recording()
    with Node("teach", BusConfig.from_args(args)) as node:
        node.subscribe(topics.CAMERA_THUMB, rec.on_thumb)
        node.subscribe(topics.ODOM, rec.on_odom)
        node.subscribe(topics.CONTROL_STATE, rec.on_servo)
        beh = node.publisher(topics.BEHAVIOR)
        deadline = time.monotonic() + args.timeout
        bid = int(time.time()) % 100000 * 100
        last_said = 0.0

        def odom():
            return rec.newest()[0]

        def say(text: str) -> None:  # a progress line on stderr at most once a second
            nonlocal last_said
            if time.monotonic() - last_said >= 1.0:
                last_said = time.monotonic()
                progress(f"teach: {text}, {rec.newest()[2]} frames")

        while node.running and odom() is None:
            if time.monotonic() > deadline:
                raise VnavError("no odometry on base/odom: is the base (or the simulator) running?")
            node.wait(0.1)
        for i, leg in enumerate(legs):
            start = odom().distance
            with rec.lock:
                rec.link = i
            bid += 1
            node.log.info("teaching link %s (%.1f m)", leg.link.name, leg.link.length_m)
            while node.running and (done := odom().distance - start) < leg.link.length_m:
                say(f"link {leg.link.name} ({i + 1}/{len(legs)}): {done:.1f} of {leg.link.length_m:.1f} m")
                if not args.manual:
                    beh.put(
                        Behavior(
                            kind="follow_corridor", behavior_id=bid, speed=args.speed, reason=f"teach {leg.link.name}"
                        )
                    )
                if time.monotonic() > deadline:
                    raise VnavError(f"teach run timed out on link {leg.link.name}")
                node.tick()
                node.wait(0.1)
            with rec.lock:
                rec.link = -1
            if leg.final:
                continue
            act = leg.action
            if args.manual and act.kind in ("turn", "enter_door"):
                theta0 = odom().theta
                while node.running and abs(odom().theta - theta0) < 0.8 * abs(act.angle):
                    say(f"waiting for the {act.describe()} at {leg.link.dst}")
                    if time.monotonic() > deadline:
                        raise VnavError(f"teach run timed out waiting for the {act.describe()} at {leg.link.dst}")
                    node.tick()
                    node.wait(0.05)
            elif act.kind in ("turn", "enter_door"):  # every node kind the mission knows: doors too
                bid += 1
                t_end = time.monotonic() + 60.0
                while node.running:
                    if time.monotonic() > min(t_end, deadline):
                        raise VnavError(f"teach run: the {act.describe()} at {leg.link.dst} was not done")
                    say(f"{act.describe()} at {leg.link.dst}")
                    beh.put(
                        Behavior(kind=act.kind, behavior_id=bid, angle=act.angle, reason=f"teach: node {leg.link.dst}")
                    )
                    sv = rec.newest()[1]
                    if sv is not None and sv.behavior_id == bid and sv.done:
                        break
                    node.tick()
                    node.wait(0.1)
            elif act.kind == "stop" and not args.manual:
                bid += 1
                beh.put(Behavior(kind="stop", behavior_id=bid, reason=f"teach: stop at {leg.link.dst}"))
                node.wait(act.wait_s)
        if not args.manual:
            beh.put(Behavior(kind="stop", behavior_id=bid + 1, reason="teach run done"))
    with rec.lock:
        got = list(rec.frames)
    links, stamps = links_from_frames(got, legs)
    out = save_run(args.out, links, f"vnav teach --map {args.map}", stamps)
    print(json.dumps({"run": str(out), "links": {lk.name: len(lk.images) for lk in links}}))
    return 0


def run_drive(args) -> int:
    """Record while the operator drives; the nodes come from teach/command; write the map at "finish"."""
    from vnav.common.messages import Reply, TeachCommand
    from vnav.common.teach_drive import DriveTeach

    name = "".join(c if c.isalnum() or c in "_-" else "_" for c in Path(args.out).resolve().name)[:64] or "taught"
    teach = DriveTeach(load_map(args.map) if args.map else None, name=name, floor=args.floor or "")
    rec = _Recording()
    finished = threading.Event()
    lock = threading.Lock()

    def on_thumb(msg) -> None:
        odom = rec.odom
        if odom is not None:
            with lock:
                teach.on_frame(msg.array().copy(), msg.stamp_ns, odom.distance, odom.theta)

    def answer(payload: bytes) -> bytes:
        try:
            cmd = TeachCommand.decode(payload)
            with lock:
                if cmd.action == "node":
                    if rec.odom is None:
                        raise VnavError("no odometry on base/odom yet: is the base running?")
                    m = teach.mark(cmd.node, cmd.kind, cmd.angle_deg, cmd.wait_s, rec.odom.distance, rec.odom.theta)
                    node.log.info("node %s (%s) at %.2f m", m.node, m.kind, m.distance)
                elif cmd.action == "finish":
                    teach.build()  # refused here, in one line, if the drive cannot be a map yet
                    finished.set()
                state = {**teach.state(), "odometry": rec.odom is not None}
            return Reply(ok=True, body=json.dumps(state).encode()).encode()
        except (VnavError, ValueError) as e:
            return Reply(ok=False, error=str(e).splitlines()[0]).encode()

    with Node("teach", BusConfig.from_args(args)) as node:
        node.subscribe(topics.CAMERA_THUMB, on_thumb)
        node.subscribe(topics.ODOM, rec.on_odom)
        node.queryable(node.keys.key(topics.TEACH_COMMAND), answer)
        progress(f"teach --drive: drive, and mark each node (console: 'node here'; {topics.TEACH_COMMAND})")
        deadline = time.monotonic() + args.timeout
        while node.running and not finished.is_set():
            if time.monotonic() > deadline:
                raise VnavError(f"teach --drive: not finished after {args.timeout:g} s")
            node.tick()
            node.wait(0.1)
    with lock:
        if len(teach.marks) < 2:
            raise VnavError("teach --drive: stopped with fewer than two nodes marked: nothing written")
        doc, links = teach.build()
    out = _write_taught_map(Path(args.out), doc, links, args.map)
    print(json.dumps({"map": str(out), "links": {lk.name: len(lk.images) for lk in links}, "nodes": doc["tour"]}))
    return 0


def _write_taught_map(out: Path, doc: dict, links, added_to: str | None) -> Path:
    from vnav.common import refset
    from vnav.common.teach_run import build_library

    lib = build_library(links, "appearance", "vnav teach --drive", progress=progress)
    if added_to and (Path(added_to) / "refs").is_dir():
        old = refset.load(added_to)
        lib = refset.RefLibrary.of([*old.sets.values(), *lib.sets.values()], f"{old.source}; vnav teach --drive")
    out.mkdir(parents=True, exist_ok=True)
    runs = 1 + sum(1 for _ in out.glob("run-*"))
    save_run(out / f"run-{runs}", links, "vnav teach --drive")  # a drive added later keeps the earlier runs
    refset.save(out, lib)
    (out / "map.json").write_text(json.dumps(doc, indent=1) + "\n")
    _write_node_views(out, doc, links, added_to)
    return out


def _write_node_views(out: Path, doc: dict, links, added_to: str | None) -> None:
    """Each node's own views (issue 14, ``common/node_views.py``) from the links just driven, beside the
    map; a drive added to a map keeps that map's views of the links it did not drive again."""
    import numpy as np

    from vnav.common.node_views import NodeViews
    from vnav.common.teach_run import node_views_from_links
    from vnav.common.topomap import load_node_views, parse_map, save_node_views

    new = {v.node: v for v in node_views_from_links(parse_map(doc), links)}
    driven = {lk.name for lk in links}
    for v in (load_node_views(added_to) or []) if added_to else []:
        keep = [i for i, lk in enumerate(v.links) if lk not in driven]
        if not keep:
            continue
        sides, names = [v.sides[i] for i in keep], [v.links[i] for i in keep]
        old = NodeViews(v.node, v.images[keep], sides, names, v.offsets_m[keep])
        cur = new.get(v.node)
        new[v.node] = (
            old
            if cur is None
            else NodeViews(
                v.node,
                np.concatenate([cur.images, old.images]),
                cur.sides + old.sides,
                cur.links + old.links,
                np.concatenate([cur.offsets_m, old.offsets_m]),
            )
        )
    save_node_views(out, list(new.values()), "vnav teach --drive")
