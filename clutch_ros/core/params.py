"""Validated, frozen parameter sets shared by the offline core and the ROS nodes.

Every field carries its unit, a description and an allowed range in its
metadata. The same metadata validates a dataclass built in Python, builds the
``ParameterDescriptor`` of the ROS parameter that mirrors the field, and names
the field in every error message.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import yaml

__all__ = [
    "ParameterError",
    "ParamsBase",
    "DrivelineParams",
    "spec",
    "load_ros_params_file",
    "read_params_document",
    "RPM",
]

RPM = 2.0 * math.pi / 60.0
"""One revolution per minute in rad/s."""

P = TypeVar("P", bound="ParamsBase")


class ParameterError(ValueError):
    """A parameter value is out of range, of the wrong type, or unknown."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f"parameter '{name}': {message}")
        self.name = name


def spec(
    default: Any,
    description: str,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    read_only: bool = False,
) -> Any:
    """Declare a parameter field with its unit, range and description."""
    metadata = {
        "description": description,
        "unit": unit,
        "lo": lo,
        "hi": hi,
        "choices": choices,
        "read_only": read_only,
    }
    if isinstance(default, (list, tuple)):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _check_number(name: str, value: Any, meta: Mapping[str, Any]) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, f"expected a number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(name, f"must be finite, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and value < lo:
        raise ParameterError(name, f"{value!r} is below the minimum {lo!r} {meta.get('unit', '')}".rstrip())
    if hi is not None and value > hi:
        raise ParameterError(name, f"{value!r} is above the maximum {hi!r} {meta.get('unit', '')}".rstrip())
    return value


@dataclasses.dataclass(frozen=True)
class ParamsBase:
    """Base of every parameter set: validation, dict and YAML round trips."""

    node_name: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            meta = f.metadata
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[operator]
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise ParameterError(f.name, f"expected true or false, got {value!r}")
            elif isinstance(default, str):
                if not isinstance(value, str):
                    raise ParameterError(f.name, f"expected a string, got {value!r}")
                choices = meta.get("choices")
                if choices and value not in choices:
                    raise ParameterError(f.name, f"{value!r} is not one of {', '.join(choices)}")
            elif isinstance(default, int) and not isinstance(default, bool):
                if isinstance(value, bool) or not isinstance(value, int):
                    if isinstance(value, float) and value.is_integer():
                        object.__setattr__(self, f.name, int(value))
                    else:
                        raise ParameterError(f.name, f"expected an integer, got {value!r}")
                _check_number(f.name, getattr(self, f.name), meta)
            elif isinstance(default, float):
                object.__setattr__(self, f.name, _check_number(f.name, value, meta))
            elif isinstance(default, tuple):
                if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                    raise ParameterError(f.name, f"expected a list of numbers, got {value!r}")
                items = tuple(_check_number(f"{f.name}[{k}]", v, meta) for k, v in enumerate(value))
                object.__setattr__(self, f.name, items)
        self.check()

    def check(self) -> None:
        """Cross-field checks; subclasses raise :class:`ParameterError`."""

    @classmethod
    def from_mapping(cls: type[P], values: Mapping[str, Any] | None = None, **overrides: Any) -> P:
        """Build from a mapping of field names; unknown names are refused."""
        merged = dict(values or {})
        merged.update(overrides)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(merged) - known)
        if unknown:
            raise ParameterError(unknown[0],
                                 f"unknown parameter of {cls.__name__}; known are {', '.join(sorted(known))}")
        return cls(**merged)

    @classmethod
    def from_yaml(cls: type[P], path: str | Path, node_name: str | None = None) -> P:
        """Build from a ROS parameter file (``/**:`` or ``<node>:`` sections).

        Keys that belong to other parameter sets in the same section are ignored,
        so one file can configure several nodes.
        """
        values = load_ros_params_file(path, node_name or cls.node_name)
        known = {f.name for f in dataclasses.fields(cls)}
        return cls.from_mapping({k: v for k, v in values.items() if k in known})

    def to_dict(self) -> dict[str, Any]:
        """Plain values, lists in place of tuples, for YAML, JSON and ROS."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    def replace(self: P, **changes: Any) -> P:
        return dataclasses.replace(self, **changes)


def read_params_document(path: str | Path) -> Any:
    """The parsed YAML of a ROS 2 parameter file; a missing or broken file raises a ``params_file`` error."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ParameterError("params_file", f"no such file {str(path)!r}") from None
    except yaml.YAMLError as exc:
        raise ParameterError("params_file", f"{str(path)!r} is not valid YAML: {exc}") from None


