"""Is the ROS domain free for a launch? The launcher and ``clutch.launch.py`` run this as a process of its own.

``python -m clutch_ros.ros.domain_check`` looks at the graph of the domain its
environment names (``ROS_DOMAIN_ID``, the discovery range, the middleware) for
``--settle`` seconds and prints, as one JSON object, what a launch would have
to share the domain with: nodes called ``plant``, ``controller``, ``reference``
or ``recorder``, and every writer of a launch topic (docs/interface.md). It
exits with 0 when there is nothing, with 3 when there is (``--domain N``
checks domain N instead of the environment's).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from clutch_ros.core.topics import TOPICS

LAUNCH_NODES = ("plant", "controller", "reference", "recorder", "estimator")
"""Node names a launch starts: another node of one of these names on the domain would be taken for one of them."""

PROBE_NAME = "clutch_ros_domain_check"

SETTLE = 3.0
"""Seconds the check listens before it answers. Discovery on one host mostly takes a fraction of a
second, but on a loaded machine a probe listening for 1.5 s missed a running controller."""

OCCUPIED = 3
"""Exit code of the check when the domain holds nodes or writers a launch would meet."""


@dataclass(frozen=True)
class Occupant:
    """A node already on the domain, and the launch topics it writes."""

    node: str
    topics: tuple[str, ...] = field(default_factory=tuple)

    def describe(self) -> str:
        return self.node + (f" (writes {', '.join(self.topics)})" if self.topics else "")


def survey(*, settle: float = SETTLE, domain: int | None = None) -> list[Occupant]:
    """The nodes of the domain a launch would share it with, after listening for ``settle`` seconds."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, args=[], domain_id=domain)
    node = None
    try:
        node = rclpy.create_node(PROBE_NAME, context=context)
        time.sleep(settle)
        writers: dict[str, list[str]] = {}
        for topic in TOPICS:
            for info in node.get_publishers_info_by_topic(topic.name):
                name = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                if info.node_name != PROBE_NAME:
                    writers.setdefault(name, []).append(topic.name)
        for name, namespace in node.get_node_names_and_namespaces():
            if name in LAUNCH_NODES:
                writers.setdefault(f"{namespace.rstrip('/')}/{name}", [])
        return [Occupant(name, tuple(sorted(set(topics)))) for name, topics in sorted(writers.items())]
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def refusal(domain: str, occupants: Sequence[Occupant], *, free_hint: str = "clutch_ros launch --free-domain") -> str:
    """The message that refuses a launch on ``domain``, naming ``occupants`` and saying how to pick another domain."""
    return (f"ROS domain {domain} is in use: {'; '.join(o.describe() for o in occupants)}. A launch there would "
            "share its topics with them. Stop them, run with another domain (ROS_DOMAIN_ID=<another, 0-101> in "
            f"the environment), or let the launcher pick a free one ({free_hint}).")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m clutch_ros.ros.domain_check", description=__doc__.splitlines()[0])
    parser.add_argument("--settle", type=float, default=SETTLE, help=f"seconds to listen (default {SETTLE})")
    parser.add_argument("--domain", type=int, help="domain to check (default: ROS_DOMAIN_ID of the environment)")
    args = parser.parse_args(argv)
    occupants = survey(settle=args.settle, domain=args.domain)
    domain = args.domain if args.domain is not None else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    print(json.dumps({"domain": domain, "occupants": [{"node": o.node, "topics": list(o.topics)} for o in occupants]}))
    return OCCUPIED if occupants else 0


if __name__ == "__main__":
    sys.exit(main())
