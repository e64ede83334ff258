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
import sys
from collections.abc import Callable, Collection, Sequence
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from clutch_ros.analysis.configuration import (
    NODE_PARAMETERS,
    ParameterGroup,
    all_parameter_names,
    nearest_name,
    node_parameter_names,
    unknown_parameters,
)
from clutch_ros.core.params import ParameterError, ParamsBase

__all__ = ["ParameterSet", "check_parameter_names", "descriptor_for"]

P = TypeVar("P", bound=ParamsBase)


def descriptor_for(field: dataclasses.Field[Any], *, read_only: bool | None = None) -> ParameterDescriptor:
    """The descriptor of ``field``; ``read_only`` overrides the field's own flag."""
    meta = field.metadata
    unit = f" [{meta['unit']}]" if meta.get("unit") else ""
    if read_only is None:
        read_only = bool(meta.get("read_only", False))
    descriptor = ParameterDescriptor(description=f"{meta.get('description', '')}{unit}", read_only=read_only)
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

    ``group`` (a :class:`~clutch_ros.analysis.configuration.ParameterGroup` of
    ``cls``) chooses the fields to declare and which of them are read-only;
    without it every field is declared as its spec says. Fields not declared
    keep their defaults in ``values``. ``values`` is always a valid instance.
    ``on_change`` is called with the new instance and the names that changed,
    after a change has been accepted.
    """

    def __init__(self, node: Node, cls: type[P], *, group: ParameterGroup | None = None,
                 on_change: Callable[[Any, set[str]], None] | None = None,
                 check: Callable[[Any, set[str]], None] | None = None) -> None:
        if group is not None and group.cls is not cls:
            raise TypeError(f"group {group.title!r} holds {group.cls.__name__}, not {cls.__name__}")
        self.node = node
        self.cls = cls
        self.group = group or ParameterGroup(cls.__name__, cls)
        declared = self.group.declared()
        self.names: Collection[str] = frozenset(f.name for f in declared)
        self.on_change = on_change
        self.check = check
        for f in declared:
            node.declare_parameter(f.name, _default(f), descriptor_for(f, read_only=self.group.is_read_only(f)))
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
                return SetParametersResult(successful=False,
                                           reason=f"parameter '{name}': must be finite, got {value!r}")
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


def _not_declared(node: Node, name: str) -> str:
    """Why ``name`` is not a parameter of ``node``: the nodes that declare it, or the nearest known name."""
    owners = [other for other in NODE_PARAMETERS if name in node_parameter_names(other)]
    if owners:
        return f"parameter '{name}': node '{node.get_name()}' does not read it (declared by {', '.join(owners)})"
    nearest = nearest_name(name, all_parameter_names())
    hint = f" (did you mean '{nearest}'?)" if nearest else ""
    return f"parameter '{name}' given to node '{node.get_name()}' is not a parameter of any clutch_ros node{hint}"


def _ros_arguments(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """The ``-p NAME:=VALUE`` names and ``--params-file`` paths of the ``--ros-args`` blocks of ``argv``."""
    names: list[str] = []
    files: list[str] = []
    inside = False
    words = iter(argv)
    for word in words:
        if word == "--ros-args":
            inside = True
        elif word == "--":
            inside = False
        elif inside and word in ("-p", "--param"):
            names.append(next(words, "").partition(":=")[0])
        elif inside and word == "--params-file":
            files.append(next(words, ""))
    return [name for name in names if name], [path for path in files if path]


def check_parameter_names(node: Node, argv: Sequence[str] | None = None) -> list[str]:
    """Warn of misspelt overrides now and refuse undeclared names later, each with a reason naming it.

    Call once the node has declared its parameters. The overrides are read
    from the process's ROS arguments (``argv``, default ``sys.argv``): every
    ``-p NAME:=VALUE`` and, in every ``--params-file``, the keys of this
    node's section and of ``/**``
    (:func:`~clutch_ros.analysis.configuration.unknown_parameters`). A name
    this node does not declare is warned of with the nodes that declare it,
    or the nearest known name; under ``/**`` only a name no node declares. A
    node built with ``allow_undeclared_parameters=True`` hands a run-time
    change of an undeclared name to the callback added here, which refuses it
    with the reason above (rclpy's own refusal does not name the parameter).
    Returns the names warned of.
    """
    names, files = _ros_arguments(sys.argv if argv is None else argv)
    own = {node.get_name(), "/" + node.get_name(), node.get_fully_qualified_name()}
    unknown = {name for name in names if not node.has_parameter(name) and not name.startswith("qos_overrides.")
               and name not in all_parameter_names()}
    for path in files:
        try:
            problems = unknown_parameters(path)
        except ParameterError:
            continue  # rclpy itself refuses a missing or broken file
        unknown.update(problem.name for problem in problems
                       if problem.name and (problem.section in own or problem.section.lstrip("/") == "**"))
    for name in sorted(unknown):
        node.get_logger().warning(f"{_not_declared(node, name)}; ignored")

    def refuse_undeclared(parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if not node.has_parameter(parameter.name):
                return SetParametersResult(successful=False, reason=_not_declared(node, parameter.name))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(refuse_undeclared)
    return sorted(unknown)
