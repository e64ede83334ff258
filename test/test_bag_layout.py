"""The bag layout rosbag2 expects, time-bounded chunks, and recovery of files cut at any byte."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from clutch_ros.bag import BagReader, BagWriteError, BagWriter, CorruptBagError, EmptyBagError
from clutch_ros.bag.convert import encoder
from clutch_ros.bag.schema import type_hash


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def pedal(k: int) -> bytes:
    return encoder("std_msgs/msg/Float64")({"data": float(k)})


def write_pedal_bag(path: Path, count: int, *, interval: float, step: float, compression: str = "zstd") -> Path:
    clock = FakeClock()
    with BagWriter(path, compression=compression, chunk_interval=interval, clock=clock) as writer:
        writer.add_topic("/driver/pedal", "std_msgs/msg/Float64")
        for k in range(count):
            writer.write("/driver/pedal", pedal(k), log_time_ns=10_000_000 * k + 5, publish_time_ns=10_000_000 * k)
            clock.now += step
    return path


def chunks_of(path: Path) -> list[Chunk]:
    with path.open("rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def test_metadata_yaml_is_rosbag2_version_9(tmp_path: Path) -> None:
    bag = write_pedal_bag(tmp_path / "run", 50, interval=0.5, step=0.01)
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["message_count"] == 50
    assert info["starting_time"]["nanoseconds_since_epoch"] == 5
    assert info["duration"]["nanoseconds"] == 490_000_000
    (topic,) = info["topics_with_message_count"]
    assert topic["message_count"] == 50
    meta = topic["topic_metadata"]
    assert meta == {"name": "/driver/pedal", "type": "std_msgs/msg/Float64", "serialization_format": "cdr",
                    "offered_qos_profiles": meta["offered_qos_profiles"],
                    "type_description_hash": type_hash("std_msgs/msg/Float64")}
    (qos,) = meta["offered_qos_profiles"]
    assert qos["reliability"] == "reliable" and qos["history"] == "keep_last"
    assert info["files"][0]["path"] == "run_0.mcap" and info["files"][0]["message_count"] == 50


def test_mcap_records_follow_the_ros2_profile(tmp_path: Path) -> None:
    bag = write_pedal_bag(tmp_path / "run", 20, interval=0.5, step=0.01, compression="lz4")
    with (bag / "run_0.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        (schema,) = summary.schemas.values()
        assert (schema.name, schema.encoding) == ("std_msgs/msg/Float64", "ros2msg")
        (channel,) = summary.channels.values()
        assert channel.message_encoding == "cdr"
        assert channel.metadata["topic_type_hash"] == type_hash("std_msgs/msg/Float64")
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"])[0]["durability"] == "volatile"
        assert summary.statistics.message_count == 20
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])["message_count"] == 20
        times = [(m.log_time, m.publish_time) for _, _, m in reader.iter_messages()]
    assert times == [(10_000_000 * k + 5, 10_000_000 * k) for k in range(20)]
    assert {c.compression for c in chunks_of(bag / "run_0.mcap")} == {"lz4"}


@pytest.mark.parametrize(("interval", "expected"), [(0.5, 4), (0.25, 7), (0.0, 100)])
def test_chunks_close_after_the_interval(tmp_path: Path, interval: float, expected: int) -> None:
    """100 messages 1/64 s apart: a chunk closes with the first message ``interval`` after the last close
    (messages 32, 64, 96 for 0.5 s; every 16th for 0.25 s; each one for 0), and the rest at close."""
    bag = write_pedal_bag(tmp_path / "run", 100, interval=interval, step=1 / 64)
    chunks = chunks_of(bag / "run_0.mcap")
    assert len(chunks) == expected
    assert all(c.compression == "zstd" for c in chunks)


def test_flush_puts_a_complete_chunk_on_disk(tmp_path: Path) -> None:
    clock = FakeClock()
    writer = BagWriter(tmp_path / "open", chunk_interval=10.0, clock=clock)
    writer.add_topic("/driver/pedal", "std_msgs/msg/Float64")
    for k in range(5):
        writer.write("/driver/pedal", pedal(k), log_time_ns=k)
    with pytest.raises(EmptyBagError, match="no complete chunk"):
        BagReader(tmp_path / "open")  # the messages are still in the open chunk
    clock.now = 10.0
    writer.maybe_flush()
    reader = BagReader(tmp_path / "open")
    assert reader.message_count == 5 and reader.truncated
    writer.close()
    assert not BagReader(tmp_path / "open").truncated


def test_cut_at_any_byte_recovers_exactly_the_complete_chunks(tmp_path: Path) -> None:
    bag = write_pedal_bag(tmp_path / "run", 60, interval=0.1, step=0.01)
    data = (bag / "run_0.mcap").read_bytes()
    # where each chunk ends, and the messages in it, from the intact file
    ends: list[tuple[int, int]] = []
    with (bag / "run_0.mcap").open("rb") as f:
        stream = StreamReader(f, emit_chunks=True)
        for record in stream.records:
            if isinstance(record, Chunk):
                ends.append((f.tell(), sum(isinstance(r, Message) for r in breakup_chunk(record))))
    assert len(ends) == 6
    header_end = 8 + 9 + 4 + len("ros2") + 4 + len("clutch_ros-0.1.0")
    for cut in range(header_end, len(data) - 1, 97):
        path = tmp_path / "cut.mcap"
        path.write_bytes(data[:cut])
        expected = sum(count for end, count in ends if end <= cut)
        try:
            reader = BagReader(path)
        except (CorruptBagError, EmptyBagError):
            assert expected == 0
            continue
        values = [round(m.data) for _, m in reader.decoded()]
        assert values == list(range(len(values))), cut
        assert len(values) == expected, cut
        assert reader.truncated


def test_writer_refuses_existing_bags_and_unknown_topics(tmp_path: Path) -> None:
    bag = write_pedal_bag(tmp_path / "run", 3, interval=0.5, step=0.01)
    with pytest.raises(BagWriteError, match="exists already"):
        BagWriter(bag)
    with BagWriter(tmp_path / "other") as writer:
        with pytest.raises(BagWriteError, match="was not added"):
            writer.write("/nope", b"", log_time_ns=0)
        writer.add_topic("/a", "std_msgs/msg/Float64")
        with pytest.raises(BagWriteError, match="already recorded as std_msgs/msg/Float64"):
            writer.add_topic("/a", "sensor_msgs/msg/JointState")
    with pytest.raises(BagWriteError, match="compression"):
        BagWriter(tmp_path / "third", compression="gzip")


def test_foxglove_layout_refers_to_recorded_topics_and_fields() -> None:
    """Every panel of config/foxglove_layout.json exists, plots a contract topic, and indexes the joints
    in the order the plant publishes them."""
    import json
    import re

    from clutch_ros.core.topics import JOINTS, TOPICS

    layout = json.loads((Path(__file__).parents[1] / "config" / "foxglove_layout.json").read_text())
    panels = layout["configById"]

    def leaves(node: object) -> list[str]:
        if isinstance(node, str):
            return [node]
        assert isinstance(node, dict)
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    names = {t.name for t in TOPICS}
    labels = {}
    for panel in panels.values():
        for entry in panel["paths"]:
            topic = re.match(r"(/[a-z_/]+?)\.", entry["value"]).group(1)
            assert topic in names, entry["value"]
            labels[entry["label"]] = entry["value"]
    joint = {name: k for k, name in enumerate(JOINTS)}
    assert labels["w_e engine"].endswith(f".velocity[{joint['engine']}]")
    assert labels["w_c clutch"].endswith(f".velocity[{joint['clutch']}]")
    assert labels["T_s shaft"].endswith(f".effort[{joint['wheel']}]")
    assert labels["T_c demand"] == "/clutch/command.effort[0]"  # commands are named clutch, engine
