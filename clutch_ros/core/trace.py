"""The run trace: aligned arrays of one launch at the plant sample times.

A :class:`RunTrace` is what the metrics, the figures and the reports consume.
It is built from an MCAP bag (:func:`clutch_ros.bag.load_trace`) or directly
from plant samples by the headless simulator, so both paths share every
metric and plot. Arrays are in SI units and all have the length of ``time``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:  # pandas is only needed by to_pandas()
    import pandas

__all__ = ["RunTrace", "TraceError", "DEFAULT_LOCK_BAND", "STATE_NAMES", "INPUT_NAMES", "OUTPUT_NAMES",
           "ESTIMATE_NAMES"]

DEFAULT_LOCK_BAND = 0.5
"""Slip speed (rad/s) below which a sample counts as stuck when the plant mode was not recorded."""

STATE_NAMES = ("engine_speed", "clutch_speed", "wheel_speed", "shaft_torque", "engine_torque")
"""Columns of :meth:`RunTrace.states`: w_e, w_c, w_wheel (rad/s), T_s, T_e (Nm)."""

INPUT_NAMES = ("clutch_demand", "engine_request")
"""Columns of :meth:`RunTrace.inputs`: clutch torque demand and engine torque request (Nm)."""

OUTPUT_NAMES = ("shaft_torque", "clutch_torque", "vehicle_speed", "vehicle_accel")
"""Columns of :meth:`RunTrace.outputs`: T_s, transmitted T_c (Nm), v (m/s), a (m/s^2)."""

_FLOAT_REQUIRED = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque")
ESTIMATE_NAMES = ("estimated_engine_speed", "estimated_clutch_speed", "estimated_wheel_speed",
                  "estimated_shaft_torque", "estimated_engine_torque")
"""Columns of the state estimate (``/driveline/estimate``), in the order of :data:`STATE_NAMES`."""

_FLOAT_OPTIONAL = ("clutch_demand", "engine_request", "reference", "reference_d1", "reference_d2", "reference_d3",
                   "engine_launch_speed", "pedal", "vehicle_speed", "vehicle_accel", "compute_time_us",
                   *ESTIMATE_NAMES, "estimated_clutch_mu")
_INT_OPTIONAL = ("controller_mode", "controller_region")
_BOOL_OPTIONAL = ("infeasible", "fallback", "stalled", "slack_active", "sensor_fault")


class TraceError(ValueError):
    """A trace field has the wrong shape or content; names the field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"trace field '{field}': {message}")
        self.field = field


