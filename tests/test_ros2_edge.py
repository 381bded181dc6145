"""The ROS 2 edge: CDR and key layouts (common/ros2.py), its safety rules step by step (common/ros2_edge.py),
and the real process (``vnav run ros2``) against the emulated ROS 2 base (common/ros2_emulator.py) over a
real Zenoh router on loopback: velocity round trip, odometry in, image in, deadman, e-stop, shutdown, the
edge killed, and rmw_zenoh's keys and attachment."""

from __future__ import annotations

import math
import signal
import struct
import threading
import time

import numpy as np
import pytest

from tests.conftest import Bus, wait_for
from vnav.common import ros2, topics
from vnav.common.camera_sources import to_gray
from vnav.common.errors import VnavError
from vnav.common.messages import EStop, VelocityCommand
from vnav.common.ros2_edge import EdgeConfig, EdgeLoop, FrameConfig, Ros2Edge
from vnav.common.ros2_emulator import Ros2BaseConfig, Ros2SimBase
from vnav.common.sim_base import run_base_realtime

# -- CDR and keys ---------------------------------------------------------------------------------


def test_cdr_round_trips_with_the_encapsulation_header():
    t = ros2.twist(0.35, -0.2)
    assert t[:4] == b"\x00\x01\x00\x00" and len(t) == 4 + 48  # CDR little endian, two Vector3 of float64
    assert struct.unpack_from("<d", t, 4)[0] == 0.35 and struct.unpack_from("<d", t, 4 + 40)[0] == -0.2
    assert ros2.read_twist(t) == (0.35, -0.2)
    o = ros2.read_odometry(ros2.odometry(1.5, -2.0, 3.0, 0.4, -0.1, 1_234_567_890_123))
    assert (o.x, o.y, o.v, o.omega, o.stamp_ns) == (1.5, -2.0, 0.4, -0.1, 1_234_567_890_123)
    assert math.isclose(o.yaw, 3.0, abs_tol=1e-12)
    img = np.random.default_rng(0).integers(0, 255, (144, 192), dtype=np.uint8)
    gray, stamp = ros2.read_image(ros2.image(img, 77))
    assert stamp == 77 and np.array_equal(gray, img)
    gray, _ = ros2.read_compressed_image(ros2.compressed_image(img, 5, quality=100))
    assert gray.shape == img.shape and np.abs(gray.astype(int) - img).mean() < 8


def test_colour_and_padded_rows_are_read_as_grey():
    ts = ros2.typestore()
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[..., 0] = 255  # red
    step = 6 * 3 + 2  # two bytes of row padding
    data = np.zeros((4, step), np.uint8)
    data[:, :18] = rgb.reshape(4, 18)
    hdr = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="")
    msg = ts.types[ros2.IMAGE](
        header=hdr, height=4, width=6, encoding="rgb8", is_bigendian=0, step=step, data=data.reshape(-1)
    )
    gray, stamp = ros2.read_image(ros2.encode(msg, ros2.IMAGE))
    assert gray.shape == (4, 6) and stamp == 1_000_000_002 and abs(int(gray[0, 0]) - 76) <= 1  # 0.299 * 255


def test_bad_payloads_are_errors_never_crashes():
    good = ros2.odometry(0, 0, 0, 0, 0, 1)
    for bad in (b"", b"\x00", good[:20], b"\x00\x01\x00\x00" + b"\xff" * 9, b"garbage!" * 10):
        with pytest.raises(ros2.Ros2Error):
            ros2.read_odometry(bad)
    with pytest.raises(ros2.Ros2Error):
        ros2.read_twist(ros2.twist(float("nan"), 0.0))
    with pytest.raises(ros2.Ros2Error, match="bytes"):  # the data does not fill height x step
        ts = ros2.typestore()
        hdr = ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
        )
        m = ts.types[ros2.IMAGE](header=hdr, height=100, width=100, encoding="mono8", is_bigendian=0, step=100,
                                 data=np.zeros(10, np.uint8))  # fmt: skip
        ros2.read_image(ros2.encode(m, ros2.IMAGE))


