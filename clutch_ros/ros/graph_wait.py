"""Waits until named nodes are in the ROS graph; the launcher runs it as a process of its own.

``python -m clutch_ros.ros.graph_wait --timeout 60 recorder reference controller`` exits
with 0 once every named node is in the graph, and with 1, naming the missing ones on
stderr, when the time-out passes first. Each ``--recorded TOPIC`` adds the condition
that the topic has a publisher and a subscription of the recorder node, which is what
the plant's start waits for in both front ends (:mod:`clutch_ros.ros.launch_args`).
In a process of its own it takes the domain, the discovery range and the middleware
from the environment it is given, as the nodes do, and the launcher's own environment
stays as it was.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.context import Context
from rclpy.node import Node


def missing_nodes(names: Sequence[str], timeout: float, recorded: Sequence[str] = ()) -> list[str]:
    """The ``names`` that are still not in the graph after up to ``timeout`` seconds (none once all are).

    With ``recorded`` topics, also each of them that still lacks a publisher or
    the recorder's subscription (listed as ``'topic TOPIC unrecorded'``).
    """
    context = Context()
    rclpy.init(context=context, args=[])
    node = None
    try:
        node = rclpy.create_node("clutch_ros_launcher", context=context)
        deadline = time.monotonic() + timeout
        while True:
            missing = sorted(set(names) - set(node.get_node_names()))
            missing += [f"topic {topic} unrecorded" for topic in recorded if not _recorded(node, topic)]
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.05)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def _recorded(node: Node, topic: str) -> bool:
    """Whether ``topic`` has a publisher and a subscription of the node named ``recorder``."""
    return node.count_publishers(topic) > 0 and any(
        info.node_name == "recorder" for info in node.get_subscriptions_info_by_topic(topic))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m clutch_ros.ros.graph_wait", description=__doc__.splitlines()[0])
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait (default 60)")
    parser.add_argument("--recorded", action="append", default=[], metavar="TOPIC",
                        help="also wait until TOPIC has a publisher and the recorder's subscription (repeatable)")
    parser.add_argument("names", nargs="+", help="node names")
    args = parser.parse_args(argv)
    missing = missing_nodes(args.names, args.timeout, args.recorded)
    if missing:
        print(f"not ready within {args.timeout:.0f} s: {', '.join(missing)} (nodes not in the ROS graph, "
              "or topics without a publisher or the recorder's subscription)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
