"""Player node: republishes the serialized messages of a bag with their recorded timing."""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from clutch_ros.bag.convert import cdr_stamp_ns, stamped_types
from clutch_ros.bag.reader import BagReader
from clutch_ros.ros.recorder import get_message
from clutch_ros.ros.runner import released_on_failure


def _qos(profiles_yaml: str) -> QoSProfile:
    """The first offered QoS profile recorded for a topic (reliable, depth 100 when none)."""
    try:
        profiles = yaml.safe_load(profiles_yaml) if profiles_yaml else None
    except yaml.YAMLError:
        profiles = None
    profile = profiles[0] if isinstance(profiles, list) and profiles and isinstance(profiles[0], dict) else {}
    reliability = (ReliabilityPolicy.BEST_EFFORT if str(profile.get("reliability")).lower() == "best_effort"
                   else ReliabilityPolicy.RELIABLE)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if str(profile.get("durability")).lower() == "transient_local"
                  else DurabilityPolicy.VOLATILE)
    depth = int(profile.get("depth") or 100)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth, 100), reliability=reliability,
                      durability=durability)


class PlayerNode(Node):
    """One publisher per replayed topic; ``play`` sends the bag once at ``rate`` times the recorded speed."""

    @released_on_failure
    def __init__(self, reader: BagReader, *, topics: Sequence[str], remap: Mapping[str, str],
                 clock_hz: float = 0.0) -> None:
        super().__init__("replay")
        self.reader = reader
        info = reader.topics()
        self.topics = list(topics)
        self.publishers_by_topic: dict[str, Any] = {}
        for name in self.topics:
            self.publishers_by_topic[name] = self.create_publisher(
                get_message(info[name].type), remap.get(name, name), _qos(info[name].metadata.get(
                    "offered_qos_profiles", "")))
        self.clock_hz = clock_hz
        self.clock_pub = self.create_publisher(Clock, "/clock", 100) if clock_hz > 0 else None
        self.published = 0

    def wait_for_subscribers(self, count: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() >= count for p in self.publishers_by_topic.values()):
                time.sleep(1.0)  # the subscriber side of a fresh match may not have seen the writer yet
                return True
            time.sleep(0.02)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        if self.clock_pub is not None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = bag_ns // 1_000_000_000, bag_ns % 1_000_000_000
            self.clock_pub.publish(msg)

    def _schedule(self, timing: str) -> list[tuple[int, Any]]:
        """(time, message) for every selected message: its log time, or with ``timing="stamp"`` its
        header stamp (messages without one keep the stamp of the message before them)."""
        stamped = stamped_types()
        schedule: list[tuple[int, Any]] = []
        last = None
        for message in self.reader.messages(self.topics):
            when = message.log_time_ns
            if timing == "stamp":
                stamp = cdr_stamp_ns(message.data) if message.type in stamped else None
                when = stamp if stamp is not None else (last if last is not None else 0)
                last = when
            schedule.append((when, message))
        if timing == "stamp":
            schedule.sort(key=lambda item: item[0])
        return schedule

    def play(self, *, rate: float, timing: str = "log") -> None:
        """Publish every selected message at its recorded log time (or header stamp), scaled by ``1 / rate``."""
        schedule = self._schedule(timing)
        if not schedule:
            return
        first = schedule[0][0]
        start = time.monotonic_ns()
        clock_period = int(1e9 / self.clock_hz) if self.clock_hz > 0 else 0
        next_clock = 0
        for when, message in schedule:
            offset = when - first
            due = start + int(offset / rate)
            while True:
                now = time.monotonic_ns()
                bag_now = first + int((now - start) * rate)
                if clock_period and now >= next_clock:
                    self._publish_clock(min(bag_now, when))
                    next_clock = now + int(clock_period / rate) if rate > 0 else now + clock_period
                if now >= due:
                    break
                wake = min(due, next_clock) if clock_period else due
                time.sleep(max(0.0, (wake - now) * 1e-9))
            self.publishers_by_topic[message.topic].publish(message.data)
            self.published += 1
        self._publish_clock(schedule[-1][0])

    def drain(self, timeout: float = 5.0) -> bool:
        """Wait until every reliable subscriber has acknowledged what was published; a process that
        exits first takes the unacknowledged samples with it."""
        publishers = list(self.publishers_by_topic.values()) + ([self.clock_pub] if self.clock_pub else [])
        return all(pub.wait_for_all_acked(Duration(seconds=timeout)) for pub in publishers)


def play(reader: BagReader, bag: str, *, topics: Sequence[str], remap: Mapping[str, str], clock_hz: float,
         rate: float, timing: str, loop: bool, wait_for_subscribers: int) -> int:
    """Republish ``topics`` of ``reader`` (the bag ``bag``) once, or again and again with ``loop``; exit status."""
    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    # SIGINT and SIGTERM end playback between two messages; the context stays valid until shutdown.
    rclpy.init(args=[sys.argv[0]], signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    node = None
    try:
        node = PlayerNode(reader, topics=topics, remap=remap, clock_hz=clock_hz)
        if wait_for_subscribers and not node.wait_for_subscribers(wait_for_subscribers, 10.0):
            print("clutch_ros replay: not every topic has a subscriber after 10 s; playing anyway", file=sys.stderr)
        while True:
            node.play(rate=rate, timing=timing)
            if not loop:
                break
        if not node.drain():
            print("clutch_ros replay: not every subscriber acknowledged the last messages", file=sys.stderr)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            print(f"replay: {node.published} messages from {bag}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