def test_key_layouts():
    assert ros2.Layout().key("cmd_vel", ros2.TWIST) == "cmd_vel"  # zenoh-bridge-ros2dds: no leading slash
    assert ros2.Layout(namespace="/bot1").key("/cmd_vel", ros2.TWIST) == "bot1/cmd_vel"  # namespace prefixed
    rmw = ros2.Layout("rmw_zenoh", namespace="/bot1", domain_id=3)
    # the type hashes REP-2011 gives, as rmw_zenoh's own talker and Twist users put them on their keys
    assert ros2.typestore().hash_rihs01("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert rmw.key("cmd_vel", ros2.TWIST) == (
        "3/bot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    )
    assert rmw.subscription("odom", ros2.ODOMETRY) == "3/bot1/odom/nav_msgs::msg::dds_::Odometry_/*"
    a = ros2.attachment(7, 1_700_000_000_000_000_000, bytes(range(16)))
    assert len(a) == 33 and a[16] == 16 and ros2.read_attachment(a) == (7, 1_700_000_000_000_000_000, bytes(range(16)))
    tokens = ros2.liveliness_tokens(rmw, "abc", "vnav_edge", {"cmd_vel": ros2.TWIST}, {})
    assert tokens[0] == "@ros2_lv/3/abc/0/0/NN/%/%bot1/vnav_edge"
    assert tokens[1].startswith(
        "@ros2_lv/3/abc/0/1/MP/%/%bot1/vnav_edge/%bot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
    )
    for bad in (
        lambda: ros2.Layout("dds"),
        lambda: ros2.Layout(namespace="/a b"),
        lambda: ros2.Layout(distro="rolling"),
    ):
        with pytest.raises(VnavError):
            bad()


# -- the edge's rules, step by step -----------------------------------------------------------------


def _edge():
    e = Ros2Edge(EdgeConfig())
    e.odometry(ros2.odometry(0, 0, 0, 0, 0, 1), 0.0, 1)
    return e


def _feed_odom(e, now):
    e.odometry(ros2.odometry(0, 0, 0, 0, 0, 1), now, 1)


def test_deadman_zero_at_once_then_repeated_then_silence():
    e = _edge()
    assert e.step(0.0).twist == (0.0, 0.0)  # the start is a stop: zero at once
    e.command(VelocityCommand(v=0.3, omega=0.1, ttl_s=1.0), 0.0)
    assert e.step(0.01).twist == (0.3, 0.1)
    _feed_odom(e, 0.25)
    assert e.step(0.035).twist is None and e.step(0.065).twist == (0.3, 0.1)  # repeated at 20 Hz
    assert e.step(0.29).twist == (0.3, 0.1)
    assert e.step(0.31).twist == (0.0, 0.0)  # 0.3 s without a command (its ttl is longer): zero at once
    sent = [e.step(0.31 + 0.01 * i).twist for i in range(1, 150)]
    zeros = [i for i, t in enumerate(sent, 1) if t is not None]
    assert all(sent[i - 1] == (0.0, 0.0) for i in zeros)
    assert 0.9 <= 0.01 * zeros[-1] <= 1.0 and 17 <= len(zeros) <= 21  # zero at 20 Hz for 1 s, then quiet


def test_a_short_ttl_and_stale_odometry_stop_it():
    e = _edge()
    e.command(VelocityCommand(v=0.3, ttl_s=0.1), 0.0)
    assert e.step(0.0).twist == (0.3, 0.0)
    assert e.step(0.11).twist == (0.0, 0.0)  # the command's own ttl
    e.command(VelocityCommand(v=0.3, ttl_s=0.3), 0.4)
    assert e.step(0.4).twist == (0.3, 0.0)
    assert e.step(0.51).twist == (0.0, 0.0)  # odometry last at 0.0: older than 0.5 s, the base is not watched
    assert e.wanted(0.51)[2] == "odometry stale"
    fresh = Ros2Edge(EdgeConfig())
    fresh.command(VelocityCommand(v=0.3), 0.0)
    assert fresh.step(0.0).twist == (0.0, 0.0) and fresh.health[0] == "degraded"  # never any odometry: never moves


def test_estop_holds_zero_until_release_and_a_new_command():
    e = _edge()
    e.command(VelocityCommand(v=0.3, ttl_s=5.0), 0.0)
    assert e.step(0.0).twist == (0.3, 0.0)
    e.estop(EStop(engaged=True, source="test"), 0.05)
    assert e.step(0.05).twist == (0.0, 0.0)
    for i in range(1, 60):  # zero without end while engaged, whatever is commanded
        now = 0.05 + 0.05 * i
        _feed_odom(e, now)
        e.command(VelocityCommand(v=0.5, ttl_s=5.0), now)
        out = e.step(now)
        assert out.twist in (None, (0.0, 0.0))
    assert e.sent > 50
    e.estop(EStop(engaged=False, source="test"), 3.1)
    _feed_odom(e, 3.1)
    assert e.wanted(3.1)[2] == "deadman"  # the command from before the release never moves the base
    e.command(VelocityCommand(v=0.2, ttl_s=5.0), 3.2)
    assert e.step(3.2).twist == (0.2, 0.0)


def test_commands_are_capped_on_the_same_arc():
    e = Ros2Edge(EdgeConfig(max_speed=0.5, max_omega=1.0))
    _feed_odom(e, 0.0)
    e.command(VelocityCommand(v=1.0, omega=0.5), 0.0)
    assert e.step(0.0).twist == (0.5, 0.25)


def test_odometry_is_in_the_start_frame_unwrapped():
    e = Ros2Edge(EdgeConfig())
    start = (10.0, 5.0, math.pi - 0.1)
    e.odometry(ros2.odometry(*start, 0, 0, 1), 0.0, 1)
    # 1 m forward along the start heading, having turned 0.2 rad left (across +-pi)
    x, y = start[0] + math.cos(start[2]), start[1] + math.sin(start[2])
    o = e.odometry(ros2.odometry(x, y, -math.pi + 0.1, 0.3, 0.2, 2), 0.1, 2)
    assert math.isclose(o.x, 1.0, abs_tol=1e-9) and abs(o.y) < 1e-9
    assert math.isclose(o.theta, 0.2, abs_tol=1e-9) and math.isclose(o.distance, 1.0, abs_tol=1e-9)


def test_the_loop_step_turns_queued_samples_into_odometry_frames_and_twists():
    loop = EdgeLoop(Ros2Edge(EdgeConfig()), FrameConfig(96, 72, 32, 24, camera_id="front"))
    for i in range(3):  # every odometry sample, in order, with its own stamp
        loop.on_odometry(ros2.odometry(0.1 * i, 0, 0, 0.2, 0, 1000 + i), "odom")
    loop.on_odometry(b"\x00\x01\x00\x00junk", "odom")  # a bad one is named, the rest go on
    old = np.zeros((144, 192), np.uint8)
    img = (np.add.outer(np.arange(144), np.arange(192)) % 256).astype(np.uint8)
    loop.on_image(ros2.image(old, 5), "camera/image_raw")
    loop.on_image(ros2.image(img, 0), "camera/image_raw")  # newest only; no stamp: the wall clock's
    assert loop.edge.wake.is_set() and loop.frame_waiting
    out = loop.step(0.0, 777)
    assert [o.stamp_ns for o in out.odometry] == [1000, 1001, 1002]
    assert out.odometry[-1].x == pytest.approx(0.2) and out.odometry[-1].distance == pytest.approx(0.2)
    assert [k for k, _why in out.invalid] == ["odom"] and loop.edge.odom_bad == 1
    image, thumb = out.frame
    assert (image.width, image.height, thumb.width, thumb.height) == (96, 72, 32, 24)
    assert image.stamp_ns == thumb.stamp_ns == 777 and image.camera_id == "front"
    assert np.array_equal(image.array(), to_gray(img, 96, 72))
    assert out.twist == (0.0, 0.0) and out.status.state == "ok"  # the start is a stop; the base is heard
    loop.edge.command(VelocityCommand(v=0.3, ttl_s=1.0), 0.01)
    out = loop.step(0.01, 778)
    assert out.twist == (0.3, 0.0) and out.frame is None and out.odometry == [] and not loop.frame_waiting
    loop.on_image(b"\x00\x01\x00\x00junk", "camera/image_raw")
    out = loop.step(0.02, 779)
    assert out.frame is None and [k for k, _ in out.invalid] == ["camera/image_raw"]
    jpeg = EdgeLoop(Ros2Edge(EdgeConfig()), FrameConfig(compressed=True))
    jpeg.on_image(ros2.compressed_image(img, 9, quality=100), "camera/image_raw/compressed")
    image, thumb = jpeg.step(0.0, 1).frame
    assert image.stamp_ns == 9 and np.abs(image.array().astype(int) - img).mean() < 8
    assert jpeg.frames.ros_type == ros2.COMPRESSED_IMAGE
    with pytest.raises(VnavError, match="at least 8x8"):
        FrameConfig(4, 4)


# -- the real process against the emulated ROS 2 base -----------------------------------------------


class Emulated:
    """The emulated ROS 2 base on a test node of the private bus, on wall time in a thread; it records
    every Twist it hears (and its attachment)."""

    def __init__(self, bus: Bus, layout: ros2.Layout, cmd_timeout_s: float = 0.5):
        self.node = bus.node("rosbase")
        self.base = Ros2SimBase(Ros2BaseConfig(layout, cmd_timeout_s=cmd_timeout_s))
        self.base.attach(self.node)
        self.twists: list[tuple[float, tuple[float, float], bytes | None]] = []
        key = layout.key("cmd_vel", ros2.TWIST)

        def heard(sample):
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            self.twists.append((time.monotonic(), ros2.read_twist(sample.payload.to_bytes()), att))

        self.node._subs.append(self.node.session.declare_subscriber(key, heard))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=run_base_realtime, args=(self.base, self.stop), daemon=True)
        self.thread.start()

    def pause(self):
        """The base stops publishing odometry (and moving): a base whose driver hung."""
        self.stop.set()
        self.thread.join(2)

    def resume(self):
        self.stop = threading.Event()
        self.thread = threading.Thread(target=run_base_realtime, args=(self.base, self.stop), daemon=True)
        self.thread.start()

    def since(self, t: float):
        return [tw for (ti, tw, _a) in list(self.twists) if ti >= t]

    def close(self):
        self.stop.set()
        self.thread.join(2)


