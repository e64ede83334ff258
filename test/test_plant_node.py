"""The plant node with real rclpy: rate and stamps, lock-step determinism, fail-safe, parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command
from clutch_ros.plant.driveline import Driveline
from clutch_ros.ros import messages

pytestmark = pytest.mark.ros


def feedback_law(stamp_ns: int, state: JointState) -> Command:
    """A deterministic test law: a clutch ramp plus engine-speed feedback."""
    t = stamp_ns * 1e-9
    engine_speed = state.velocity[list(state.name).index("engine")]
    return Command(clutch_torque=min(120.0, 150.0 * t), engine_torque=40.0 + 0.5 * (209.0 - engine_speed))


class Recorder:
    """Collects joint states and plant status on the peer; optionally answers with commands."""

    def __init__(self, peer, *, answer=None) -> None:  # type: ignore[no-untyped-def]
        self.states: list[JointState] = []
        self.status: list[dict[str, str]] = []
        self.status_stamps: list[int] = []
        self.answer = answer
        self.pub = peer.node.create_publisher(JointState, "/clutch/command", messages.DATA_QOS)
        peer.node.create_subscription(JointState, "/driveline/joint_states", self._on_state, messages.DATA_QOS)
        peer.node.create_subscription(DiagnosticArray, "/driveline/status", self._on_status, messages.DATA_QOS)

    def _on_state(self, msg: JointState) -> None:
        self.states.append(msg)
        if self.answer is not None:
            command = self.answer(messages.stamp_ns(msg.header.stamp), msg)
            if command is not None:
                out = JointState()
                out.header.stamp = msg.header.stamp
                out.name = ["clutch", "engine"]
                out.effort = [command.clutch_torque, command.engine_torque]
                self.pub.publish(out)

    def _on_status(self, msg: DiagnosticArray) -> None:
        self.status.append({kv.key: kv.value for kv in msg.status[0].values})
        self.status_stamps.append(messages.stamp_ns(msg.header.stamp))

    def reached(self, duration: float) -> bool:
        """The state and the status of the plant's last sample (at ``duration`` s) have arrived."""
        end = round(duration * 1e9)
        return (any(messages.stamp_ns(m.header.stamp) >= end for m in self.states[-5:])
                and any(stamp >= end for stamp in self.status_stamps[-5:]))


def plant_args(*params: str) -> list[str]:
    args = ["plant", "--ros-args"]
    for p in params:
        args += ["-p", p]
    return args


def run_lockstep(nodes, ros_peer, name: str) -> list[tuple[int, tuple[float, ...], tuple[float, ...]]]:  # type: ignore[no-untyped-def]
    rec = Recorder(ros_peer, answer=feedback_law)
    # A long time-out: on a loaded machine a 50 ms stall of the test process must not
    # turn into a fail-safe step, which would make the runs differ for a reason other than the plant.
    plant = nodes.start(*plant_args("mode:=lockstep", "duration:=1.0", "command_timeout:=2.0"), name=name)
    assert ros_peer.spin_until(lambda: not plant.alive(), timeout=60.0), plant.output()
    assert ros_peer.spin_until(lambda: rec.reached(1.0), timeout=10.0), plant.output()
    assert plant.wait(5) == 0, plant.output()
    assert "0 fail-safe events" in plant.output()
    seen: dict[int, JointState] = {}
    for msg in rec.states:
        seen.setdefault(messages.stamp_ns(msg.header.stamp), msg)
    return [(k, tuple(m.velocity), tuple(m.effort)) for k, m in sorted(seen.items())]


