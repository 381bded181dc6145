"""Teaching: ``vnav teach`` honours every node kind (doors too), and ``vnav teach --drive`` (issue 18)."""

from __future__ import annotations

import argparse
import json
import math
import threading
import time

import numpy as np

from vnav.common import topics
from vnav.common.bus import BusConfig, Node
from vnav.common.messages import Behavior, Image, Odometry, ServoState
from vnav.common.topomap import load_node_views

DOOR_MAP = {
    "format": "vnav-topomap",
    "version": 1,
    "name": "door",
    "start": "s",
    "tour": ["s", "d", "e"],
    "nodes": [{"name": "s"}, {"name": "d", "action": {"kind": "enter_door", "angle_deg": 90}}, {"name": "e"}],
    "links": [
        {"name": "A", "from": "s", "to": "d", "length_m": 0.3},
        {"name": "R", "from": "d", "to": "e", "length_m": 0.2},
    ],
}


class FakeRobot:
    """A base and a servo on a memory bus: follow_corridor drives 0.5 m/s, a turn or a door is done after
    0.2 s; thumbnails at 20 Hz. What it was asked is in ``asked`` (kind, angle, distance then)."""

    def __init__(self, hub: str):
        self.node = Node("fake-robot", BusConfig(robot="r", mode="memory", connect=[hub]), health_period_s=None)
        self.node.open()
        self.behavior: Behavior | None = None
        self.asked: list[tuple[str, float, float]] = []
        self.node.subscribe(topics.BEHAVIOR, self._on_behavior)
        self.odom, self.servo = self.node.publisher(topics.ODOM), self.node.publisher(topics.CONTROL_STATE)
        self.thumb = self.node.publisher(topics.CAMERA_THUMB)
        self.distance, self.theta = 0.0, 0.0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on_behavior(self, b: Behavior) -> None:
        if self.behavior is None or b.behavior_id != self.behavior.behavior_id:
            self.asked.append((b.kind, b.angle, self.distance))
            self._since = time.monotonic()
        self.behavior = b

    def _loop(self) -> None:
        img = np.zeros((48, 64), np.uint8)
        while not self.stop.wait(0.05):
            b = self.behavior
            if b is not None and b.kind == "follow_corridor":
                self.distance += 0.025
            done = b is not None and b.kind in ("turn", "enter_door") and time.monotonic() - self._since > 0.2
            if done and not getattr(self, "_turned", None) == b.behavior_id:
                self.theta += b.angle
                self._turned = b.behavior_id
            self.odom.put(Odometry(distance=self.distance, theta=self.theta))
            if b is not None:
                self.servo.put(ServoState(behavior_id=b.behavior_id, kind=b.kind, done=done))
            img[:] = int(self.distance * 100) % 255
            self.n = getattr(self, "n", 0) + 1
            self.thumb.put(Image.from_array(img.copy(), time.time_ns(), self.n))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.node.close()


def _teach_args(*argv):
    from vnav.tools import teach

    p = argparse.ArgumentParser()
    teach.add_arguments(p)
    return teach, p.parse_args(list(argv))


def test_teach_honours_a_door_node(tmp_path, capsys):
    """Before: vnav teach turned only at turn nodes; at a door it drove on into the wall. Now it asks the
    servo to enter the door (its angle) and waits for it to be done before teaching the next link."""
    (tmp_path / "map.json").write_text(json.dumps(DOOR_MAP))
    robot = FakeRobot("memory/teach-door")
    try:
        teach, args = _teach_args(
            "--map", str(tmp_path), "--out", str(tmp_path / "run"), "--robot", "r", "--mode", "memory",
            "--connect", "memory/teach-door", "--timeout", "20",
        )  # fmt: skip
        assert teach.run(args) == 0
    finally:
        robot.close()
    kinds = [(k, round(math.degrees(a))) for k, a, _ in robot.asked]
    assert kinds == [("follow_corridor", 0), ("enter_door", 90), ("follow_corridor", 0), ("stop", 0)], kinds
    door_at = robot.asked[1][2]
    assert door_at >= 0.3 - 1e-9
    out = json.loads(capsys.readouterr().out)
    assert set(out["links"]) == {"A", "R"} and all(n > 0 for n in out["links"].values())