def _edge_proc(bus, *extra):
    return bus.spawn("run", "ros2", "--deadman", "0.3", "--zero-repeat", "0.5", *extra)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    bus = Bus(tmp_path_factory.mktemp("ros2"))
    emu = Emulated(bus, ros2.Layout())
    edge = _edge_proc(bus)
    node = bus.node()
    rings = {t: node.latest(t) for t in (topics.ODOM, topics.CAMERA_IMAGE, topics.CAMERA_THUMB, topics.BASE_STATUS)}
    assert wait_for(lambda: emu.twists, 15), "the edge never said anything on cmd_vel:\n" + edge.log()
    yield bus, emu, edge, node, node.publisher(topics.CMD_VEL), rings
    emu.close()
    bus.close()


def _drive(pub, v, w, seconds, ttl=0.3):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pub.put(VelocityCommand(v=v, omega=w, ttl_s=ttl))
        time.sleep(1 / 15)


@pytest.mark.integration
def test_velocity_round_trip_and_odometry_in(rig):
    bus, emu, edge, node, pub, rings = rig
    assert emu.twists[0][1] == (0.0, 0.0), "the edge starts by holding the base still"
    assert wait_for(lambda: rings[topics.ODOM].peek(), 5), "no odometry came through"
    t0 = time.monotonic()
    _drive(pub, 0.3, 0.2, 1.0)
    heard = emu.since(t0)
    assert (0.3, 0.2) in heard, f"the command never reached the base: {heard[-5:]}"
    assert emu.base.emulator.cmd == (0.3, 0.2)
    time.sleep(0.15)
    o = rings[topics.ODOM].peek()
    with emu.base.lock:
        truth = emu.base.robot.odom.x, emu.base.robot.odom.y, emu.base.robot.odom.theta
    assert o.distance > 0.15 and math.hypot(o.x - truth[0], o.y - truth[1]) < 0.05 and abs(o.theta - truth[2]) < 0.05
    st = rings[topics.BASE_STATUS].peek()
    assert st.state == "ok" and st.port == "cmd_vel" and st.frames_ok > 10


