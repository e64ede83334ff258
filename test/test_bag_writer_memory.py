"""The writer's memory does not grow with the recording, and its spooled summary is a correct MCAP index."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader

from clutch_ros.bag import BagReader, BagWriter

TOPICS = [f"/signal_{k}" for k in range(10)]
PAYLOAD = bytes(12)  # the writer never decodes what it stores


class ManualClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def write_chunks(writer: BagWriter, clock: ManualClock, chunks: int, first: int) -> int:
    """Fifty samples on every topic per chunk (0.5 s at 100 Hz); returns the next sample number."""
    k = first
    for _ in range(chunks):
        for _ in range(50):
            for topic in TOPICS:
                writer.write(topic, PAYLOAD, log_time_ns=k * 10_000_000)
            k += 1
            clock.now += 0.01
    return k


def open_writer(path: Path, clock: ManualClock) -> BagWriter:
    writer = BagWriter(path, chunk_interval=0.5, clock=clock)
    for topic in TOPICS:
        writer.add_topic(topic, "std_msgs/msg/Float64")
    return writer


def test_memory_per_chunk_stays_flat(tmp_path: Path) -> None:
    clock = ManualClock()
    writer = open_writer(tmp_path / "bag", clock)
    k = write_chunks(writer, clock, 50, 0)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        write_chunks(writer, clock, 400, k)  # 200 s of a 100 Hz, ten-topic recording
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(stat.size_diff for stat in after.compare_to(before, "filename"))
    writer.close()
    # Held as objects, the chunk indexes alone would be about 1 kB per chunk (400 kB here).
    assert grown < 80 * 1024, f"{grown / 400:.0f} B per chunk"


def test_spooled_chunk_indexes_index_every_chunk(tmp_path: Path) -> None:
    clock = ManualClock()
    writer = open_writer(tmp_path / "bag", clock)
    samples = write_chunks(writer, clock, 40, 0)
    path = writer.close()
    with open(writer.file_path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) == 40
        assert summary.statistics is not None and summary.statistics.message_count == samples * len(TOPICS)
        starts = [index.message_start_time for index in summary.chunk_indexes]
        assert starts == sorted(starts) and starts[0] == 0
        for index in summary.chunk_indexes:
            assert set(index.message_index_offsets) == set(summary.channels)
        # The indexed read path (the summary's chunk indexes) returns every message in time order.
        times = [message.log_time for _, _, message in reader.iter_messages(topics=[TOPICS[3]])]
    assert times == [k * 10_000_000 for k in range(samples)]
    ours = BagReader(path)
    assert ours.message_count == samples * len(TOPICS)
    with RosbagsReader(path) as other:
        assert other.message_count == samples * len(TOPICS)