def load_ros_params_file(path: str | Path, node_name: str = "") -> dict[str, Any]:
    """Read the parameters of one node from a ROS 2 parameter YAML file.

    The wildcard section ``/**`` applies first, then the section of ``node_name``
    (with or without a leading slash), as the ROS 2 launch system merges them.
    """
    document = read_params_document(path)
    if document is None:
        return {}
    if not isinstance(document, dict):
        raise ParameterError("params_file", f"{str(path)!r} must map node names to 'ros__parameters'")
    merged: dict[str, Any] = {}
    names = ["/**", "**"] + ([node_name, "/" + node_name] if node_name else [])
    for key in names:
        section = document.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ParameterError("params_file", f"section {key!r} of {str(path)!r} has no 'ros__parameters'")
        merged.update(section["ros__parameters"] or {})
    return merged


@dataclasses.dataclass(frozen=True)
class DrivelineParams(ParamsBase):
    """Physical parameters of the launch driveline.

    The reduced model of the paper (Table 1) plus the values it leaves open
    (docs/plant.md): engine map, idle and stall, clutch actuator, torsion damper,
    tyre and road loads. Inertias on the driveline side are referred to the wheel.
    """

    node_name: ClassVar[str] = "plant"

    # Table 1 of the paper.
    engine_inertia: float = spec(0.184, "engine inertia J_e", unit="kg m^2", lo=1e-3, hi=10.0)
    driveline_inertia: float = spec(1.1828, "clutch and driveline inertia J_d, referred to the wheel", unit="kg m^2",
                                    lo=1e-3, hi=100.0)
    wheel_inertia: float = spec(1.35, "inertia of the driven wheels J_w", unit="kg m^2", lo=1e-3, hi=100.0)
    vehicle_mass: float = spec(1145.0, "vehicle mass m; J_v = m R_w^2 + J_w", unit="kg", lo=50.0, hi=40000.0)
    wheel_radius: float = spec(0.281, "dynamic wheel radius R_w", unit="m", lo=0.1, hi=1.5)
    shaft_stiffness: float = spec(6000.0, "drive-shaft stiffness k_s", unit="Nm/rad", lo=10.0, hi=1e6)
    shaft_damping: float = spec(42.0, "drive-shaft damping b_s", unit="Nms/rad", lo=0.0, hi=1e4)
    gear_ratio: float = spec(13.894, "overall ratio i_tot of gearbox and final drive", unit="", lo=1.0, hi=100.0)
    clutch_mu: float = spec(0.2, "true dynamic friction coefficient of the clutch lining", unit="", lo=0.01, hi=2.0)
    engine_tau: float = spec(0.1, "engine torque time constant tau", unit="s", lo=1e-3, hi=2.0)

    # Clutch and actuator.
    clutch_mu_nominal: float = spec(0.2, "friction coefficient the actuator assumes to map torque to normal force",
                                    unit="", lo=0.01, hi=2.0)
    static_friction_ratio: float = spec(1.2, "static over dynamic friction mu_0 / mu", unit="", lo=1.0, hi=3.0)
    clutch_torque_max: float = spec(195.0, "maximum clutch torque capacity at nominal mu", unit="Nm", lo=1.0, hi=5000.0)
    clutch_rate_max: float = spec(780.0, "clutch torque-capacity rate limit", unit="Nm/s", lo=1.0, hi=1e5)
    clutch_actuator_tau: float = spec(0.02, "time constant of the clutch actuator", unit="s", lo=1e-4, hi=1.0)

    # Engine.
    engine_torque_max: float = spec(130.0, "peak engine torque", unit="Nm", lo=1.0, hi=2000.0)
    engine_torque_min: float = spec(-15.0, "engine drag torque at closed throttle", unit="Nm", lo=-500.0, hi=0.0)
    engine_curve_speed: tuple[float, ...] = spec(
        (52.36, 73.30, 104.72, 209.44, 366.52, 575.96, 680.68, 733.04),
        "engine speeds of the full-load curve (500 to 7000 rpm)", unit="rad/s", lo=0.0, hi=2000.0)
    engine_curve_factor: tuple[float, ...] = spec(
        (0.6, 0.78, 0.95, 1.0, 1.0, 0.9, 0.75, 0.0),
        "full-load torque as a fraction of the peak, at engine_curve_speed; the last point, zero at "
        "7000 rpm, is the rev limiter's fuel cut", unit="", lo=0.0, hi=1.0)
    idle_speed: float = spec(800 * RPM, "idle speed the engine governor holds", unit="rad/s", lo=10.0, hi=300.0)
    idle_gain: float = spec(2.0, "proportional gain of the idle governor", unit="Nm s/rad", lo=0.0, hi=100.0)
    stall_speed: float = spec(500 * RPM, "engine speed below which the engine stalls", unit="rad/s", lo=0.0, hi=200.0)
    engine_friction: float = spec(10.0, "friction torque of a stalled engine", unit="Nm", lo=0.0, hi=200.0)

    # Extended model: torsion damper, tyre, road loads.
    plant_model: str = spec("reduced", "plant model", choices=("reduced", "extended"))
    damper_stiffness_1: float = spec(100.0, "torsion damper first-stage stiffness", unit="Nm/rad", lo=1.0, hi=1e6)
    damper_stiffness_2: float = spec(1000.0, "torsion damper second-stage stiffness", unit="Nm/rad", lo=1.0, hi=1e6)
    damper_angle_1: float = spec(math.radians(3.0), "half-width of the damper first stage", unit="rad", lo=0.0, hi=1.0)
    damper_damping: float = spec(1.0, "viscous damping of the torsion damper", unit="Nms/rad", lo=0.0, hi=1000.0)
    disc_inertia: float = spec(0.01, "inertia of the clutch disc friction side, engine side", unit="kg m^2", lo=1e-4,
                               hi=1.0)
    tyre_b: float = spec(10.0, "Magic Formula stiffness factor B", unit="", lo=0.1, hi=100.0)
    tyre_c: float = spec(1.9, "Magic Formula shape factor C", unit="", lo=0.1, hi=5.0)
    tyre_d: float = spec(1.0, "Magic Formula peak factor D (road friction)", unit="", lo=0.01, hi=3.0)
    tyre_e: float = spec(0.97, "Magic Formula curvature factor E", unit="", lo=-10.0, hi=1.0)
    tyre_relaxation_length: float = spec(0.3, "tyre longitudinal relaxation length", unit="m", lo=0.01, hi=5.0)
    drive_axle_load_fraction: float = spec(0.6, "share of the weight on the driven (front) axle", unit="", lo=0.05,
                                           hi=1.0)
    drag_area: float = spec(0.65, "aerodynamic drag area c_w A", unit="m^2", lo=0.0, hi=20.0)
    air_density: float = spec(1.2, "air density rho", unit="kg/m^3", lo=0.0, hi=2.0)
    rolling_resistance: float = spec(0.012, "rolling resistance coefficient f_r", unit="", lo=0.0, hi=0.2)
    grade: float = spec(0.0, "road grade angle, positive uphill", unit="rad", lo=-0.5, hi=0.5)
    gravity: float = spec(9.81, "gravitational acceleration g", unit="m/s^2", lo=0.0, hi=20.0)

    # Initial conditions of a launch.
    initial_engine_speed: float = spec(2000 * RPM, "engine speed at the start of a launch", unit="rad/s", lo=0.0,
                                       hi=800.0)
    initial_vehicle_speed: float = spec(0.0, "vehicle speed at the start of a launch", unit="m/s", lo=0.0, hi=60.0)

    # Sampling.
    sample_time: float = spec(0.01, "sample time t_s of plant outputs and controller", unit="s", lo=1e-4, hi=0.1,
                              read_only=True)

    def check(self) -> None:
        if len(self.engine_curve_speed) != len(self.engine_curve_factor):
            raise ParameterError("engine_curve_factor", "must have as many entries as engine_curve_speed")
        if len(self.engine_curve_speed) < 2:
            raise ParameterError("engine_curve_speed", "needs at least two points")
        if any(b <= a for a, b in zip(self.engine_curve_speed, self.engine_curve_speed[1:])):
            raise ParameterError("engine_curve_speed", "must be strictly increasing")
        if self.stall_speed >= self.idle_speed:
            raise ParameterError("stall_speed", f"{self.stall_speed!r} must be below idle_speed {self.idle_speed!r}")
        if self.damper_stiffness_2 < self.damper_stiffness_1:
            raise ParameterError("damper_stiffness_2", "must not be softer than the first stage")

    # Derived quantities, in the names of the paper.
    @property
    def vehicle_inertia(self) -> float:
        """Lumped vehicle inertia J_v = m R_w^2 + J_w (kg m^2)."""
        return self.vehicle_mass * self.wheel_radius**2 + self.wheel_inertia

    @property
    def locked_inertia(self) -> float:
        """J_tot = i^2 J_e + J_d, the driveline inertia with the clutch stuck (kg m^2)."""
        return self.gear_ratio**2 * self.engine_inertia + self.driveline_inertia

    @property
    def static_mu(self) -> float:
        return self.clutch_mu * self.static_friction_ratio

    def engine_torque_limit(self, engine_speed: float) -> float:
        """Full-load engine torque at ``engine_speed`` (rad/s), linear in the map."""
        xs, fs = self.engine_curve_speed, self.engine_curve_factor
        if engine_speed <= xs[0]:
            return self.engine_torque_max * fs[0]
        if engine_speed >= xs[-1]:
            return self.engine_torque_max * fs[-1]
        for k in range(1, len(xs)):
            if engine_speed <= xs[k]:
                w = (engine_speed - xs[k - 1]) / (xs[k] - xs[k - 1])
                return self.engine_torque_max * (fs[k - 1] + w * (fs[k] - fs[k - 1]))
        return self.engine_torque_max * fs[-1]


