"""Recorder node: writes every clutch_ros topic, as received (raw CDR), to an MCAP bag."""

from __future__ import annotations

import datetime as dt
import importlib
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.bag.layout import INFINITE_DURATION, default_qos_profile
from clutch_ros.bag.metadata import CONFIG_RECORD, RUN_RECORD, provenance
from clutch_ros.bag.recording import LIST_PARAMETERS, RecorderParams
from clutch_ros.bag.writer import BagWriteError, BagWriter
from clutch_ros.core.params import ParameterError
from clutch_ros.core.topics import TOPICS
from clutch_ros.ros.parameter_watch import ParameterWatch
from clutch_ros.ros.ros_params import ParameterSet, check_parameter_names
from clutch_ros.ros.runner import Waiter, released_on_failure, run_node

RECEIVE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)


def get_message(type_name: str) -> type:
    """The Python class of ``pkg/msg/Name``."""
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def _qos_dict(qos: QoSProfile) -> dict[str, Any]:
    def duration(d: Any) -> dict[str, int]:
        ns = int(d.nanoseconds)
        if ns >= 2**31 * 1_000_000_000:  # rmw reports "infinite" as a huge duration
            return dict(INFINITE_DURATION)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    profile = default_qos_profile(depth=qos.depth, reliability=qos.reliability.name.lower(),
                                  durability=qos.durability.name.lower(), history=qos.history.name.lower())
    profile.update(deadline=duration(qos.deadline), lifespan=duration(qos.lifespan),
                   liveliness=qos.liveliness.name.lower(),
                   liveliness_lease_duration=duration(qos.liveliness_lease_duration),
                   avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))
    return profile