@pytest.mark.integration
def test_image_in(rig):
    bus, emu, edge, node, pub, rings = rig
    img = (np.add.outer(np.arange(144), np.arange(192)) % 256).astype(np.uint8)
    emu.base.publish_frame(img, 1_500_000_000)
    got = wait_for(lambda: (m := rings[topics.CAMERA_IMAGE].take()) is not None and m, 5)
    assert got and got.stamp_ns == 1_500_000_000 and np.array_equal(got.array(), img)
    thumb = wait_for(lambda: rings[topics.CAMERA_THUMB].peek(), 2)
    assert thumb.seq == got.seq and (thumb.width, thumb.height) == (64, 48)
    health = node.latest(topics.HEALTH.at("ros2"))
    emu.node.session.put("camera/image_raw", b"\x00\x01\x00\x00junk")  # counted in health, dropped
    emu.node.session.put("odom", ros2.odometry(0, 0, 0, 0, 0, 1)[:30])  # a truncated Odometry
    seen = wait_for(lambda: (h := health.peek()) and {"camera/image_raw", "odom"} <= set(h.invalid_by_key) and h, 4)
    assert seen and edge.alive(), "garbage is counted per key and the edge stays up"


@pytest.mark.integration
def test_deadman_and_estop(rig):
    bus, emu, edge, node, pub, rings = rig
    _drive(pub, 0.3, 0.0, 0.5)
    t_last = time.monotonic()
    assert wait_for(lambda: emu.since(t_last) and emu.since(t_last)[-1] == (0.0, 0.0), 1.0)
    zero_at = next(t for (t, tw, _a) in emu.twists if t >= t_last and tw == (0.0, 0.0))
    assert zero_at - t_last < 0.3 + 0.1, f"zero {zero_at - t_last:.3f} s after the last command"
    time.sleep(0.8)
    repeated = [tw for tw in emu.since(t_last) if tw == (0.0, 0.0)]
    assert 7 <= len(repeated) <= 13, f"zero repeated at 20 Hz for --zero-repeat 0.5 s: {len(repeated)}"
    assert not emu.since(time.monotonic() - 0.2), "then cmd_vel is left quiet"
    estop = node.publisher(topics.ESTOP)
    _drive(pub, 0.3, 0.0, 0.3, ttl=1.0)
    estop.put(EStop(engaged=True, source="test"))
    t_engage = time.monotonic()
    _drive(pub, 0.4, 0.0, 0.7, ttl=1.0)  # commands keep coming: ignored while engaged
    during = emu.since(t_engage + 0.1)
    assert during and all(tw == (0.0, 0.0) for tw in during) and len(during) >= 10  # zero at 20 Hz, no end
    assert rings[topics.BASE_STATUS].peek().state == "stopped"
    estop.put(EStop(engaged=False, source="test"))
    time.sleep(0.2)
    t_rel = time.monotonic()
    _drive(pub, 0.25, 0.0, 0.4)
    assert (0.25, 0.0) in emu.since(t_rel), "a fresh command after the release moves the base again"


