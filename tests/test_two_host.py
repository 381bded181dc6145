"""The robot and the workstation as two hosts, with the secured configs that ``vnav deploy install`` writes.

Hosts: as root, two network namespaces made here and joined by a veth pair (robot 192.0.2.1, workstation
192.0.2.2; TEST-NET-1 addresses that exist only inside these namespaces), each with its own loopback, so
both use the standard ports and the processes run with the installed profiles exactly as their units
would. Otherwise: two loopback addresses, the workstation reaching the robot through a fault-injecting
TCP proxy on 127.0.0.2. Cutting the link: ``ip link set down`` on the workstation's end of the veth, or the
proxy silently dropping every byte (as a dead wireless link does).

On the robot: the router (robot-router.json5: mutual TLS, passwords, access control; the unit's
environment), the real camera (frames of corridor A rendered by the simulator), the real vp, servo and
mission processes (the mission runs the office tour with the map it fetches from the matcher across the
link), a stand-in for the base driver that counts what reaches it and follows the mission's
localisation, and a prober for liveliness and the map (``agents_two_host.py``). On the workstation: the
real matcher on the shipped office map, and an intruder: an authenticated workstation identity that puts
velocity commands and behaviors. Where the real processes are not part of the build, stand-ins take
their place (a pattern video, a matcher that answers every thumbnail, a servo that publishes commands).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

import vnav.common
from vnav.bench import common as benchtools
from vnav.common.config import load_profile
from vnav.common.processes import NAMES as PROCESSES
from vnav.tools import deploy, procs

pytestmark = pytest.mark.integration

HERE = Path(__file__).resolve().parent
AGENT = str(HERE / "agents_two_host.py")
VENV = str(Path(sys.executable).parent.parent)
ROBOT_ADDR, WS_ADDR = "192.0.2.1", "192.0.2.2"
LEASE_S = 3.0  # transport/link/tx/lease in the shipped configs
MAP = Path(vnav.common.__file__).resolve().parent / "data" / "maps" / "office"  # the shipped floor
LINK = "A"  # the tour's first link in that map


def wait_for(predicate, timeout: float, interval: float = 0.1):
    end = time.monotonic() + timeout
    while True:
        v = predicate()
        if v:
            return v
        if time.monotonic() > end:
            return None
        time.sleep(interval)


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def netns_possible() -> str | None:
    """None if we can make network namespaces here, else why not."""
    if os.geteuid() != 0:
        return "not root"
    if shutil.which("ip") is None:
        return "the ip command is missing (apt-get install -y iproute2)"
    name = f"vnav-probe-{uuid.uuid4().hex[:6]}"
    r = _ip("netns", "add", name, check=False)
    if r.returncode != 0:
        return "ip netns add failed: " + r.stderr.strip()
    _ip("netns", "del", name, check=False)
    return None


class Namespaces:
    """Two namespaces joined by a veth pair; removed in close(), whatever happened."""

    kind = "netns"

    def __init__(self):
        uid = uuid.uuid4().hex[:6]
        self.ns = {"robot": f"vnav-r-{uid}", "workstation": f"vnav-w-{uid}"}
        self.veth = {"robot": f"vr{uid}", "workstation": f"vw{uid}"}
        self.robot_host = ROBOT_ADDR
        self.robot_local = "tcp/127.0.0.1:7447"
        self.robot_tls_listen = f"tls/{ROBOT_ADDR}:7448"
        self.ws_connect = f"tls/{ROBOT_ADDR}:7448"
        try:
            for n in self.ns.values():
                _ip("netns", "add", n)
            _ip("link", "add", self.veth["robot"], "type", "veth", "peer", "name", self.veth["workstation"])
            for host, addr in (("robot", ROBOT_ADDR), ("workstation", WS_ADDR)):
                ns, dev = self.ns[host], self.veth[host]
                _ip("link", "set", dev, "netns", ns)
                _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", dev, "up")
        except Exception:
            self.close()
            raise

    def wrap(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], *argv]

    def cut(self):
        _ip("-n", self.ns["workstation"], "link", "set", self.veth["workstation"], "down")

    def restore(self):
        _ip("-n", self.ns["workstation"], "link", "set", self.veth["workstation"], "up")

    def close(self):
        for n in self.ns.values():
            _ip("netns", "del", n, check=False)  # takes the veth pair with it

    def leftovers(self) -> list[str]:
        listed = _ip("netns", "list", check=False).stdout
        return [n for n in self.ns.values() if n in listed]


class FaultyProxy:
    """A TCP proxy on loopback; ``cut()`` drops every byte both ways (nothing is closed, as with a dead
    radio link), ``restore()`` forwards again and closes the connections that lost data."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int]):
        self.target = target
        self.cutting = threading.Event()
        self.closed = threading.Event()
        self.conns: list[tuple[socket.socket, socket.socket]] = []
        self.lock = threading.Lock()
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(listen)
        self.server.listen(16)
        self.server.settimeout(0.2)
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while not self.closed.is_set():
            try:
                client, _ = self.server.accept()
            except (TimeoutError, OSError):
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=2.0)
            except OSError:
                client.close()
                continue
            with self.lock:
                self.conns.append((client, upstream))
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket):
        try:
            while not self.closed.is_set():
                data = src.recv(65536)
                if not data:
                    break
                if not self.cutting.is_set():
                    dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self):
        self.cutting.set()

    def restore(self):
        with self.lock:
            stale, self.conns = self.conns, []
        for pair in stale:
            for s in pair:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                s.close()
        self.cutting.clear()

    def close(self):
        self.closed.set()
        self.restore()
        self.server.close()


