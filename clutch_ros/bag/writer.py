"""Write serialized (CDR) messages to a rosbag2-layout MCAP bag.

The writer never deserializes: it takes the bytes a raw subscription hands
over and stores them with the ``ros2msg`` schema of their type. Chunks are
compressed (zstd or lz4) and closed both when they reach ``chunk_size`` bytes
and when ``chunk_interval`` seconds have passed since the last one, so a
process that dies without closing the file loses at most the last interval:
every complete chunk before it stays readable (:mod:`clutch_ros.bag.reader`
recovers such files).

mcap's writer keeps one chunk index per chunk in memory until it writes the
summary on close: about 1 kB per chunk with nine or ten channels, so at the
recorder's two chunks a second (``chunk_interval`` 0.5 s) memory grows by
about 7.4 MB per hour of recording.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from clutch_ros import __version__
from clutch_ros.bag.layout import TopicInfo, bag_metadata, default_qos_profile, qos_profiles_yaml, write_metadata_yaml
from clutch_ros.bag.schema import message_definition, type_hash

__all__ = ["BagWriter", "BagWriteError", "COMPRESSIONS"]

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class BagWriteError(RuntimeError):
    """The bag cannot be created or written; names the path or topic."""


class BagWriter:
    """A rosbag2-layout MCAP bag open for writing.

    Parameters
    ----------
    path : path
        Bag directory to create; the MCAP file inside is ``<name>_0.mcap``.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int, bytes
        Uncompressed size at which a chunk is closed.
    chunk_interval : float, s
        Longest time a message waits in an open chunk (0 closes one per message).
    overwrite : bool
        Allow an existing, empty directory (a non-empty one is always refused).
    clock : callable
        Monotonic seconds, for the chunk interval.
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 chunk_interval: float = 0.5, overwrite: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if compression not in COMPRESSIONS:
            raise BagWriteError(f"compression {compression!r} is not one of {', '.join(COMPRESSIONS)}")
        if chunk_size <= 0:
            raise BagWriteError(f"chunk_size must be positive, got {chunk_size!r}")
        if chunk_interval < 0.0:
            raise BagWriteError(f"chunk_interval must be >= 0 s, got {chunk_interval!r}")
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir()) or not overwrite):
            raise BagWriteError(f"bag directory {str(self.path)!r} exists already; choose a new path")
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_path = self.path / f"{self.path.name}_0.mcap"
        self.compression = compression
        self.chunk_interval = float(chunk_interval)
        self._clock = clock
        self._stream = self.file_path.open("wb")
        self._mcap = McapWriter(self._stream, chunk_size=chunk_size, compression=COMPRESSIONS[compression])
        self._mcap.start(profile="ros2", library=f"clutch_ros-{__version__}")
        self._stream.flush()  # a file killed before its first chunk still shows it is MCAP
        self._topics: dict[str, TopicInfo] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._pending = 0
        self._last_flush = clock()
        self.start_ns: int | None = None
        self.end_ns = 0
        self.custom_data: dict[str, str] = {}
        self.closed = False

    # ------------------------------------------------------------------ topics
    def add_topic(self, name: str, type_name: str, *, qos_profiles: Sequence[Mapping[str, Any]] | None = None,
                  definition: str | None = None, rihs01: str | None = None) -> int:
        """Register ``name`` with message type ``type_name`` (``pkg/msg/Name``); returns the channel id.

        The schema text and type hash are read from the installed interface
        files unless given.
        """
        self._check_open()
        if name in self._channels:
            known = self._topics[name].type
            if known != type_name:
                raise BagWriteError(f"topic {name!r} is already recorded as {known}, not {type_name}")
            return self._channels[name]
        if type_name not in self._schemas:
            text = definition if definition is not None else message_definition(type_name)
            self._schemas[type_name] = self._mcap.register_schema(type_name, "ros2msg", text.encode("utf-8"))
        profiles = [dict(p) for p in (qos_profiles if qos_profiles is not None else [default_qos_profile()])]
        digest = rihs01 if rihs01 is not None else type_hash(type_name)
        channel = self._mcap.register_channel(
            topic=name, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": qos_profiles_yaml(profiles), "topic_type_hash": digest})
        self._channels[name] = channel
        self._topics[name] = TopicInfo(name=name, type=type_name, type_hash=digest, qos_profiles=profiles)
        self._sequence[name] = 0
        return channel

    def has_topic(self, name: str) -> bool:
        return name in self._channels

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self._topics.values())

    # ---------------------------------------------------------------- messages
    def write(self, topic: str, data: bytes, *, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized message; ``log_time_ns`` is the receive time (ns)."""
        self._check_open()
        channel = self._channels.get(topic)
        if channel is None:
            raise BagWriteError(f"topic {topic!r} was not added to the bag")
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(channel_id=channel, log_time=log_time_ns, data=bytes(data),
                               publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                               sequence=self._sequence[topic])
        self._sequence[topic] += 1
        self._topics[topic].message_count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)
        self._pending += 1
        self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Close the open chunk if it is older than ``chunk_interval``; returns whether it did."""
        if self._pending and self._clock() - self._last_flush >= self.chunk_interval:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and push everything to the operating system."""
        self._check_open()
        self._mcap.flush()
        self._pending = 0
        self._last_flush = self._clock()

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Add an MCAP metadata record; values that are not strings are stored as JSON-like YAML."""
        self._check_open()
        self._mcap.add_metadata(name, {str(k): v if isinstance(v, str) else yaml.safe_dump(v).strip()
                                       for k, v in data.items()})
        self._stream.flush()

    # ------------------------------------------------------------------- close
    def close(self) -> Path:
        """Write the summary, the rosbag2 metadata record and ``metadata.yaml``; returns the bag directory."""
        if self.closed:
            return self.path
        information = bag_metadata(file_name=self.file_path.name, topics=list(self._topics.values()),
                                   start_ns=self.start_ns or 0, end_ns=self.end_ns, custom_data=self.custom_data)
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(
            information, default_flow_style=False, sort_keys=False).strip()})
        self._mcap.finish()
        self._stream.close()
        self.closed = True
        write_metadata_yaml(self.path, information)
        return self.path

    def _check_open(self) -> None:
        if self.closed:
            raise BagWriteError(f"bag {str(self.path)!r} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
