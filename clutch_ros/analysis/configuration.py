"""What each node reads, and checks of ROS parameter files against it, without ROS.

:data:`NODE_PARAMETERS` lists, node by node, the parameter dataclasses the node
declares and which of their fields: the plant declares every
:class:`~clutch_ros.core.params.DrivelineParams` field, the controller and the
reference only the fields of the nominal design model their code reads
(:data:`DESIGN_MODEL_FIELDS`, :data:`REFERENCE_MODEL_FIELDS`). The nodes
declare exactly these groups, ``scripts/param_tables.py`` writes them into
``docs/parameters.md``, and :func:`check_params_files` warns of keys in a
parameter file that no node would read, naming the nearest known name.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from clutch_ros.bag.recording import LIST_PARAMETERS, RecorderParams
from clutch_ros.control.pi import PiParams
from clutch_ros.control.reference import ReferenceParams
from clutch_ros.control.supervisor import ControllerParams
from clutch_ros.core.params import DrivelineParams, ParameterError, ParamsBase, PlantNodeParams, read_params_document
from clutch_ros.estimation.hybrid import EstimatorParams
from clutch_ros.plant.sensors import SensorParams

__all__ = [
    "DESIGN_MODEL_FIELDS", "REFERENCE_MODEL_FIELDS", "SENSOR_FIELDS", "PLANT_SENSOR_FIELDS", "NODE_PARAMETERS",
    "ParameterGroup", "UnknownParameter",
    "all_parameter_names", "check_duration", "check_params_files", "nearest_name", "node_parameter_names",
    "unknown_parameters",
]

DESIGN_MODEL_FIELDS: tuple[str, ...] = (
    "engine_inertia", "driveline_inertia", "wheel_inertia", "vehicle_mass", "wheel_radius", "shaft_stiffness",
    "shaft_damping", "gear_ratio", "engine_tau", "clutch_torque_max", "clutch_rate_max", "engine_torque_max",
    "engine_torque_min", "engine_curve_speed", "engine_curve_factor", "idle_speed", "clutch_actuator_tau",
    "sample_time",
)
"""The :class:`DrivelineParams` fields the controller reads: its strategies' design model and
limits (``control/*.py``, ``mpc/problem.py``, ``plant/pwa.py``), the supervisor's limits and the
sample time. ``test/test_node_parameters.py`` records the fields every strategy reads."""

REFERENCE_MODEL_FIELDS: tuple[str, ...] = (
    "engine_inertia", "driveline_inertia", "wheel_inertia", "vehicle_mass", "wheel_radius", "gear_ratio",
    "engine_torque_max", "engine_curve_speed", "engine_curve_factor", "sample_time",
)
"""The :class:`DrivelineParams` fields the reference node reads: the pedal map's vehicle and
engine bound (:class:`~clutch_ros.control.reference.ReferenceGenerator`) and the sample time."""


@dataclasses.dataclass(frozen=True)
class ParameterGroup:
    """Some or all fields of one parameter dataclass, as one node declares them.

    ``fields`` empty means every field. A field is read-only on the node when
    its spec says so, when ``read_only`` is true, or when it is in
    ``read_only_fields`` (read once, at start). ``note`` says when a live
    change takes effect.
    """

    title: str
    cls: type[ParamsBase]
    fields: tuple[str, ...] = ()
    read_only: bool = False
    read_only_fields: tuple[str, ...] = ()
    note: str = ""

    def __post_init__(self) -> None:
        known = {f.name for f in dataclasses.fields(self.cls)}
        for name in (*self.fields, *self.read_only_fields):
            if name not in known:
                raise ParameterError(name, f"is not a field of {self.cls.__name__}")

    def declared(self) -> list[dataclasses.Field[Any]]:
        """The dataclass fields the node declares, in the dataclass's order."""
        return [f for f in dataclasses.fields(self.cls) if not self.fields or f.name in self.fields]

    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.declared())

    def is_read_only(self, field: dataclasses.Field[Any]) -> bool:
        return self.read_only or field.name in self.read_only_fields or bool(field.metadata.get("read_only"))


PLANT_SENSOR_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SensorParams)
                                             if f.name != "sample_time")
"""Sensor parameters the plant declares: all but the sample time, which is the plant's."""
SENSOR_FIELDS: tuple[str, ...] = tuple(f for f in PLANT_SENSOR_FIELDS if not f.startswith("fault_"))
"""Sensor parameters the estimator declares: the plant's without the injected fault, which it is not told of."""

NODE_PARAMETERS: dict[str, tuple[ParameterGroup, ...]] = {
    "plant": (
        ParameterGroup("physics", DrivelineParams, note="live changes take effect at the next ~/reset"),
        ParameterGroup("node", PlantNodeParams,
                       read_only_fields=("wait_for_subscribers", "start_timeout", "thread_priority")),
        ParameterGroup("sensors (/driveline/sensors)", SensorParams, fields=PLANT_SENSOR_FIELDS,
                       note="live changes take effect at the next ~/reset; the sample time is the plant's"),
    ),
    "controller": (
        ParameterGroup("nominal design model", DrivelineParams, fields=DESIGN_MODEL_FIELDS, read_only=True,
                       note="read-only: the gains and partitions are designed offline for one model"),
        ParameterGroup("supervisor and strategy", ControllerParams, read_only_fields=("thread_priority",),
                       note="a live change of strategy or of its file builds the new strategy and blends it in"),
        ParameterGroup("PI tuning (strategy pi)", PiParams),
    ),
    "reference": (
        ParameterGroup("nominal vehicle and engine", DrivelineParams, fields=REFERENCE_MODEL_FIELDS,
                       note="a live change rebuilds the reference generator"),
        ParameterGroup("profile", ReferenceParams),
    ),
    "recorder": (
        ParameterGroup("recording", RecorderParams),
    ),
    "estimator": (
        ParameterGroup("nominal design model", DrivelineParams, fields=DESIGN_MODEL_FIELDS, read_only=True,
                       note="read-only: the driveline the controller knows"),
        ParameterGroup("sensors", SensorParams, fields=SENSOR_FIELDS, read_only=True,
                       note="read-only: the plant's sensor parameters (the launcher passes the same)"),
        ParameterGroup("filter", EstimatorParams, read_only=True, note="read-only: read at start"),
    ),
}
"""Node name -> the parameter groups the node declares (the recorder adds the string arrays
of :data:`~clutch_ros.bag.recording.LIST_PARAMETERS`)."""

_EXTRA: dict[str, tuple[str, ...]] = {"recorder": tuple(LIST_PARAMETERS)}
_WILDCARDS = ("/**", "**")


def node_parameter_names(node: str) -> tuple[str, ...]:
    """Every parameter node ``node`` declares."""
    if node not in NODE_PARAMETERS:
        raise ParameterError("node", f"{node!r} is not one of {', '.join(NODE_PARAMETERS)}")
    names: list[str] = []
    for group in NODE_PARAMETERS[node]:
        names += [n for n in group.names() if n not in names]
    return (*names, *_EXTRA.get(node, ()))


def all_parameter_names() -> frozenset[str]:
    """The parameters of every node: what a ``/**`` section may hold."""
    return frozenset(n for node in NODE_PARAMETERS for n in node_parameter_names(node))


def nearest_name(name: str, known: Iterable[str]) -> str | None:
    """The known name closest to ``name`` (:func:`difflib.get_close_matches`), if any is close."""
    matches = difflib.get_close_matches(name, sorted(known), n=1)
    return matches[0] if matches else None


@dataclasses.dataclass(frozen=True)
class UnknownParameter:
    """A key of a parameter file that the node section it is under does not read."""

    path: Path
    section: str
    name: str
    nearest: str | None

    def __str__(self) -> str:
        hint = f"; did you mean '{self.nearest}'?" if self.nearest else ""
        if not self.name:
            return f"{self.path}: section '{self.section}' names no node ({', '.join(NODE_PARAMETERS)}){hint}"
        where = "any node" if self.section in _WILDCARDS else f"node '{self.section.lstrip('/')}'"
        return f"{self.path}: '{self.name}' under '{self.section}' is not a parameter of {where}{hint}"


def unknown_parameters(path: str | Path) -> list[UnknownParameter]:
    """Keys of the ROS parameter file ``path`` that the node of their section does not declare.

    Under ``/**`` a key must be a parameter of some node; under ``plant:``,
    ``controller:``, ``reference:`` or ``recorder:`` (with or without the
    leading slash) a parameter of that node. A section naming no node is
    reported with an empty ``name``.
    """
    path = Path(path)
    document = read_params_document(path)
    if not isinstance(document, Mapping):
        return []
    found: list[UnknownParameter] = []
    for section, body in document.items():
        section = str(section)
        node = section.lstrip("/")
        if section in _WILDCARDS:
            known: Iterable[str] = all_parameter_names()
        elif node in NODE_PARAMETERS:
            known = node_parameter_names(node)
        else:
            found.append(UnknownParameter(path, section, "", nearest_name(node, NODE_PARAMETERS)))
            continue
        values = body.get("ros__parameters") if isinstance(body, Mapping) else None
        for name in (values or {}):
            if name not in known:
                found.append(UnknownParameter(path, section, str(name), nearest_name(str(name), known)))
    return found


def check_params_files(files: Sequence[str | Path], *, strict: bool = False,
                       warn: Any = None) -> list[UnknownParameter]:
    """Report unknown keys of ``files``: each through ``warn(text)``, or, with ``strict``, as an error.

    Raises :class:`~clutch_ros.core.params.ParameterError` naming the first
    unknown key when ``strict``; otherwise returns what it reported.
    """
    found = [problem for path in files for problem in unknown_parameters(path)]
    if strict and found:
        first = found[0]
        raise ParameterError(first.name or first.section, f"{first} (--strict)")
    for problem in found:
        if warn is not None:
            warn(f"warning: {problem}; ignored")
    return found


def check_duration(duration: float) -> float:
    """``duration`` (s) if it is positive and within the range of the plant's ``duration`` parameter.

    Raises :class:`~clutch_ros.core.params.ParameterError` naming ``duration`` otherwise.
    """
    if not duration > 0.0:
        raise ParameterError("duration", f"must be positive, got {duration!r}")
    return PlantNodeParams(duration=duration).duration