class Loopback:
    """Separate loopback addresses; the workstation reaches the robot through the faulty proxy."""

    kind = "loopback"

    def __init__(self):
        self.robot_host = "127.0.0.2"
        self.robot_local = f"tcp/127.0.0.1:{procs.free_port()}"
        tls_port, proxy_port = procs.free_port(), procs.free_port()
        self.robot_tls_listen = f"tls/127.0.0.1:{tls_port}"
        self.ws_connect = f"tls/127.0.0.2:{proxy_port}"
        self.proxy = FaultyProxy(("127.0.0.2", proxy_port), ("127.0.0.1", tls_port))

    def wrap(self, host, argv):
        return argv

    def cut(self):
        self.proxy.cut()

    def restore(self):
        self.proxy.restore()

    def close(self):
        self.proxy.close()

    def leftovers(self):
        return []


class Deployment:
    """The two installed machines, their processes and what the stand-ins report."""

    def __init__(self, tmp: Path, net):
        self.tmp, self.net = tmp, net
        self.robot = procs.unique_robot("r")
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []
        self.secrets = tmp / "secrets"
        self.other_ca = tmp / "other-ca"
        vnav = [sys.executable, "-m", "vnav.tools.cli"]
        subprocess.run(
            [*vnav, "certs", "--out", str(self.secrets), "--robot-host", net.robot_host],
            check=True,
            capture_output=True,
            timeout=60,
        )
        subprocess.run(
            [*vnav, "certs", "--out", str(self.other_ca), "--robot-host", net.robot_host],
            check=True,
            capture_output=True,
            timeout=60,
        )
        self.root = {"robot": tmp / "robot-host", "workstation": tmp / "workstation-host"}
        for role, prefix in self.root.items():
            subprocess.run(
                [
                    *vnav,
                    "deploy",
                    "install",
                    "--role",
                    role,
                    "--prefix",
                    str(prefix),
                    "--secrets",
                    str(self.secrets),
                    "--venv",
                    VENV,
                    "--no-venv-install",
                    "--robot",
                    self.robot,
                    "--robot-host",
                    net.robot_host,
                ],
                check=True,
                capture_output=True,
                timeout=60,
            )
        self.etc = {role: prefix / "etc" / "vnav" for role, prefix in self.root.items()}
        self.profile = {role: self.etc[role] / f"{role}.toml" for role in self.root}
        self.zconf = {
            "robot": str(self.etc["robot"] / "zenoh" / "robot-local.json5"),
            "workstation": str(self.etc["workstation"] / "zenoh" / "workstation.json5"),
        }
        self.reports = tmp / "reports"
        self.reports.mkdir()

    # -- processes --------------------------------------------------------------------------------
    def spawn(self, host: str, name: str, argv: list[str], env: dict | None = None) -> subprocess.Popen:
        log = self.tmp / f"{host}-{name}.log"
        with open(log, "ab") as f:
            p = subprocess.Popen(
                self.net.wrap(host, argv),
                stdout=f,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            )
        self.procs.append((f"{host}-{name}", p, log))
        return p

    def vnav_run(self, host: str, process: str, *extra: str) -> subprocess.Popen:
        """``vnav run PROCESS`` with the installed profile, as the unit runs it (with the test's endpoints
        on the command line where the loopback variant needs ports of its own)."""
        argv = [sys.executable, "-m", "vnav.tools.cli", "run", process]
        if self.net.kind == "netns":
            argv += ["--profile", str(self.profile[host]), *extra]
        else:
            prof = load_profile(self.profile[host], PROCESSES)
            zc = prof.processes.get(process, {}).get("zenoh_config") or prof.bus_defaults()["zenoh_config"]
            argv += ["--robot", prof.robot, "--zenoh-config", str(zc), *extra]
            if process == "router":
                argv += ["--listen", self.net.robot_local, "--listen", self.net.robot_tls_listen]
            else:
                argv += ["--connect", self.net.robot_local if host == "robot" else self.net.ws_connect]
        env = deploy.unit_environment(process)  # as systemd sets it, but for the compiled-kernel cache:
        env.pop("NUMBA_CACHE_DIR", None)  # systemd makes that folder; here the session's warm cache is used
        return self.spawn(host, process, argv, env=env)

    def agent(self, host: str, role: str, *extra: str, name: str | None = None, identity: str | None = None) -> Path:
        report = self.reports / f"{name or role}.json"
        ep = self.net.robot_local if host == "robot" else self.net.ws_connect
        argv = [
            sys.executable,
            AGENT,
            role,
            "--robot",
            self.robot,
            "--connect",
            ep,
            "--zenoh-config",
            identity or self.zconf[host],
            "--report",
            str(report),
            *extra,
        ]
        self.spawn(host, name or role, argv)
        return report

    def run_agent(self, host: str, role: str, *extra: str, timeout: float = 30.0) -> str:
        ep = self.net.robot_local if host == "robot" else self.net.ws_connect
        argv = [
            sys.executable,
            AGENT,
            role,
            "--robot",
            self.robot,
            "--connect",
            ep,
            "--zenoh-config",
            self.zconf[host],
            *extra,
        ]
        r = subprocess.run(self.net.wrap(host, argv), capture_output=True, text=True, timeout=timeout)
        assert r.returncode == 0, r.stdout + r.stderr
        return r.stdout

    def logs(self) -> str:
        return "\n".join(
            f"--- {n} (exit {p.poll()})\n{log.read_text(errors='replace')[-3000:]}" for n, p, log in self.procs
        )

    def close(self):
        for _, p, _ in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for _, p, _ in reversed(self.procs):
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def real_matcher_available() -> bool:
    try:
        from vnav.common import matching, teach_run
    except ImportError:
        return False
    return hasattr(teach_run, "render_route_run") and hasattr(matching, "default_map")