LOCKSTEP_COMMAND_TIMEOUT = 1.0
"""Least fail-safe time-out (s, wall clock) of a lock-step plant: one a loaded machine meets, so that a
lock-step run does not depend on how fast the controller happened to answer."""


@dataclasses.dataclass(frozen=True)
class PlantNodeParams(ParamsBase):
    """How the plant node runs: clocking, fail-safe and start-up."""

    node_name: ClassVar[str] = "plant"

    mode: str = spec("realtime", "realtime: wall-clock 100 Hz loop holding the latest command; "
                     "lockstep: advance one sample when the command for the current sample arrives",
                     choices=("realtime", "lockstep"), read_only=True)
    command_timeout: float = spec(0.05, "time without a valid command after which the fail-safe opens the clutch "
                                  "(wall clock); in lockstep at least 1 s, which a loaded machine meets",
                                  unit="s", lo=0.001, hi=10.0)
    duration: float = spec(0.0, "simulated time after which the plant stops and the node exits; 0 runs until stopped",
                           unit="s", lo=0.0, hi=86400.0)
    open_loop: bool = spec(False,
                           "drive the plant with the built-in open-loop launch profile instead of /clutch/command")
    lockstep_speed_limit: float = spec(0.0, "in lock-step, the most times real time the plant may run (to watch a run, "
                                       "or give a slow observer time); 0 runs as fast as the controller answers",
                                       lo=0.0, hi=1000.0)
    wait_for_subscribers: int = spec(1, "subscribers of /driveline/joint_states to wait for before the first sample",
                                     lo=0, hi=100)
    start_timeout: float = spec(60.0, "longest wait for subscribers and the controller before giving up",
                                unit="s", lo=0.0, hi=3600.0)
    disturbance_start: float = spec(0.0, "time from which the torque disturbance acts on the applied command",
                                    unit="s", lo=0.0, hi=86400.0)
    disturbance_duration: float = spec(0.0, "how long the torque disturbance acts; 0 keeps it to the end",
                                       unit="s", lo=0.0, hi=86400.0)
    disturbance_engine_torque: float = spec(0.0, "offset added to the engine torque request the plant applies",
                                            unit="Nm", lo=-500.0, hi=500.0)
    disturbance_clutch_torque: float = spec(0.0, "offset added to the clutch torque demand the plant applies "
                                            "(the result stays >= 0)", unit="Nm", lo=-500.0, hi=500.0)
    command_writer_node: str = spec("controller", "node whose commands the plant obeys whenever it writes "
                                    "/clutch/command (a relative name is taken in the plant's namespace); another "
                                    "writer is obeyed only while no node of this name writes the topic; empty: the "
                                    "first writer of a launch", read_only=True)
    thread_priority: int = spec(50, "SCHED_FIFO priority of every thread of the plant process, the middleware's "
                                "included; 0 keeps the normal scheduler. Needs CAP_SYS_NICE (or root); without it "
                                "the node warns and runs normally", lo=0, hi=99)
