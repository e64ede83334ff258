"""Messages through DDS, the raw-CDR writer and back through three readers, compared deserialized."""

from __future__ import annotations

import array
import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from clutch_ros.bag import BagReader, BagWriter, write_trace
from clutch_ros.bag.convert import encoder
from clutch_ros.core.topics import TOPICS

pytestmark = pytest.mark.ros


def plain(value: Any) -> Any:
    """Nested plain Python values of an rclpy, mcap_ros2 or rosbags message."""
    if isinstance(value, (bytes, bytearray)):
        return value[0] if len(value) == 1 else list(value)
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (list, tuple, np.ndarray, array.array)):
        return [plain(v) for v in value]
    if hasattr(value, "get_fields_and_field_types"):
        return {k: plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not f.name.startswith("__") and not f.name.isupper()}  # constants are fields in rosbags
    if hasattr(value, "__slots__"):
        return {k: plain(getattr(value, k)) for k in value.__slots__}
    raise TypeError(f"cannot flatten {type(value)}")


def samples(k: int) -> dict[str, Any]:
    """One message per topic, every field set to a value that depends on ``k``."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import AccelStamped, TwistStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    stamp = Time(sec=100 + k, nanosec=1000 * k + 7)
    state = JointState(name=["wheel", "engine", "clutch"], position=[0.5 * k, -1.25, 3e-9],
                       velocity=[1e3 + k, 2.5, -0.125], effort=[np.pi, -np.e, 1e-300])
    state.header.stamp, state.header.frame_id = stamp, f"frame{k}"
    command = JointState(name=["clutch", "engine"], effort=[12.5 + k, -3.0])
    command.header.stamp = stamp
    twist = TwistStamped()
    twist.header.stamp, twist.twist.linear.x, twist.twist.angular.z = stamp, 1.5 * k, -0.25
    accel = AccelStamped()
    accel.header.stamp, accel.accel.linear.x, accel.accel.angular.y = stamp, 0.75, 2.0 * k
    status = DiagnosticArray()
    status.header.stamp = stamp
    status.status = [DiagnosticStatus(level=bytes([k % 3]), name="plant", message="ok" * k, hardware_id="hw",
                                      values=[KeyValue(key="mode", value="slip"), KeyValue(key="k", value=str(k))]),
                     DiagnosticStatus(level=b"\x02", name="second", values=[])]
    return {"/driveline/joint_states": state, "/clutch/command": command, "/clock": Clock(clock=stamp),
            "/driveline/reference": JointState(name=["shaft_torque"], position=[float(k)]),
            "/vehicle/twist": twist, "/vehicle/accel": accel, "/driveline/status": status,
            "/controller/status": DiagnosticArray(), "/driver/pedal": Float64(data=0.1 * k)}


@pytest.fixture(scope="module")
def wire_bytes() -> Iterator[dict[str, list[bytes]]]:
    """Three samples per topic as received by raw subscriptions over DDS (a private context)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context, args=[])
    received: dict[str, list[bytes]] = {name: [] for name in samples(0)}
    try:
        node = rclpy.create_node("roundtrip", context=context)
        publishers = {}
        for name, msg in samples(0).items():
            node.create_subscription(type(msg), name, lambda data, n=name: received[n].append(data), 10, raw=True)
            publishers[name] = node.create_publisher(type(msg), name, 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not all(p.get_subscription_count() for p in publishers.values()):
            executor.spin_once(timeout_sec=0.02)
        for k in range(3):
            for name, msg in samples(k).items():
                publishers[name].publish(msg)
        while time.monotonic() < deadline and not all(len(v) == 3 for v in received.values()):
            executor.spin_once(timeout_sec=0.02)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert all(len(v) == 3 for v in received.values()), {k: len(v) for k, v in received.items()}
    yield received


@pytest.fixture(params=["zstd", "lz4", "none"])
def bag(request: pytest.FixtureRequest, wire_bytes: dict[str, list[bytes]], tmp_path: Path) -> Path:
    types = {t.name: t.type for t in TOPICS}
    with BagWriter(tmp_path / f"bag_{request.param}", compression=request.param, chunk_interval=0.0) as writer:
        for name in wire_bytes:
            writer.add_topic(name, types[name])
        for k in range(3):
            for name, data in wire_bytes.items():
                writer.write(name, data[k], log_time_ns=1_000 * k + 10, publish_time_ns=1_000 * k)
    return tmp_path / f"bag_{request.param}"


def test_our_reader_decodes_what_was_published(bag: Path) -> None:
    reader = BagReader(bag)
    assert not reader.truncated and reader.message_count == 27
    seen = {name: 0 for name in samples(0)}
    for message, decoded in reader.decoded():
        k = seen[message.topic]
        assert plain(decoded) == plain(samples(k)[message.topic]), message.topic
        assert (message.log_time_ns, message.publish_time_ns, message.sequence) == (1_000 * k + 10, 1_000 * k, k)
        seen[message.topic] += 1


def test_rosbags_reads_the_directory_and_deserializes_every_message(bag: Path) -> None:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    seen = {name: 0 for name in samples(0)}
    with RosbagsReader(bag) as reader:
        assert reader.message_count == 27
        for connection in reader.connections:
            assert connection.digest == typestore.hash_rihs01(connection.msgtype)
            assert connection.ext.serialization_format == "cdr"
        for connection, timestamp, raw in reader.messages():
            k = seen[connection.topic]
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            assert plain(msg) == plain(samples(k)[connection.topic]), connection.topic
            assert timestamp == 1_000 * k + 10
            seen[connection.topic] += 1
    assert all(v == 3 for v in seen.values())


def test_rclpy_deserializes_the_stored_bytes(bag: Path) -> None:
    from rclpy.serialization import deserialize_message

    seen = {name: 0 for name in samples(0)}
    for message in BagReader(bag).messages():
        expected = samples(seen[message.topic])[message.topic]
        assert plain(deserialize_message(message.data, type(expected))) == plain(expected)
        seen[message.topic] += 1


def test_our_encoder_agrees_with_rclpy() -> None:
    """The encoder write_trace uses produces bytes rclpy reads back as the same message."""
    from rclpy.serialization import deserialize_message

    types = {t.name: t.type for t in TOPICS}
    for name, msg in samples(2).items():
        data = encoder(types[name])(plain(msg))
        assert plain(deserialize_message(data, type(msg))) == plain(msg), name


def test_trace_bag_opens_in_rosbags(tmp_path: Path) -> None:
    from test_analyze import synthetic

    path = write_trace(synthetic(), tmp_path / "trace")
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(path) as reader:
        states = [typestore.deserialize_cdr(raw, c.msgtype) for c, _, raw in
                  reader.messages(connections=[c for c in reader.connections if c.topic == "/driveline/joint_states"])]
    expected = synthetic()
    np.testing.assert_array_equal([s.velocity[1] for s in states], expected.clutch_speed)
    assert [list(s.name) for s in states[:1]] == [["engine", "clutch", "wheel"]]


def test_direct_cdr_readers_agree_with_the_schema_decoder(wire_bytes: dict[str, list[bytes]]) -> None:
    """Two methods: the struct-based readers load_trace uses, and mcap_ros2's schema-driven decoder."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    from clutch_ros.bag import cdr
    from clutch_ros.bag.schema import message_definition

    types = {t.name: t.type for t in TOPICS}
    factory = DecoderFactory()
    for schema_id, (name, items) in enumerate(wire_bytes.items(), start=1):  # the factory caches by schema id
        schema = Schema(id=schema_id, name=types[name], encoding="ros2msg",
                        data=message_definition(types[name]).encode())
        decode = factory.decoder_for("cdr", schema)
        for data in items:
            msg = decode(data)
            if types[name] == "sensor_msgs/msg/JointState":
                stamp, names, position, velocity, effort = cdr.joint_state(data)
                assert (names, list(position), list(velocity), list(effort)) == (
                    list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort))
            elif name in ("/vehicle/twist", "/vehicle/accel"):
                stamp, x = cdr.vector_stamped(data)
                assert x == (msg.twist if name == "/vehicle/twist" else msg.accel).linear.x
            elif types[name] == "diagnostic_msgs/msg/DiagnosticArray":
                stamp, statuses = cdr.diagnostic_array(data)
                assert statuses == [(s.name, {kv.key: kv.value for kv in s.values}) for s in msg.status]
            elif name == "/clock":
                stamp = cdr.clock(data)
            else:
                continue
            header = msg.clock if name == "/clock" else msg.header.stamp
            assert stamp == header.sec * 1_000_000_000 + header.nanosec
    with pytest.raises(cdr.CdrError):
        cdr.joint_state(wire_bytes["/driveline/joint_states"][0][:40])