def render_corridor(folder: Path, n: int = 120) -> Path:
    """The first ``n`` frames (10 fps at 0.3 m/s: the first 3.6 m of corridor A) of the office tour."""
    import itertools

    import cv2

    from vnav.common.matching import default_map
    from vnav.common.teach_run import render_route_run
    from vnav.common.topomap import load_map
    from vnav.common.world import default_floor

    folder.mkdir()
    run = render_route_run(load_map(default_map()), default_floor(), size=(192, 144))
    for i, fr in enumerate(itertools.islice(run, n)):
        cv2.imwrite(str(folder / f"{i:04d}.png"), fr.image)
    return folder


def places(report: dict) -> int:
    """Place estimates the robot received from the workstation's matcher (any link but the viewer's)."""
    return sum(n for link, n in report.get("place_by_link", {}).items() if link != "viewer")


def read(report: Path) -> dict:
    try:
        return json.loads(report.read_text())
    except (OSError, ValueError):
        return {}


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is not installed (apt-get install -y openssl)")
    # VNAV_TWO_HOST=loopback runs the loopback variant even as root (to check it where CI has netns)
    why_not = "VNAV_TWO_HOST=loopback" if os.environ.get("VNAV_TWO_HOST") == "loopback" else netns_possible()
    net = Namespaces() if why_not is None else Loopback()
    d = None
    try:
        d = Deployment(tmp_path_factory.mktemp("two-hosts"), net)
        d.vnav_run("robot", "router")
        d.real_matcher = real_matcher_available()
        # the camera's input: corridor A as the simulator renders it (so the real matcher has something
        # to recognise), or a moving pattern for the stand-in
        source = (
            render_corridor(d.tmp / "frames")
            if d.real_matcher
            else benchtools.write_video(d.tmp / "corridor.avi", 192, 144, frames=60)
        )
        d.real_servo = all(importlib.util.find_spec(f"vnav.services.{m}") for m in ("vp", "servo"))
        expect = "" if d.real_matcher else LINK
        if d.real_servo:  # the real corridor-following loop: camera -> vp -> servo -> (base)
            d.robot_report = d.agent("robot", "robot", "--servo-source", "", "--expect-link", expect)
            d.vnav_run("robot", "vp")
            d.vnav_run("robot", "servo")
        else:
            d.robot_report = d.agent("robot", "robot", "--expect-link", expect)
        d.vnav_run("robot", "camera", "--source", str(source), "--fps", "10")
        d.probe_report = d.agent("robot", "prober")
        if d.real_matcher:  # the real matcher, on the shipped office map; a separate intruder process
            d.vnav_run("workstation", "matcher")
            d.ws_report = d.agent(
                "workstation", "matcher", "--intrude", "--no-place", "--name", "intruder", name="intruder"
            )
        else:
            d.ws_report = d.agent("workstation", "matcher", "--intrude", "--link", LINK)
        d.real_mission = importlib.util.find_spec("vnav.services.mission") is not None
        if d.real_mission:  # the office tour; its map fetched from the workstation's matcher if it is real
            where = [] if d.real_matcher else ["--map", str(MAP), "--no-positions"]
            # The base's stand-in counts commands but does not move, so no odometry comes: without a long
            # progress timeout the mission would rightly say "stalled" during the link cut this test makes.
            d.vnav_run("robot", "mission", *where, "--start", "tour", "--progress-timeout", "600")
        ok = wait_for(lambda: places(read(d.robot_report)) >= 5, 40.0)
        assert ok, (
            f"[{net.kind}{'' if why_not is None else ': ' + why_not}] no place estimates reached "
            f"the robot\nrobot: {read(d.robot_report)}\nworkstation: {read(d.ws_report)}\n{d.logs()}"
        )
        yield d
    finally:
        if d is not None:
            d.close()
        net.close()
        assert net.leftovers() == [], "network namespaces left behind"