@dataclasses.dataclass(frozen=True, eq=False)
class RunTrace:
    """One launch as aligned arrays at the plant sample times (SI units).

    Parameters
    ----------
    time : array, s
        Sample times from the stamps (ns * 1e-9), non-decreasing.
    engine_speed, clutch_speed, wheel_speed : array, rad/s
        w_e, w_c and w_wheel of ``/driveline/joint_states``.
    engine_torque, clutch_torque, shaft_torque : array, Nm
        T_e, the transmitted clutch torque T_c, and the drive-shaft torque T_s.
    clutch_demand, engine_request : array, Nm, optional
        The command answering each sample; NaN where none was recorded.
    reference, reference_d1, reference_d2, reference_d3 : array, optional
        r (Nm) and its derivatives (Nm/s, Nm/s^2, Nm/s^3); NaN where none.
    engine_launch_speed : array, rad/s, optional
        Launch engine speed from the pedal; NaN where none.
    pedal : array, optional
        Accelerator position in [0, 1]; NaN where none.
    vehicle_speed, vehicle_accel : array, m/s and m/s^2, optional
        NaN where not recorded.
    locked : bool array, optional
        True plant mode (stick) when recorded; otherwise derived as
        :math:`|w_e - w_c| < \\eta` with ``lock_band`` :math:`\\eta` (rad/s).
    controller_mode, controller_region : int array, optional
        Design-model mode (0 slip, 1 stick) and explicit-MPC region; -1 unknown.
    compute_time_us : array, us, optional
        Controller compute time per step; NaN where unknown.
    infeasible, fallback, stalled, slack_active : bool array, optional
        Flags per sample; False where unknown.
    estimated_engine_speed, estimated_clutch_speed, estimated_wheel_speed : array, rad/s, optional
        The state estimate for the sample (``/driveline/estimate``); NaN where none.
    estimated_shaft_torque, estimated_engine_torque : array, Nm, optional
        The estimated T_s and T_e; NaN where none.
    estimated_clutch_mu : array, optional
        The estimated friction coefficient; NaN where none.
    sensor_fault : bool array, optional
        A sensor fault is latched by the estimator at this sample; False where unknown.
    strategy : object array of str, optional
        Active strategy per sample; "" where unknown.
    metadata : dict
        Run configuration (parameters, versions, source bag).
    lock_band : float, rad/s
        Stick band used only to derive ``locked`` when it is not given.
    """

    time: NDArray[np.float64]
    engine_speed: NDArray[np.float64]
    clutch_speed: NDArray[np.float64]
    wheel_speed: NDArray[np.float64]
    engine_torque: NDArray[np.float64]
    clutch_torque: NDArray[np.float64]
    shaft_torque: NDArray[np.float64]
    clutch_demand: NDArray[np.float64] | None = None
    engine_request: NDArray[np.float64] | None = None
    reference: NDArray[np.float64] | None = None
    reference_d1: NDArray[np.float64] | None = None
    reference_d2: NDArray[np.float64] | None = None
    reference_d3: NDArray[np.float64] | None = None
    engine_launch_speed: NDArray[np.float64] | None = None
    pedal: NDArray[np.float64] | None = None
    vehicle_speed: NDArray[np.float64] | None = None
    vehicle_accel: NDArray[np.float64] | None = None
    locked: NDArray[np.bool_] | None = None
    controller_mode: NDArray[np.int64] | None = None
    controller_region: NDArray[np.int64] | None = None
    compute_time_us: NDArray[np.float64] | None = None
    infeasible: NDArray[np.bool_] | None = None
    fallback: NDArray[np.bool_] | None = None
    stalled: NDArray[np.bool_] | None = None
    slack_active: NDArray[np.bool_] | None = None
    estimated_engine_speed: NDArray[np.float64] | None = None
    estimated_clutch_speed: NDArray[np.float64] | None = None
    estimated_wheel_speed: NDArray[np.float64] | None = None
    estimated_shaft_torque: NDArray[np.float64] | None = None
    estimated_engine_torque: NDArray[np.float64] | None = None
    estimated_clutch_mu: NDArray[np.float64] | None = None
    sensor_fault: NDArray[np.bool_] | None = None
    strategy: NDArray[np.object_] | None = None
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    lock_band: float = DEFAULT_LOCK_BAND

    def __post_init__(self) -> None:
        time = _as_float("time", self.time, None)
        n = time.size
        if n and np.any(np.diff(time) < 0.0):
            raise TraceError("time", "sample times must be non-decreasing")
        set_ = object.__setattr__
        set_(self, "time", time)
        for name in _FLOAT_REQUIRED:
            set_(self, name, _as_float(name, getattr(self, name), n))
        for name in _FLOAT_OPTIONAL:
            value = getattr(self, name)
            set_(self, name, np.full(n, np.nan) if value is None else _as_float(name, value, n))
        for name in _INT_OPTIONAL:
            value = getattr(self, name)
            set_(self, name, np.full(n, -1, dtype=np.int64) if value is None else _as_typed(name, value, n, np.int64))
        for name in _BOOL_OPTIONAL:
            value = getattr(self, name)
            set_(self, name, np.zeros(n, dtype=bool) if value is None else _as_typed(name, value, n, np.bool_))
        if self.locked is None:
            set_(self, "locked", np.abs(self.engine_speed - self.clutch_speed) < self.lock_band)
            set_(self, "metadata", {**self.metadata, "locked_source": "slip_band"})
        else:
            set_(self, "locked", _as_typed("locked", self.locked, n, np.bool_))
        if self.strategy is None:
            set_(self, "strategy", np.full(n, "", dtype=object))
        else:
            strategy = np.asarray(self.strategy, dtype=object).reshape(-1)
            if strategy.size != n:
                raise TraceError("strategy", f"has {strategy.size} samples, time has {n}")
            set_(self, "strategy", np.array(["" if s is None else str(s) for s in strategy], dtype=object))
        set_(self, "metadata", dict(self.metadata))

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.time.size)

    @property
    def dt(self) -> float:
        """Median sample interval (s); NaN with fewer than two samples."""
        return float(np.median(np.diff(self.time))) if len(self) > 1 else float("nan")

    @property
    def slip_speed(self) -> NDArray[np.float64]:
        """w_e - w_c (rad/s)."""
        return self.engine_speed - self.clutch_speed

    def states(self) -> NDArray[np.float64]:
        """Measured states, shape (n, 5), columns :data:`STATE_NAMES`."""
        return np.column_stack([getattr(self, name) for name in STATE_NAMES])

    def inputs(self) -> NDArray[np.float64]:
        """Commands, shape (n, 2), columns :data:`INPUT_NAMES`."""
        return np.column_stack([getattr(self, name) for name in INPUT_NAMES])

    def outputs(self) -> NDArray[np.float64]:
        """Outputs, shape (n, 4), columns :data:`OUTPUT_NAMES`."""
        return np.column_stack([getattr(self, name) for name in OUTPUT_NAMES])

    def has(self, name: str) -> bool:
        """Whether the float field ``name`` holds at least one recorded (finite) value."""
        value = getattr(self, name)
        if value.dtype.kind == "f":
            return bool(np.any(np.isfinite(value)))
        if name in _INT_OPTIONAL:
            return bool(np.any(value >= 0))
        if name == "strategy":
            return bool(np.any(value != ""))
        return len(self) > 0

    def array_fields(self) -> list[str]:
        """Names of every per-sample array, in declaration order."""
        return [f.name for f in dataclasses.fields(self) if f.name not in ("metadata", "lock_band")]

    def slice(self, start: int | None = None, stop: int | None = None) -> RunTrace:
        """The samples ``start:stop`` as a new trace (same metadata)."""
        index = slice(start, stop)
        arrays = {name: getattr(self, name)[index] for name in self.array_fields()}
        return RunTrace(**arrays, metadata=self.metadata, lock_band=self.lock_band)

    def to_pandas(self) -> pandas.DataFrame:
        """All per-sample arrays as a DataFrame indexed by ``time`` (s)."""
        import pandas

        columns = {name: getattr(self, name) for name in self.array_fields() if name != "time"}
        return pandas.DataFrame(columns, index=pandas.Index(self.time, name="time"))

    # ----------------------------------------------------------- constructors
    @classmethod
    def from_columns(cls, columns: Mapping[str, ArrayLike], *, metadata: Mapping[str, Any] | None = None,
                     lock_band: float = DEFAULT_LOCK_BAND) -> RunTrace:
        """Build from a mapping of field name to array; unknown names raise :class:`TraceError`."""
        known = {f.name for f in dataclasses.fields(cls)} - {"metadata", "lock_band"}
        unknown = sorted(set(columns) - known)
        if unknown:
            raise TraceError(unknown[0], f"is not a trace field; fields are {', '.join(sorted(known))}")
        return cls(**{k: np.asarray(v) for k, v in columns.items()}, metadata=dict(metadata or {}),
                   lock_band=lock_band)

    @classmethod
    def from_pandas(cls, frame: pandas.DataFrame, *, metadata: Mapping[str, Any] | None = None) -> RunTrace:
        """Inverse of :meth:`to_pandas`."""
        columns = {name: frame[name].to_numpy() for name in frame.columns}
        columns["time"] = frame.index.to_numpy(dtype=float)
        return cls.from_columns(columns, metadata=metadata)


def _as_float(name: str, value: ArrayLike, n: int | None) -> NDArray[np.float64]:
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise TraceError(name, f"cannot be read as floats ({exc})") from None
    if n is not None and array.size != n:
        raise TraceError(name, f"has {array.size} samples, time has {n}")
    return array


def _as_typed(name: str, value: ArrayLike, n: int, dtype: type) -> NDArray[Any]:
    array = np.asarray(value).reshape(-1)
    if array.size != n:
        raise TraceError(name, f"has {array.size} samples, time has {n}")
    if dtype is np.int64 and array.dtype.kind == "f":
        array = np.where(np.isfinite(array), array, -1)
    return array.astype(dtype)