# ---------------------------------------------------------------------------------------------
# Teaching by driving: the pure part, then a scripted operator through the console's WebSocket.


def test_a_drive_gives_lengths_topology_measured_turns_and_back_links():
    import pytest

    from vnav.common.errors import VnavError
    from vnav.common.teach_drive import DriveTeach
    from vnav.common.topomap import parse_map

    t = DriveTeach(name="drv")
    img = np.zeros((48, 64), np.uint8)
    d, th = 0.0, 0.0

    def drive(metres, turn_deg=0.0):
        nonlocal d, th
        th += math.radians(turn_deg)  # a turn in place: the distance does not move
        t.on_frame(img, 0, d, th)
        for _ in range(int(metres / 0.1)):
            d += 0.1
            t.on_frame(img, 0, d, th)

    t.mark("s", "pass", 0, 0, d, th)
    drive(3.0)
    with pytest.raises(VnavError, match="drive at least 0.5 m"):
        t.mark("x", "pass", 0, 0, d - 2.8, th)
    t.mark("c", "turn", 0, 0, d, th)  # the angle: measured
    drive(2.0, turn_deg=-88)
    t.mark("e", "enter_door", 0, 0, d, th)
    drive(1.0, turn_deg=180)  # turned back at e: the way back along c-e
    t.mark("c", "pass", 0, 0, d, th)
    doc, links = t.build()
    topo = parse_map(doc)
    assert topo.tour == ["s", "c", "e", "c"] and topo.start == "s"
    assert {n: round(lk.length_m, 2) for n, lk in topo.links.items()} == {"s-c": 3.0, "c-e": 2.0, "e-c": 1.0}
    assert topo.nodes["c"].action.kind == "turn" and math.degrees(topo.nodes["c"].action.angle) == -88
    assert topo.nodes["e"].action.kind == "enter_door" and math.degrees(topo.nodes["e"].action.angle) == 180
    assert topo.links["e-c"].back_of == "c-e"
    assert [lk.name for lk in links] == ["s-c", "c-e", "e-c"]
    assert all(abs(len(lk.images) - 10 * lk.length_m) <= 1 for lk in links)  # the frames driven, not the turns
    assert links[0].positions[0] > 0 and abs(links[0].positions[-1] - 3.0) < 1e-6
    # links taught later are added to the map: the drive starts at one of its nodes
    more = DriveTeach(topo)
    with pytest.raises(VnavError, match="starts at one of its nodes"):
        more.mark("zz", "pass", 0, 0, 0, 0)
    more.mark("e", "pass", 0, 0, 0.0, 0.0)
    more.on_frame(img, 0, 0.5, 0.0)
    more.on_frame(img, 0, 1.0, 0.0)
    more.mark("f", "stop", 0, 0, 1.0, 0.0)
    doc2, new = more.build()
    assert set(parse_map(doc2).links) == {"s-c", "c-e", "e-c", "e-f"} and [lk.name for lk in new] == ["e-f"]
    assert doc2["tour"] == topo.tour


def test_teleop_keys_drive_only_while_held():
    from vnav.tools.teleop import KeyDriver

    k = KeyDriver(speed=0.3, omega=0.6, hold_s=0.6)
    assert k.command(0.0) is None
    k.key("w", 0.0)
    assert k.command(0.1) == (0.3, 0.0) and k.command(0.59) == (0.3, 0.0)
    assert k.command(0.61) is None  # not repeated: the command stops, the base's deadman does the rest
    k.key("\x1b[D", 1.0)
    assert k.command(1.1) == (0.0, 0.6)
    k.key(" ", 1.2)
    assert k.command(1.21) is None
    k.key("x", 2.0)
    assert k.quit


