"""``vnav run matcher``: where the robot is along its route, by appearance.

In: ``camera/thumb`` (Image; latest only, so it can run on a workstation over a wireless link) and
``base/odom`` (Odometry, optional: the distance travelled drives the tracker's motion prior; the distance
and the turn weigh each frame's evidence). Out: ``place`` (PlaceEstimate, one per thumbnail processed)
and, on a map with node views, ``place/node`` (NodeView: the thumbnail against every node's stored views,
``common/node_views.py``). Serves its map (``--map FOLDER``: ``map.json`` and ``refs/``) on queryables:
``map/topology`` (the flattened map document, JSON), ``map/refs`` (the reference index, JSON),
``map/refs/<set>`` (JSON: name, count, positions in metres, length, selection, image size) and
``map/refs/<set>/images`` (the set's ``.npz`` bytes, ``common/refset.py``). The step is
``common/matching.py``'s ``PlaceMatcher``; the matching itself is ``common/appearance.py``. A thumbnail it
cannot use is an invalid message on ``camera/thumb``: counted in health, logged once.
"""

from __future__ import annotations

from pathlib import Path

from vnav.common import topics
from vnav.common.appearance import DEFAULT_REPRESENTATION, REPRESENTATIONS, TrackerParams
from vnav.common.bus import BusConfig, Node, add_bus_arguments
from vnav.common.matching import PlaceMatcher, default_map, map_replies, place_message, single_thread_blas
from vnav.common.node_views import node_view_matcher, node_view_message


def add_arguments(p) -> None:
    add_bus_arguments(p)
    p.add_argument("--map", default=None, help="route map folder (map.json and refs/); default: the shipped office map")
    p.add_argument("--representation", default=DEFAULT_REPRESENTATION, choices=sorted(REPRESENTATIONS))
    p.add_argument(
        "--advance",
        type=float,
        default=0.05,
        help="expected references per frame when there is no odometry (default 0.05)",
    )
    p.add_argument("--no-odom", action="store_true", help="ignore base/odom (motion prior from --advance only)")
    p.add_argument("--top-k", type=int, default=5)


def run(args) -> int:
    params = TrackerParams(advance=args.advance, top_k=max(1, min(64, args.top_k)))
    matcher = PlaceMatcher(Path(args.map) if args.map else default_map(), args.representation, params)
    with Node("matcher", BusConfig.from_args(args)) as node, single_thread_blas():
        for item, reply in map_replies(matcher.topo, matcher.lib).items():
            node.queryable(node.keys.map_item(item), lambda _p, r=reply: r)
        thumbs = node.latest(topics.CAMERA_THUMB)
        if not args.no_odom:
            matcher.expects_odometry = True  # until base/odom comes, the robot is at rest (issue 14)
            node.subscribe(topics.ODOM, lambda odom: matcher.odometry(odom.distance, odom.theta))
        pub = node.publisher(topics.PLACE)
        views, views_note = node_view_matcher(Path(args.map) if args.map else default_map(), matcher.topo)
        node.log.info("%s", views_note)  # issue 14: the nodes' own views, or why there are none
        views_pub = node.publisher(topics.PLACE_NODE) if views else None
        node.log.info("%s", matcher.describe())  # a partial map is said here, once
        partial = f" [partial map, no references: {', '.join(matcher.unmapped[:8])}]" if matcher.unmapped else ""
        node.set_state("degraded", "no thumbnail yet" + partial)
        while node.running:
            node.tick()
            frame = thumbs.take(timeout=0.2)
            if frame is None:
                continue
            try:
                with node.timed():
                    image = frame.array()  # (a JPEG thumbnail is decoded here: once, for both)
                    est = matcher.step(image)
                    seen = views.match(image) if views else None
            except Exception as e:  # a frame we cannot use must not end the process, nor log a line per frame
                node.invalid(topics.CAMERA_THUMB, str(e))  # counted in health, logged once per key
                node.state, node.detail = "degraded", f"unusable thumbnail {frame.seq}: {e}"
                continue
            pub.put(place_message(est, frame.stamp_ns, frame.seq))
            if seen is not None:
                views_pub.put(node_view_message(seen, frame.seq))
            if est.state in ("lost", "unmapped"):
                node.set_state("degraded", "lost: searching every link" + partial)
            else:
                node.set_state("ok", f"{est.link} {est.index + 1}/{est.count}" + partial)
    return 0
