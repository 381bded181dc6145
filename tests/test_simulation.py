"""The simulator's step (common/simulation.py) frame by frame, without a bus: the test stands in for the
driver by writing Labmate frames into the real pseudo-terminal, and for the servo by calling on_command."""

from __future__ import annotations

import os
import time

import pytest

from vnav.common import labmate as lm
from vnav.common.camera_model import CameraModel
from vnav.common.errors import VnavError
from vnav.common.messages import VelocityCommand
from vnav.common.render import Renderer, RenderSettings
from vnav.common.ros2_emulator import Ros2BaseConfig, Ros2SimBase
from vnav.common.sim_base import SimBase
from vnav.common.simulation import SIM_EPOCH_NS, SimClock, Simulation, start_pose
from vnav.common.world import default_floor


@pytest.fixture
def make_sim(tmp_path):
    made = []

    def make(**clock):
        floor = default_floor()
        base = SimBase(tmp_path / f"labmate{len(made)}", start_pose(floor), floor.walls, seed=1)
        renderer = Renderer(floor, CameraModel(width=64, height=48), RenderSettings(seed=1))
        sim = Simulation(floor, renderer, base, SimClock(**clock), thumb_size=(16, 12))
        made.append(sim)
        return sim

    yield make
    for sim in made:
        sim.close()


def driver_writes(sim: Simulation, data: bytes) -> None:
    """Bytes from the driver's side of the line (the pty's slave), as the base driver writes them."""
    os.write(sim.base.port.slave, data)


def step_until(sim: Simulation, what, steps: int = 400):
    """Step (waiting on the line as the process does) until ``what(out)``; that step's output."""
    for _ in range(steps):
        out = sim.step(time.monotonic())
        if what(out):
            return out
        sim.wait()
    raise AssertionError("the step never came")


def test_lockstep_waits_for_the_link_then_moves_only_on_the_answered_command(make_sim):
    sim = make_sim(step_timeout_s=0.05, link_wait_s=5.0, max_frames=3)
    first = sim.step(time.monotonic())
    assert not first.frame_due and first.pose is not None  # before a driver: the start pose, frame_seq 0
    assert first.pose.frame_seq == 0 and first.pose.stamp_ns == SIM_EPOCH_NS
    driver_writes(sim, lm.sync(0) + lm.sync(1) + lm.sync(2) + lm.simple(lm.OPEN) + lm.enable(True))
    step_until(sim, lambda out: out.frame_due)
    frame = sim.render()
    assert frame.pose.frame_seq == 1 and frame.image.stamp_ns == SIM_EPOCH_NS  # frame N is seq N
    assert (frame.image.width, frame.image.height, frame.thumb.width, frame.thumb.height) == (64, 48, 16, 12)
    x0 = sim.base.robot.true.x
    # frame 1 answered: on the bus (which frame) and on the serial line (the motion)
    sim.on_command(VelocityCommand(v=0.4, omega=0.0, source="test", image_seq=1))
    driver_writes(sim, lm.velocity(0.4, 0.0))
    assert step_until(sim, lambda out: out.health_due)
    assert sim.t == pytest.approx(1 / 15) and sim.waits_timed_out == 0
    assert sim.base.robot.true.x > x0
    # frame 2 is not answered: after step_timeout_s simulated time moves on anyway, counted
    step_until(sim, lambda out: out.frame_due)
    assert sim.render().pose.frame_seq == 2
    step_until(sim, lambda out: out.health_due)
    assert sim.waits_timed_out == 1 and sim.t == pytest.approx(2 / 15)
    assert sim.health()[0] == "ok" and "frames=2" in sim.health()[1]
    step_until(sim, lambda out: out.frame_due)
    sim.render()
    assert not sim.done  # the last frame's period is simulated before the run ends
    step_until(sim, lambda out: out.health_due)
    assert sim.done and sim.frames == 3


def test_lockstep_without_a_driver_starts_after_the_link_wait(make_sim):
    sim = make_sim(step_timeout_s=0.01, link_wait_s=0.1)
    out = step_until(sim, lambda out: out.frame_due)
    assert sim.base.emulator.state != "open" and sim.frames == 0
    assert not out.reopened


def test_realtime_frames_come_at_the_frame_rate(make_sim):
    sim = make_sim(mode="realtime", fps=20.0, max_frames=4)
    assert sim.step(100.0).frame_due  # the first step's frame is due at once
    sim.render()
    assert not sim.step(100.01).frame_due
    assert sim.step(100.05).frame_due and sim.t == pytest.approx(0.05)
    sim.request_reopen()
    assert sim.step(100.06).reopened  # a new pty behind the same link
    assert os.readlink(sim.base.port.link) == sim.base.port.name
    assert sim.link_line(reopened=True) == f"labmate port: {sim.base.port.link} -> {sim.base.port.name} (reopened)"
    ros = Simulation(sim.floor, sim.renderer, Ros2SimBase(Ros2BaseConfig()), SimClock())
    assert ros.link_line() == "ros2 cmd_vel: cmd_vel -> cmd_vel"  # the key the ROS 2 base hears its Twists on


def test_bad_clock_and_start_pose_are_one_line_errors():
    with pytest.raises(VnavError, match="--fps"):
        SimClock(fps=0)
    with pytest.raises(VnavError, match="in a wall"):
        start_pose(default_floor(), offset=0.9)
