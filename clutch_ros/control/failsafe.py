"""Validation of incoming actuator commands and the plant's fail-safe reaction.

A command is rejected when a value is NaN, Inf or out of range, when a joint
name is missing, or when its stamp is not newer than the last accepted one
(out of order or duplicate) or ahead of the plant's current sample. When
no valid command has arrived for ``timeout_ns``, the plant falls back to the
safe command: clutch demand zero (the actuator rate limit ramps the clutch
open) and engine torque request zero (the idle governor holds idle).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

from clutch_ros.core.signals import Command

__all__ = ["CommandGuard", "SAFE_COMMAND", "WriterBinding", "parse_command", "writer_node"]

SAFE_COMMAND = Command(clutch_torque=0.0, engine_torque=0.0)

COMMAND_LIMIT = 1e4
"""Largest magnitude (Nm) a command value may have before it counts as garbage."""


def parse_command(names: Sequence[str], efforts: Sequence[float]) -> tuple[Command | None, str]:
    """Command from the joint names and efforts of a ``/clutch/command`` message.

    Returns the command and ``""``, or ``None`` and the reason for rejecting it.
    """
    if len(names) != len(efforts):
        return None, f"{len(names)} joint names but {len(efforts)} efforts"
    lookup = dict(zip(names, efforts))
    for joint in ("clutch", "engine"):
        if joint not in lookup:
            return None, f"no joint named '{joint}'"
    clutch, engine = float(lookup["clutch"]), float(lookup["engine"])
    if not (math.isfinite(clutch) and math.isfinite(engine)):
        return None, f"non-finite value (clutch {clutch!r}, engine {engine!r})"
    if clutch < 0.0:
        return None, f"negative clutch torque demand {clutch!r}"
    if abs(clutch) > COMMAND_LIMIT or abs(engine) > COMMAND_LIMIT:
        return None, f"value beyond {COMMAND_LIMIT:g} Nm (clutch {clutch!r}, engine {engine!r})"
    return Command(clutch_torque=clutch, engine_torque=engine), ""


class CommandGuard:
    """Holds the latest valid command and decides when the fail-safe acts.

    Times are integer nanoseconds on whatever clock the caller uses (simulation
    time in real-time mode, wall time for the lock-step time-out).
    """

    def __init__(self, timeout_ns: int) -> None:
        self.timeout_ns = int(timeout_ns)
        self.rejected: Counter[str] = Counter()
        self.reset()

    def reset(self) -> None:
        self.latest: Command | None = None
        self.latest_stamp_ns = -1
        self.received_at_ns: int | None = None
        self.failsafe = False
        self.failsafe_events = 0

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def offer(self, names: Sequence[str], efforts: Sequence[float], stamp_ns: int, now_ns: int,
              *, newest_ns: int | None = None, oldest_ns: int | None = None) -> str:
        """Consider one incoming command; returns ``""`` if accepted, else the reason.

        ``newest_ns`` is the stamp of the plant's current sample: a command
        stamped later than that answers no sample and is rejected. A command
        stamped before ``oldest_ns`` answers a sample too old to act on.
        """
        command, reason = parse_command(names, efforts)
        if command is not None and stamp_ns <= self.latest_stamp_ns:
            command, reason = None, f"stamp {stamp_ns} not newer than the last accepted {self.latest_stamp_ns}"
        if command is not None and newest_ns is not None and stamp_ns > newest_ns:
            command, reason = None, f"stamp {stamp_ns} ahead of the plant sample {newest_ns}"
        if command is not None and oldest_ns is not None and stamp_ns < oldest_ns:
            command, reason = None, f"stamp {stamp_ns} too old, before {oldest_ns}"
        if command is None:
            self.rejected[_category(reason)] += 1
            return reason
        self.latest = command
        self.latest_stamp_ns = stamp_ns
        self.received_at_ns = now_ns
        return ""

    def stale(self, now_ns: int) -> bool:
        return self.received_at_ns is None or now_ns - self.received_at_ns > self.timeout_ns

    def command(self, now_ns: int) -> Command:
        """The command to apply now: the latest valid one, or the safe command when stale."""
        stale = self.stale(now_ns)
        if stale and not self.failsafe:
            self.failsafe_events += 1
        self.failsafe = stale
        if stale or self.latest is None:
            return SAFE_COMMAND
        return self.latest


def _category(reason: str) -> str:
    """A short, stable key for counting rejections by kind."""
    for key in ("joint", "efforts", "non-finite", "negative", "beyond", "not newer", "ahead", "too old"):
        if key in reason:
            return {"joint": "missing joint", "efforts": "malformed", "beyond": "out of range",
                    "not newer": "old or duplicate stamp", "ahead": "future stamp",
                    "too old": "late command"}.get(key, key)
    return "other"


class StampFilter:
    """Accepts sample stamps that can belong to the running launch.

    A stamp must lie on the sample grid, be newer than the last accepted one,
    and be at most ``max_jump_ns`` ahead of it, unless nothing was accepted for
    ``resync_ns`` of wall time (then any grid stamp starts a new sequence); a
    stamp at most ``reorder_ns`` behind the newest is accepted too. This
    keeps a stray publisher with wild stamps from hijacking the time line.
    """

    def __init__(self, sample_ns: int, *, max_jump_ns: int = 1_000_000_000, resync_ns: int = 1_000_000_000,
                 reorder_ns: int = 0) -> None:
        self.sample_ns = int(sample_ns)
        self.reorder_ns = int(reorder_ns)
        self.max_jump_ns = int(max_jump_ns)
        self.resync_ns = int(resync_ns)
        self.last_ns: int | None = None
        self.accepted_at_ns = 0
        self.rejected = 0

    def check(self, stamp_ns: int, now_ns: int, *, allow_equal: bool = False) -> str:
        """``""`` if ``stamp_ns`` is plausible (and record it), else the reason."""
        reason = ""
        if stamp_ns < 0 or stamp_ns % self.sample_ns:
            reason = f"stamp {stamp_ns} is not on the {self.sample_ns} ns sample grid"
        elif self.last_ns is not None and now_ns - self.accepted_at_ns < self.resync_ns:
            if stamp_ns < self.last_ns - self.reorder_ns or (stamp_ns == self.last_ns and not allow_equal):
                reason = f"stamp {stamp_ns} is older than {self.last_ns}"
            elif stamp_ns < self.last_ns:
                return ""  # a little behind: accepted, the time line stays where it is
            elif stamp_ns - self.last_ns > self.max_jump_ns:
                reason = f"stamp {stamp_ns} jumps more than {self.max_jump_ns * 1e-9:g} s ahead of {self.last_ns}"
        if reason:
            self.rejected += 1
            return reason
        self.last_ns = stamp_ns
        self.accepted_at_ns = now_ns
        return ""


FOREIGN_WRITER = "foreign writer"
"""The kind under which a :class:`CommandGuard` counts commands from a writer other than the bound one."""


def writer_node(writer: str) -> str:
    """The node name a writer identity claims (``"/controller#1a2b..."`` -> ``"/controller"``; ``""`` if none)."""
    return writer.split("#", 1)[0]


class WriterBinding:
    """The one writer a node obeys on a topic.

    A writer is named by the identity its messages carry (the ``frame_id`` of
    their header, ``"<node>#<nonce>"``, fresh in each process; ``""`` for a writer
    that gives none). The binding takes the writer of the first message the
    caller accepts (:meth:`bind`); messages of any other writer are foreign
    (:meth:`is_foreign`), and :meth:`refuse` counts them per writer. The caller
    decides when the binding may move (:meth:`release`): when the bound writer
    has left the graph, or when it has stopped answering.
    """

    def __init__(self) -> None:
        self.writer: str | None = None
        self.foreign: Counter[str] = Counter()
        self.moves = 0

    @property
    def foreign_total(self) -> int:
        return sum(self.foreign.values())

    def is_foreign(self, writer: str) -> bool:
        return self.writer is not None and writer != self.writer

    def refuse(self, writer: str) -> None:
        self.foreign[writer] += 1

    def bind(self, writer: str) -> bool:
        """Bind to ``writer`` if nothing is bound; True if this call bound it."""
        if self.writer is not None:
            return False
        self.writer = writer
        self.moves += 1
        return True

    def release(self) -> None:
        self.writer = None

    def foreign_writers(self) -> list[str]:
        """The node names the foreign writers claim, sorted (``"?"`` for one that names none)."""
        return sorted({writer_node(w) or "?" for w in self.foreign})
