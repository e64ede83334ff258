"""The one writer a node obeys on a topic, its binding kept against the ROS graph."""

from __future__ import annotations

import time

from rclpy.node import Node

from clutch_ros.control.failsafe import WriterBinding, writer_node

GRAPH_CHECK_INTERVAL_NS = 200_000_000
"""Least wall time between two looks at the graph for the bound writer (it is looked up on foreign messages only)."""


def _full_name(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def resolve_node_name(node: Node, name: str) -> str:
    """``name`` as a full node name: absolute as given, relative in ``node``'s namespace; ``""`` stays empty."""
    if not name:
        return ""
    return name if name.startswith("/") else _full_name(node.get_namespace(), name)


class BoundWriter:
    """A :class:`~clutch_ros.control.failsafe.WriterBinding` for ``topic`` with the bound writer's graph endpoints.

    On binding, the endpoints (publisher GIDs) of ``topic`` whose node has the
    name the writer claims are taken as its own; the writer has left the graph
    once none of them is there any more (a restarted node has new ones).
    """

    def __init__(self, node: Node, topic: str, expected: str = "") -> None:
        self.node = node
        self.topic = topic
        self.expected = resolve_node_name(node, expected)
        self.binding = WriterBinding()
        self.gids: set[tuple[int, ...]] = set()
        self._checked_ns = 0
        self._left = False
        self._expected_checked_ns = -GRAPH_CHECK_INTERVAL_NS
        self._expected_present = False

    @property
    def writer(self) -> str | None:
        return self.binding.writer

    def endpoints(self) -> list[tuple[str, tuple[int, ...]]]:
        """``(node name, publisher GID)`` of every writer of the topic in the graph."""
        return [(_full_name(info.node_namespace, info.node_name), tuple(info.endpoint_gid))
                for info in self.node.get_publishers_info_by_topic(self.topic)]

    def may_bind(self, writer: str) -> bool:
        """Whether ``writer`` may take the binding: it claims the expected node's name, or no writer of the
        topic in the graph has that name (looked up at most every 0.2 s); any writer when none is expected.

        So a stray writer that answers first at the start of a launch does not take the binding from the
        launch's own node, while a writer of another name still serves where the expected node is absent.
        """
        if not self.expected or writer_node(writer) == self.expected:
            return True
        now = time.monotonic_ns()
        if now - self._expected_checked_ns >= GRAPH_CHECK_INTERVAL_NS:
            self._expected_checked_ns = now
            self._expected_present = any(node == self.expected for node, _ in self.endpoints())
        return not self._expected_present

    def bind(self, writer: str) -> bool:
        """Bind to ``writer`` if nothing is bound (True if this call bound it), noting its endpoints."""
        if not self.binding.bind(writer):
            return False
        name = writer_node(writer)
        self.gids = {gid for node, gid in self.endpoints() if node == name}
        self._left = False
        return True

    def release(self) -> None:
        self.binding.release()
        self.gids = set()

    def left(self) -> bool:
        """Whether the bound writer's endpoints have all gone from the graph (looked up at most every 0.2 s)."""
        if self.binding.writer is None or not self.gids:
            return False
        now = time.monotonic_ns()
        if now - self._checked_ns >= GRAPH_CHECK_INTERVAL_NS:
            self._checked_ns = now
            present = {gid for _, gid in self.endpoints()}
            self._left = not (self.gids & present)
        return self._left

    def describe(self, writer: str | None) -> str:
        """The node name of ``writer``: the one it claims, else the other writers of the topic in the graph."""
        if writer is None:
            return "nobody"
        claimed = writer_node(writer)
        if claimed:
            return claimed
        others = sorted({node for node, gid in self.endpoints() if gid not in self.gids})
        return "an unnamed writer (" + (", ".join(others) if others else "not in the graph") + ")"