@pytest.mark.integration
def test_stale_odometry_stops_motion(rig):
    bus, emu, edge, node, pub, rings = rig
    _drive(pub, 0.3, 0.0, 0.3)
    emu.pause()
    t = time.monotonic()
    _drive(pub, 0.3, 0.0, 1.0)  # commands keep coming, odometry does not
    motion = [ti - t for (ti, tw, _a) in list(emu.twists) if ti > t and tw != (0.0, 0.0)]
    assert not motion or max(motion) < 0.5 + 0.1, f"motion forwarded {max(motion):.2f} s after the last odometry"
    assert (0.0, 0.0) in emu.since(t) and rings[topics.BASE_STATUS].peek().state == "disconnected"
    emu.resume()
    assert wait_for(lambda: rings[topics.BASE_STATUS].peek().state == "ok", 3)
    t = time.monotonic()
    _drive(pub, 0.2, 0.0, 0.4)
    assert (0.2, 0.0) in emu.since(t), "fresh odometry: the base is driven again"


@pytest.mark.integration
def test_shutdown_sends_zero_and_a_killed_edge_is_stopped_by_the_base_timeout(rig):
    bus, emu, edge, node, pub, rings = rig
    _drive(pub, 0.3, 0.0, 0.4)
    t = time.monotonic()
    edge.stop()  # SIGTERM: the edge's last words are zero
    assert emu.since(t) and emu.since(t)[-1] == (0.0, 0.0)
    edge2 = _edge_proc(bus)
    assert wait_for(lambda: "cmd_vel on" in edge2.log(), 10)
    _drive(pub, 0.3, 0.0, 0.6)
    assert emu.base.emulator.target == (0.3, 0.0)
    edge2.popen.send_signal(signal.SIGKILL)
    t_kill = time.monotonic()
    assert wait_for(lambda: emu.base.emulator.target == (0.0, 0.0), 1.5)
    assert time.monotonic() - t_kill < 0.5 + 0.3, "the base's own cmd_vel timeout (0.5 s) stops it"
    edge2.popen.wait(5)