def test_matcher_on_the_workstation_gets_thumbnails_and_its_places_reach_the_robot(deployment):
    d = deployment
    ws, robot = read(d.ws_report), read(d.robot_report)
    assert sum(ws.get("thumbs", {}).values()) >= 5
    assert ws["thumbs"].keys() == {"cam0"}
    assert places(robot) >= 5
    print(f"[{d.net.kind}] {'real' if d.real_matcher else 'stand-in'} matcher: places by link {robot['place_by_link']}")
    # the map the workstation's matcher serves reaches the robot's side (the mission's map query)
    replies = wait_for(lambda: read(d.probe_report).get("map_replies"), 10.0)
    if d.real_matcher:
        assert replies and len(replies) == 1 and '"links"' in replies[0], replies
    else:
        assert replies == [f"map of {LINK}"], replies
    # the robot sees the workstation's process alive (liveliness through the ACL), and its own camera
    expected = (
        {"matcher", "camera", "base"}
        | ({"vp", "servo"} if d.real_servo else set())
        | ({"mission"} if d.real_mission else set())
    )
    assert wait_for(lambda: expected <= set(read(d.probe_report).get("alive", [])), 10.0), read(d.probe_report)


def test_an_authenticated_workstation_never_reaches_the_base_driver(deployment):
    d = deployment
    assert wait_for(lambda: read(d.ws_report).get("sent", {}).get("intrusions", 0) >= 30, 15.0)
    robot = read(d.robot_report)
    assert robot["cmd_by_source"].get("servo", 0) >= 10  # the robot's own commands do arrive
    assert "intruder" not in robot["cmd_by_source"], robot
    assert "intruder" not in robot.get("behavior_by_reason", {}), robot


def test_the_workstation_may_speak_only_for_its_own_processes(deployment):
    """The workstation identity puts health and declares liveliness for the matcher and recorder only: a
    spoofed ``health/base`` (state "error") and a token ``alive/spoofed`` never reach the robot, while
    the matcher's own health and liveliness do."""
    d = deployment
    assert wait_for(lambda: read(d.ws_report).get("sent", {}).get("intrusions", 0) >= 30, 15.0)
    robot, alive = read(d.robot_report), read(d.probe_report).get("alive", [])
    print(f"[{d.net.kind}] spoofed health/base received on the robot: {robot.get('spoofed_health', {})}")
    assert robot.get("spoofed_health", {}) == {}, robot
    assert "matcher" in alive and "spoofed" not in alive and "intruder" not in alive, alive


