"""The parameters of every other node in the graph, and their changes, as seen by one node."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python


class ParameterWatch:
    """Reads each node's parameters once through its parameter services and follows ``/parameter_events``.

    ``parameters`` maps a node's full name to ``{name: value}``; ``changes`` lists every change as
    ``{time_ns, node, name, previous, value}`` in arrival order. Call :meth:`discover` periodically
    (the owner's timer); requests and answers run on the owner's executor, never blocking it.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.parameters: dict[str, dict[str, Any]] = {}
        self.changes: list[dict[str, Any]] = []
        self._queried: set[str] = set()
        self._clients: dict[str, tuple[Any, Any]] = {}
        node.create_subscription(ParameterEvent, "/parameter_events", self._on_event, 100)

    def discover(self) -> None:
        """Ask every node not asked yet whose parameter services are up."""
        own = self.node.get_fully_qualified_name()
        for name, namespace in self.node.get_node_names_and_namespaces():
            full = namespace.rstrip("/") + "/" + name
            if full != own and full not in self._queried:
                self._query(full)

    def _query(self, node: str) -> None:
        clients = self._clients.get(node)
        if clients is None:
            clients = (self.node.create_client(ListParameters, f"{node}/list_parameters"),
                       self.node.create_client(GetParameters, f"{node}/get_parameters"))
            self._clients[node] = clients
        lister, getter = clients
        if not lister.service_is_ready() or not getter.service_is_ready():
            return  # not discovered yet: asked again on the next round
        self._queried.add(node)

        def got_names(future: Any) -> None:
            names = list(future.result().result.names) if future.result() is not None else []
            getter.call_async(GetParameters.Request(names=names)).add_done_callback(
                lambda f: got_values(f, names))

        def got_values(future: Any, names: list[str]) -> None:
            if future.result() is not None:
                values = [parameter_value_to_python(v) for v in future.result().values]
                # values that parameter events have brought in meanwhile are newer than this answer
                self.parameters[node] = {**dict(zip(names, values)), **self.parameters.get(node, {})}

        lister.call_async(ListParameters.Request()).add_done_callback(got_names)

    def _on_event(self, event: ParameterEvent) -> None:
        if event.node == self.node.get_fully_qualified_name():
            return
        stamp = event.stamp.sec * 1_000_000_000 + event.stamp.nanosec
        known = self.parameters.setdefault(event.node, {})
        for p in event.new_parameters:
            known[p.name] = parameter_value_to_python(p.value)
        for p in event.changed_parameters:
            value = parameter_value_to_python(p.value)
            self.changes.append({"time_ns": stamp, "node": event.node, "name": p.name,
                                 "previous": known.get(p.name), "value": value})
            known[p.name] = value
