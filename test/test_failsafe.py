"""The command guard: validation of incoming commands and the fail-safe time-out."""

import math

import pytest

from clutch_ros.control.failsafe import SAFE_COMMAND, CommandGuard, parse_command
from clutch_ros.core.signals import Command

MS = 1_000_000


@pytest.mark.parametrize(("names", "efforts", "reason"), [
    (["clutch", "engine"], [math.nan, 10.0], "non-finite"),
    (["clutch", "engine"], [10.0, math.inf], "non-finite"),
    (["clutch", "engine"], [-1.0, 10.0], "negative"),
    (["clutch"], [10.0], "no joint named 'engine'"),
    (["engine", "wheel"], [1.0, 2.0], "no joint named 'clutch'"),
    (["clutch", "engine"], [1.0], "2 joint names but 1 efforts"),
    (["clutch", "engine"], [1e9, 0.0], "beyond"),
])
def test_bad_commands_are_rejected_with_a_reason(names, efforts, reason):
    command, why = parse_command(names, efforts)
    assert command is None
    assert reason in why


def test_joints_are_looked_up_by_name_not_index():
    command, why = parse_command(["engine", "clutch"], [40.0, 120.0])
    assert why == ""
    assert command == Command(clutch_torque=120.0, engine_torque=40.0)


def test_guard_holds_the_latest_command_and_times_out_to_the_safe_command():
    guard = CommandGuard(timeout_ns=50 * MS)
    assert guard.command(now_ns=0) == SAFE_COMMAND and guard.failsafe  # nothing received yet
    assert guard.offer(["clutch", "engine"], [80.0, 30.0], stamp_ns=10 * MS, now_ns=1 * MS) == ""
    assert guard.command(now_ns=40 * MS) == Command(80.0, 30.0)
    assert not guard.failsafe
    assert guard.command(now_ns=52 * MS) == SAFE_COMMAND
    assert guard.failsafe and guard.failsafe_events == 2


def test_guard_counts_out_of_order_duplicate_future_and_garbage_commands():
    guard = CommandGuard(timeout_ns=50 * MS)
    assert guard.offer(["clutch", "engine"], [1.0, 1.0], stamp_ns=20 * MS, now_ns=0) == ""
    assert "not newer" in guard.offer(["clutch", "engine"], [2.0, 1.0], stamp_ns=20 * MS, now_ns=0)
    assert "not newer" in guard.offer(["clutch", "engine"], [2.0, 1.0], stamp_ns=10 * MS, now_ns=0)
    assert "ahead" in guard.offer(["clutch", "engine"], [2.0, 1.0], stamp_ns=90 * MS, now_ns=0, newest_ns=30 * MS)
    assert "non-finite" in guard.offer(["clutch", "engine"], [math.nan, 1.0], stamp_ns=30 * MS, now_ns=0)
    assert guard.rejected_total == 4
    assert guard.rejected == {"old or duplicate stamp": 2, "future stamp": 1, "non-finite": 1}
    assert guard.latest == Command(1.0, 1.0)


def test_stamp_filter_rejects_off_grid_old_and_far_stamps_and_tolerates_a_little_reordering():
    from clutch_ros.control.failsafe import StampFilter

    f = StampFilter(10 * MS, reorder_ns=10 * MS)
    assert f.check(0, now_ns=0) == ""
    assert f.check(20 * MS, now_ns=1) == ""
    assert f.check(10 * MS, now_ns=2) == ""          # one sample behind: tolerated
    assert f.last_ns == 20 * MS
    assert "older" in f.check(0, now_ns=3)           # two behind: refused
    assert "grid" in f.check(25 * MS, now_ns=4)
    assert "jumps" in f.check(5_000 * MS, now_ns=5)
    assert f.check(5_000 * MS, now_ns=5 + 2_000 * MS) == ""  # after a second without input: a new time line
    assert f.rejected == 3