def test_no_certificate_other_ca_or_wrong_password_cannot_connect(deployment):
    d = deployment
    out = d.run_agent("workstation", "connect", "--other-ca-dir", str(d.other_ca), "--timeout", "3")
    result = json.loads(out.strip().splitlines()[-1])
    assert result == {
        "workstation": True,
        "no-certificate": False,
        "other-ca": False,
        "wrong-password": False,
        "no-password": False,
    }


def test_a_viewer_may_only_subscribe(deployment):
    d = deployment
    # the viewer's files, on the workstation host for this test: its certificate and its filled-in config
    etc = d.etc["workstation"]
    for f in ("viewer.pem", "viewer.key"):
        shutil.copyfile(d.secrets / f, etc / "tls" / f)
    layout = deploy.Layout(prefix=str(d.root["workstation"]), venv=VENV)
    conf = etc / "zenoh" / "viewer.json5"
    conf.write_text(deploy.render_zenoh_config("viewer.json5", layout, d.secrets, d.net.robot_host))
    report = d.agent("workstation", "viewer", identity=str(conf))
    assert wait_for(lambda: sum(read(report).get("thumbs", {}).values()) >= 5, 20.0), d.logs()
    assert wait_for(lambda: read(report)["sent"]["place"] >= 20, 10.0)
    robot = read(d.robot_report)
    assert "viewer" not in robot.get("place_by_link", {}), robot
    assert "viewer" not in robot.get("cmd_by_source", {}), robot


FOXGLOVE_CLIENT = r"""
import json, struct, sys, time
import websocket
port, want = int(sys.argv[1]), sys.argv[2]
end = time.monotonic() + 45  # a loaded 2-core machine: the viewer's TLS session and first frames take a while
ws = None
while ws is None and time.monotonic() < end:
    try:
        ws = websocket.create_connection(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], timeout=1)
    except OSError:
        time.sleep(0.2)
topics, frames, subscribed = set(), 0, False
while ws is not None and frames < 3 and time.monotonic() < end:
    try:
        data = ws.recv()
    except websocket.WebSocketTimeoutException:
        continue
    if isinstance(data, str):
        msg = json.loads(data)
        for c in msg.get("channels", []) if msg.get("op") == "advertise" else []:
            topics.add(c["topic"])
            if c["topic"] == want and not subscribed:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": c["id"]}]}))
                subscribed = True
    elif data[0] == 1:
        frames += 1
time.sleep(1.0)  # the channels advertised meanwhile
print(json.dumps({"topics": sorted(topics), "frames": frames}))
"""


