"""Production sensing through the nodes: the plant's /driveline/sensors, the estimator node and the launcher."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from clutch_ros.analysis.analyze import analyze_bag, read_trace
from clutch_ros.analysis.sensing import PHASES
from clutch_ros.analysis.sim import simulate
from clutch_ros.bag import BagReader
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command
from clutch_ros.core.trace import ESTIMATE_NAMES, STATE_NAMES
from clutch_ros.plant.sensors import SensorParams
from clutch_ros.ros import messages

pytestmark = pytest.mark.ros


class SensorListener:
    """Answers each joint state with a fixed clutch ramp and keeps the states and the sensor values."""

    def __init__(self, peer) -> None:  # type: ignore[no-untyped-def]
        self.states: dict[int, JointState] = {}
        self.sensors: dict[int, JointState] = {}
        self.pub = peer.node.create_publisher(JointState, "/clutch/command", messages.DATA_QOS)
        peer.node.create_subscription(JointState, "/driveline/joint_states", self._on_state, messages.DATA_QOS)
        peer.node.create_subscription(JointState, "/driveline/sensors", self._on_sensors, messages.DATA_QOS)

    def _on_state(self, msg: JointState) -> None:
        stamp = messages.stamp_ns(msg.header.stamp)
        self.states[stamp] = msg
        command = Command(clutch_torque=min(60.0, 100.0 * stamp * 1e-9), engine_torque=30.0)
        self.pub.publish(messages.command_msg(command, stamp))

    def _on_sensors(self, msg: JointState) -> None:
        self.sensors[messages.stamp_ns(msg.header.stamp)] = msg


def test_the_plant_publishes_what_a_tcu_reads(nodes, ros_peer) -> None:
    listener = SensorListener(ros_peer)
    plant = nodes.start("plant", "--ros-args", "-p", "mode:=lockstep", "-p", "duration:=0.5", "-p",
                        "command_timeout:=2.0", "-p", "sensor_model:=production", "-p", "clutch_mu:=0.3")
    assert ros_peer.spin_until(lambda: not plant.alive(), timeout=60.0), plant.output()
    assert ros_peer.spin_until(lambda: len(listener.sensors) >= 51, timeout=10.0), plant.output()
    assert plant.wait(5) == 0, plant.output()
    assert sorted(listener.sensors) == sorted(listener.states) and len(listener.states) == 51
    stamps = sorted(listener.states)
    for k, stamp in enumerate(stamps):
        sensed = listener.sensors[stamp]
        assert list(sensed.name) == ["engine", "clutch", "wheel"]
        assert all(math.isnan(v) for v in sensed.position)
        y, reason = messages.sensor_measurement(sensed)
        assert y is not None, reason
        assert math.isnan(y.shaft_torque)  # not measured in production
        true = listener.states[stamp]
        if k >= 2:  # the engine speed is one CAN cycle late: compare with the state of the sample before
            before = listener.states[stamps[k - 1]]
            assert abs(y.engine_speed - before.velocity[0]) < 3.0
            assert abs(y.clutch_speed - true.velocity[1]) < 3.0 or math.isnan(y.clutch_speed)
    # the first sample has no speed yet (no edge seen), and no torque estimate (one sample late)
    first, _ = messages.sensor_measurement(listener.sensors[stamps[0]])
    assert first is not None and math.isnan(first.engine_speed) and math.isnan(first.engine_torque)
    # the sensors are noisy: not the true values
    engine = np.array([listener.sensors[s].velocity[0] for s in stamps[2:]])
    truth = np.array([listener.states[s].velocity[0] for s in stamps[1:-1]])
    assert np.abs(engine - truth).max() > 0.05


def launch(nodes, tmp_path: Path, name: str, *args: str, timeout: float = 240.0):  # type: ignore[no-untyped-def]
    """Run ``clutch_ros launch`` in lock-step and return its metrics, the trace of its bag and the bag's topics."""
    bag = tmp_path / name
    metrics = nodes.launch(bag, *args, timeout=timeout)
    return metrics, read_trace(bag), BagReader(bag).topics()


FIELDS = ("engine_speed", "clutch_speed", "wheel_speed", "shaft_torque", "clutch_demand", "engine_request",
          *ESTIMATE_NAMES)


def test_a_launch_on_production_sensors_reads_the_estimate_and_equals_the_headless_run(nodes, tmp_path) -> None:
    metrics, trace, topics = launch(nodes, tmp_path, "production", "--controller", "pwlq", "--mu", "0.3",
                                    "--duration", "2.0", "--sensors", "production", "--state-source", "estimated")
    for name in ("/driveline/sensors", "/driveline/estimate", "/estimator/status"):
        assert topics[name].message_count >= 201, name
    assert metrics["lockup_time_s"] is not None and metrics["lockup_time_s"] < 1.6, metrics
    assert metrics["min_engine_rpm"] > 700.0 and not metrics["stalled"], metrics
    headless = simulate(controller="pwlq", plant=DrivelineParams(clutch_mu=0.3), duration=2.0,
                        sensors=SensorParams(sensor_model="production"), state_source="estimated")
    assert len(trace.time) == len(headless.time) == 201
    for field in FIELDS:
        np.testing.assert_allclose(getattr(trace, field), getattr(headless, field), rtol=0, atol=1e-9, err_msg=field)
    assert not trace.sensor_fault.any()
    # clutch_ros analyze reports the estimation error per state, over the launch, in slip and after lock-up
    _, analyzed = analyze_bag(tmp_path / "production")
    for state in STATE_NAMES:
        for phase in PHASES:
            assert analyzed[f"estimation_rms_{state}_{phase}"] is not None, (state, phase)
    assert analyzed["estimation_ts_rms_locked_rel"] < 0.05
    after = trace.time >= metrics["lockup_time_s"]
    rms = float(np.sqrt(np.mean((trace.estimated_shaft_torque[after] - trace.shaft_torque[after]) ** 2)))
    assert analyzed["estimation_rms_shaft_torque_locked"] == pytest.approx(rms, rel=1e-12)


