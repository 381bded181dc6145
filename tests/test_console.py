"""vnav console (issue 18): the demo's processes and the console, the page in a real headless Chromium, and
the operator's commands over the console's WebSocket (the viewer's socket cannot command)."""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import pytest
from conftest import wait_for

from vnav.bench.common import CHROMIUM
from vnav.common import topics
from vnav.common.messages import EStop, Odometry
from vnav.tools import procs
from vnav.tools.demo import DEFAULT_MAP, Demo, DemoOptions

REPO = Path(__file__).resolve().parents[1]
SHOTS = REPO / "out" / "test_console"  # screenshots: the repository's test output (out/ is not committed)
PASSWORD = "operator-test-credential"
needs_chromium = pytest.mark.skipif(
    shutil.which(CHROMIUM) is None,
    reason=f"no {CHROMIUM}: install Debian's chromium (apt-get install chromium; .ci/run does) for the page test",
)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo's processes (lock-step simulator, base, vp, servo, matcher, mission) and the console."""
    tmp = tmp_path_factory.mktemp("console")
    secret = tmp / "operator.password"
    secret.write_text(PASSWORD + "\n")
    port = procs.free_port()
    d = Demo(
        DemoOptions(
            out=tmp,
            record=False,
            report=False,
            extra={"console": {"port": port, "map": str(DEFAULT_MAP), "operator_password_file": str(secret)}},
        ),
        quiet=True,
    )
    d.start()
    try:
        d.wait_ready(90.0)
        d.console_url = f"http://127.0.0.1:{port}/"
        odoms: list[tuple[float, Odometry]] = []
        estops: list[EStop] = []
        d.node.subscribe(topics.ODOM, lambda m: odoms.append((time.monotonic(), m)))
        d.node.subscribe(topics.ESTOP, estops.append)
        d.odoms, d.estops = odoms, estops
        yield d
    finally:
        d.stop()


def _ws(url: str, path: str):
    from websockets.sync.client import connect

    return connect(url.replace("http://", "ws://").rstrip("/") + path, open_timeout=5, max_size=None)


@pytest.mark.integration
def test_the_viewer_socket_cannot_command_and_the_operator_can(demo):
    """The page's viewing socket refuses every command; the command socket refuses a wrong credential and
    closes; with the operator's credential it commands (an emergency stop reaches the bus, and is released)."""
    with _ws(demo.console_url, "/ws/view") as view:
        hello = json.loads(view.recv(timeout=5))
        assert hello["topic"] == "console" and hello["commands"] is True
        view.send(json.dumps({"cmd": "estop", "engaged": True}))
        view.send(json.dumps({"cmd": "goto", "node": "corner2"}))
        refusals = []
        end = time.monotonic() + 5
        while len(refusals) < 2 and time.monotonic() < end:
            m = view.recv(timeout=5)
            if isinstance(m, str) and "topic" not in (d := json.loads(m)):
                refusals.append(d)
        assert [r["ok"] for r in refusals] == [False, False] and "only views" in refusals[0]["error"]
    time.sleep(0.5)
    assert not any(e.engaged for e in demo.estops), "the viewing socket must not reach the bus"
    assert demo.command("status").state == "idle"
    with _ws(demo.console_url, "/ws/command") as cmd:
        cmd.send(json.dumps({"auth": "not-the-password"}))
        assert "not the operator" in json.loads(cmd.recv(timeout=5))["error"]
        from websockets.exceptions import ConnectionClosed

        with pytest.raises(ConnectionClosed):
            cmd.send(json.dumps({"cmd": "estop", "engaged": True}))
            cmd.recv(timeout=5)
    assert cmd.close_code == 4401
    with _ws(demo.console_url, "/ws/command") as cmd:
        cmd.send(json.dumps({"auth": PASSWORD}))
        assert json.loads(cmd.recv(timeout=5)) == {"ok": True, "operator": True}
        cmd.send(json.dumps({"id": 1, "cmd": "status"}))
        r = json.loads(cmd.recv(timeout=5))
        assert r["ok"] and r["id"] == 1 and r["state"]["state"] == "idle"
        cmd.send(json.dumps({"id": 2, "cmd": "goto", "node": "nowhere"}))
        r = json.loads(cmd.recv(timeout=5))
        assert not r["ok"] and "no node 'nowhere'" in r["error"]
        cmd.send(json.dumps({"id": 3, "cmd": "estop", "engaged": True}))
        assert json.loads(cmd.recv(timeout=5))["ok"]
        assert wait_for(lambda: len([e for e in demo.estops if e.engaged]) >= 3, 3.0)  # repeated while engaged
        assert demo.estops[-1].source == "console"
        cmd.send(json.dumps({"id": 4, "cmd": "estop", "engaged": False}))
        assert json.loads(cmd.recv(timeout=5))["ok"]
        assert wait_for(lambda: not demo.estops[-1].engaged, 2.0)
        n = len(demo.estops)
        time.sleep(0.5)
        assert len(demo.estops) == n, "a released stop is not repeated"


