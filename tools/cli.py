"""The ``vnav`` command: one table of subcommands, each in its own module, imported only when used.

A subcommand module provides ``add_arguments(parser)`` and ``run(args) -> int`` (or the names given in
the table). Processes are started with ``vnav run NAME`` (the table in common/processes.py); benchmarks
with ``vnav bench NAME`` (one module each in bench/).

Errors a user can cause (a bad option value, a file that is not there, a bad robot id) are one line on
stderr and exit code 2; ``-v`` / ``-q`` (or ``VNAV_LOG=DEBUG|INFO|WARNING|ERROR``) set how much is logged.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from dataclasses import dataclass

from vnav.common import processes
from vnav.common.config import apply_profile
from vnav.common.errors import VnavError


@dataclass(frozen=True)
class Command:
    module: str
    summary: str
    add: str = "add_arguments"
    run: str = "run"


# fmt: off
COMMANDS: dict[str, Command] = {
    "demo": Command("vnav.tools.demo", "run the simulated office tour, every process over Zenoh, and write its report"),
    "up": Command("vnav.services.launcher", "start the processes of a profile, restart those that die, stop all on Ctrl-C"),
    "run": Command("vnav.tools.cli", "run one process (vnav run --help lists them)", "add_run_arguments", "run_process"),
    "status": Command("vnav.tools.status", "show which processes are alive and their rates"),
    "router": Command("vnav.services.router", "run a Zenoh router (the same as vnav run router)"),
    "mission": Command("vnav.tools.mission_client", "start, cancel, resume or query a mission (tour or goto NODE)"),
    "vp": Command("vnav.tools.vp", "estimate the corridor vanishing point of image files"),
    "camera": Command("vnav.tools.camera", "camera bring-up: calibrate pitch, height and field of view into the profile; check a frame"),
    "match": Command("vnav.tools.match", "match query images against reference images"),
    "teach": Command("vnav.tools.teach", "record a teach run (frames and odometry) along a route"),
    "map": Command("vnav.tools.map_build", "build a route's reference sets from a teach run (map build)"),
    "replay": Command("vnav.tools.replay", "republish a recording with its original timing"),
    "log": Command("vnav.tools.log", "describe a recording (log info)"),
    "report": Command("vnav.tools.report", "draw the paper's figures and a summary from a recording"),
    "bench": Command("vnav.tools.cli", "benchmarks, printed as JSON (vnav bench --help lists them)", "add_bench_arguments", "run_bench"),
    "certs": Command("vnav.tools.deploy", "make a CA and certificates for a robot and a workstation", "add_certs_arguments", "run_certs"),
    "deploy": Command("vnav.tools.deploy", "install vnav as systemd services on a robot or a workstation"),
    "console": Command("vnav.services.console", "serve the live console page (the same as vnav run console)"),
    "teleop": Command("vnav.tools.teleop", "drive the robot from the terminal's keys (short-lived commands: a deadman)"),
    "stop": Command("vnav.tools.stop", "engage the emergency stop (the base held at rest until vnav stop --release)"),
}
# fmt: on

# vnav bench NAME -> vnav.bench.NAME (add_arguments, run), and what it measures
BENCHES: dict[str, str] = {
    "camera": "frames per second over the bus from a video file, against the same payloads put raw between two sessions",
    "sim": "rendered frames per second, against the least a renderer must do (one cv2.remap per frame)",
    "vp": "vanishing-point latency and accuracy, against OpenCV's LSD on the same frames",
    "match": "matching latency and accuracy, against plain SSD on the same references",
    "record": "recording throughput, against writing the same payloads to a file",
    "mission": "closed-loop tours: lateral error, place-correct ratio, wall contact",
    "stops": "where the robot stops at each node and the matcher's switch lag, from recorded tours (leave-one-out)",
    "console": "camera frame to its image on the console's page (headless Chromium), and the page's frame rate",
    "routes": "the way back and chained goals on the office taught both ways, after the one-way tour",
    "ros2": "latency through the ROS 2 edge (command to Twist, odometry, images), against raw puts between two sessions",
    "bases": "every base on the 4 x 4 m square over a pty: odometry against the emulator's encoders, and a lost driver",
    "place": "place accuracy on the development sets, the tracker's parts off in turn, confidence calibration",
    "obstacles": "tours with people and a chair: contacts, bump pushes and stops, blocked, against no safety stage",
}

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def positive_int(text: str) -> int:
    """argparse type for counts (frames, repetitions, tours): a count below 1 is refused."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: must be 1 or more")
    return n


