"""The controller node: refusals, live strategy switching, one answer per state, status topic."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from clutch_ros.control.base import strategy_names
from clutch_ros.ros import messages

pytestmark = pytest.mark.ros


def test_unknown_strategy_is_refused_with_the_valid_names(ros_peer):
    from clutch_ros.ros.controller import ControllerNode

    node = ControllerNode(context=ros_peer.context, parameter_overrides=[Parameter("strategy", value="pi")])
    try:
        result = node.set_parameters([Parameter("strategy", value="fuzzy")])[0]
        assert not result.successful
        for name in strategy_names():
            assert name in result.reason
        assert node.strategy == "pi"
        wrong_type = node.set_parameters([Parameter("strategy", value=3)])[0]
        assert not wrong_type.successful
        assert node.get_parameter("strategy").value == "pi"
    finally:
        node.destroy_node()


def test_missing_controller_file_is_refused_and_the_previous_controller_kept(ros_peer, tmp_path):
    from clutch_ros.ros.controller import ControllerNode

    node = ControllerNode(context=ros_peer.context, parameter_overrides=[Parameter("strategy", value="pi")])
    try:
        missing = str(tmp_path / "none.json")
        assert node.set_parameters([Parameter("pwlq_gains_file", value=missing)])[0].successful  # not in use yet
        assert node.switches == 0
        result = node.set_parameters([Parameter("strategy", value="pwlq")])[0]
        assert not result.successful and "none.json" in result.reason
        assert node.strategy == "pi"
        corrupt = tmp_path / "corrupt.json"
        corrupt.write_text('{"L": [[1, 2,')
        result = node.set_parameters_atomically([Parameter("strategy", value="pwlq"),
                                                 Parameter("pwlq_gains_file", value=str(corrupt))])
        assert not result.successful and "corrupt.json" in result.reason
        assert node.strategy == "pi"
    finally:
        node.destroy_node()


def test_missing_controller_file_at_startup_is_a_clear_error(nodes, tmp_path):
    proc = nodes.start("controller", "--ros-args", "-p", "strategy:=pwlq",
                       "-p", f"pwlq_gains_file:={tmp_path / 'gone.json'}", name="controller-bad")
    assert proc.wait(30) == 2
    out = proc.output()
    assert "gone.json" in out and "Traceback" not in out


class StackProbe:
    """Records commands and controller status; sets the strategy at a chosen sample time."""

    def __init__(self, peer, switch_at_ns: int, strategy: str) -> None:  # type: ignore[no-untyped-def]
        self.peer = peer
        self.commands: list[tuple[int, float, float]] = []
        self.states: list[int] = []
        self.status: list[tuple[int, dict[str, str]]] = []
        self.switch_at_ns = switch_at_ns
        self.strategy = strategy
        self.future = None
        self.client = peer.node.create_client(SetParameters, "/controller/set_parameters")
        # A passive observer of a lock-step run at 10x real time or more takes one message per
        # executor pass: its queues must hold the whole run, as the recorder's do.
        qos = messages.LOCKSTEP_QOS
        self.subscriptions = [
            peer.node.create_subscription(JointState, "/clutch/command", self._on_command, qos),
            peer.node.create_subscription(DiagnosticArray, "/controller/status", self._on_status, qos)]
        peer.node.create_subscription(JointState, "/driveline/joint_states",
                                      lambda m: self.states.append(messages.stamp_ns(m.header.stamp)), qos)

    def hears_the_controller(self) -> bool:
        return all(sub.get_publisher_count() >= 1 for sub in self.subscriptions)

    def _on_command(self, msg: JointState) -> None:
        effort = dict(zip(msg.name, msg.effort))
        stamp = messages.stamp_ns(msg.header.stamp)
        self.commands.append((stamp, effort["clutch"], effort["engine"]))
        if self.future is None and stamp >= self.switch_at_ns:
            request = SetParameters.Request(parameters=[Parameter("strategy", value=self.strategy).to_parameter_msg()])
            self.future = self.client.call_async(request)

    def _on_status(self, msg: DiagnosticArray) -> None:
        self.status.append((messages.stamp_ns(msg.header.stamp), {kv.key: kv.value for kv in msg.status[0].values}))


@pytest.mark.slow
def test_live_switch_is_bumpless_logged_and_every_state_answered_once(nodes, ros_peer, request):
    from clutch_ros.ros.runner import make_executor

    probe = StackProbe(ros_peer, switch_at_ns=600_000_000, strategy="pwlq")
    # The probe is served as the controller is (its callbacks take no message info: EventsExecutor).
    executor = make_executor(ros_peer.node)
    request.addfinalizer(executor.shutdown)  # before ros_peer's teardown destroys the node

    def spin_until(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    nodes.start("reference", name="reference")
    controller = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", name="controller")
    assert spin_until(lambda: probe.client.service_is_ready() and probe.hears_the_controller(), timeout=30.0), \
        controller.output()
    # Lock-step, so that every state is answered, held to real time: unpaced (10x or more) a probe
    # on a busy machine can hear the 0.6 s command only after the launch has ended.
    plant = nodes.start("plant", "--ros-args", "-p", "mode:=lockstep", "-p", "duration:=1.5",
                        "-p", "lockstep_speed_limit:=1.0", "-p", "wait_for_subscribers:=2", name="plant")
    assert spin_until(lambda: not plant.alive(), timeout=90.0), plant.output()
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    assert plant.wait(5) == 0, plant.output()
    heard = (f"{len(probe.states)} states and {len(probe.commands)} commands heard, last command "
             f"{probe.commands[-1][0] if probe.commands else None}")
    assert probe.future is not None and probe.future.done(), heard + "\n" + plant.output() + controller.output()
    assert probe.future.result().results[0].successful
    speed = re.search(r"\(([0-9.]+)x real time\)", plant.output())
    assert speed is not None and float(speed.group(1)) <= 1.05, plant.output()  # lockstep_speed_limit held

    stamps = [c[0] for c in probe.commands]
    assert stamps == sorted(set(stamps)), "a state was answered twice or out of order"
    assert set(stamps) >= set(range(0, 1_500_000_000, 10_000_000)), "a state went unanswered"

    strategies = [(t, s["strategy"]) for t, s in probe.status]
    switch_ns = next((t for t, name in strategies if name == "pwlq"), None)
    assert switch_ns is not None and switch_ns < 1_000_000_000, ("the switch must land well inside the slip phase",
                                                                 switch_ns)
    assert all(name == "pi" for t, name in strategies if t < switch_ns)
    assert all(name == "pwlq" for t, name in strategies if t >= switch_ns)
    assert int(probe.status[-1][1]["switches"]) == 1
    assert "strategy switched from 'pi' to 'pwlq'" in controller.output()

    commands = np.array([c[1:] for c in probe.commands])
    k = stamps.index(switch_ns)
    steps = np.abs(np.diff(commands[k - 1:k + 30], axis=0))
    assert np.all(steps[:, 0] <= 7.8 + 1e-9), steps[:, 0].max()   # 780 Nm/s at 100 Hz
    assert np.all(steps[:, 1] <= 10.0 + 1e-9), steps[:, 1].max()  # 1000 Nm/s at 100 Hz


def test_pi_tuning_parameters_reach_the_controller_and_retune_it_live(ros_peer):
    from clutch_ros.ros.controller import ControllerNode

    node = ControllerNode(context=ros_peer.context, parameter_overrides=[
        Parameter("strategy", value="pi"), Parameter("pi_speed_kp", value=3.0)])
    try:
        assert node.supervisor.controller.params.pi_speed_kp == 3.0
        assert node.set_parameters([Parameter("pi_speed_ki", value=4.0)])[0].successful
        assert node.supervisor.controller.params.pi_speed_ki == 4.0
        assert node.supervisor.controller.params.pi_speed_kp == 3.0
        assert node.switches == 1
    finally:
        node.destroy_node()


def _set_through_the_service(peer, name: str, value: float):  # type: ignore[no-untyped-def]
    """What ``ros2 param set /controller <name> <value>`` gets back: one SetParameters call from another node."""
    client = peer.node.create_client(SetParameters, "/controller/set_parameters")
    try:
        assert peer.spin_until(client.service_is_ready, timeout=30.0)
        request = SetParameters.Request(parameters=[Parameter(name, Parameter.Type.DOUBLE, value).to_parameter_msg()])
        future = client.call_async(request)
        assert peer.spin_until(future.done, timeout=10.0)
        return future.result().results[0]
    finally:
        peer.node.destroy_client(client)


def test_design_model_physics_are_refused_at_run_time_with_a_reason(ros_peer):
    """The controller's nominal model is read-only, and a plant-only parameter is not one of its parameters."""
    from clutch_ros.analysis.configuration import DESIGN_MODEL_FIELDS
    from clutch_ros.ros.controller import ControllerNode

    node = ControllerNode(context=ros_peer.context, parameter_overrides=[Parameter("strategy", value="pi")])
    ros_peer.executor.add_node(node)
    try:
        declared = {name for name in node._parameters if name in DESIGN_MODEL_FIELDS}
        assert declared == set(DESIGN_MODEL_FIELDS)
        assert not node.has_parameter("clutch_mu_nominal") and not node.has_parameter("tyre_b")
        law = node.supervisor.controller

        result = _set_through_the_service(ros_peer, "clutch_mu_nominal", 0.3)
        assert not result.successful
        assert "clutch_mu_nominal" in result.reason and "controller" in result.reason and "plant" in result.reason
        assert not node.has_parameter("clutch_mu_nominal")

        result = _set_through_the_service(ros_peer, "engine_inertia", 0.3)
        assert not result.successful and "read-only" in result.reason and "engine_inertia" in result.reason
        assert node.get_parameter("engine_inertia").value == pytest.approx(0.184)
        assert node.physics.values.engine_inertia == pytest.approx(0.184)

        result = _set_through_the_service(ros_peer, "clutch_mux", 0.3)
        assert not result.successful and "did you mean 'clutch_mu'" in result.reason
        assert node.supervisor.controller is law and node.switches == 0
        assert node.set_parameters([Parameter("lock_band", value=0.4)])[0].successful  # live ones still are
    finally:
        ros_peer.executor.remove_node(node)
        node.destroy_node()