def test_the_live_foxglove_view_runs_as_the_viewer_and_shows_what_it_may_receive(deployment):
    """``vnav run foxglove`` with the viewer's identity (it only subscribes): a Foxglove WebSocket client on
    the viewer's machine receives the camera's thumbnails; no channel it may not receive appears among its
    channels; and the robot hears nothing from it."""
    pytest.importorskip("websocket", reason="websocket-client (a test dependency) is not installed")
    d = deployment
    etc = d.etc["workstation"]
    for f in ("viewer.pem", "viewer.key"):
        shutil.copyfile(d.secrets / f, etc / "tls" / f)
    layout = deploy.Layout(prefix=str(d.root["workstation"]), venv=VENV)
    conf = etc / "zenoh" / "viewer.json5"
    conf.write_text(deploy.render_zenoh_config("viewer.json5", layout, d.secrets, d.net.robot_host))
    port = procs.free_port()
    argv = [sys.executable, "-m", "vnav.tools.cli", "run", "foxglove", "--robot", d.robot, "--connect"]
    fox = d.spawn(
        "workstation", "foxglove", [*argv, d.net.ws_connect, "--zenoh-config", str(conf), "--port", str(port)]
    )
    client = [sys.executable, "-c", FOXGLOVE_CLIENT, str(port), "/camera/thumb"]
    r = subprocess.run(d.net.wrap("workstation", client), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr + d.logs()
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    assert seen["frames"] >= 3 and "/camera/thumb" in seen["topics"], (seen, d.logs())
    # Only what the robot's router lets the viewer receive (deploy/zenoh/robot-router.json5: the remote and
    # console rules), and the channels the view derives from those; mission/behavior, which the mission
    # publishes, is refused to the viewer.
    may = ("camera/thumb", "camera/image", "vision/vp", "control/cmd_vel", "control/state", "safety/estop")
    may += ("mission/state", "mission/log", "base/status", "base/odom", "place", "health/", "tf", "map/scene")
    refused = [t for t in seen["topics"] if not t.lstrip("/").startswith(may)]
    assert not refused and "/mission/behavior" not in seen["topics"], (refused, seen)
    assert fox.poll() is None, d.logs()


@pytest.mark.parametrize("host", ["robot", "workstation"])
def test_vnav_status_on_either_host_sees_both_sides(deployment, host):
    """What deploy/README.md tells an operator to run: ``vnav status --profile /etc/vnav/ROLE.toml``."""
    d = deployment
    argv = [sys.executable, "-m", "vnav.tools.cli", "status", "--json", "--wait", "1.5"]
    if d.net.kind == "netns":
        argv += ["--profile", str(d.profile[host])]
    else:
        ep = d.net.robot_local if host == "robot" else d.net.ws_connect
        argv += ["--robot", d.robot, "--connect", ep, "--zenoh-config", d.zconf[host]]
    r = subprocess.run(d.net.wrap(host, argv), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    procs = json.loads(r.stdout.strip().splitlines()[-1])["processes"]
    for name in ("router", "camera", "base", "matcher"):
        assert procs.get(name, {}).get("alive"), (name, procs)
    # health crosses the link too: the workstation sees the camera's rates, the robot the matcher's
    assert procs["camera"]["state"] == "ok" and procs["matcher"]["state"] in ("ok", "degraded"), procs


def test_cutting_the_link_leaves_the_robot_running_and_it_recovers(deployment):
    d = deployment
    if d.real_mission:  # the mission localises by appearance while the matcher's estimates arrive
        assert wait_for(lambda: read(d.robot_report).get("mission", {}).get("localisation") == "appearance", 15.0), (
            read(d.robot_report)
        )
    before = read(d.robot_report)
    places_before = places(before)
    d.net.cut()
    try:
        t_cut = time.time()
        # past the lease (both sides have given the link up), watching the robot's own flows all along
        worst = {"thumb": 0.0, "cmd": 0.0}
        while time.time() < t_cut + LEASE_S + 2.0:
            time.sleep(0.1)
            r, now = read(d.robot_report), time.time()
            for k in worst:
                worst[k] = max(worst[k], now - r.get(f"last_{k}_t", 0.0))
        print(
            f"[{d.net.kind}] link cut: longest gap at the base: frames {worst['thumb']:.2f} s, "
            f"servo commands {worst['cmd']:.2f} s"
        )
        assert worst["thumb"] < 1.0 and worst["cmd"] < 1.0, worst  # never long enough to matter
        mid = read(d.robot_report)
        # the robot's own loop goes on: camera frames and servo commands keep arriving at the base
        assert mid["t"] > time.time() - 1.0, "the robot's stand-in stopped reporting"
        assert mid["last_thumb_t"] > time.time() - 1.0, mid
        assert mid["last_cmd_t"] > time.time() - 1.0, mid
        assert mid["cmd_by_source"]["servo"] > before["cmd_by_source"]["servo"] + 20
        # ...and the place estimates have stopped (the mission would now go on by odometry)
        assert mid["last_place_t"] < t_cut + 1.0, mid
        stalled = places(mid)
        assert stalled - places_before <= 15  # only what was in flight when the link went
        if d.real_mission:  # ...and the mission has fallen back to odometry, still running
            assert mid["mission"]["localisation"] == "odometry", mid
            assert mid["mission"]["state"] == "running", mid
    finally:
        d.net.restore()
    t_back = time.time()
    back = wait_for(lambda: places(read(d.robot_report)) >= stalled + 10, 30.0)
    assert back, f"place estimates did not come back after the link returned\n{d.logs()}"
    print(f"[{d.net.kind}] place estimates back {time.time() - t_back:.1f} s after the link returned")
    if d.real_mission:  # relocalised by appearance
        assert wait_for(lambda: read(d.robot_report)["mission"]["localisation"] == "appearance", 10.0), read(
            d.robot_report
        )
        changes = [c for t, c in read(d.robot_report)["localisation_changes"] if t >= t_cut]
        assert changes[:2] == ["odometry", "appearance"], changes
    assert "intruder" not in read(d.robot_report)["cmd_by_source"]