@pytest.mark.integration
@needs_chromium
def test_the_page_shows_live_frames_goes_to_corner2_and_the_emergency_stop_stops_the_base(demo):
    from vnav.bench.common import Chromium

    t0 = time.monotonic()
    page = Chromium(demo.console_url, log=SHOTS.parent / "chromium.log" if SHOTS.parent.is_dir() else None)
    try:
        # (40 s: on a loaded 2-core machine the first valid VPs once came after more than 20 s)
        assert page.wait("vnav.frames > 10 && vnav.vpDrawn > 5", 40), page.evaluate("JSON.stringify(vnav)")[:500]
        assert page.evaluate("document.querySelectorAll('[data-goto]').length") == 5  # the map's nodes
        assert page.evaluate("document.querySelector('[data-goto=corner2]').disabled"), "view only until unlocked"
        page.type_text("#password", PASSWORD)
        page.click("#unlock")
        assert page.wait("vnav.operator", 5)
        page.click("[data-goto=corner2]")
        assert page.wait("document.getElementById('mission-state').textContent === 'running'", 5)
        assert "goto corner2" in page.evaluate("document.getElementById('mission-detail').textContent")
        assert page.wait("document.getElementById('link-A').getAttribute('stroke') === '#e80'", 3)  # its link
        assert page.wait("document.querySelectorAll('#health tbody tr').length >= 7", 5)  # each process's health
        assert "mission 1 started: goto corner2" in page.evaluate("document.getElementById('events').textContent")
        assert wait_for(lambda: demo.odoms and demo.odoms[-1][1].v > 0.3, 20.0), "the robot does not drive"
        page.click("#estop")
        pressed = time.monotonic()
        assert wait_for(lambda: demo.odoms[-1][0] > pressed and abs(demo.odoms[-1][1].v) < 0.01, 3.0)
        stopped = next(t for t, o in demo.odoms if t > pressed and abs(o.v) < 0.01)
        assert page.wait("document.getElementById('estop-state').textContent.includes('EMERGENCY STOP')", 3)
        assert page.wait("document.getElementById('mission-state').textContent === 'paused'", 3)
        shot = page.screenshot(SHOTS / "console.png")
        print(f"\nscreenshot: {shot}")
        print(f"base stopped {1000 * (stopped - pressed):.0f} ms after the emergency stop was pressed")
        print(f"page: {page.evaluate('vnav.fps'):.1f} frames/s; browser test {time.monotonic() - t0:.1f} s")
        assert stopped - pressed < 0.5
        lat = page.evaluate("vnav.latencies.slice(-50)")
        assert lat and all(math.isfinite(x) for x in lat)
        page.click("#release")
        assert page.wait("!document.getElementById('estop-state').textContent", 3)
        assert page.evaluate("document.getElementById('mission-state').textContent") == "paused"  # not by itself
        # keyboard driving goes out while the key is held, and the console refuses it: the servo commands
        page.click("#drive-keys")
        page.key("ArrowUp", True, 38)
        assert page.wait("document.getElementById('reply').textContent.includes('servo is commanding')", 3)
        page.key("ArrowUp", False, 38)
    finally:
        page.close()


