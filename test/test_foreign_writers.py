"""The plant obeys one controller and the controller one reference: second writers are refused and reported."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcesses, wait_until
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from clutch_ros.analysis.analyze import read_trace
from clutch_ros.bag.reader import BagReader
from clutch_ros.control.failsafe import WriterBinding, writer_node
from clutch_ros.core.topics import REFERENCE_FIELDS
from clutch_ros.ros import domain_check, messages

FIELDS = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque",
          "clutch_demand", "engine_request", "reference")


def test_binding_takes_the_first_writer_and_counts_the_others():
    binding = WriterBinding()
    assert not binding.is_foreign("/controller#a")
    assert binding.bind("/controller#a") and not binding.bind("/rogue#b")
    assert binding.writer == "/controller#a" and not binding.is_foreign("/controller#a")
    assert binding.is_foreign("/rogue#b") and binding.is_foreign("/controller#c") and binding.is_foreign("")
    for writer in ("/rogue#b", "/rogue#b", ""):
        binding.refuse(writer)
    assert binding.foreign_total == 3 and binding.foreign_writers() == ["/rogue", "?"]
    binding.release()
    assert not binding.is_foreign("/rogue#b") and binding.bind("/rogue#b") and binding.moves == 2
    assert writer_node("/ns/controller#00ff") == "/ns/controller" and writer_node("") == ""


def _launch(nodes, bag: Path, *args: str):  # type: ignore[no-untyped-def]
    return nodes.start("launch", "--bag", str(bag), "--json", "--no-plot", "--controller", "pwlq", *args,
                       name=f"launch-{bag.name}")


def _paced(directory: Path) -> list[str]:
    """Launch arguments of a 6 s lock-step launch held to real time, long enough for a second node to join it."""
    path = directory / "paced.yaml"
    path.write_text("plant:\n  ros__parameters:\n    lockstep_speed_limit: 1.0\n")
    return ["--duration", "6.0", "--params-file", str(path)]


def _finished(proc, timeout: float = 240.0) -> tuple[dict, str]:  # type: ignore[no-untyped-def]
    code = proc.wait(timeout)
    out = proc.output()
    assert code == 0, out
    return json.loads(next(line for line in reversed(out.splitlines()) if line.startswith("{"))), out


def _plant_running(ros_peer) -> bool:  # type: ignore[no-untyped-def]
    return bool(ros_peer.node.get_publishers_info_by_topic("/driveline/joint_states"))


def _wait_until_the_launch_runs(ros_peer, proc, at_least_s: float = 0.3) -> None:  # type: ignore[no-untyped-def]
    """Wait for a /clock of at least ``at_least_s``: the plant is past its first samples, under its controller."""
    seen: list[int] = []
    clock = ros_peer.node.create_subscription(Clock, "/clock", lambda msg: seen.append(messages.stamp_ns(msg.clock)),
                                              messages.DATA_QOS)
    try:
        running = ros_peer.spin_until(lambda: (bool(seen) and seen[-1] >= at_least_s * 1e9) or not proc.alive(), 120.0)
    finally:
        ros_peer.node.destroy_subscription(clock)
    assert running and proc.alive(), proc.output()


def _wait_for_probe_to_see_an_occupant() -> None:
    """Wait until a probe process sees something on the domain: the node under test is on it, for others too."""
    probe = [sys.executable, "-m", "clutch_ros.ros.domain_check", "--settle", "0.5"]
    assert wait_until(lambda: subprocess.run(probe, capture_output=True).returncode == domain_check.OCCUPIED, 60.0)


@pytest.fixture(scope="module")
def clean_lockstep(tmp_path_factory):  # type: ignore[no-untyped-def]
    """A clean lock-step launch of the defaults (pwlq, 6 s): the run the others must equal."""
    registry = NodeProcesses(tmp_path_factory.mktemp("clean"))
    try:
        bag = registry.log_dir / "clean"
        metrics, out = _finished(_launch(registry, bag, *_paced(registry.log_dir)))
    finally:
        registry.stop_all()
    assert metrics["foreign_commands"] == 0 and "warning" not in out
    return metrics, read_trace(bag)


def _assert_same_trace(trace, clean, atol: float = 1e-9) -> None:  # type: ignore[no-untyped-def]
    np.testing.assert_array_equal(trace.time, clean.time)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(trace, name), getattr(clean, name), rtol=0, atol=atol, err_msg=name)


@pytest.mark.ros
@pytest.mark.slow
def test_a_second_controller_on_the_domain_makes_the_launch_refuse_naming_it(nodes, ros_peer, tmp_path):
    rogue = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", "-r", "__node:=rogue", name="rogue")
    assert ros_peer.spin_until(lambda: "rogue" in ros_peer.node.get_node_names(), 60.0), rogue.output()
    _wait_for_probe_to_see_an_occupant()
    proc = _launch(nodes, tmp_path / "refused", "--duration", "2.0")
    code = proc.wait(120)
    out = proc.output()
    assert code == 2, out
    assert "/rogue (writes /clutch/command, /controller/status)" in out and "ROS_DOMAIN_ID" in out, out
    assert not (tmp_path / "refused").exists(), "nothing may start on a refused domain"
    # --free-domain runs the launch on another domain, which it names, and the rogue is not in it.
    metrics, out = _finished(_launch(nodes, tmp_path / "moved", "--duration", "2.0", "--free-domain"))
    assert "is in use (/rogue" in out and "running on domain" in out, out
    assert metrics["foreign_commands"] == 0 and metrics["lockup_time_s"] is not None


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("topic", ["/driveline/reference", "/driver/pedal"])
def test_a_stray_publisher_of_references_or_pedal_values_makes_the_launch_refuse(nodes, ros_peer, tmp_path, topic):
    ros_peer.node.create_publisher(JointState if topic == "/driveline/reference" else Float64, topic, 10)
    # Already on the domain: wait until a probe process sees it (one created at the very moment of
    # the check can be missed by it, and on a busy host discovery takes a few seconds).
    _wait_for_probe_to_see_an_occupant()
    proc = _launch(nodes, tmp_path / "refused", "--duration", "2.0")
    code = proc.wait(120)
    out = proc.output()
    assert code == 2, out
    assert f"/{ros_peer.node.get_name()} (writes {topic})" in out, out


@pytest.mark.ros
@pytest.mark.slow
def test_a_controller_started_during_a_lockstep_launch_is_refused_and_the_trace_equals_the_clean_run(
        nodes, ros_peer, tmp_path, clean_lockstep):
    clean_metrics, clean = clean_lockstep
    bag = tmp_path / "rogue"
    proc = _launch(nodes, bag, *_paced(tmp_path))
    _wait_until_the_launch_runs(ros_peer, proc)
    rogue = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", "-r", "__node:=rogue", name="rogue")
    metrics, out = _finished(proc)
    assert rogue.alive(), rogue.output()
    assert metrics["foreign_commands"] > 0, "the rogue must have answered during the launch"
    assert "rejected" in out and "/rogue" in out and "second writer on /clutch/command" in out, out
    trace = read_trace(bag)
    _assert_same_trace(trace, clean)
    assert trace.metadata["foreign_commands"]["writers"] == ["/rogue"]
    for key in ("lockup_time_s", "max_abs_jerk_mps3", "ts_tracking_rms_Nm", "post_lock_ts_p2p_Nm"):
        assert metrics[key] == pytest.approx(clean_metrics[key], abs=1e-9), key
    # analyze says the same of the bag.
    analyze = nodes.start("analyze", str(bag), "--json", name="analyze")
    assert analyze.wait(120) == 0, analyze.output()
    assert "second writer on /clutch/command (/rogue)" in analyze.output()
    assert json.loads(analyze.output()[analyze.output().index("{"):])["foreign_commands"] == metrics["foreign_commands"]


@pytest.mark.ros
@pytest.mark.slow
def test_a_stray_reference_during_a_lockstep_launch_is_refused_and_the_trace_equals_the_clean_run(
        nodes, ros_peer, tmp_path, clean_lockstep):
    _, clean = clean_lockstep
    bag = tmp_path / "stray"
    proc = _launch(nodes, bag, *_paced(tmp_path))
    assert ros_peer.spin_until(lambda: _plant_running(ros_peer), 120.0), proc.output()
    stray = ros_peer.node.create_publisher(JointState, "/driveline/reference", messages.DATA_QOS)
    sent = []

    def answer(msg: Clock) -> None:
        # A plausible reference (on the grid, for the current sample) that is wrong: 400 Nm.
        ref = JointState()
        ref.header.stamp = msg.clock
        ref.name = list(REFERENCE_FIELDS)
        ref.position = [400.0, 0.0, 0.0, 0.0, 150.0, 0.5]
        stray.publish(ref)
        sent.append(messages.stamp_ns(msg.clock))

    ros_peer.node.create_subscription(Clock, "/clock", answer, messages.DATA_QOS)
    while proc.alive():
        ros_peer.spin_for(0.05)
    _finished(proc)
    assert len(sent) > 50, len(sent)
    trace = read_trace(bag)
    _assert_same_trace(trace, clean)
    assert trace.metadata["foreign_references"]["count"] > 50


@pytest.mark.ros
@pytest.mark.slow
def test_a_controller_started_during_a_realtime_launch_is_refused(nodes, ros_peer, tmp_path, clean_lockstep):
    clean_metrics, clean = clean_lockstep
    bag = tmp_path / "realtime"
    proc = _launch(nodes, bag, "--duration", "10.0", "--mode", "realtime")
    _wait_until_the_launch_runs(ros_peer, proc)
    # Under the normal scheduler: a second SCHED_FIFO process starting up on two cores can stall
    # the launch's own controller past the 50 ms time-out, which is not what this test is about.
    rogue = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", "-p", "thread_priority:=0",
                        "-r", "__node:=rogue", name="rogue")
    assert ros_peer.spin_until(lambda: "rogue" in ros_peer.node.get_node_names(), 60.0), rogue.output()
    assert proc.alive() and _plant_running(ros_peer), "the rogue must join while the launch runs"
    metrics, out = _finished(proc)
    assert rogue.alive(), rogue.output()
    assert metrics["foreign_commands"] > 0 and "second writer on /clutch/command (/rogue)" in out, out
    trace = read_trace(bag)
    assert trace.metadata["foreign_commands"]["writers"] == ["/rogue"]
    status = [(messages.stamp_ns(msg.header.stamp), {kv.key: kv.value for kv in msg.status[0].values})
              for record, msg in BagReader(bag).decoded() if record.topic == "/driveline/status"]
    # Every command applied came from the launch's own controller: one bound writer all through.
    bound = {v["command_writer"] for _, v in status if v.get("command_writer")}
    assert len(bound) == 1 and bound.pop().startswith("/controller#"), bound
    # Real time is not bit-exact. A participant joining can stall the launch's own controller past
    # the 50 ms time-out on this loaded 2-core machine (seen: 0.3 s, once per run at the join), and
    # the fail-safe then opens the clutch; so the launch is compared with the clean one up to the
    # first fail-safe sample, and the fail-safe may hold at most 5 % of the samples.
    failsafe = np.array([v["failsafe"] == "true" for _, v in status])
    assert failsafe.mean() < 0.05, failsafe.sum()
    onset = min((stamp for stamp, v in status if v["failsafe"] == "true"), default=None)
    end = clean.time[-1] if onset is None else min(clean.time[-1], (onset - 10_000_000) * 1e-9)
    common = np.flatnonzero(trace.time <= end + 1e-9)
    assert common.size > 150, "the comparison must reach past lock-up"
    np.testing.assert_array_equal(trace.time[common], clean.time[common])
    deviation = np.max(np.abs(trace.shaft_torque[common] - clean.shaft_torque[common]))
    assert deviation < 50.0, deviation
    if not failsafe.any():  # then it is the clean launch, not the mix of two laws
        assert metrics["lockup_time_s"] == pytest.approx(clean_metrics["lockup_time_s"], abs=0.05)
        assert metrics["max_abs_jerk_mps3"] < 1.5 * clean_metrics["max_abs_jerk_mps3"]


def test_a_keystore_runs_each_node_under_its_enclave_with_security_enforced(tmp_path):
    from clutch_ros.ros import launcher

    args = launcher._parser().parse_args(["--keystore", str(tmp_path), "--controller", "pi"])
    (tmp_path / "secured").mkdir()
    commands = launcher.node_arguments(args, tmp_path / "bag", tmp_path / "secured")
    for name, argv in commands.items():
        assert argv[:4] == [name, "--ros-args", "--enclave", f"/clutch_ros/{name}"], argv
    (tmp_path / "plain").mkdir()
    plain = launcher.node_arguments(launcher._parser().parse_args([]), tmp_path / "bag", tmp_path / "plain")
    assert all("--enclave" not in argv for argv in plain.values())
    env = launcher.secure_environment({"ROS_DOMAIN_ID": "7"}, tmp_path)
    assert env["ROS_SECURITY_ENABLE"] == "true" and env["ROS_SECURITY_STRATEGY"] == "Enforce"
    assert env["ROS_SECURITY_KEYSTORE"] == str(tmp_path.resolve())
    assert launcher.probe_environment(env)["ROS_SECURITY_ENCLAVE_OVERRIDE"] == "/clutch_ros/launcher"


@pytest.mark.ros
def test_a_keystore_without_the_enclaves_is_refused_before_any_node_starts(nodes, tmp_path):
    # What this machine can run: the pip wheels' Fast DDS has no security plugins, and rcl
    # refuses first anyway when the keystore lacks the enclave.
    proc = _launch(nodes, tmp_path / "secure", "--duration", "1.0", "--keystore", str(tmp_path / "keystore"))
    code = proc.wait(120)
    out = proc.output()
    assert code == 2, out
    assert "SECURITY ERROR" in out and "enclaves/clutch_ros/launcher" in out, out
    assert not (tmp_path / "secure").exists()
