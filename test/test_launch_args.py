"""The launch arguments both front ends share (ros/launch_args.py), tested without ``launch`` installed."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from clutch_ros.control.base import strategy_names
from clutch_ros.core.params import RPM, ParameterError
from clutch_ros.ros.launch_args import (
    LAUNCH_ARGUMENTS,
    LOCKSTEP_COMMAND_TIMEOUT,
    LaunchSettings,
    node_arguments,
    node_parameters,
    plant_readiness_command,
    readiness_command,
    ready_topics,
    write_override_files,
)

CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_the_shared_code_does_not_import_launch():
    code = "import sys, clutch_ros.ros.launch_args; print(sorted(m for m in sys.modules if m.startswith('launch')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert set(LAUNCH_ARGUMENTS) == {"controller", "duration", "bag", "mu", "engine_rpm", "plant", "mode",
                                     "params_file", "sensors", "state_source"}
    assert set(LAUNCH_ARGUMENTS["controller"].choices) == set(strategy_names()) | {"open_loop"}


@pytest.mark.parametrize(("values", "name", "text"), [
    ({"controller": "nonsense"}, "controller", "'nonsense' is not one of pwlq"),
    ({"plant": "full"}, "plant", "'full' is not one of reduced, extended"),
    ({"mode": "fast"}, "mode", "'fast' is not one of lockstep, realtime"),
    ({"duration": "three"}, "duration", "must be a number, got 'three'"),
    ({"duration": "0"}, "duration", "must be positive"),
    ({"mu": "-0.3"}, "mu", "must be positive, got -0.3"),
    ({"engine_rpm": "nan"}, "engine_rpm", "must be finite"),
    ({"params_file": "/no/such.yaml"}, "params_file", "'/no/such.yaml' is not a file"),
    ({"controler": "pi"}, "controler", "is not a launch argument"),
    ({"sensors": "exact"}, "sensors", "'exact' is not one of ideal, production"),
    ({"sensors": "production"}, "state_source", "needs state_source estimated"),
    ({"controller": "open_loop", "state_source": "estimated", "sensors": "production"}, "state_source",
     "open_loop has none"),
    ({"state_source": "estimated"}, "state_source", "estimated needs sensors production"),
])
def test_a_bad_argument_is_refused_naming_it(values, name, text):
    with pytest.raises(ParameterError) as info:
        LaunchSettings.from_strings(values)
    assert info.value.name == name
    assert text in str(info.value)


def test_texts_become_settings_and_empty_ones_take_the_defaults():
    settings = LaunchSettings.from_strings({"controller": "pi", "duration": "2.0", "mu": "0.3", "engine_rpm": ""})
    assert settings == LaunchSettings(controller="pi", duration=2.0, mu=0.3)
    assert LaunchSettings.from_strings({}) == LaunchSettings()
    assert LaunchSettings.from_strings({"controller": "open_loop"}).nodes() == ("recorder", "reference", "plant")


def test_the_estimated_state_starts_the_estimator_and_sets_the_sensors_on_plant_and_estimator(tmp_path):
    settings = LaunchSettings.from_strings({"sensors": "production", "state_source": "estimated"})
    assert settings.nodes() == ("recorder", "reference", "estimator", "controller", "plant")
    assert LaunchSettings().nodes() == ("recorder", "reference", "controller", "plant")
    parameters = node_parameters(settings, tmp_path / "bag", "0")
    assert parameters["plant"]["sensor_model"] == parameters["estimator"]["sensor_model"] == "production"
    assert parameters["controller"]["state_source"] == "estimated"
    assert {"/driveline/estimate", "/estimator/status"} <= set(ready_topics(settings))
    assert "/driveline/estimate" not in ready_topics(LaunchSettings())


def _plant_file(tmp_path: Path) -> Path:
    """A user file whose plant section comes after a /** one, both setting what the launch sets."""
    path = tmp_path / "user.yaml"
    path.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"mode": "realtime", "clutch_mu": 0.25}},
        "plant": {"ros__parameters": {"mode": "realtime", "duration": 0.0, "clutch_mu": 0.22,
                                      "initial_engine_speed": 150.0, "command_timeout": 0.05}},
    }, sort_keys=False))
    return path


@pytest.mark.parametrize("files", [["user"], ["packaged", "user"], ["user", "packaged"]])
def test_launch_arguments_win_over_every_params_file(ros_peer, tmp_path, files):
    """The plant node built from the command line the front ends give it has the launch's values, whatever
    sections and order the user's files have; what the launch does not set keeps the file's value."""
    from clutch_ros.ros.plant import PlantNode

    paths = [str(_plant_file(tmp_path)) if f == "user" else str(CONFIG / "plant.yaml") for f in files]
    settings = LaunchSettings(controller="pi", duration=2.0, mu=0.3, params_files=tuple(paths))
    overrides = write_override_files(settings, tmp_path / "bag", "test", tmp_path / "parameters")
    argv = node_arguments(settings, overrides)
    assert argv["plant"][:2] == ["plant", "--ros-args"]
    assert argv["plant"][-2:] == ["--params-file", str(overrides["plant"])]
    node = PlantNode(context=ros_peer.context, cli_args=argv["plant"][1:])
    try:
        values = node.settings.values
        assert values.mode == "lockstep" and values.duration == 2.0
        # The user's 50 ms is raised to the lock-step least, whoever starts the plant.
        assert values.command_timeout == 0.05 and node.guard.timeout_ns == round(LOCKSTEP_COMMAND_TIMEOUT * 1e9)
        assert node.physics.values.clutch_mu == 0.3
        # Not a launch argument here: the user's plant section decides.
        assert node.physics.values.initial_engine_speed == 150.0
    finally:
        node.destroy_node()
    # Open loop and an engine speed: the same rule for every value the launch sets.
    settings = settings.replace(controller="open_loop", engine_rpm=1800.0, mode="realtime")
    overrides = write_override_files(settings, tmp_path / "bag", "test", tmp_path / "parameters2")
    node = PlantNode(context=ros_peer.context, cli_args=node_arguments(settings, overrides)["plant"][1:])
    try:
        values = node.settings.values
        assert values.mode == "realtime" and values.open_loop and values.wait_for_subscribers == 1
        assert node.guard.timeout_ns == 50_000_000  # the user's time-out holds in real time
        assert node.physics.values.initial_engine_speed == pytest.approx(1800.0 * RPM)
    finally:
        node.destroy_node()


def test_every_node_gets_the_launch_parameters(ros_peer, tmp_path):
    from clutch_ros.ros.controller import ControllerNode

    user = tmp_path / "controller.yaml"
    user.write_text("controller:\n  ros__parameters:\n    strategy: pwlq\n")
    settings = LaunchSettings(controller="pi", params_files=(str(user),))
    overrides = write_override_files(settings, tmp_path / "bag", "test", tmp_path / "parameters")
    node = ControllerNode(context=ros_peer.context, cli_args=node_arguments(settings, overrides)["controller"][1:])
    try:
        assert node.strategy == "pi"
    finally:
        node.destroy_node()
    recorder = yaml.safe_load(overrides["recorder"].read_text())["/recorder"]["ros__parameters"]
    assert recorder["bag"] == str(tmp_path / "bag")
    assert "/driveline/reference" in recorder["ready_topics"] and "/clutch/command" in recorder["ready_topics"]


def test_the_readiness_probe_waits_for_the_recorder_on_every_ready_topic(ros_peer):
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import Float64

    topic = f"/test_ready_{os.getpid()}"
    name = ros_peer.node.get_name()
    publisher = ros_peer.node.create_publisher(Float64, topic, 10)
    started = time.monotonic()
    probe = subprocess.run(readiness_command([name], [topic], timeout=2.0), capture_output=True, text=True)
    assert probe.returncode == 1 and f"topic {topic} unrecorded" in probe.stderr
    assert time.monotonic() - started >= 2.0
    context = Context()
    rclpy.init(context=context, args=[])
    recorder = rclpy.create_node("recorder", context=context)
    try:
        recorder.create_subscription(Float64, topic, lambda _: None, 10)
        probe = subprocess.run(readiness_command([name], [topic], timeout=30.0), capture_output=True, text=True)
        assert probe.returncode == 0, probe.stderr
    finally:
        recorder.destroy_node()
        rclpy.shutdown(context=context)
        ros_peer.node.destroy_publisher(publisher)
    command = plant_readiness_command(LaunchSettings(controller="open_loop"))
    assert command[-2:] == ["recorder", "reference"] and "/clutch/command" not in command


def test_an_empty_bag_is_removed_and_one_with_messages_kept(tmp_path):
    from std_msgs.msg import Float64

    from clutch_ros.bag.writer import BagWriter
    from clutch_ros.ros.launch_args import remove_empty_bag

    empty = tmp_path / "empty"
    BagWriter(empty).close()
    assert remove_empty_bag(empty) and not empty.exists()
    kept = tmp_path / "kept"
    writer = BagWriter(kept)
    writer.add_topic("/driver/pedal", "std_msgs/msg/Float64")
    from rclpy.serialization import serialize_message

    writer.write("/driver/pedal", serialize_message(Float64(data=1.0)), log_time_ns=1)
    writer.close()
    assert not remove_empty_bag(kept) and kept.is_dir()
    assert not remove_empty_bag(tmp_path / "none")


def _monitor(nodes=("recorder", "reference", "controller", "plant")):
    from clutch_ros.ros.launch_args import ExitMonitor

    removed: list[str] = []
    monitor = ExitMonitor(nodes, "bags/b", remove_bag=lambda bag: removed.append(str(bag)) or True)
    return monitor, removed


def test_a_launch_that_runs_through_is_analysed_and_shut_down():
    monitor, removed = _monitor()
    assert monitor.exited("readiness", 0).action == "start_plant"
    stop = monitor.exited("plant", 0)
    assert (stop.action, stop.interrupt) == ("stop", ("readiness", "controller", "reference", "recorder"))
    assert monitor.exited("controller", 0).action == "none"  # stopped by the launch
    assert monitor.exited("reference", -2).action == "none"
    assert monitor.exited("recorder", 0).action == "analyze"
    assert monitor.exited("analyze", 0).action == "shutdown"
    assert not monitor.failed and removed == []


@pytest.mark.parametrize("name,code", [("controller", 1), ("reference", 0), ("controller", -11)])
def test_a_node_exiting_at_start_fails_the_launch_naming_it_and_removes_the_empty_bag(name, code):
    monitor, removed = _monitor()
    stop = monitor.exited(name, code)
    assert stop.action == "stop" and name not in stop.interrupt and stop.interrupt[-1] == "recorder"
    assert f"node '{name}' exited with code {code}" in stop.message
    assert monitor.exited("readiness", 1).action == "none"  # interrupted by the stop: not a second failure
    end = monitor.exited("recorder", 0)
    assert end.action == "fail" and removed == ["bags/b"]
    assert f"node '{name}' exited with code {code} before the launch ended" in end.message
    assert "removed the empty bag bags/b" in end.message


def test_a_node_failing_while_the_plant_runs_stops_the_plant_too_and_the_launch_fails():
    monitor, _ = _monitor()
    monitor.exited("readiness", 0)
    stop = monitor.exited("controller", 1)
    assert stop.interrupt == ("readiness", "plant", "reference", "recorder")
    assert monitor.exited("plant", 0).action == "none"  # its end after the interrupt does not clear the failure
    assert monitor.exited("recorder", 0).action == "fail"


@pytest.mark.parametrize("events,reason", [
    ([("readiness", 1)], "the nodes were not ready (readiness probe exit code 1)"),
    ([("readiness", 0), ("plant", 3)], "node 'plant' exited with code 3"),
    ([("recorder", 2)], "node 'recorder' exited with code 2 before the launch ended"),
    ([("readiness", 0), ("plant", 0), ("recorder", 1)], "node 'recorder' exited with code 1 while closing the bag"),
])
def test_every_failure_ends_the_launch_with_its_reason(events, reason):
    monitor, _ = _monitor()
    for name, code in events:
        decision = monitor.exited(name, code)
    if decision.action == "stop":
        decision = monitor.exited("recorder", 0)
    assert decision.action == "fail" and reason in decision.message, decision


def test_a_failed_analysis_fails_the_launch_and_an_open_loop_launch_has_no_controller():
    from clutch_ros.ros.launch_args import ExitMonitor

    monitor, _ = _monitor(("recorder", "reference", "plant"))
    monitor.exited("readiness", 0)
    assert monitor.exited("plant", 0).interrupt == ("readiness", "reference", "recorder")
    assert monitor.exited("recorder", 0).action == "analyze"
    failed = monitor.exited("analyze", 1)
    assert failed.action == "fail" and "the analysis exited with code 1" in failed.message
    with pytest.raises(ParameterError, match="'controller' is not a process"):
        monitor.exited("controller", 0)
    with pytest.raises(ParameterError, match="'rogue'"):
        ExitMonitor(("recorder", "rogue"), "b")
