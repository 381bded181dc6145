"""``vnav demo``: the paper's office tour in the simulator, every process on its own over Zenoh.

It writes a profile for a private bus (a router on a free loopback port, a robot id of its own) and starts
it with the launcher (``services/launcher.py``), exactly as ``vnav up`` would: every process of the table
(``common/processes.py``) but the camera, whose frames the simulator renders (router, sim: the floor, the
renderer and the emulated base, ``--base`` labmate, create2 or kobuki, on a pseudo-terminal (docs/bases.md),
base: the real serial driver on that terminal, vp,
servo, matcher, mission, recorder). It asks the mission for the tour (``tools/mission_client.py``), shows
progress (corridor, node, distance) until the mission ends, stops everything, and writes ``--out``:
``recording.mcap``, the report (``report/report.html``, from ``tools/report.py``), ``summary.json`` (the
figures of ``common/tour_metrics.py``) and ``processes.log``. Exit 0 when the mission succeeded.

``vnav bench mission`` (``bench/mission.py``) runs it many times with different seeds and starts.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from vnav.common import refset, topics
from vnav.common.base_backends import BASE_NAMES
from vnav.common.bus import BusConfig, Node
from vnav.common.config import write_profile
from vnav.common.errors import VnavError
from vnav.common.map_source import folder_positions
from vnav.common.messages import MissionCommand, MissionState, TruePose
from vnav.common.processes import PROCESSES
from vnav.common.recorder import earlier_recordings
from vnav.common.run_summary import load
from vnav.common.topomap import load_map
from vnav.common.tour_metrics import measure
from vnav.common.world import floor_path, load_floor
from vnav.tools import procs
from vnav.tools.mission_client import ENDED, StateLog, request

DATA = Path(__file__).resolve().parents[1] / "common" / "data"
DEFAULT_MAP = DATA / "maps" / "office"
# Processes the simulator stands in for: it renders the frames a camera would take. (The base's Labmate
# is emulated on a pseudo-terminal instead, so the real base driver runs.)
STOOD_IN_FOR_BY_SIM = ("camera",)
# The console serves a page on a port of its own: the demo's tour does not need it (tests/test_console.py
# starts it beside the demo's processes); foxglove is a viewer's process on a fixed port, started by hand.
NOT_IN_DEMO = ("console", "foxglove")


def demo_processes(record: bool = True, ros2: bool = False) -> list[str]:
    """The processes the demo runs, in the table's start order (the recorder only when recording). With
    ``ros2`` the sim is a ROS 2 base and camera on Zenoh, driven through the ROS 2 edge instead of the
    serial driver."""
    left_out = {*STOOD_IN_FOR_BY_SIM, *NOT_IN_DEMO, "base" if ros2 else "ros2"}
    return [p.name for p in PROCESSES if p.name not in left_out and (record or p.name != "recorder")]


@dataclass
class DemoOptions:
    seed: int = 1
    world_level: str = "realistic"  # the simulated office's (common/render.py WORLD_LEVELS)
    out: Path = Path("out/demo")
    start_offset: float = 0.0  # metres left of the centre line
    start_heading: float = 0.0  # degrees, counter-clockwise
    realtime: bool = False
    map: Path = DEFAULT_MAP
    timeout_s: float = 240.0  # wall seconds for the whole tour
    stuck_s: float = 20.0  # wall seconds stopped unconfirmed or stalled before the demo gives up
    record: bool = True
    report: bool = True
    base: str = "labmate"  # the base emulated and driven (docs/bases.md): labmate, create2, kobuki
    external: tuple[str, ...] = ()  # processes the caller starts itself (tests), not the launcher
    extra: dict[str, dict] = field(default_factory=dict)  # per-process parameters to add or override
    ros2: bool = False  # drive the sim's ROS 2 base and camera through the ROS 2 edge (vnav run ros2)
    ros2_layout: str = "ros2dds"  # their Zenoh keys: zenoh-bridge-ros2dds's or rmw_zenoh's


class Display:
    """The tour on the terminal: each mission event as a line, and a progress line (corridor, node,
    distance, lateral error), rewritten in place on a terminal and printed once at the end otherwise."""

    def __init__(self, mission: StateLog, stream=None):
        self.mission = mission
        self.stream = stream or sys.stdout
        self._shown = 0  # states whose events are printed

    def show(self, pose: TruePose | None, wall_s: float, final: bool = False) -> None:
        new = self.mission.since(self._shown)
        self._shown += len(new)
        tty = self.stream.isatty()
        clear = "\r\033[K" if tty else ""
        for e in (x.event for x in new if x.event):
            print(f"{clear}  {e}", file=self.stream, flush=True)
        s = self.mission.latest()
        if s is not None and (tty or final):
            print(clear + progress_line(s, pose, wall_s), end="\n" if final else "", file=self.stream, flush=True)


def progress_line(s: MissionState, pose: TruePose | None, wall_s: float) -> str:
    where = f"corridor {s.link:<3} {s.node} -> {s.next_node or '-':<8} {s.distance_m:5.1f} m ({100 * s.progress:3.0f}%)"
    lat = f"lateral {pose.lateral:+.2f} m" if pose is not None else ""
    return f"{s.state:<10} {where}  {lat}  by {s.localisation:<10} wall {wall_s:5.1f} s"


class Demo:
    """One run: the processes, a node of its own watching them, and the numbers at the end."""

    def __init__(self, opts: DemoOptions, *, quiet: bool = False):
        self.opts = opts
        self.quiet = quiet
        self.out = Path(opts.out)
        self.port = procs.free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.robot = procs.unique_robot("demo")
        self.topo = load_map(opts.map)
        self.map_dir = Path(opts.map)  # the map the run uses: the shipped one, or one taught for this seed
        self.work = Path(tempfile.mkdtemp(prefix="vnav-demo-"))
        self.pty = self.work / opts.base
        self.recording = self.out / "recording.mcap"
        self.launcher = None
        self.node: Node | None = None
        self.mission: StateLog | None = None
        self.display: Display | None = None
        self.last_pose: TruePose | None = None
        self.t_start = self.t_end = None

    # -- the processes ----------------------------------------------------------------------------
    def processes(self) -> dict[str, dict]:
        """Each process the demo runs, with its parameters."""
        o = self.opts
        params: dict[str, dict] = {
            "router": {"listen": [self.endpoint]},
            "sim": {
                "seed": o.seed,
                "world_level": o.world_level,
                "pty": str(self.pty),
                "start_offset": o.start_offset,
                "start_heading": o.start_heading,
                "clock": "realtime" if o.realtime else "lockstep",
                "base": o.base,
            },
            "base": {"port": str(self.pty), "base": o.base},
            # The vp process runs the one default estimator, with the camera's pitch and height (its defaults
            # are the simulator's camera). The last ~3.5 m before an end wall give no VP: hold the heading
            # on odometry there.
            "servo": {"blind_distance": 3.5},
            "matcher": {"map": str(self.map_dir)},
            # The matcher names the next reference about 0.49 s (7 frames) after the robot crossed the two
            # cells' boundary, whatever the speed (realistic world, median over 20 tours, leave-one-out:
            # docs/mission.md); else the mission places the robot that far behind where it is (a fixed
            # 0.1 m, measured on the plain world at corridor speed, stopped it 5-7 cm short of each node,
            # where it creeps up to the end wall). It depends on the tracker: measure it again when that changes.
            "mission": {"map": str(self.map_dir), "switch_lag_s": 0.49},
            "recorder": {"out": str(self.recording)},
        }
        if self.topo.floor:
            params["sim"]["floor"] = str(floor_path(self.topo.floor))  # the floor the map was taught on
            params["recorder"]["floor"] = params["sim"]["floor"]  # drawn on the recording's /map/scene
        if not o.realtime:  # the simulator's first frame waits for the base driver: the file starts on its clock
            params["recorder"]["clock_hold_s"] = 30.0
        if o.ros2:
            params["sim"].update(ros2=True, ros2_layout=o.ros2_layout)
            params["ros2"] = {"layout": o.ros2_layout}
        procs = {name: params.get(name, {}) for name in demo_processes(o.record, o.ros2)}
        for name, extra in o.extra.items():
            procs.setdefault(name, {}).update(extra)
        return procs

    def write_profile(self, path: Path) -> Path:
        return write_profile(
            path,
            self.robot,
            zenoh={"connect": [self.endpoint]},
            launcher={"backoff_s": 0.5, "stop_timeout_s": 5},
            processes=self.processes(),
            comment="Written by vnav demo: a private bus for one run.",
        )

    def recordings(self) -> list[Path]:
        """The files of this run's recording, in order (more than one if the recorder was restarted)."""
        return earlier_recordings(self.recording, self.robot)

    def bus_args(self) -> list[str]:
        return ["--robot", self.robot, "--connect", self.endpoint]

    def prepare_map(self) -> Path:
        """The simulator's seed draws the floor's look (doors, posters, textures) as well as its lighting
        and noise, so a seed other than the one the map was taught on is another office: teach it first,
        automatically (``vnav map build --render``, a few seconds), into ``OUT/map``."""
        taught = load_floor(floor_path(self.topo.floor)).seed if self.topo.floor else None
        # the shipped map was taught on the plain level: another level is another look of the same office
        if taught is None or (self.opts.seed == taught and self.opts.world_level == "plain"):
            return self.map_dir
        # references recorded by driving (vnav teach, teach --drive) are of the office as it was driven, and
        # their links need not be the floor's corridors: only rendered references are taught again
        if not refset.read_index(self.map_dir)[1].get("source", "").startswith("rendered"):
            return self.map_dir
        d = self.out / "map"
        d.mkdir(parents=True, exist_ok=True)
        shutil.copy(Path(self.opts.map) / "map.json" if Path(self.opts.map).is_dir() else self.opts.map, d / "map.json")
        r = subprocess.run(
            procs.vnav_argv(
                "map",
                "build",
                "--render",
                "--map",
                str(d),
                "--floor-seed",
                str(self.opts.seed),
                "--world-level",
                self.opts.world_level,
            ),
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            raise VnavError(
                f"teaching the office of seed {self.opts.seed} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}"
            )
        self.map_dir = d
        return d

    def start(self) -> None:
        from vnav.services.launcher import Launcher

        self.out.mkdir(parents=True, exist_ok=True)
        self.prepare_map()
        for old in self.recordings():  # this run's recording replaces the last one's, parts and all
            old.unlink()
        profile = self.write_profile(self.work / "demo.toml")
        self.log_file = open(self.out / "processes.log", "w")
        only = [n for n in self.processes() if n not in self.opts.external]
        self.launcher = Launcher(profile, out=self.log_file, only=only)
        self.launcher.start()
        self.node = Node(
            "demo",
            BusConfig(robot=self.robot, connect=[self.endpoint]),
            wait_for_router=True,
            health_period_s=None,
            handle_signals=False,
            liveliness=False,
        ).open()
        self.mission = StateLog(self.node)
        self.display = Display(self.mission)
        self.node.subscribe(topics.SIM_POSE, self._on_pose)

    def _on_pose(self, p: TruePose) -> None:
        self.last_pose = p

    def poll(self) -> None:
        if self.launcher is not None:
            self.launcher.poll()

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Every process alive, and the mission answering its queryable."""
        want = set(self.processes()) - {"router"}
        end = time.monotonic() + timeout_s
        missing = want
        while time.monotonic() < end:
            self.poll()
            missing = want - set(self.node.alive(timeout=0.5))
            if not missing and self.last_pose is not None:
                try:
                    self.command("status")
                    return
                except VnavError:
                    pass
            time.sleep(0.2)
        raise VnavError(
            f"demo: processes not up after {timeout_s:g} s: {', '.join(sorted(missing)) or 'sim pose'}"
            f" (see {self.out / 'processes.log'})"
        )

    def command(self, action: str, node_name: str = "") -> MissionState:
        return request(self.node, MissionCommand(action=action, node=node_name), timeout=2.0)

    def wait_until(self, predicate, timeout_s: float, progress: bool = True) -> bool:
        """Poll (restarting dead children) and show progress until ``predicate()`` or the timeout."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll()
            if predicate():
                return True
            if progress and not self.quiet:
                self.display.show(self.last_pose, self.wall_s())
            time.sleep(0.05)
        return False

    def wall_s(self) -> float:
        return (self.t_end or time.monotonic()) - (self.t_start or time.monotonic())

    def run_tour(self) -> bool:
        """The tour, until it ends, or the robot has been stopped unconfirmed, or stalled, for ``stuck_s``."""
        mid = self.command("tour").mission_id
        self.t_start = time.monotonic()
        stuck_since = [None]

        def ended():
            s = self.mission.latest()
            if s is None or s.mission_id != mid:
                return False
            if s.state in ("stopped_unconfirmed", "stalled"):
                stuck_since[0] = stuck_since[0] or time.monotonic()
                return time.monotonic() - stuck_since[0] > self.opts.stuck_s
            stuck_since[0] = None
            return s.state in ENDED

        done = self.wait_until(ended, self.opts.timeout_s)
        self.t_end = time.monotonic()
        if not self.quiet:
            self.display.show(self.last_pose, self.wall_s(), final=True)
        s = self.mission.latest()
        return bool(done and s is not None and s.state == "succeeded")

    def stop(self) -> None:
        if self.node is not None:
            self.node.close()
            self.node = None
        if self.launcher is not None:
            self.launcher.stop()
            self.launcher = None
            self.log_file.close()
        shutil.rmtree(self.work, ignore_errors=True)

    # -- the numbers ------------------------------------------------------------------------------
    def summary(self, success: bool) -> dict:
        final = self.mission.latest() if self.mission is not None else None
        out = {
            "success": success,
            "nodes_visited": list(final.nodes_visited) if final else [],
            "nodes_confirmed_by": list(final.confirmed_by) if final else [],  # issue 14: image or odometry
            "nodes_confirmed_how": list(final.confirmed_how) if final else [],  # ... by what (node-view, ...)
            "mission_state": final.state if final else "none",
            "wall_s": round(self.wall_s(), 2),
            "seed": self.opts.seed,
            "world_level": self.opts.world_level,
            "start_offset_m": self.opts.start_offset,
            "start_heading_deg": self.opts.start_heading,
            "clock": "realtime" if self.opts.realtime else "lockstep",
        }
        if self.recordings():
            floor = load_floor(floor_path(self.topo.floor)) if self.topo.floor else None
            positions = folder_positions(self.map_dir, self.topo)
            out.update(measure(load(self.recordings(), recover=True), self.topo, floor, positions))
        return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        help="the simulated office's look, lighting and noise (default 1, the shipped map's; "
        "another seed is another office, taught first into OUT/map)",
    )
    p.add_argument(
        "--world-level",
        choices=("plain", "realistic"),
        default="realistic",
        help="the simulated office: realistic (default: open doors, pilasters, clutter, glossy floor, motion blur, "
        "JPEG) or plain (bare walls, doors and posters, as before)",
    )
    p.add_argument("--out", default="out/demo", help="folder for the recording, the report and summary.json")
    p.add_argument("--start-offset", type=float, default=0.0, help="start this many metres left of the centre line")
    p.add_argument("--start-heading", type=float, default=0.0, help="start this many degrees off the corridor's axis")
    p.add_argument("--realtime", action="store_true", help="real-time clock (default: lock-step, fast)")
    p.add_argument("--map", default=str(DEFAULT_MAP), help="route map folder (default: the office tour)")
    p.add_argument("--timeout", type=float, default=240.0, help="wall seconds allowed for the tour")
    p.add_argument("--no-report", action="store_true", help="skip drawing the report")
    p.add_argument("--base", choices=BASE_NAMES, default="labmate", help="the base emulated and driven (docs/bases.md)")
    p.add_argument("--quiet", action="store_true", help="print only the result")
    p.add_argument(
        "--ros2",
        action="store_true",
        help="the sim is a ROS 2 base and camera (CDR on Zenoh), driven through `vnav run ros2`",
    )
    p.add_argument("--ros2-layout", choices=("ros2dds", "rmw_zenoh"), default="ros2dds", help="with --ros2: the keys")