@pytest.mark.integration
def test_rmw_zenoh_layout_keys_and_attachment(tmp_path):
    bus = Bus(tmp_path)
    layout = ros2.Layout("rmw_zenoh", namespace="/bot1", domain_id=7)
    emu = Emulated(bus, layout)
    try:
        edge = _edge_proc(bus, "--layout", "rmw_zenoh", "--namespace", "/bot1", "--domain-id", "7", "--image", "")
        assert wait_for(lambda: emu.twists, 15), edge.log()
        node = bus.node()
        odom = node.latest(topics.ODOM)
        assert wait_for(lambda: odom.peek(), 5), "odometry on 7/bot1/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_..."
        _drive(node.publisher(topics.CMD_VEL), 0.2, 0.0, 0.5)
        atts = [a for (_t, _tw, a) in emu.twists]
        seqs = [ros2.read_attachment(a)[0] for a in atts]
        assert seqs == list(range(1, len(seqs) + 1)), "sequence numbers from 1, one per sample"
        gids = {ros2.read_attachment(a)[2] for a in atts}
        stamp = ros2.read_attachment(atts[-1])[1]
        assert len(gids) == 1 and abs(stamp - time.time_ns()) < 5e9
        tokens = [str(r.ok.key_expr) for r in node.session.liveliness().get("@ros2_lv/7/**", timeout=1.0) if r.ok]
        assert any("/NN/%/%bot1/vnav_edge" in k for k in tokens), tokens
        assert any("/MP/%/%bot1/vnav_edge/%bot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_" in k for k in tokens)
    finally:
        emu.close()
        bus.close()


def test_the_ros2_demo_runs_the_edge_instead_of_the_serial_driver(tmp_path):
    from vnav.tools.demo import Demo, DemoOptions, demo_processes

    assert "ros2" not in demo_processes() and "base" in demo_processes()
    procs = Demo(DemoOptions(out=tmp_path, ros2=True, ros2_layout="rmw_zenoh")).processes()
    assert "base" not in procs and procs["ros2"] == {"layout": "rmw_zenoh"}
    assert procs["sim"]["ros2"] is True and procs["sim"]["ros2_layout"] == "rmw_zenoh"


