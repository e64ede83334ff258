"""Read rosbag2-layout MCAP bags, including files whose writer was killed.

The reader scans the file record by record. A complete file ends in a footer;
a file cut short (the recorder got SIGKILL, or the disk filled) is read up to
its last complete chunk, and :attr:`BagReader.truncated` says so. Messages are
decoded from the ``ros2msg`` schema stored in the file itself (mcap_ros2's
dynamic decoder), so reading needs no ROS installation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from clutch_ros.bag.layout import mcap_file_in

__all__ = [
    "BagError", "BagNotFoundError", "EmptyBagError", "CorruptBagError",
    "BagMessage", "TopicSummary", "BagReader",
]

MAGIC = b"\x89MCAP0\r\n"


class BagError(Exception):
    """A bag cannot be read as needed; the message says what is wrong with which file."""


class BagNotFoundError(BagError):
    """No bag directory or MCAP file at the path."""


class EmptyBagError(BagError):
    """The file is empty or holds no messages."""


class CorruptBagError(BagError):
    """The file is not MCAP, or its first records are unreadable."""


@dataclasses.dataclass(frozen=True, slots=True)
class BagMessage:
    """One recorded message: serialized CDR ``data`` and its MCAP times (ns)."""

    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclasses.dataclass
class TopicSummary:
    name: str
    type: str
    message_count: int
    metadata: dict[str, str]


class BagReader:
    """An MCAP bag (a rosbag2 directory or a ``.mcap`` file) opened for reading.

    Opening scans the file once: topics, message counts, metadata records,
    first and last log times, and whether the file is complete.

    Raises
    ------
    BagNotFoundError, EmptyBagError, CorruptBagError
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            found = mcap_file_in(self.path)
            if found is None:
                raise BagNotFoundError(f"{str(self.path)!r} is a directory with no .mcap file in it")
            self.file_path = found
        elif self.path.is_file():
            self.file_path = self.path
        else:
            raise BagNotFoundError(f"no bag at {str(self.path)!r}")
        size = self.file_path.stat().st_size
        if size == 0:
            raise EmptyBagError(f"{str(self.file_path)!r} is empty (0 bytes)")
        with self.file_path.open("rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise CorruptBagError(f"{str(self.file_path)!r} is not an MCAP file (bad magic bytes)")
        self.profile = ""
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.counts: dict[int, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.truncated = False
        self.problem = ""
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._factory = DecoderFactory()
        for message in self._scan(collect=True):
            self.counts[message.channel_id] = self.counts.get(message.channel_id, 0) + 1
            t = message.log_time
            self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
            self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
        if not self.channels and self.truncated and not self.counts:
            raise EmptyBagError(f"{str(self.file_path)!r} holds no complete chunk ({self.problem})")

    # ------------------------------------------------------------------ scan
    def _scan(self, *, collect: bool) -> Iterator[Message]:
        """Yield every message of every readable record, in file order."""
        seen_footer = False
        with self.file_path.open("rb") as f:
            reader = StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=False)
            records = reader.records
            while True:
                try:
                    record = next(records)
                    inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                except StopIteration:
                    break
                except EndOfFile:
                    if collect:
                        self.truncated = True
                        self.problem = ("the file ends before its footer (the writer did not close it); "
                                        f"{self.file_path.stat().st_size} bytes, every complete chunk recovered")
                    break
                except Exception as exc:  # any other damage ends the readable part of the file
                    if collect:
                        self.truncated = True
                        self.problem = _describe(exc, f.tell(), self.file_path)
                    break
                for item in inner:
                    if isinstance(item, Message):
                        yield item
                    elif collect:
                        self._collect(item)
                if isinstance(record, Footer):
                    seen_footer = True
                    break
                if isinstance(record, DataEnd):
                    continue
        if collect and not seen_footer and not self.truncated:
            self.truncated = True
            self.problem = "the file ends before its footer (the writer did not close it)"

    def _collect(self, record: Any) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif type(record).__name__ == "Header":
            self.profile = record.profile

    # ------------------------------------------------------------------ views
    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def type_of(self, channel_id: int) -> str:
        channel = self.channels[channel_id]
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def topics(self) -> dict[str, TopicSummary]:
        """Topic name -> type, message count and channel metadata."""
        result: dict[str, TopicSummary] = {}
        for cid, channel in self.channels.items():
            result[channel.topic] = TopicSummary(channel.topic, self.type_of(cid), self.counts.get(cid, 0),
                                                 dict(channel.metadata))
        return result

    def channel_ids(self, topics: Iterable[str] | None) -> set[int] | None:
        if topics is None:
            return None
        wanted = set(topics)
        return {cid for cid, ch in self.channels.items() if ch.topic in wanted}

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Serialized messages in file order (log-time order for our recordings)."""
        wanted = self.channel_ids(topics)
        for m in self._scan(collect=False):
            if wanted is not None and m.channel_id not in wanted:
                continue
            channel = self.channels.get(m.channel_id)
            if channel is None:
                continue
            yield BagMessage(channel.topic, self.type_of(m.channel_id), m.log_time, m.publish_time,
                             m.sequence, bytes(m.data))

    def decoded(self, topics: Iterable[str] | None = None) -> Iterator[tuple[BagMessage, Any]]:
        """``(message, decoded)`` pairs; ``decoded`` has the fields of the ROS message as attributes."""
        wanted = self.channel_ids(topics)
        for m in self._scan(collect=False):
            if wanted is not None and m.channel_id not in wanted:
                continue
            channel = self.channels.get(m.channel_id)
            if channel is None:
                continue
            decoder = self._decoder(m.channel_id)
            yield (BagMessage(channel.topic, self.type_of(m.channel_id), m.log_time, m.publish_time,
                              m.sequence, bytes(m.data)), decoder(m.data))

    def decode(self, message: BagMessage) -> Any:
        """The decoded form of one message from :meth:`messages`."""
        for cid, channel in self.channels.items():
            if channel.topic == message.topic:
                return self._decoder(cid)(message.data)
        raise CorruptBagError(f"topic {message.topic!r} is not in {str(self.file_path)!r}")

    def _decoder(self, channel_id: int) -> Callable[[bytes], Any]:
        decoder = self._decoders.get(channel_id)
        if decoder is None:
            channel = self.channels[channel_id]
            schema = self.schemas.get(channel.schema_id)
            if schema is None:
                raise CorruptBagError(f"topic {channel.topic!r} in {str(self.file_path)!r} has no schema")
            decoder = self._factory.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise CorruptBagError(f"topic {channel.topic!r} has message encoding "
                                      f"{channel.message_encoding!r}, which cannot be decoded")
            self._decoders[channel_id] = decoder
        return decoder

    def describe(self) -> str:
        """A short human-readable summary (like ``ros2 bag info``)."""
        lines = [f"bag:       {self.path}", f"file:      {self.file_path.name}",
                 f"messages:  {self.message_count}"]
        if self.start_ns is not None and self.end_ns is not None:
            lines.append(f"duration:  {(self.end_ns - self.start_ns) * 1e-9:.3f} s")
        if self.truncated:
            lines.append(f"truncated: {self.problem}")
        for name, info in sorted(self.topics().items()):
            lines.append(f"  {name:<28} {info.type:<40} {info.message_count}")
        return "\n".join(lines)


def _describe(exc: BaseException, offset: int, path: Path) -> str:
    text = str(exc) or type(exc).__name__
    return f"unreadable record near byte {offset} of {path.name} ({type(exc).__name__}: {text}); " \
           "everything before it was recovered"
