"""Direct CDR readers for the message types of the ROS contract.

:func:`clutch_ros.bag.load_trace` reads hundreds of thousands of messages from
a long recording; a general schema-driven decoder spends most of its time in
Python per field. These readers unpack exactly the fields the trace needs,
with ``struct`` at the CDR alignments (each primitive aligned to its size,
counted from the end of the 4-byte encapsulation header; strings and
sequences prefixed by a ``uint32`` length). They are checked against the
schema-driven decoder in the tests.
"""

from __future__ import annotations

import struct
from typing import Any

__all__ = ["CdrError", "joint_state", "frame_id", "vector_stamped", "diagnostic_array", "clock"]


class CdrError(ValueError):
    """The bytes do not hold a message of the expected type."""


class _Cursor:
    __slots__ = ("data", "pos", "order")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4:
            raise CdrError(f"{len(data)} bytes are too short for a CDR message")
        self.data = data
        self.order = "<" if data[1] & 1 else ">"
        self.pos = 4

    def align(self, size: int) -> None:
        offset = self.pos - 4
        self.pos += (-offset) % size

    def unpack(self, fmt: str, size: int, align: int) -> tuple[Any, ...]:
        self.align(align)
        try:
            values = struct.unpack_from(self.order + fmt, self.data, self.pos)
        except struct.error as exc:
            raise CdrError(f"message ends early at byte {self.pos} ({exc})") from None
        self.pos += size
        return values

    def uint32(self) -> int:
        return int(self.unpack("I", 4, 4)[0])

    def string(self) -> str:
        pos = self.pos + (-(self.pos - 4)) % 4
        try:
            (length,) = struct.unpack_from(self.order + "I", self.data, pos)
        except struct.error as exc:
            raise CdrError(f"message ends early at byte {pos} ({exc})") from None
        self.pos = pos + 4
        end = self.pos + length
        if length == 0 or end > len(self.data):
            raise CdrError(f"string of {length} bytes at {self.pos} does not fit the message")
        text = self.data[self.pos:end - 1].decode("utf-8", errors="replace")  # drop the terminating NUL
        self.pos = end
        return text

    def stamp(self) -> int:
        sec, nanosec = self.unpack("iI", 8, 4)
        return int(sec) * 1_000_000_000 + int(nanosec)

    def header(self) -> int:
        stamp = self.stamp()
        self.string()  # frame_id
        return stamp

    def doubles(self) -> tuple[float, ...]:
        count = self.uint32()
        if count == 0:
            return ()
        return self.unpack(f"{count}d", 8 * count, 8)

    def strings(self) -> list[str]:
        return [self.string() for _ in range(self.uint32())]


def joint_state(data: bytes) -> tuple[int, list[str], tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """``sensor_msgs/msg/JointState``: stamp (ns), names, positions, velocities, efforts."""
    c = _Cursor(data)
    stamp = c.header()
    return stamp, c.strings(), c.doubles(), c.doubles(), c.doubles()


def frame_id(data: bytes) -> str:
    """The ``frame_id`` of a message that begins with a ``std_msgs/Header``."""
    c = _Cursor(data)
    c.stamp()
    return c.string()


def vector_stamped(data: bytes) -> tuple[int, float]:
    """``TwistStamped`` or ``AccelStamped``: stamp (ns) and the ``linear.x`` component."""
    c = _Cursor(data)
    stamp = c.header()
    (x,) = c.unpack("d", 8, 8)
    return stamp, float(x)


def diagnostic_array(data: bytes) -> tuple[int, list[tuple[str, dict[str, str]]]]:
    """``diagnostic_msgs/msg/DiagnosticArray``: stamp (ns) and ``(name, {key: value})`` per status."""
    c = _Cursor(data)
    stamp = c.header()
    statuses = []
    for _ in range(c.uint32()):
        c.unpack("B", 1, 1)  # level
        name = c.string()
        c.string()  # message
        c.string()  # hardware_id
        values = {}
        for _ in range(c.uint32()):
            key = c.string()
            values[key] = c.string()
        statuses.append((name, values))
    return stamp, statuses


def clock(data: bytes) -> int:
    """``rosgraph_msgs/msg/Clock``: the time (ns)."""
    return _Cursor(data).stamp()
