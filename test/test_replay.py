"""``clutch_ros replay``: headless replay against controllers, and republishing through real ROS."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from clutch_ros.analysis.replay import replay_against
from clutch_ros.bag import BagReader, load_trace, write_trace
from clutch_ros.control import base
from clutch_ros.control.base import make_controller
from clutch_ros.control.supervisor import ControllerParams, Supervisor
from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample
from clutch_ros.core.trace import RunTrace
from clutch_ros.ros.replay import main as replay


class AffineController:
    """A test strategy with a known law: T_c = gain (w_e - w_c) + offset (after ``from_step``), T_e = r / 10."""

    name = "test_affine"

    def __init__(self, plant: DrivelineParams, *, gain: float = 0.2, offset: float = 0.0,
                 from_step: int = 0) -> None:
        self.gain, self.offset, self.from_step = gain, offset, from_step
        self.reset()

    def reset(self) -> None:
        self.steps = 0

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        pass

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        extra = self.offset if self.steps >= self.from_step else 0.0
        self.steps += 1
        return ControlOutput(Command(clutch_torque=self.gain * (y.engine_speed - y.clutch_speed) + extra,
                                     engine_torque=ref.r / 10.0), mode=0)


@pytest.fixture
def affine(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setitem(base.STRATEGIES, "test_affine", f"{__name__}:AffineController")
    return "test_affine"


def plant_run(n: int = 150) -> RunTrace:
    """States of a slipping launch (clutch well short of lock-up), no commands yet."""
    t = np.arange(n) * 0.01
    engine = np.full(n, 1800 * RPM) - 20.0 * t
    clutch = 60.0 * t
    return RunTrace(time=t, engine_speed=engine, clutch_speed=clutch, wheel_speed=clutch / 13.894,
                    engine_torque=np.full(n, 90.0), clutch_torque=40.0 + 10.0 * t, shaft_torque=300.0 * t,
                    reference=400.0 * t, reference_d1=np.full(n, 400.0), reference_d2=np.zeros(n),
                    reference_d3=np.zeros(n), engine_launch_speed=np.full(n, 1800 * RPM), pedal=np.full(n, 0.5),
                    vehicle_speed=0.5 * t, vehicle_accel=np.full(n, 0.5))


def with_commands(trace: RunTrace, strategy: str, **options: Any) -> RunTrace:
    """The trace with the commands ``strategy`` (behind the Supervisor) gives at each recorded state."""
    plant = DrivelineParams()
    supervisor = Supervisor(make_controller(strategy, plant, options), plant, ControllerParams())
    demand, request, mode = [], [], []
    for k in range(len(trace)):
        stamp = int(round(trace.time[k] * 1e9))
        y = Measurement(stamp, trace.engine_speed[k], trace.clutch_speed[k], trace.wheel_speed[k],
                        trace.engine_torque[k], trace.clutch_torque[k], trace.shaft_torque[k])
        ref = ReferenceSample(stamp, trace.reference[k], trace.reference_d1[k], trace.reference_d2[k],
                              trace.reference_d3[k], trace.engine_launch_speed[k], trace.pedal[k])
        out = supervisor.step(y, ref)
        demand.append(out.command.clutch_torque)
        request.append(out.command.engine_torque)
        mode.append(out.mode)
    fields = {name: getattr(trace, name) for name in trace.array_fields()}
    fields.update(clutch_demand=np.array(demand), engine_request=np.array(request),
                  controller_mode=np.array(mode), strategy=np.full(len(trace), strategy, dtype=object))
    return RunTrace(**fields)


@pytest.mark.parametrize("strategy", ["pi", "test_affine"])
def test_the_recording_controller_reproduces_its_commands_exactly(strategy: str, affine: str,
                                                                  tmp_path: Path) -> None:
    bag = write_trace(with_commands(plant_run(), strategy), tmp_path / strategy)
    comparison = replay_against(load_trace(bag), strategy)
    summary = comparison.summary()
    assert summary["steps"] == 150
    assert summary["first_difference"] is None
    assert summary["clutch_demand"]["max_abs_diff_Nm"] == 0.0
    assert summary["engine_request"]["max_abs_diff_Nm"] == 0.0
    assert summary["mode_mismatches"] == 0


def test_a_known_offset_is_found_from_its_first_step(affine: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_trace(with_commands(plant_run(), affine), tmp_path / "recorded")
    out_csv = tmp_path / "steps.csv"
    code = replay([str(bag), "--against", affine, "--options", '{"offset": 2.5, "from_step": 40}',
                   "--json", "--csv", str(out_csv), "--check"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 1  # --check: it differs
    clutch = summary["clutch_demand"]
    assert clutch["first_differing_step"] == 40 and clutch["differing_steps"] == 110
    assert clutch["max_abs_diff_Nm"] == pytest.approx(2.5, abs=1e-9)
    assert clutch["rms_diff_Nm"] == pytest.approx(2.5 * np.sqrt(110 / 150), rel=1e-9)
    assert summary["engine_request"]["differing_steps"] == 0
    assert summary["first_difference"]["time_s"] == pytest.approx(0.40)
    rows = list(csv.DictReader(out_csv.open()))
    assert len(rows) == 150
    assert float(rows[40]["diff_clutch_Nm"]) == pytest.approx(2.5, abs=1e-9)
    assert float(rows[39]["diff_clutch_Nm"]) == 0.0


def test_against_pi_on_an_affine_recording_differs(affine: str, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_trace(with_commands(plant_run(), affine), tmp_path / "recorded")
    assert replay([str(bag), "--against", "pi"]) == 0
    text = capsys.readouterr().out
    assert "first differing step 0 at t = 0.000 s" in text


def test_against_bad_inputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_trace(with_commands(plant_run(), "pi"), tmp_path / "recorded")
    assert replay([str(bag), "--against", "no_such"]) == 2
    assert "unknown strategy 'no_such'" in capsys.readouterr().err
    assert replay([str(bag), "--against", "pi", "--options", "[1]"]) == 2
    assert replay([str(tmp_path / "missing"), "--against", "pi"]) == 1
    assert "no bag at" in capsys.readouterr().err


def test_recorded_parameters_are_used(affine: str, tmp_path: Path) -> None:
    """A recorded lock band and clutch limit reach the replayed Supervisor."""
    trace = with_commands(plant_run(), affine)
    records = {"clutch_ros.run": {"parameters": {"/controller": {"clutch_torque_max": 30.0, "lock_band": 0.9,
                                                                  "use_sim_time": False}}}}
    bag = write_trace(trace, tmp_path / "limited", records=records)
    summary = replay_against(load_trace(bag), affine).summary()
    recorded = trace.clutch_demand
    expected = np.max(np.abs(np.minimum(recorded, 30.0) - recorded))
    assert summary["clutch_demand"]["max_abs_diff_Nm"] == pytest.approx(expected, rel=1e-12)
    assert expected > 1.0


# ------------------------------------------------------------------------ republishing (ROS)
@dataclasses.dataclass
class Received:
    stamps: list[int]
    arrival: list[float]
    values: list[float]


def listen(topics: dict[str, type], proc: subprocess.Popen[bytes], timeout: float,
           interrupt_when: Callable[[dict[str, Received]], bool] | None = None) -> dict[str, Received]:
    """What arrives on ``topics`` until ``proc`` ends; SIGINT to ``proc`` once ``interrupt_when`` holds."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    context = Context()
    rclpy.init(context=context, args=[])
    received = {name: Received([], [], []) for name in topics}
    try:
        node = rclpy.create_node("replay_listener", context=context)

        def callback(name: str):  # type: ignore[no-untyped-def]
            def on(msg: Any) -> None:
                stamp = msg.clock if hasattr(msg, "clock") else msg.header.stamp
                received[name].stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
                received[name].arrival.append(time.monotonic())
                received[name].values.append(float(msg.velocity[0]) if hasattr(msg, "velocity") else 0.0)
            return on

        for name, kind in topics.items():
            node.create_subscription(kind, name, callback(name),
                                     QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        interrupted = False
        while time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.02)
            if interrupt_when is not None and not interrupted and interrupt_when(received):
                os.kill(proc.pid, signal.SIGINT)
                interrupted = True
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    return received


