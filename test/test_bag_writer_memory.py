"""The writer's memory grows by one chunk index per chunk and not with the messages; its summary indexes every chunk.

mcap's writer keeps the chunk indexes for the summary it writes on close: about
1.1 kB per chunk with ten channels, whatever the number of messages in a chunk.
"""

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


def write_chunks(writer: BagWriter, clock: ManualClock, chunks: int, first: int, samples: int = 50) -> int:
    """``samples`` samples on every topic per chunk (0.5 s at 100 Hz by default); returns the next sample number."""
    k = first
    for _ in range(chunks):
        for _ in range(samples):
            for topic in TOPICS:
                writer.write(topic, PAYLOAD, log_time_ns=k * 10_000_000)
            k += 1
            clock.now += 0.5 / samples
    return k


def open_writer(path: Path, clock: ManualClock) -> BagWriter:
    writer = BagWriter(path, chunk_interval=0.5, clock=clock)
    for topic in TOPICS:
        writer.add_topic(topic, "std_msgs/msg/Float64")
    return writer


def grown_per_chunk(path: Path, chunks: int, samples: int) -> float:
    """Bytes the writer holds more after ``chunks`` chunks of ``samples`` samples per topic, per chunk."""
    clock = ManualClock()
    writer = open_writer(path, clock)
    k = write_chunks(writer, clock, 50, 0, samples)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        write_chunks(writer, clock, chunks, k, samples)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    writer.close()
    return sum(stat.size_diff for stat in after.compare_to(before, "filename")) / chunks


def test_memory_grows_by_one_chunk_index_per_chunk(tmp_path: Path) -> None:
    # 200 chunks of ten topics at 10 samples a chunk, then as many chunks of twice the messages.
    per_chunk = grown_per_chunk(tmp_path / "bag", 200, 10)
    assert per_chunk < 1280, f"{per_chunk:.0f} B per chunk"
    # What the writer keeps is per chunk (its index), not per message: 100 more messages a chunk
    # add less than 128 B to it (a reference kept per message would add 800 B or more).
    fuller = grown_per_chunk(tmp_path / "fuller", 200, 20)
    assert fuller < per_chunk + 128, f"{per_chunk:.0f} B, {fuller:.0f} B per chunk"


def test_chunk_indexes_index_every_chunk(tmp_path: Path) -> None:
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