def test_a_misspelt_override_is_warned_of_at_start_up_naming_the_nearest_parameter(nodes, tmp_path):
    from conftest import wait_until

    params = tmp_path / "controller.yaml"
    params.write_text("controller:\n  ros__parameters:\n    strategy: pi\n    lock_bandd: 0.4\n"
                      "/**:\n  ros__parameters:\n    vehicle_mass: 1300.0\n    tyre_b: 9.0\n")
    proc = nodes.start("controller", "--ros-args", "--params-file", str(params), name="controller-misspelt")
    assert wait_until(lambda: "strategy 'pi'" in proc.output() or not proc.alive(), timeout=30.0), proc.output()
    out = proc.output()
    assert proc.alive(), out
    warnings = [line for line in out.splitlines() if "WARN" in line]
    assert len(warnings) == 1, out  # /** keys other nodes read are not warned of
    assert "'lock_bandd'" in warnings[0] and "'controller'" in warnings[0] and "did you mean 'lock_band'" in warnings[0]


def test_a_misspelt_command_line_override_is_warned_of_naming_the_nearest_parameter(nodes):
    from conftest import wait_until

    proc = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", "-p", "lock_bandd:=0.4",
                       name="controller-misspelt-arg")
    assert wait_until(lambda: "strategy 'pi'" in proc.output() or not proc.alive(), timeout=30.0), proc.output()
    out = proc.output()
    assert proc.alive(), out
    warnings = [line for line in out.splitlines() if "WARN" in line]
    assert len(warnings) == 1, out
    assert "'lock_bandd'" in warnings[0] and "did you mean 'lock_band'" in warnings[0]
