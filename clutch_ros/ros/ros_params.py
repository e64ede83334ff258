"""Declare a node's parameters from a :class:`~clutch_ros.core.params.ParamsBase` dataclass.

Each field becomes one ROS parameter with a ``ParameterDescriptor`` built from
the field's metadata (description, unit, range, choices, read-only). rclpy
checks the ranges at declaration, YAML overrides included; the dataclass
checks everything else (types, choices, cross-field rules). Changes at run
time are validated by building a new dataclass in the set-parameters callback
and applied afterwards in the post-set callback.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from clutch_ros.core.params import ParameterError, ParamsBase

__all__ = ["ParameterSet", "descriptor_for"]

P = TypeVar("P", bound=ParamsBase)


def descriptor_for(field: dataclasses.Field[Any]) -> ParameterDescriptor:
    meta = field.metadata
    unit = f" [{meta['unit']}]" if meta.get("unit") else ""
    descriptor = ParameterDescriptor(description=f"{meta.get('description', '')}{unit}",
                                     read_only=bool(meta.get("read_only", False)))
    default = field.default if field.default is not dataclasses.MISSING else None
    lo, hi = meta.get("lo"), meta.get("hi")
    if isinstance(default, float) and lo is not None and hi is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    elif isinstance(default, int) and not isinstance(default, bool) and lo is not None and hi is not None:
        descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    if meta.get("choices"):
        descriptor.additional_constraints = "one of: " + ", ".join(meta["choices"])
    elif (lo is not None or hi is not None) and not descriptor.floating_point_range:
        descriptor.additional_constraints = f"each value in [{lo}, {hi}]"
    return descriptor


def _default(field: dataclasses.Field[Any]) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    value = field.default_factory()  # type: ignore[misc]
    return list(value) if isinstance(value, tuple) else value


class ParameterSet:
    """The parameters of one dataclass type, declared on ``node`` and kept valid.

    ``values`` is always a valid instance. ``on_change`` is called with the new
    instance and the names that changed, after a change has been accepted.
    """

    def __init__(self, node: Node, cls: type[P], *,
                 on_change: Callable[[Any, set[str]], None] | None = None,
                 check: Callable[[Any, set[str]], None] | None = None) -> None:
        self.node = node
        self.cls = cls
        self.names = {f.name for f in dataclasses.fields(cls)}
        self.on_change = on_change
        self.check = check
        for f in dataclasses.fields(cls):
            node.declare_parameter(f.name, _default(f), descriptor_for(f))
        values = {name: node.get_parameter(name).value for name in self.names}
        self.values = cls.from_mapping(values)
        self._pending: Any = None
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in self.names}
        if not changes:
            return SetParametersResult(successful=True)
        for name, value in changes.items():
            if isinstance(value, float) and not math.isfinite(value):
                return SetParametersResult(successful=False, reason=f"parameter '{name}': must be finite, got {value!r}")
        try:
            candidate = self.values.replace(**changes)
            if self.check is not None:
                self.check(candidate, set(changes))
        except (ParameterError, ValueError, TypeError) as exc:
            self.node.get_logger().warning(f"refused parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = (candidate, set(changes))
        return SetParametersResult(successful=True)

    def _apply(self, parameters: list[Parameter]) -> None:
        if self._pending is None:
            return
        candidate, changed = self._pending
        self._pending = None
        self.values = candidate
        if self.on_change is not None:
            self.on_change(candidate, changed)
