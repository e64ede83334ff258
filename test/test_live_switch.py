"""Strategy switches on a running stack, through the node processes: no state unanswered, no fail-safe."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock

from clutch_ros.control.base import make_controller
from clutch_ros.control.supervisor import ControllerParams, controller_options
from clutch_ros.core.params import DrivelineParams
from clutch_ros.ros import messages

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CASES = {
    # real time: the explicit MPC, its locator on disk already, while ten short-lived participants join, echo
    # one message and leave; the niced child still took 13 s to build it at a load average of 11 (from an empty
    # cache 10-36 s, more than a launch should last in a test)
    "realtime": ("empc", 20.0, 10, True),
    # lock-step: the online MPC from an empty cache, which takes seconds to build (its modules, its solver)
    "lockstep": ("mpc", 12.0, 0, False),
}
"""Per mode: the strategy switched to from pwlq (and back), the launch's duration (s), the echo visitors, whether
the locator cache is warm."""
FIRST_SWITCH_S = 1.0
"""Simulated time of the first switch; each further one follows 0.5 s after the previous took effect."""
ECHO = """
import sys, time, rclpy
from geometry_msgs.msg import TwistStamped
rclpy.init()
node = rclpy.create_node('echo_once')
got = []
node.create_subscription(TwistStamped, '/vehicle/twist', got.append, 10)
end = time.monotonic() + 20
while not got and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node()
rclpy.shutdown()
sys.exit(0 if got else 1)
"""
"""A visitor as ``ros2 topic echo --once /vehicle/twist`` is: joins, takes one message, leaves."""


def read_bag(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of the bag, decoded with rosbags, by topic: (header stamp in ns, message)."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    topics: dict[str, list[tuple[int, object]]] = {}
    with RosbagsReader(bag) as reader:
        for connection, _, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            header = getattr(msg, "header", None)
            stamp = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec if header is not None else -1
            topics.setdefault(connection.topic, []).append((stamp, msg))
    return topics


def values(msg: object) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.status[0].values}  # type: ignore[attr-defined]


@pytest.mark.parametrize("mode", [
    pytest.param("realtime", marks=pytest.mark.xfail(
        strict=False, reason="real time on this loaded 2-core machine (load average 5-13) still has fail-safe "
                             "events away from the switch: in the runs looked at, a plant sample 65-322 ms late, or "
                             "commands missing for 60 ms with every answer under 1.2 ms, 7 s after the switches; "
                             "the answers around the handover stayed under 1 ms")),
    "lockstep",
])
def test_switches_keep_every_state_answered_and_never_trip_the_failsafe(mode, ros_peer, tmp_path, request):
    target, duration, echoes, warm = CASES[mode]
    switches = (target, "pwlq")
    bag = tmp_path / "bag"
    env = os.environ.copy()
    if warm:  # the session's cache, with the packaged partition's locator in it
        make_controller(target, DrivelineParams(), controller_options(target, ControllerParams()))
    else:
        env["CLUTCH_ROS_CACHE_DIR"] = str(tmp_path / "cache")  # empty: nothing built before
        (tmp_path / "cache").mkdir()
    cmd = [sys.executable, "-m", "clutch_ros", "launch", "--no-domain-check", "--mode", mode,
           "--duration", str(duration), "--controller", "pwlq", "--bag", str(bag), "--no-plot", "--json"]
    if mode == "lockstep":
        cmd += ["--params-file", str(tmp_path / "pace.yaml")]
        (tmp_path / "pace.yaml").write_text("plant:\n  ros__parameters:\n    lockstep_speed_limit: 1.0\n")
    node = ros_peer.node
    client = node.create_client(SetParameters, "/controller/set_parameters")
    sim_ns = [-1]
    node.create_subscription(Clock, "/clock", lambda m: sim_ns.__setitem__(0, messages.stamp_ns(m.clock)),
                             messages.DATA_QOS)
    active: dict[str, int] = {}  # strategy -> simulated time it was first seen in control (ns)

    def on_status(msg: DiagnosticArray) -> None:
        active.setdefault(values(msg)["strategy"], messages.stamp_ns(msg.header.stamp))

    node.create_subscription(DiagnosticArray, "/controller/status", on_status, messages.DATA_QOS)
    with open(tmp_path / "launch.log", "wb") as log:
        launch = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    request.addfinalizer(lambda: launch.poll() is None and launch.kill())
    visitors: list[subprocess.Popen[bytes]] = []

    def end_visitors() -> None:
        for visitor in visitors:
            if visitor.poll() is None:
                visitor.kill()
            visitor.wait()

    request.addfinalizer(end_visitors)
    answers: list[tuple[str, float, bool, str]] = []
    pending = list(switches)
    future = None
    sent = 0.0
    due_ns = round(FIRST_SWITCH_S * 1e9)
    while launch.poll() is None:
        ros_peer.executor.spin_once(timeout_sec=0.005)
        # one visitor after another once the launch runs, while the first switch is pending
        if sim_ns[0] >= 0 and len(visitors) < echoes and all(v.poll() is not None for v in visitors):
            visitors.append(subprocess.Popen([sys.executable, "-c", ECHO], env=env, stdout=subprocess.DEVNULL,
                                             stderr=subprocess.DEVNULL, start_new_session=True))
        if answers and answers[-1][0] in active:
            due_ns = max(due_ns, active[answers[-1][0]] + 500_000_000)
        if (future is None and pending and sim_ns[0] >= due_ns and client.service_is_ready()
                and (not answers or answers[-1][0] in active)):
            strategy = pending[0]
            sent = time.monotonic()
            future = client.call_async(SetParameters.Request(
                parameters=[Parameter("strategy", value=strategy).to_parameter_msg()]))
        if future is not None and future.done():
            result = future.result().results[0]
            answers.append((pending.pop(0), time.monotonic() - sent, result.successful, result.reason))
            future = None
    end_visitors()
    out = (tmp_path / "launch.log").read_text()
    assert launch.returncode == 0, out
    assert [(name, ok) for name, _, ok, _ in answers] == [(target, True), ("pwlq", True)], (answers, out)
    assert len(visitors) >= min(echoes, 3)  # one after another: some 4 s each at a load average of 11
    # Accepted and pending at once (the slack is the service round trip on a loaded machine).
    assert all(seconds < 0.5 for _, seconds, _, _ in answers), answers

    topics = read_bag(bag)
    states = {stamp for stamp, _ in topics["/driveline/joint_states"]}
    commands = {stamp for stamp, _ in topics["/clutch/command"]}
    unanswered = len(states - commands)
    plant = values(topics["/driveline/status"][-1][1])
    # where a fail-safe came from: a late plant sample (deadline error) or a late answer (round trip), in ms
    late = [(stamp * 1e-9, float(v["deadline_error_us"]) * 1e-3, float(v["round_trip_us"]) * 1e-3)
            for stamp, v in ((stamp, values(msg)) for stamp, msg in topics["/driveline/status"])
            if float(v["deadline_error_us"]) > 20_000 or float(v["round_trip_us"]) > 20_000]
    assert int(plant["failsafe_events"]) == 0, (late, plant, out)
    if mode == "lockstep":
        assert unanswered == 0
    else:
        assert unanswered <= 0.01 * len(states), (unanswered, len(states))
    status = [(stamp, values(msg)) for stamp, msg in topics["/controller/status"]]
    active = [s["strategy"] for _, s in status]
    # pwlq, then the target, then pwlq again, each switch once and pending for a while before it takes effect.
    runs = [name for k, name in enumerate(active) if k == 0 or active[k - 1] != name]
    assert runs == ["pwlq", target, "pwlq"], runs
    assert any(s["pending_strategy"] == target and s["strategy"] == "pwlq" for _, s in status)
    assert int(status[-1][1]["switches"]) == 2
    assert len(topics.get("/driveline/launch", [])) >= 1  # the latched start-of-launch announcement
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics  # the launch was analysed
