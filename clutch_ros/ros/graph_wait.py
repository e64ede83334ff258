"""Waits until named nodes are in the ROS graph; the launcher runs it as a process of its own.

``python -m clutch_ros.ros.graph_wait --timeout 60 recorder reference controller`` exits
with 0 once every named node is in the graph, and with 1, naming the missing ones on
stderr, when the time-out passes first. In a process of its own it takes the domain, the
discovery range and the middleware from the environment it is given, as the nodes do,
and the launcher's own environment stays as it was.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.context import Context


def missing_nodes(names: Sequence[str], timeout: float) -> list[str]:
    """The ``names`` that are still not in the graph after up to ``timeout`` seconds (none once all are)."""
    context = Context()
    rclpy.init(context=context, args=[])
    node = None
    try:
        node = rclpy.create_node("clutch_ros_launcher", context=context)
        deadline = time.monotonic() + timeout
        while True:
            missing = sorted(set(names) - set(node.get_node_names()))
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.05)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m clutch_ros.ros.graph_wait", description=__doc__.splitlines()[0])
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait (default 60)")
    parser.add_argument("names", nargs="+", help="node names")
    args = parser.parse_args(argv)
    missing = missing_nodes(args.names, args.timeout)
    if missing:
        print(f"node(s) {', '.join(missing)} did not join the ROS graph within {args.timeout:.0f} s", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