# ---------------------------------------------------------------------------------------------
# The identities themselves: the robot's router with its shipped access control (mutual TLS, passwords).


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """The robot router's shipped config on loopback ports of its own (certificates from vnav certs), a real
    mission process as the robot, and the viewer's and operator's configs as vnav deploy renders them."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is not installed (vnav certs needs it)")
    from vnav.tools import deploy

    tmp = tmp_path_factory.mktemp("secured")
    secrets = tmp / "secrets"
    deploy.make_certs(secrets, robot_hosts=["127.0.0.1"], workstation_hosts=["workstation"])
    layout = deploy.Layout(prefix=str(tmp / "root"))
    etc = Path(layout.etc)
    (etc / "tls").mkdir(parents=True)
    (etc / "zenoh").mkdir(parents=True)
    for f in ("ca.pem", "robot.pem", "robot.key", "viewer.pem", "viewer.key", "operator.pem", "operator.key"):
        shutil.copy(secrets / f, etc / "tls" / f)
    shutil.copy(secrets / "users.txt", etc / "zenoh" / "users.txt")
    confs = {}
    for name in ("robot-router.json5", "robot-local.json5", "viewer.json5", "operator.json5"):
        confs[name] = etc / "zenoh" / name
        confs[name].write_text(deploy.render_zenoh_config(name, layout, secrets, "127.0.0.1"))
    tls, tcp = procs.free_port(), procs.free_port()
    robot = procs.unique_robot("acl")
    logs = tmp / "logs"
    logs.mkdir()
    started = []

    def spawn(name, *argv):
        p = procs.spawn(list(argv), logs / f"{name}.log")
        started.append(p)
        return p

    spawn("router", "run", "router", "--robot", robot, "--zenoh-config", str(confs["robot-router.json5"]),
          "--listen", f"tcp/127.0.0.1:{tcp}", "--listen", f"tls/127.0.0.1:{tls}")  # fmt: skip
    from vnav.common.bus import wait_port

    assert wait_port("127.0.0.1", tcp, 10), (logs / "router.log").read_text()
    local = ["--robot", robot, "--zenoh-config", str(confs["robot-local.json5"]), "--connect", f"tcp/127.0.0.1:{tcp}"]
    spawn("mission", "run", "mission", "--map", str(DEFAULT_MAP), *local)
    info = {"robot": robot, "tls": f"tls/127.0.0.1:{tls}", "tcp": f"tcp/127.0.0.1:{tcp}", "confs": confs, "logs": logs}
    try:
        yield info
    finally:
        for p in reversed(started):
            procs.stop(p)


@pytest.mark.integration
def test_the_viewer_identity_cannot_command_and_the_operator_identity_can(secured):
    """Over the robot router's own access control: the viewer's mission/goal query is answered by nobody
    and its emergency stop never reaches the robot; the operator's query is answered and its stop arrives."""
    from vnav.common.bus import BusConfig, Node
    from vnav.common.messages import MissionCommand
    from vnav.tools.mission_client import request

    def node(name, conf, endpoint):
        cfg = BusConfig(robot=secured["robot"], connect=[endpoint], zenoh_config=str(conf))
        return Node(name, cfg, wait_for_router=False, health_period_s=None, liveliness=False, handle_signals=False)

    confs = secured["confs"]
    with (
        node("robot-side", confs["robot-local.json5"], secured["tcp"]) as robot,
        node("viewer", confs["viewer.json5"], secured["tls"]) as viewer,
        node("operator", confs["operator.json5"], secured["tls"]) as operator,
    ):
        got: list[EStop] = []
        robot.subscribe(topics.ESTOP, got.append)
        seen = []
        viewer.subscribe(topics.MISSION_STATE, seen.append)  # a viewer reads
        assert wait_for(lambda: seen, 15.0), (secured["logs"] / "mission.log").read_text()[-2000:]
        assert wait_for(lambda: _answers(operator), 10.0), "the operator's query is not answered"
        st = request(operator, MissionCommand(action="status"), 3.0)
        assert st.state == "idle"
        assert not viewer.query(viewer.keys.key(topics.MISSION_GOAL), MissionCommand(action="tour").encode(), 2.0)
        estop_v = viewer.publisher(topics.ESTOP)
        for _ in range(10):
            estop_v.put(EStop(engaged=True, source="viewer"))
            time.sleep(0.05)
        estop_o = operator.publisher(topics.ESTOP)
        assert wait_for(lambda: (estop_o.put(EStop(engaged=True, source="console")), got)[1], 5.0)
        time.sleep(0.3)
        assert {e.source for e in got} == {"console"}, "the viewer's stop must not reach the robot"
        assert request(operator, MissionCommand(action="status"), 3.0).state == "idle"  # the viewer's tour: refused


def _answers(node) -> bool:
    from vnav.common.messages import MissionCommand

    return bool(node.query(node.keys.key(topics.MISSION_GOAL), MissionCommand(action="status").encode(), 1.0))