def start_replay(tmp_path: Path, *args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "clutch_ros", "replay", *args],
                            stdout=open(tmp_path / "replay.log", "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True, env=os.environ.copy())


def end(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.ros
@pytest.mark.slow
def test_republish_with_rate_and_remap(tmp_path: Path) -> None:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    trace = with_commands(plant_run(n=200), "pi")
    bag = write_trace(trace, tmp_path / "recorded")  # log times = stamps: 2 s of recording
    proc = start_replay(tmp_path, str(bag), "--rate", "2", "--topics", "/driveline/joint_states", "/clock",
                        "--remap", "/driveline/joint_states:=/replayed/joint_states", "--wait-for-subscribers", "1")
    try:
        got = listen({"/replayed/joint_states": JointState, "/clock": Clock}, proc, timeout=30)
        assert proc.wait(timeout=10) == 0, (tmp_path / "replay.log").read_text()
    finally:
        end(proc)
    states = got["/replayed/joint_states"]
    expected = [int(round(t * 1e9)) for t in trace.time]
    assert states.stamps == expected
    np.testing.assert_allclose(states.values, trace.engine_speed, rtol=0, atol=0)
    assert got["/clock"].stamps == expected
    span = states.arrival[-1] - states.arrival[0]
    # recorded 1.99 s played at twice the speed: paced (not a burst) and faster than the recording; the
    # +/- 0.15 s timing target is checked by bench/timing.py
    assert 0.7 * 1.99 / 2 < span < 1.99 / 2 + 0.75, span


@pytest.mark.ros
@pytest.mark.slow
def test_clock_from_playback_time(tmp_path: Path) -> None:
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    trace = with_commands(plant_run(n=100), "pi")
    bag = write_trace(trace, tmp_path / "recorded", log_offset_ns=5_000_000_000)
    proc = start_replay(tmp_path, str(bag), "--clock", "50", "--topics", "/driveline/joint_states",
                        "--wait-for-subscribers", "1")
    try:
        got = listen({"/driveline/joint_states": JointState, "/clock": Clock}, proc, timeout=30)
        assert proc.wait(timeout=10) == 0, (tmp_path / "replay.log").read_text()
    finally:
        end(proc)
    clock = np.array(got["/clock"].stamps)
    assert len(got["/driveline/joint_states"].stamps) == 100
    assert clock.size >= 30  # about 50 Hz over the 0.99 s recording
    assert np.all(np.diff(clock) >= 0)
    assert clock[0] >= 5_000_000_000 and clock[-1] == 5_000_000_000 + 990_000_000


@pytest.mark.ros
@pytest.mark.slow
def test_stamp_timing_plays_a_fast_recording_at_simulation_speed(tmp_path: Path) -> None:
    """Stamps 10 ms apart received 1 ms apart (a lock-step run): --timing stamp spaces them by the stamps."""
    from sensor_msgs.msg import JointState

    from clutch_ros.bag import BagWriter
    from clutch_ros.bag.convert import encoder

    encode = encoder("sensor_msgs/msg/JointState")
    with BagWriter(tmp_path / "fast") as writer:
        writer.add_topic("/driveline/joint_states", "sensor_msgs/msg/JointState")
        writer.add_topic("/driver/pedal", "std_msgs/msg/Float64")
        for k in range(100):
            stamp = {"sec": 0, "nanosec": 10_000_000 * k}
            writer.write("/driveline/joint_states", encode({"header": {"stamp": stamp}, "name": ["engine"],
                                                            "velocity": [float(k)]}), log_time_ns=1_000_000 * k)
            writer.write("/driver/pedal", encoder("std_msgs/msg/Float64")({"data": 0.5}),
                         log_time_ns=1_000_000 * k + 1)
    proc = start_replay(tmp_path, str(tmp_path / "fast"), "--timing", "stamp", "--wait-for-subscribers", "1")
    try:
        got = listen({"/driveline/joint_states": JointState}, proc, timeout=30)
        assert proc.wait(timeout=10) == 0, (tmp_path / "replay.log").read_text()
    finally:
        end(proc)
    states = got["/driveline/joint_states"]
    assert states.values == [float(k) for k in range(100)]
    # spaced by the stamps (0.99 s), not by the 0.099 s of log time; bench/timing.py checks +/- 0.15 s
    span = states.arrival[-1] - states.arrival[0]
    assert 0.7 * 0.99 < span < 0.99 + 0.75, span


@pytest.mark.ros
@pytest.mark.slow
def test_loop_repeats_until_sigint(tmp_path: Path) -> None:
    from sensor_msgs.msg import JointState

    trace = with_commands(plant_run(n=50), "pi")
    bag = write_trace(trace, tmp_path / "recorded")  # 0.49 s of log time
    proc = start_replay(tmp_path, str(bag), "--loop", "--rate", "2", "--topics", "/driveline/joint_states",
                        "--wait-for-subscribers", "1")
    try:
        # SIGINT in the fourth pass: the loop has repeated until then and still runs
        got = listen({"/driveline/joint_states": JointState}, proc, timeout=60,
                     interrupt_when=lambda r: len(r["/driveline/joint_states"].stamps) > 3 * 50)
        assert proc.wait(timeout=10) == 0
    finally:
        end(proc)
    log = (tmp_path / "replay.log").read_text()
    assert "Traceback" not in log and "messages from" in log
    stamps = got["/driveline/joint_states"].stamps
    assert len(stamps) > 3 * 50  # several passes before SIGINT
    expected = [int(round(t * 1e9)) for t in trace.time]
    assert stamps[:100] == expected + expected  # each pass starts from the first sample again


def test_replay_refuses_unknown_topics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_trace(with_commands(plant_run(n=20), "pi"), tmp_path / "recorded")
    assert replay([str(bag), "--topics", "/nope"]) == 1
    assert "has no topic /nope" in capsys.readouterr().err
    assert replay([str(bag), "--remap", "bad"]) == 2
    assert BagReader(bag).message_count > 0