# -- the ROS 2 tour, small: the simulator's ROS 2 base driven through the edge ---------------------------


@pytest.mark.integration
def test_the_simulated_ros2_base_drives_a_corridor_through_the_edge(tmp_path):
    """What ``vnav demo --ros2`` runs, on two metres of corridor A: ``vnav run sim --ros2`` (lock-step, its
    ROS 2 base and camera speaking CDR on their own keys) and ``vnav run ros2``, the frames answered on vnav's
    bus as the servo answers them. The edge's frames drive the loop, its odometry reaches ``base/odom``, the
    true pose runs along the corridor, and when the commands stop the edge's deadman (not the base's own
    timeout) stops the base."""
    bus = Bus(tmp_path)
    try:
        node = bus.node("servo")
        odom, status = node.latest(topics.ODOM), node.latest(topics.BASE_STATUS)
        poses: list = []
        twists: list[tuple[float, tuple[float, float]]] = []  # what the base hears on its cmd_vel, and when
        node.subscribe(topics.SIM_POSE, lambda p: p.frame_seq and poses.append((time.monotonic(), p)))
        node._subs.append(  # the ROS 2 side's cmd_vel, as the emulated base hears it
            node.session.declare_subscriber(
                "cmd_vel", lambda s: twists.append((time.monotonic(), ros2.read_twist(s.payload.to_bytes())))
            )
        )
        driving, commands = threading.Event(), node.publisher(topics.CMD_VEL)
        driving.set()
        node.subscribe(  # frame N of the edge's camera/image answered with image_seq N, as the servo does
            topics.CAMERA_IMAGE,
            lambda img: driving.is_set() and commands.put(VelocityCommand(v=0.6, source="test", image_seq=img.seq)),
        )
        sim = bus.spawn("run", "sim", "--ros2", "--seed", "3", "--world-level", "plain", "--step-timeout", "0.1")
        edge = bus.spawn("run", "ros2")

        def two_metres_or_dead():
            return not (sim.alive() and edge.alive()) or (poses and poses[-1][1].x - poses[0][1].x >= 2.0)

        assert wait_for(two_metres_or_dead, 40) and sim.alive() and edge.alive(), sim.log() + edge.log()
        driving.clear()
        t_stop = time.monotonic()
        first = poses[0][1]
        assert first.corridor == "A" and poses[-1][1].frame_seq > 40, "frames through the edge, answered in lock-step"
        assert all(p.corridor == "A" and abs(p.lateral) < 0.1 for _t, p in poses), "along the corridor"
        assert wait_for(lambda: any(t > t_stop and tw == (0.0, 0.0) for t, tw in twists), 1.0), twists[-5:]
        zero_at = next(t for t, tw in twists if t > t_stop and tw == (0.0, 0.0))
        assert zero_at - t_stop < 0.3 + 0.15, f"the edge's deadman sent zero {zero_at - t_stop:.2f} s after"
        assert wait_for(lambda: (s := status.peek()) and s.deadman, 1.0), "base/status says the deadman stopped it"
        # at rest: the frames go on (each waits --step-timeout for a command that never comes), the pose does not
        # (from 0.6 m/s at the base's 3 m/s^2 the stop takes 0.2 s, 3 frames; the last 3 of 8 are well after)
        n = len(poses)
        assert wait_for(lambda: len(poses) >= n + 8, 5), sim.log()
        rest = [p for _t, p in poses[-3:]]
        assert max(abs(p.x - rest[-1].x) for p in rest) < 1e-4, "the base stopped"
        travelled = rest[-1].x - first.x
        o = odom.peek()
        assert o is not None and abs(o.distance - travelled) < 0.05 + 0.03 * travelled, (o, travelled)
        assert abs(o.x - travelled) < 0.05 + 0.03 * travelled and abs(o.y) < 0.1, "odometry in the start frame"
        for p in (sim, edge):  # a handler that raised on a Zenoh thread leaves the process up, and its traceback
            assert p.alive() and "Traceback" not in p.log(), p.log()
    finally:
        bus.close()