class RecorderNode(Node):
    """Subscribes raw to the recorded topics and appends each message, with its receive time, to the bag."""

    @released_on_failure
    def __init__(self, **node_options: Any) -> None:
        super().__init__("recorder", allow_undeclared_parameters=True, **node_options)
        self.settings = ParameterSet(self, RecorderParams, group=NODE_PARAMETERS["recorder"][0]).values
        for name, description in LIST_PARAMETERS.items():
            self.declare_parameter(name, Parameter.Type.STRING_ARRAY, ParameterDescriptor(
                type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True, description=description))
        try:
            extra = list(self.get_parameter("topics").value or [])
        except rclpy.exceptions.ParameterUninitializedException:
            extra = []
        try:
            self.ready_topics = list(self.get_parameter("ready_topics").value or [])
        except rclpy.exceptions.ParameterUninitializedException:
            self.ready_topics = []
        check_parameter_names(self)
        self.ready = False
        self.wanted: dict[str, str] = {t.name: t.type for t in TOPICS}
        for entry in extra:
            name, _, type_name = entry.partition(":")
            if name.startswith("-"):
                self.wanted.pop(name[1:], None)
            elif name:
                self.wanted[name] = type_name or self.wanted.get(name, "")
        s = self.settings
        path = Path(s.bag) if s.bag else Path("bags") / dt.datetime.now().strftime("%Y%m%d_%H%M%S")
        try:
            config = json.loads(s.run_config) if s.run_config else {}
        except json.JSONDecodeError as exc:
            raise ParameterError("run_config", f"is not valid JSON ({exc})") from None
        try:
            self.writer = BagWriter(path, compression=s.compression, chunk_size=s.chunk_size,
                                    chunk_interval=s.chunk_interval)
        except (BagWriteError, OSError) as exc:
            raise ParameterError("bag", str(exc)) from None
        self.writer.add_metadata(CONFIG_RECORD, {
            "run_config": config, "recorder": s.to_dict(), "topics": dict(self.wanted),
            "start_time": dt.datetime.now(dt.timezone.utc).isoformat(), **provenance()})
        self.subscriptions_by_topic: dict[str, Any] = {}
        self.subscription_qos: dict[str, ReliabilityPolicy] = {}
        self.subscription_durability: dict[str, DurabilityPolicy] = {}
        # Source time of the last message recorded per topic, and, for a topic re-subscribed
        # transient local, the newest one recorded before: its publisher's history, offered
        # again to the new subscription, is not written twice.
        self.last_source_ns: dict[str, int] = {}
        self.replayed_until_ns: dict[str, int] = {}
        self.stop_at: float | None = None
        self.closed = False
        self._subscribe_known()
        self.watch = ParameterWatch(self) if s.query_parameters else None
        self.create_timer(0.1, self._tick)
        self.create_timer(0.5, self._discover)
        self.create_timer(0.05, self._check_ready)
        self.get_logger().info(f"recording {len(self.wanted)} topics to {path}")

    # -- subscriptions ------------------------------------------------------------------
    def _subscribe_known(self) -> None:
        for name, type_name in self.wanted.items():
            if type_name and name not in self.subscriptions_by_topic:
                self._subscribe(name, type_name)

    def _subscribe(self, name: str, type_name: str) -> None:
        try:
            msg_type = get_message(type_name)
        except (AttributeError, ModuleNotFoundError, ValueError) as exc:
            self.get_logger().error(f"cannot record {name}: message type {type_name!r} unknown ({exc})")
            self.wanted.pop(name, None)
            return
        reliability = ReliabilityPolicy.BEST_EFFORT if self._best_effort_publisher(name) else ReliabilityPolicy.RELIABLE
        durability = DurabilityPolicy.TRANSIENT_LOCAL if self._latched_publisher(name) else DurabilityPolicy.VOLATILE
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECEIVE_QOS.depth, reliability=reliability,
                         durability=durability)

        def on_message(data: bytes, info: dict[str, Any], topic: str = name, kind: str = type_name) -> None:
            self._record(topic, kind, data, info)

        self.subscriptions_by_topic[name] = self.create_subscription(msg_type, name, on_message, qos, raw=True)
        self.subscription_qos[name] = qos.reliability
        self.subscription_durability[name] = qos.durability

    def _latched_publisher(self, name: str) -> bool:
        """Whether the topic's publishers all keep their last messages for late subscribers (transient local).

        A transient-local subscription would not match a volatile publisher, so
        the recorder asks for the history only where every publisher offers it.
        """
        offered = [p.qos_profile.durability for p in self.get_publishers_info_by_topic(name)]
        return bool(offered) and all(d == DurabilityPolicy.TRANSIENT_LOCAL for d in offered)

    def _best_effort_publisher(self, name: str) -> bool:
        """A reliable subscription never matches a best-effort publisher; such topics are received best effort."""
        return any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                   for p in self.get_publishers_info_by_topic(name))

    def _record(self, topic: str, type_name: str, data: bytes, info: dict[str, Any]) -> None:
        if self.closed:
            return
        writer = self.writer
        if not writer.has_topic(topic):
            offered = [_qos_dict(p.qos_profile) for p in self.get_publishers_info_by_topic(topic)]
            writer.add_topic(topic, type_name, qos_profiles=offered or [default_qos_profile()])
        now = self.get_clock().now().nanoseconds
        source_ns = int(info.get("source_timestamp") or now)
        if source_ns <= self.replayed_until_ns.get(topic, -1):
            return
        self.last_source_ns[topic] = source_ns
        writer.write(topic, data, log_time_ns=now, publish_time_ns=source_ns)

    # -- timers ---------------------------------------------------------------------------
    def _tick(self) -> None:
        if not self.closed:
            self.writer.maybe_flush()

    def _check_ready(self) -> None:
        """Log 'ready' once this node's own graph shows a publisher on every ready topic."""
        if self.ready or self.closed:
            return
        if all(self.count_publishers(topic) > 0 for topic in self.ready_topics):
            self.ready = True
            self.get_logger().info(f"ready: publishers seen on {', '.join(self.ready_topics) or 'no required topic'}")

    def _discover(self) -> None:
        if self.closed or self.stop_at is not None:
            return
        types = dict(self.get_topic_names_and_types())
        for name, type_name in list(self.wanted.items()):
            if not type_name and name in types:
                self.wanted[name] = types[name][0]
                self._subscribe(name, self.wanted[name])
            elif (name in self.subscriptions_by_topic and self.subscription_qos[name] == ReliabilityPolicy.RELIABLE
                  and self._best_effort_publisher(name)):
                self.get_logger().info(f"{name} has a best-effort publisher: receiving it best effort")
                self.destroy_subscription(self.subscriptions_by_topic.pop(name))
                self._subscribe(name, type_name)
            elif (name in self.subscriptions_by_topic
                  and self.subscription_durability[name] == DurabilityPolicy.VOLATILE
                  and self._latched_publisher(name)):
                self.get_logger().info(f"{name} has a transient-local publisher: receiving its history")
                self.destroy_subscription(self.subscriptions_by_topic.pop(name))
                self.replayed_until_ns[name] = self.last_source_ns.get(name, -1)
                self._subscribe(name, type_name)
        if self.watch is not None:
            self.watch.discover()

    # -- shutdown ------------------------------------------------------------------------------
    def request_stop(self, signum: int, _frame: Any = None) -> None:
        if self.stop_at is not None:  # a second signal: close now
            self.stop_at = 0.0
            return
        self.stop_at = time.monotonic() + self.settings.drain_time

    def finished(self) -> bool:
        return self.stop_at is not None and time.monotonic() >= self.stop_at

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        parameters = self.watch.parameters if self.watch is not None else {}
        changes = self.watch.changes if self.watch is not None else []
        strategy_changes = [c for c in changes if c["name"] == "strategy"]
        controller = parameters.get("/controller", {})
        self.writer.add_metadata(RUN_RECORD, {
            "parameters": parameters, "parameter_changes": changes,
            "strategy_changes": strategy_changes, "controller": str(controller.get("strategy", "")),
            "message_counts": {n: t.message_count for n, t in self.writer.topics.items()},
            "stop_time": dt.datetime.now(dt.timezone.utc).isoformat()})
        path = self.writer.close()
        print(f"recorder: {self.writer.message_count} messages on {len(self.writer.topics)} topics in {path}",
              flush=True)


def _record(node: RecorderNode, waiter: Waiter) -> int:
    while not node.finished():
        waiter.spin_once(timeout_sec=0.05)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    # rclpy's own handlers would shut the context down at once and drop what DDS still holds;
    # here a signal starts a short drain, then the bag is closed and rclpy shut down.
    return run_node(RecorderNode, argv, body=_record, message_info=True, high_rate=True,
                    stop_handler=lambda node: node.request_stop,
                    close=RecorderNode.close)


if __name__ == "__main__":
    sys.exit(main())
