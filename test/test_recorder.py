"""The recorder node as a separate process: nothing lost on SIGINT, readable after SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from clutch_ros.bag import BagError, BagReader, recover_bag
from clutch_ros.bag.metadata import CONFIG_RECORD, RUN_RECORD, parse_record
from clutch_ros.core.topics import TOPICS

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PUBLISHER = Path(__file__).with_name("bag_publisher.py")
TOPIC_NAMES = sorted(t.name for t in TOPICS)


def wait_until(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        time.sleep(0.05)
    return bool(predicate())


def index_of(topic: str, msg: object) -> int:
    """The sample number the test publisher encoded in a decoded message."""
    if topic == "/clock":
        return round((msg.clock.sec * 1_000_000_000 + msg.clock.nanosec) / 10_000_000)
    if topic == "/driver/pedal":
        return round(msg.data)
    if topic in ("/driveline/status", "/driveline/launch", "/controller/status", "/estimator/status"):
        return int({kv.key: kv.value for kv in msg.status[0].values}["index"])
    if topic == "/vehicle/twist":
        return round(msg.twist.linear.x)
    if topic == "/vehicle/accel":
        return round(msg.accel.linear.x)
    names = list(msg.name)
    if topic in ("/driveline/joint_states", "/driveline/sensors", "/driveline/estimate"):
        return round(msg.velocity[names.index("engine")])
    if topic == "/clutch/command":
        return round(msg.effort[names.index("clutch")])
    return round(msg.position[names.index("shaft_torque")])


def recorded_indices(bag: Path) -> dict[str, list[int]]:
    reader = BagReader(bag)
    indices: dict[str, list[int]] = {name: [] for name in TOPIC_NAMES}
    for message, msg in reader.decoded():
        indices[message.topic].append(index_of(message.topic, msg))
    return indices


def start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, *args], stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, env=os.environ.copy())


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
    if proc.poll() is None:
        os.kill(proc.pid, sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode


def start_recorder(tmp_path: Path, bag: Path, *extra: str) -> subprocess.Popen[bytes]:
    return start(["-m", "clutch_ros", "recorder", "--ros-args", "-p", f"bag:={bag}",
                  "-p", 'run_config:="{\\"controller\\": \\"test\\", \\"duration\\": 3.0}"', *extra],
                 tmp_path / "recorder.log")


def published(log: Path) -> list[tuple[int, int]]:
    lines = log.read_text().split("\n")
    return [tuple(map(int, line.split())) for line in lines[:-1] if line]  # the last line may be partial


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_while_publishing_keeps_every_message_sent_before_it(tmp_path: Path, stop_signal: int) -> None:
    bag = tmp_path / "run"
    recorder = start_recorder(tmp_path, bag)
    pub_log = tmp_path / "published.txt"
    publisher = start([str(PUBLISHER), str(pub_log), "--count", "0", "--rate", "100"], tmp_path / "publisher.log")
    try:
        assert wait_until(lambda: pub_log.exists() and len(published(pub_log)) >= 200, timeout=60), \
            (tmp_path / "publisher.log").read_text() + (tmp_path / "recorder.log").read_text()
        signal_ns = time.time_ns()
        assert stop(recorder, stop_signal) == 0, (tmp_path / "recorder.log").read_text()
    finally:
        stop(publisher)
        stop(recorder, signal.SIGKILL)
    sent_before = [k for k, t in published(pub_log) if t < signal_ns]
    assert len(sent_before) >= 200
    indices = recorded_indices(bag)
    for name in TOPIC_NAMES:
        got = indices[name]
        assert got == list(range(len(got))), f"{name}: samples out of order or missing"
        assert len(got) >= len(sent_before), f"{name}: {len(sent_before) - len(got)} messages sent before SIGINT lost"
    # the independent reader opens the same bag and agrees on every count
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {name: len(indices[name]) for name in TOPIC_NAMES}
        for connection, _, raw in reader.messages(connections=[c for c in reader.connections
                                                              if c.topic == "/driveline/joint_states"]):
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
        assert round(msg.velocity[0]) == indices["/driveline/joint_states"][-1]
    config = parse_record(BagReader(bag).metadata[CONFIG_RECORD])
    assert config["run_config"] == {"controller": "test", "duration": 3.0}
    assert config["package_version"]
    run = parse_record(BagReader(bag).metadata[RUN_RECORD])
    assert "/bag_test_publisher" in run["parameters"]
    assert run["message_counts"]["/clock"] == len(indices["/clock"])


def test_sigkill_leaves_every_complete_chunk_readable(tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    recorder = start_recorder(tmp_path, bag, "-p", "chunk_interval:=0.2")
    pub_log = tmp_path / "published.txt"
    publisher = start([str(PUBLISHER), str(pub_log), "--count", "150", "--rate", "100"],
                      tmp_path / "publisher.log")
    try:
        assert publisher.wait(timeout=60) == 0, (tmp_path / "publisher.log").read_text()

        def all_in_complete_chunks() -> bool:
            """Every message sent is in a chunk the recorder has finished writing (read while it writes)."""
            try:
                return all(len(v) >= 150 for v in recorded_indices(bag).values())
            except BagError:  # no .mcap yet, or no complete chunk yet
                return False

        assert wait_until(all_in_complete_chunks, timeout=60), (tmp_path / "recorder.log").read_text()
        os.kill(recorder.pid, signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        stop(publisher)
        stop(recorder, signal.SIGKILL)
    assert not (bag / "metadata.yaml").exists()
    reader = BagReader(bag)
    assert reader.truncated and "footer" in reader.problem
    indices = recorded_indices(bag)
    assert all(indices[name] == list(range(150)) for name in TOPIC_NAMES), \
        {name: len(v) for name, v in indices.items()}
    # the recovered copy is a complete bag that the independent reader opens
    fixed = recover_bag(bag, tmp_path / "recovered")
    with RosbagsReader(fixed) as other:
        assert {c.topic: c.msgcount for c in other.connections} == {name: 150 for name in TOPIC_NAMES}


def test_topics_parameter_removes_and_adds_topics(tmp_path: Path) -> None:
    bag = tmp_path / "selected"
    recorder = start_recorder(tmp_path, bag, "-p", 'topics:=["-/driver/pedal", "-/clock", "/extra/pedal"]')
    pub_log = tmp_path / "published.txt"
    kept = [name for name in TOPIC_NAMES if name not in ("/driver/pedal", "/clock")]
    # The switch comes 0.6 s into the publishing: after the recorder's parameter watcher (which looks
    # for new nodes every 0.5 s) has read the value it had before, so the change has its previous value.
    publisher = start([str(PUBLISHER), str(pub_log), "--count", "90", "--switch-at", "60", "--only", *kept],
                      tmp_path / "publisher.log")
    extra = start([str(PUBLISHER), str(tmp_path / "extra.txt"), "--count", "30", "--only", "/driver/pedal",
                   "--rename", "/extra/pedal"], tmp_path / "extra.log")
    try:
        assert publisher.wait(timeout=60) == 0 and extra.wait(timeout=60) == 0, \
            (tmp_path / "publisher.log").read_text() + (tmp_path / "extra.log").read_text()
        assert stop(recorder) == 0
    finally:
        stop(publisher)
        stop(extra)
        stop(recorder, signal.SIGKILL)
    topics = BagReader(bag).topics()
    assert "/driver/pedal" not in topics and "/clock" not in topics
    assert topics["/extra/pedal"].type == "std_msgs/msg/Float64"
    assert topics["/extra/pedal"].message_count == 30
    assert topics["/driveline/joint_states"].message_count == 90
    run = parse_record(BagReader(bag).metadata[RUN_RECORD])
    (change,) = run["strategy_changes"]
    assert change["node"] == "/bag_test_publisher" and (change["previous"], change["value"]) == ("first", "second")
    assert run["parameters"]["/bag_test_publisher"]["strategy"] == "second"


@pytest.mark.parametrize(("arguments", "needle"), [
    (["-p", "compression:=gzip"], "is not one of zstd, lz4, none"),
    (["-p", "chunk_interval:=-1.0"], "chunk_interval"),
    (["-p", "run_config:=not json"], "run_config"),
])
def test_bad_parameters_end_with_a_message_not_a_traceback(tmp_path: Path, arguments: list[str],
                                                           needle: str) -> None:
    proc = start(["-m", "clutch_ros", "recorder", "--ros-args", "-p", f"bag:={tmp_path / 'b'}", *arguments],
                 tmp_path / "bad.log")
    assert proc.wait(timeout=30) == 2
    text = (tmp_path / "bad.log").read_text()
    assert needle in text and "Traceback" not in text


def test_existing_bag_is_refused(tmp_path: Path) -> None:
    existing = tmp_path / "exists"
    existing.mkdir()
    (existing / "file").write_text("x")
    proc = start(["-m", "clutch_ros", "recorder", "--ros-args", "-p", f"bag:={existing}"], tmp_path / "bad.log")
    assert proc.wait(timeout=30) == 2
    text = (tmp_path / "bad.log").read_text()
    assert "exists already" in text and "Traceback" not in text
    assert (existing / "file").read_text() == "x"


def test_best_effort_publisher_is_received_best_effort(tmp_path: Path) -> None:
    """In process (private context): a reliable subscription never matches a best-effort publisher, so the
    recorder re-subscribes best effort and records the publisher's QoS."""
    import rclpy
    import yaml
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64

    from clutch_ros.ros.recorder import RecorderNode

    context = Context()
    rclpy.init(context=context, args=[])
    try:
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter("bag", value=str(tmp_path / "best_effort")), Parameter("query_parameters", value=False)])
        other = rclpy.create_node("best_effort_publisher", context=context)
        publisher = other.create_publisher(Float64, "/driver/pedal",
                                           QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        executor.add_node(other)

        def spin_until(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
            end = time.monotonic() + timeout
            while time.monotonic() < end and not predicate():
                executor.spin_once(timeout_sec=0.02)
            return bool(predicate())

        assert spin_until(lambda: recorder.subscription_qos["/driver/pedal"] == ReliabilityPolicy.BEST_EFFORT
                          and publisher.get_subscription_count() > 0, timeout=10)
        spin_until(lambda: False, timeout=0.3)
        for k in range(20):
            publisher.publish(Float64(data=float(k)))
            spin_until(lambda: False, timeout=0.01)
        assert spin_until(lambda: recorder.writer.topics.get("/driver/pedal") is not None
                          and recorder.writer.topics["/driver/pedal"].message_count == 20, timeout=5)
        recorder.close()
        recorder.destroy_node()
        other.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    topics = BagReader(tmp_path / "best_effort").topics()
    (profile,) = yaml.safe_load(topics["/driver/pedal"].metadata["offered_qos_profiles"])
    assert profile["reliability"] == "best_effort"
    assert [round(m.data) for _, m in BagReader(tmp_path / "best_effort").decoded()] == list(range(20))


@pytest.mark.parametrize("publisher_first", [True, False], ids=["publisher_first", "recorder_first"])
def test_latched_launch_announcement_is_recorded_once(tmp_path: Path, publisher_first: bool) -> None:
    """In process (private context): the first /driveline/launch, published transient local before the
    recorder has matched it, is in the bag (read with rosbags), and its history offered again to the
    recorder's transient-local subscription is not written twice."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy

    from clutch_ros.ros import messages
    from clutch_ros.ros.recorder import RecorderNode

    bag = tmp_path / "latched"
    context = Context()
    rclpy.init(context=context, args=[])
    try:
        executor = SingleThreadedExecutor(context=context)

        def spin_until(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
            end = time.monotonic() + timeout
            while time.monotonic() < end and not predicate():
                executor.spin_once(timeout_sec=0.02)
            return bool(predicate())

        def announce(node, k: int):  # type: ignore[no-untyped-def]
            publisher = node.create_publisher(messages.DiagnosticArray, "/driveline/launch", messages.LATCHED_QOS)
            publisher.publish(messages.status_msg(k * 10_000_000, "plant", {"launch": k, "index": k}))
            return publisher

        other = rclpy.create_node("latched_publisher", context=context)
        executor.add_node(other)
        publisher = announce(other, 0) if publisher_first else None
        recorder = RecorderNode(context=context, parameter_overrides=[
            Parameter("bag", value=str(bag)), Parameter("query_parameters", value=False)])
        executor.add_node(recorder)
        if publisher is None:
            spin_until(lambda: False, timeout=0.3)
            publisher = announce(other, 0)
        assert spin_until(lambda: recorder.subscription_durability["/driveline/launch"]
                          == DurabilityPolicy.TRANSIENT_LOCAL and publisher.get_subscription_count() > 0, timeout=10)
        spin_until(lambda: False, timeout=1.0)  # the history reaches the new subscription
        publisher.publish(messages.status_msg(10_000_000, "plant", {"launch": 1, "index": 1}))
        assert spin_until(lambda: recorder.writer.topics.get("/driveline/launch") is not None
                          and recorder.writer.topics["/driveline/launch"].message_count >= 2, timeout=5)
        spin_until(lambda: False, timeout=0.5)
        recorder.close()
        recorder.destroy_node()
        other.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(bag) as reader:
        launches = [c for c in reader.connections if c.topic == "/driveline/launch"]
        indices = [index_of("/driveline/launch", typestore.deserialize_cdr(raw, connection.msgtype))
                   for connection, _, raw in reader.messages(connections=launches)]
    assert indices == [0, 1]