def test_lockstep_runs_are_identical_and_match_the_headless_core(nodes, ros_peer):
    first = run_lockstep(nodes, ros_peer, "plant-a")
    second = run_lockstep(nodes, ros_peer, "plant-b")
    assert len(first) == 101  # t = 0 ... 1.0 s
    assert first == second
    assert [k for k, *_ in first] == [10_000_000 * n for n in range(101)]

    core = Driveline(DrivelineParams())
    sample = core.reset()
    for k, velocity, effort in first:
        assert sample.stamp_ns == k
        np.testing.assert_allclose(velocity, (sample.engine_speed, sample.clutch_speed, sample.wheel_speed),
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(effort, (sample.engine_torque, sample.clutch_torque, sample.shaft_torque),
                                   rtol=0, atol=1e-9)
        msg = JointState(name=["engine", "clutch", "wheel"], velocity=list(velocity))
        sample = core.step(feedback_law(k, msg))


def test_realtime_rate_stamps_and_joint_names(nodes, ros_peer):
    rec = Recorder(ros_peer)
    arrivals: list[float] = []
    ros_peer.node.create_subscription(JointState, "/driveline/joint_states",
                                      lambda m: arrivals.append(ros_peer.node.get_clock().now().nanoseconds),
                                      messages.DATA_QOS)
    plant = nodes.start(*plant_args("mode:=realtime", "open_loop:=true", "duration:=2.0",
                                    "wait_for_subscribers:=1"), name="plant-rt")
    assert ros_peer.spin_until(lambda: not plant.alive(), timeout=30.0), plant.output()
    assert ros_peer.spin_until(lambda: rec.reached(2.0), timeout=10.0), plant.output()
    stamps = np.array([messages.stamp_ns(m.header.stamp) for m in rec.states])
    assert len(stamps) == 201
    assert np.all(np.diff(stamps) == 10_000_000)
    assert all(list(m.name) == ["engine", "clutch", "wheel"] for m in rec.states)
    assert all(len(m.position) == len(m.velocity) == len(m.effort) == 3 for m in rec.states)
    periods = np.diff(arrivals[5:]) * 1e-6
    assert abs(np.median(periods) - 10.0) < 0.5, np.percentile(periods, [5, 50, 95])
    errors = np.array([float(s["deadline_error_us"]) for s in rec.status[5:]])
    assert np.median(errors) < 500.0


def test_stale_command_opens_the_clutch_within_the_timeout(nodes, ros_peer):
    stop_at = 1_000_000_000

    def answer(stamp_ns, msg):  # type: ignore[no-untyped-def]
        return Command(clutch_torque=150.0, engine_torque=60.0) if stamp_ns < stop_at else None

    rec = Recorder(ros_peer, answer=answer)
    plant = nodes.start(*plant_args("mode:=realtime", "duration:=2.0", "command_timeout:=0.05"), name="plant-stale")
    assert ros_peer.spin_until(lambda: not plant.alive(), timeout=30.0), plant.output()
    assert ros_peer.spin_until(lambda: rec.reached(2.0), timeout=10.0), plant.output()
    failsafe = np.array([s["failsafe"] == "true" for s in rec.status])
    stamps = np.array(rec.status_stamps)
    demand = np.array([float(s["clutch_demand"]) for s in rec.status])
    before = (stamps > 200_000_000) & (stamps < stop_at)
    assert not failsafe[before].any()
    first = stamps[failsafe & (stamps >= stop_at)][0]
    # 50 ms time-out, counted from the last command's arrival, plus one sample of granularity.
    assert first - stop_at <= 70_000_000, (first - stop_at) * 1e-6
    late = stamps > first + 300_000_000
    assert np.all(demand[late] == 0.0)
    assert int(rec.status[-1]["failsafe_events"]) >= 1
    assert "fail-safe" in plant.output()


def test_nan_commands_are_rejected_counted_and_trigger_the_failsafe(nodes, ros_peer):
    rec = Recorder(ros_peer, answer=lambda stamp, msg: Command(clutch_torque=math.nan, engine_torque=10.0))
    plant = nodes.start(*plant_args("mode:=realtime", "duration:=1.0"), name="plant-nan")
    assert ros_peer.spin_until(lambda: not plant.alive(), timeout=30.0), plant.output()
    assert ros_peer.spin_until(lambda: rec.reached(1.0), timeout=10.0), plant.output()
    last = rec.status[-1]
    assert int(last["rejected_commands"]) >= 90
    assert last["failsafe"] == "true"
    assert all(float(s["clutch_demand"]) == 0.0 for s in rec.status)
    assert all(math.isfinite(v) for m in rec.states for v in (*m.velocity, *m.effort))
    assert "rejected command: non-finite" in plant.output()


def test_out_of_range_parameter_at_startup_names_the_parameter(nodes):
    plant = nodes.start(*plant_args("clutch_mu:=-1.0"), name="plant-bad")
    assert plant.wait(30) == 2
    out = plant.output()
    assert "clutch_mu" in out and "Traceback" not in out


def test_parameter_changes_at_run_time_are_validated(ros_peer):
    from clutch_ros.ros.plant import PlantNode

    node = PlantNode(context=ros_peer.context)
    try:
        cases = [
            Parameter("clutch_mu", Parameter.Type.DOUBLE, -0.5),     # below the declared range
            Parameter("clutch_mu", Parameter.Type.STRING, "high"),   # wrong type
            Parameter("stall_speed", Parameter.Type.DOUBLE, 150.0),  # above idle speed (cross-field rule)
            Parameter("mode", Parameter.Type.STRING, "lockstep"),    # read-only
        ]
        for parameter in cases:
            result = node.set_parameters([parameter])[0]
            assert not result.successful, parameter.name
            assert result.reason
        assert "stall_speed" in node.set_parameters([cases[2]])[0].reason
        ok = node.set_parameters([Parameter("clutch_mu", Parameter.Type.DOUBLE, 0.3)])[0]
        assert ok.successful
        assert node.physics.values.clutch_mu == 0.3
        assert node.get_parameter("clutch_mu").value == 0.3
    finally:
        node.destroy_node()


def test_parameter_service_refuses_with_a_reason(nodes, ros_peer):
    plant = nodes.start(*plant_args("mode:=realtime", "open_loop:=true", "wait_for_subscribers:=0"),
                        name="plant-param")
    client = ros_peer.node.create_client(SetParameters, "/plant/set_parameters")
    assert ros_peer.spin_until(client.service_is_ready, timeout=30.0), plant.output()
    request = SetParameters.Request(
        parameters=[Parameter("command_timeout", Parameter.Type.DOUBLE, 99.0).to_parameter_msg()])
    future = client.call_async(request)
    assert ros_peer.spin_until(future.done, timeout=10.0)
    result = future.result().results[0]
    assert not result.successful and "command_timeout" in result.reason
    assert plant.alive()


def test_params_file_and_reset_service_restart_the_launch(nodes, ros_peer, tmp_path):
    from std_srvs.srv import Trigger

    params = tmp_path / "plant.yaml"
    params.write_text("/**:\n  ros__parameters:\n    initial_engine_speed: 150.0\n"
                      "plant:\n  ros__parameters:\n    mode: realtime\n    open_loop: true\n"
                      "    wait_for_subscribers: 1\n")
    rec = Recorder(ros_peer)
    plant = nodes.start("plant", "--ros-args", "--params-file", str(params), name="plant-reset")
    client = ros_peer.node.create_client(Trigger, "/plant/reset")
    assert ros_peer.spin_until(lambda: len(rec.states) > 50, timeout=30.0), plant.output()
    first = rec.states[0]
    assert first.velocity[0] == pytest.approx(150.0)  # the file's initial engine speed
    future = client.call_async(Trigger.Request())
    assert ros_peer.spin_until(future.done, timeout=10.0)
    assert future.result().success
    count = len(rec.states)
    assert ros_peer.spin_until(lambda: len(rec.states) > count + 20, timeout=10.0)
    stamps = [messages.stamp_ns(m.header.stamp) for m in rec.states]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "time must stay monotonic across a reset"
    launch_at = dict(zip(rec.status_stamps, (s.get("launch") for s in rec.status)))
    restarted = [m for m in rec.states if launch_at.get(messages.stamp_ns(m.header.stamp)) == "1"]
    assert restarted and restarted[0].velocity[0] == pytest.approx(150.0)
    assert restarted[0].velocity[2] == pytest.approx(0.0)
    assert plant.alive()


def test_the_plant_names_its_writer_profile_unless_the_environment_names_one():
    import xml.etree.ElementTree as ET

    from clutch_ros.ros.plant import WRITER_PROFILE, use_writer_profile

    env: dict[str, str] = {}
    assert use_writer_profile(env) and env == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(WRITER_PROFILE)}
    for named in ({"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"}, {"FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"},
                  {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        env = dict(named)
        assert not use_writer_profile(env) and env == named
    ns = {"dds": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    writer = ET.parse(WRITER_PROFILE).getroot().find("dds:profiles/dds:data_writer", ns)
    assert writer is not None and writer.get("is_default_profile") == "true"
    period = writer.find("dds:times/dds:heartbeatPeriod", ns)
    assert period is not None and int(period.findtext("dds:nanosec", namespaces=ns)) == 50_000_000