def progress(text: str) -> None:
    """A line of progress on stderr, so that --json output on stdout stays only JSON."""
    print(text, file=sys.stderr, flush=True)


def _load(module: str, what: str):
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name == module:
            raise VnavError(f"{module} is not part of this build") from None
        raise
    return getattr(mod, what)


def _choice(parent: argparse.ArgumentParser, dest: str, rows: dict[str, str]) -> None:
    """Second-level dispatch (run NAME, bench NAME): only the chosen module is imported."""
    width = max(len(n) for n in rows)
    parent.formatter_class = argparse.RawDescriptionHelpFormatter
    parent.epilog = "\n".join(f"  {n:<{width}}  {rows[n]}" for n in rows)
    parent.add_argument(dest, choices=list(rows), metavar=dest.upper(), help=f"one of: {', '.join(rows)}")
    parent.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def add_run_arguments(p):
    _choice(p, "process", {pr.name: pr.summary for pr in processes.PROCESSES})


def add_bench_arguments(p):
    _choice(p, "target", BENCHES)


def run_process(args) -> int:
    proc = processes.process(args.process)
    p = argparse.ArgumentParser(prog=f"vnav run {proc.name}", description=proc.summary)
    proc.load("add_arguments")(p)
    apply_profile(p, args.rest, proc.name, processes.NAMES)
    return proc.load("run")(p.parse_args(args.rest))


def run_bench(args) -> int:
    module = f"vnav.bench.{args.target}"
    p = argparse.ArgumentParser(prog=f"vnav bench {args.target}", description=BENCHES[args.target])
    _load(module, "add_arguments")(p)
    return _load(module, "run")(p.parse_args(args.rest))


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = [
        "usage: vnav [-v | -q] COMMAND [options]   (vnav COMMAND --help for each)",
        "",
        "  -v, --verbose  log debug messages      -q, --quiet  log only errors",
        "  (or VNAV_LOG=DEBUG, INFO, WARNING or ERROR; the default is INFO)",
        "",
        "commands:",
    ]
    lines += [f"  {n:<{width}}  {c.summary}" for n, c in COMMANDS.items()]
    lines += ["", "processes (vnav run NAME): " + ", ".join(processes.NAMES)]
    lines += ["benchmarks (vnav bench NAME): " + ", ".join(BENCHES)]
    return "\n".join(lines)


def _log_level(flags: list[str]) -> str:
    env = os.environ.get("VNAV_LOG", "INFO").upper()
    if env not in LOG_LEVELS:
        raise VnavError(f"VNAV_LOG={env!r}: use one of {', '.join(LOG_LEVELS)}")
    if "-v" in flags or "--verbose" in flags:
        return "DEBUG"
    if "-q" in flags or "--quiet" in flags:
        return "ERROR"
    return env


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    flags = []
    while argv and argv[0] in ("-v", "--verbose", "-q", "--quiet"):
        flags.append(argv.pop(0))
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        from vnav.common import __version__

        print(__version__)
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(f"vnav: unknown command {name!r} (vnav --help lists them)", file=sys.stderr)
        return 2
    cmd = COMMANDS[name]
    try:
        logging.basicConfig(level=_log_level(flags), stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
        p = argparse.ArgumentParser(prog=f"vnav {name}", description=cmd.summary)
        _load(cmd.module, cmd.add)(p)
        apply_profile(p, argv[1:], None, processes.NAMES)
        args = p.parse_args(argv[1:])
        rc = _load(cmd.module, cmd.run)(args)
        return int(rc or 0)
    except VnavError as e:
        what = f"{name} {argv[1]}" if name in ("run", "bench") and len(argv) > 1 else name
        print(f"vnav {what}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