def test_a_dropped_clutch_speed_through_the_nodes_is_detected_and_opens_the_clutch(nodes, tmp_path) -> None:
    fault = {"fault_channel": "clutch_speed", "fault_kind": "dropped", "fault_start": 0.4}
    params = tmp_path / "fault.yaml"
    params.write_text(yaml.safe_dump({"plant": {"ros__parameters": fault}}))
    metrics, trace, _ = launch(nodes, tmp_path, "fault", "--controller", "pwlq", "--mu", "0.3", "--duration", "1.5",
                               "--sensors", "production", "--state-source", "estimated", "--params-file", str(params))
    detected = trace.metadata["fault_times"]
    assert list(detected) == ["clutch_speed"] and 0.4 <= detected["clutch_speed"] <= 0.5, detected
    assert trace.metadata["detected_faults"] == {"clutch_speed": "dropped"}
    first = int(np.argmax(trace.sensor_fault))
    assert trace.sensor_fault[first:].all() and trace.fallback[first + 1:].all()
    step = 780.0 * 0.01
    drops = -np.diff(trace.clutch_demand[first:])
    assert (drops >= -1e-9).all() and (drops <= step + 1e-9).all() and trace.clutch_demand[-1] == 0.0
    assert metrics["lockup_time_s"] is None and not metrics["stalled"] and metrics["min_engine_rpm"] > 700.0
    headless = simulate(controller="pwlq", plant=DrivelineParams(clutch_mu=0.3), duration=1.5,
                        sensors=SensorParams(sensor_model="production", **fault), state_source="estimated")
    for field in FIELDS:
        np.testing.assert_allclose(getattr(trace, field), getattr(headless, field), rtol=0, atol=1e-9, err_msg=field)


def test_state_source_switches_at_run_time_without_a_missed_sample(ros_peer, tmp_path, request) -> None:
    """estimated -> measured at 0.3 s -> estimated at 0.6 s, in lock-step held to real time."""
    bag = tmp_path / "switch"
    (tmp_path / "pace.yaml").write_text("plant:\n  ros__parameters:\n    lockstep_speed_limit: 1.0\n")
    cmd = [sys.executable, "-m", "clutch_ros", "launch", "--no-domain-check", "--controller", "pwlq", "--mu", "0.3",
           "--duration", "1.5", "--sensors", "production", "--state-source", "estimated", "--bag", str(bag),
           "--no-plot", "--json", "--params-file", str(tmp_path / "pace.yaml")]
    node = ros_peer.node
    client = node.create_client(SetParameters, "/controller/set_parameters")
    sim_ns = [-1]
    node.create_subscription(Clock, "/clock", lambda m: sim_ns.__setitem__(0, messages.stamp_ns(m.clock)),
                             messages.DATA_QOS)
    with open(tmp_path / "launch.log", "wb") as log:
        launch_proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    request.addfinalizer(lambda: launch_proc.poll() is None and launch_proc.kill())
    pending = [(300_000_000, "measured"), (600_000_000, "estimated")]
    answers = []
    future = None
    while launch_proc.poll() is None:
        ros_peer.executor.spin_once(timeout_sec=0.005)
        if future is None and pending and sim_ns[0] >= pending[0][0] and client.service_is_ready():
            future = client.call_async(SetParameters.Request(
                parameters=[Parameter("state_source", value=pending[0][1]).to_parameter_msg()]))
        if future is not None and future.done():
            answers.append((pending.pop(0)[1], future.result().results[0].successful))
            future = None
    out = (tmp_path / "launch.log").read_text()
    assert launch_proc.returncode == 0, out
    assert answers == [("measured", True), ("estimated", True)], (answers, out)
    reader = BagReader(bag)
    states, commands, sources, failsafe = set(), set(), [], "0"
    for record, msg in reader.decoded():
        stamp = messages.stamp_ns(msg.header.stamp) if hasattr(msg, "header") else None
        if record.topic == "/driveline/joint_states":
            states.add(stamp)
        elif record.topic == "/clutch/command":
            commands.add(stamp)
        elif record.topic == "/controller/status":
            sources.append({kv.key: kv.value for kv in msg.status[0].values}["state_source"])
        elif record.topic == "/driveline/status":
            failsafe = {kv.key: kv.value for kv in msg.status[0].values}["failsafe_events"]
    assert states == commands and failsafe == "0", out
    runs = [s for k, s in enumerate(sources) if k == 0 or sources[k - 1] != s]
    assert runs == ["estimated", "measured", "estimated"], runs
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["lockup_time_s"] < 1.6 and metrics["min_engine_rpm"] > 700.0, metrics