def test_a_scripted_operator_teaches_by_driving_through_the_console_and_vnav_mission_repeats_it(tmp_path, bus):
    """The operator drives the simulated floor through the console's command socket (keys held: drive
    commands every 0.1 s), 3.5 s (1.7 m) between marks, three nodes; teach --drive writes the map and its
    references; the demo's processes then repeat it with vnav mission (tour) and it succeeds."""
    import pytest
    from websockets.sync.client import connect

    from vnav.common.world import floor_path
    from vnav.tools import procs
    from vnav.tools.demo import Demo, DemoOptions

    taught = tmp_path / "taught"
    secret = tmp_path / "operator.password"
    secret.write_text("operator-test-credential\n")
    port = procs.free_port()
    pty = tmp_path / "labmate"
    sim = bus.spawn("run", "sim", "--clock", "realtime", "--pty", str(pty), "--floor", str(floor_path("office")))
    base = bus.spawn("run", "base", "--port", str(pty))
    console = bus.spawn(
        "run", "console", "--port", str(port), "--operator-password-file", str(secret), "--max-teleop-speed", "0.5"
    )
    teach = bus.spawn("teach", "--drive", "--out", str(taught), "--floor", "office", "--timeout", "120")
    try:
        ws = None
        end = time.monotonic() + 30
        while ws is None and time.monotonic() < end:
            try:
                ws = connect(f"ws://127.0.0.1:{port}/ws/command", open_timeout=2).__enter__()
            except OSError:
                time.sleep(0.2)
        assert ws is not None, console.log()
        ws.send(json.dumps({"auth": "operator-test-credential"}))
        assert json.loads(ws.recv(timeout=5))["operator"]
        n = [0]

        def ask(**cmd):
            n[0] += 1
            ws.send(json.dumps({"id": n[0], **cmd}))
            return json.loads(ws.recv(timeout=10))

        def drive(seconds, v=0.5):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                r = ask(cmd="drive", v=v, omega=0.0)
                assert r["ok"], r
                time.sleep(0.1)

        end = time.monotonic() + 30
        while not ((r := ask(cmd="teach", action="status"))["ok"] and r["teach"]["odometry"]):
            assert time.monotonic() < end, (r, teach.log(), base.log())
            time.sleep(0.3)  # the teach run and the base come up
        assert r["ok"], (r, teach.log())
        assert ask(cmd="teach", action="finish")["error"].startswith("a teach by driving needs at least two nodes")
        assert ask(cmd="teach", action="node", node="start", kind="pass")["ok"]
        drive(3.5)
        r = ask(cmd="teach", action="node", node="mid", kind="pass")
        assert r["ok"] and r["teach"]["nodes"] == ["start", "mid"], r
        drive(3.5)
        assert ask(cmd="teach", action="node", node="far", kind="stop")["ok"]
        r = ask(cmd="teach", action="finish")
        assert r["ok"] and len(r["teach"]["links"]) == 2, r
        ws.close()
        assert teach.popen.wait(60) == 0, teach.log()
    finally:
        for p in (teach, console, base, sim):
            p.stop()
    doc = json.loads((taught / "map.json").read_text())
    lengths = [lk["length_m"] for lk in doc["links"]]
    assert doc["tour"] == ["start", "mid", "far"] and all(1.3 < x < 1.9 for x in lengths), doc
    assert (taught / "refs" / "index.json").exists()
    views = {v.node: v for v in load_node_views(taught)}  # issue 14: each node's own views, beside the map
    assert set(views) == {"start", "mid", "far"} and views["mid"].sides.count("before") >= 5, views
    demo = Demo(DemoOptions(out=tmp_path / "repeat", map=taught, record=False, report=False, timeout_s=90), quiet=True)
    demo.start()
    try:
        demo.wait_ready(60.0)
        ok = demo.run_tour()
        st = demo.mission.latest()
    finally:
        demo.stop()
    if not ok:
        pytest.fail(f"the taught map was not repeated: {st}\n" + "\n".join(demo.mission.events()[-15:]))
    assert st.nodes_visited == ["start", "mid", "far"]