def options_from_args(args) -> DemoOptions:
    if not 0.0 <= abs(args.start_offset) <= 0.8:
        raise VnavError(f"--start-offset {args.start_offset}: the corridor is 2 m wide; use -0.8 .. 0.8 m")
    if abs(args.start_heading) > 45:
        raise VnavError(f"--start-heading {args.start_heading}: use -45 .. 45 degrees")
    return DemoOptions(
        seed=args.seed,
        world_level=args.world_level,
        out=Path(args.out),
        start_offset=args.start_offset,
        start_heading=args.start_heading,
        realtime=args.realtime,
        map=Path(args.map),
        timeout_s=args.timeout,
        report=not args.no_report,
        ros2=getattr(args, "ros2", False),
        ros2_layout=getattr(args, "ros2_layout", "ros2dds"),
        base=args.base,
    )


def run_demo(opts: DemoOptions, quiet: bool = False) -> dict:
    """One tour, start to finish; its summary (also written to OUT/summary.json)."""
    demo = Demo(opts, quiet=quiet)
    say = (lambda *_: None) if quiet else (lambda text: print(text, flush=True))
    say(
        f"vnav demo: the office tour ({demo.topo.route_length(demo.topo.tour_links()):.1f} m, "
        f"{len(demo.topo.tour)} nodes), seed {opts.seed}, start {opts.start_offset:+.2f} m, "
        f"{opts.start_heading:+.1f} deg, {'real-time' if opts.realtime else 'lock-step'}, base {opts.base}; "
        f"output in {demo.out}"
    )
    success = False
    try:
        demo.start()
        say(
            f"started {', '.join(n for n in demo.processes() if n not in opts.external)} "
            f"on {demo.endpoint} (robot {demo.robot}); waiting for them"
        )
        demo.wait_ready()
        say("all up; starting the tour")
        success = demo.run_tour()
    finally:
        demo.stop()
    summary = demo.summary(success)
    if opts.report and demo.recordings():
        from vnav.tools.report import build_report

        say("drawing the report")
        rep = build_report(demo.recordings(), demo.out / "report", recover=True, map_dir=demo.map_dir)
        summary["report"] = str(demo.out / "report" / "report.html")
        summary["report_figures"] = sorted(rep.get("figures", {}))
    (demo.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


SHOWN = (
    "success",
    "nodes_visited",
    "path_length_m",
    "sim_duration_s",
    "wall_s",
    "rms_lateral_m",
    "max_abs_lateral_m",
    "wall_contacts",
    "frames",
    "vp_valid_ratio",
    "place_correct_ratio",
)


def _interrupt(*_):
    raise KeyboardInterrupt  # SIGTERM ends the demo like Ctrl-C: every process stopped on the way out


def run(args) -> int:
    opts = options_from_args(args)
    signal.signal(signal.SIGTERM, _interrupt)
    s = run_demo(opts, quiet=args.quiet)
    print(json.dumps({k: s.get(k) for k in SHOWN}))
    if "report" in s:
        print(f"report: {s['report']}")
    print(f"{'SUCCESS' if s['success'] else 'FAILED'}: summary in {opts.out / 'summary.json'}")
    return 0 if s["success"] else 1
