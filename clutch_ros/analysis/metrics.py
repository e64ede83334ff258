"""Launch metrics (docs/metrics.md) from a closed-loop trace.

One function, :func:`launch_metrics`, serves the headless simulator, the batch
sweeps and the MCAP analysis. It reads the aligned arrays of a
:class:`~clutch_ros.core.trace.RunTrace` (or of any object with the same attribute
names) and returns a flat dictionary of plain Python numbers, ``None`` where a
metric is undefined (for example every post-lock metric of a launch that never
locks), ready for JSON.

Definitions
-----------
Lock-up time
    The first sample time after which the slip speed stays inside the stick
    band to the end of the trace,

    .. math::

        t_{lock} = \\min \\{ t_k : |\\omega_e(t_j) - \\omega_c(t_j)| < \\eta \\;
        \\forall j \\ge k \\}.

Dissipated energy
    The clutch friction work over the slip phase, by the trapezoidal rule on
    the samples,

    .. math::

        E = \\int_{t_0}^{t_{lock}} T_c (\\omega_e - \\omega_c) \\, dt,

    to the end of the trace when the clutch never locks.

Jerk
    The derivative of the vehicle acceleration. Differencing 100 Hz samples
    amplifies noise by ``1/dt``, so the derivative is taken by a
    Savitzky-Golay filter: a cubic least-squares fit over a centred window of
    ``jerk_window_s`` (default 0.09 s, nine samples at 100 Hz), differentiated
    at its centre. The fit is exact for accelerations that are cubic in time
    within the window, and it passes the 11 Hz slip-phase shaft mode of the
    reduced driveline while it suppresses sample-to-sample noise. At the two
    ends of the trace the polynomial fitted to the first and last window is
    differentiated. Where a trace carries no acceleration, it is derived the
    same way from the vehicle speed, or from ``R_w w_wheel``.

Drive-shaft torque tracking
    ``ts_tracking_rms_Nm`` is the RMS of ``T_s - r`` over the whole trace;
    ``post_lock_ts_p2p_Nm`` is the peak-to-peak of ``T_s - r`` from lock-up to
    the end (with ``r`` constant after lock-up, the peak-to-peak of ``T_s``);
    ``ts_tracking_rms_rel`` is the RMS of ``T_s - r`` from ``t_lock +
    settle_delay_s`` to the end, divided by the magnitude of the final
    reference. Samples without a recorded reference are left out.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.mpc.problem import EmpcConfig

__all__ = [
    "METRIC_KEYS",
    "ENGINE_FLOOR",
    "MetricsError",
    "floor_violation",
    "launch_metrics",
    "lockup_index",
    "dissipated_energy",
    "jerk",
    "format_metrics_table",
]

METRIC_KEYS: tuple[str, ...] = (
    "lockup_time_s",
    "dissipated_energy_kJ",
    "min_engine_rpm",
    "stalled",
    "max_accel_mps2",
    "max_abs_jerk_mps3",
    "post_lock_min_jerk_mps3",
    "ts_tracking_rms_Nm",
    "post_lock_ts_p2p_Nm",
    "compute_time_median_us",
    "compute_time_p99_us",
    "infeasible_steps",
    "fallback_steps",
    "engine_floor_violation_s",
    "engine_floor_violation_max_rpm",
    "slack_active_steps",
)
"""The keys docs/metrics.md defines, in its order."""

ENGINE_FLOOR = EmpcConfig().engine_speed_min
"""Default minimum engine speed w_e,min of the constraint accounting (rad/s): the MPC design's, 1100 rpm."""

EXTRA_KEYS: tuple[str, ...] = (
    "stall_margin_rpm",
    "final_slip_rpm",
    "lockup_engine_rpm",
    "ts_tracking_rms_rel",
    "max_clutch_torque_Nm",
    "final_vehicle_speed_mps",
    "duration_s",
)
"""Further keys :func:`launch_metrics` reports."""

_DEFAULT_PLANT = DrivelineParams()


class MetricsError(ValueError):
    """A trace cannot be evaluated: missing, misaligned or too short arrays."""


def _array(trace: Any, name: str) -> NDArray[np.float64]:
    try:
        value = getattr(trace, name)
    except AttributeError:
        raise MetricsError(f"trace has no array {name!r}") from None
    return np.asarray(value, dtype=float)


def lockup_index(slip_speed: ArrayLike, band: float) -> int | None:
    """Index of the first sample after which ``|slip_speed| < band`` holds to the end.

    Parameters
    ----------
    slip_speed : array_like
        ``w_e - w_c`` per sample (rad/s).
    band : float
        Half-width of the stick band eta (rad/s).

    Returns
    -------
    int or None
        The index, or ``None`` when the last sample is outside the band.
    """
    inside = np.abs(np.asarray(slip_speed, dtype=float)) < band
    if inside.size == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return 0 if outside.size == 0 else int(outside[-1]) + 1


def dissipated_energy(time: ArrayLike, clutch_torque: ArrayLike, slip_speed: ArrayLike,
                      *, end_index: int | None = None) -> float:
    """Clutch friction work ``int T_c (w_e - w_c) dt`` up to sample ``end_index`` (J).

    Trapezoidal rule over the samples ``0 .. end_index`` (inclusive); the whole
    trace when ``end_index`` is ``None``.
    """
    t = np.asarray(time, dtype=float)
    power = np.asarray(clutch_torque, dtype=float) * np.asarray(slip_speed, dtype=float)
    stop = t.size if end_index is None else end_index + 1
    if stop < 2:
        return 0.0
    return float(np.trapezoid(power[:stop], t[:stop]))


def jerk(time: ArrayLike, accel: ArrayLike, *, window_s: float = 0.09) -> NDArray[np.float64]:
    """Vehicle jerk (m/s^3) from sampled acceleration (m/s^2) by a Savitzky-Golay derivative.

    A cubic is fitted by least squares over a centred window of about
    ``window_s`` seconds (rounded to an odd number of samples, at least five)
    and differentiated at the window centre. Uniform sampling is assumed; the
    sample time is the median spacing of ``time``.
    """
    return _smooth_derivative(time, accel, window_s=window_s)


def _smooth_derivative(time: ArrayLike, values: ArrayLike, *, window_s: float) -> NDArray[np.float64]:
    t = np.asarray(time, dtype=float)
    a = np.asarray(values, dtype=float)
    if a.size < 2:
        return np.zeros_like(a)
    dt = float(np.median(np.diff(t)))
    if not dt > 0.0:
        raise MetricsError(f"time must increase; median sample spacing is {dt!r} s")
    window = max(5, int(round(window_s / dt)) | 1)
    if a.size < window:
        return np.gradient(a, t)
    centre, head, tail = _cubic_derivative_weights(window)
    half = window // 2
    out = np.empty_like(a)
    out[half:a.size - half] = sliding_window_view(a, window) @ centre
    out[:half] = head @ a[:window]
    out[a.size - half:] = tail @ a[a.size - window:]
    return out / dt


@functools.lru_cache(maxsize=8)
def _cubic_derivative_weights(window: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Savitzky-Golay weights of a cubic least-squares fit over ``window`` samples, per unit sample time.

    With sample offsets ``k = -h .. h`` the fit is ``c = V^+ a`` for the
    Vandermonde matrix ``V = [1, k, k^2, k^3]``; its derivative at offset ``k``
    is ``[0, 1, 2k, 3k^2] c``. Returns the weights at the centre (interior
    samples), and the matrices that give the first and last ``h`` samples from
    the first and last window.
    """
    half = window // 2
    k = np.arange(window, dtype=float) - half
    fit = np.linalg.pinv(np.vander(k, 4, increasing=True))
    derivative = np.column_stack([np.zeros(window), np.ones(window), 2.0 * k, 3.0 * k**2]) @ fit
    return derivative[half], derivative[:half], derivative[half + 1:]


def floor_violation(time: ArrayLike, engine_speed: ArrayLike, floor: float) -> tuple[float, float]:
    """Time (s) the engine spends under ``floor`` (rad/s) and the largest shortfall (rpm).

    Each sample under the floor counts for the median sample spacing; the
    shortfall is 0 when the engine never goes under.
    """
    t = np.asarray(time, dtype=float)
    w = np.asarray(engine_speed, dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    under = w < floor
    shortfall = float(np.max(floor - w)) if w.size else 0.0
    return float(np.count_nonzero(under)) * dt, max(0.0, shortfall) / RPM


def _count(trace: Any, name: str) -> int:
    value = getattr(trace, name, None)
    if value is None:
        return 0
    return int(np.count_nonzero(np.asarray(value, dtype=bool)))


def foreign_commands(trace: Any) -> int | None:
    """Commands the plant refused because they came from a writer other than the controller it obeyed.

    Read from the plant's status in a recorded launch (``metadata['foreign_commands']``
    of :func:`clutch_ros.bag.load_trace`); None for a run without a plant node (headless), whose
    :func:`launch_metrics` then have no ``foreign_commands`` key.
    """
    found = (getattr(trace, "metadata", None) or {}).get("foreign_commands")
    return int(found["count"]) if isinstance(found, Mapping) and "count" in found else None


def foreign_warning(trace: Any) -> str:
    """A one-line warning naming the foreign writers of a recorded launch, or ``""`` when there were none."""
    found = (getattr(trace, "metadata", None) or {}).get("foreign_commands")
    count = foreign_commands(trace)
    if not count:
        return ""
    writers = ", ".join(found.get("writers") or []) or "unnamed writers"
    return (f"warning: the plant rejected {count} commands from a second writer on /clutch/command ({writers}); "
            "it obeyed only the controller it was bound to")


def _rms(values: NDArray[np.float64]) -> float | None:
    return float(np.sqrt(np.mean(values**2))) if values.size else None


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


_RUN_RECORD = "clutch_ros.run"
"""Metadata record of a bag that holds every node's parameters (:mod:`clutch_ros.bag.metadata`)."""


def _plant_value(trace: Any, name: str) -> float:
    """A driveline parameter of the recorded plant, else its default.

    Looked up in ``metadata['plant']`` (headless runs) and in the plant node's
    parameters of a bag's run record.
    """
    metadata = getattr(trace, "metadata", None) or {}
    record = metadata.get(_RUN_RECORD)
    parameters = record.get("parameters") if isinstance(record, Mapping) else None
    candidates = [metadata.get("plant")]
    if isinstance(parameters, Mapping):
        candidates += [parameters.get("/plant"), parameters.get("plant")]
    for plant in candidates:
        if isinstance(plant, Mapping) and isinstance(plant.get(name), (int, float)):
            return float(plant[name])
    return float(getattr(_DEFAULT_PLANT, name))


def _acceleration(trace: Any, time: NDArray[np.float64], wheel_radius: float, window_s: float) -> NDArray[np.float64]:
    """Recorded vehicle acceleration, else the derivative of vehicle speed, else of ``R_w w_wheel``."""
    accel = np.asarray(getattr(trace, "vehicle_accel", np.full(time.size, np.nan)), dtype=float)
    if np.all(np.isfinite(accel)):
        return accel
    speed = np.asarray(getattr(trace, "vehicle_speed", np.full(time.size, np.nan)), dtype=float)
    if not np.all(np.isfinite(speed)):
        speed = wheel_radius * _array(trace, "wheel_speed")
    return _smooth_derivative(time, speed, window_s=window_s)


def launch_metrics(trace: Any, *, lock_band: float | None = None, stall_speed: float | None = None,
                   wheel_radius: float | None = None, jerk_window_s: float = 0.09,
                   settle_delay_s: float = 0.2, engine_floor: float = ENGINE_FLOOR) -> dict[str, Any]:
    """The launch metrics of one trace (docs/metrics.md).

    Parameters
    ----------
    trace : RunTrace
        Aligned arrays ``time`` (s), ``engine_speed``, ``clutch_speed`` (rad/s),
        ``clutch_torque``, ``shaft_torque``, ``reference`` (Nm),
        ``vehicle_speed`` (m/s), ``vehicle_accel`` (m/s^2), and optionally
        ``clutch_demand`` (Nm), ``compute_time_us``, ``infeasible``,
        ``fallback``, ``slack_active``.
    lock_band : float, optional
        Stick band eta on ``|w_e - w_c|`` (rad/s); the trace's ``lock_band``
        attribute by default, else 0.5 rad/s.
    stall_speed : float, optional
        Engine speed below which the engine counts as stalled (rad/s); by
        default the recorded plant's ``stall_speed`` (``metadata['plant']`` of a
        headless run, the plant node's parameters in a bag), else that of
        :class:`~clutch_ros.core.params.DrivelineParams`. A
        trace whose ``stalled`` flags are set counts as stalled as well.
    wheel_radius : float, optional
        R_w (m), from the metadata or the defaults like ``stall_speed``; used only when neither
        ``vehicle_accel`` nor ``vehicle_speed`` was recorded and the acceleration is derived from ``wheel_speed``.
    jerk_window_s : float
        Window of the Savitzky-Golay jerk derivative (s), see :func:`jerk`.
    settle_delay_s : float
        Delay after lock-up before ``ts_tracking_rms_rel`` is evaluated (s).
    engine_floor : float
        Minimum engine speed w_e,min (rad/s) of ``engine_floor_violation_s`` and
        ``engine_floor_violation_max_rpm``; the MPC design's 1100 rpm by default.

    Returns
    -------
    dict
        The keys of :data:`METRIC_KEYS` then :data:`EXTRA_KEYS`; energies in kJ,
        speeds in rpm where the key says so, ``None`` where undefined.
    """
    time = _array(trace, "time")
    n = time.size
    if n < 2:
        raise MetricsError(f"trace needs at least two samples, has {n}")
    engine_speed = _array(trace, "engine_speed")
    clutch_speed = _array(trace, "clutch_speed")
    clutch_torque = _array(trace, "clutch_torque")
    shaft_torque = _array(trace, "shaft_torque")
    reference = _array(trace, "reference")
    vehicle_speed = _array(trace, "vehicle_speed")
    for name, arr in (("engine_speed", engine_speed), ("clutch_speed", clutch_speed),
                      ("clutch_torque", clutch_torque), ("shaft_torque", shaft_torque),
                      ("reference", reference), ("vehicle_speed", vehicle_speed)):
        if arr.shape != time.shape:
            raise MetricsError(f"array {name!r} has shape {arr.shape}, time has {time.shape}")
    if lock_band is None:
        lock_band = float(getattr(trace, "lock_band", 0.5))
    stall = _plant_value(trace, "stall_speed") if stall_speed is None else float(stall_speed)
    radius = _plant_value(trace, "wheel_radius") if wheel_radius is None else float(wheel_radius)
    accel = _acceleration(trace, time, radius, jerk_window_s)
    flagged_stall = bool(np.any(np.asarray(getattr(trace, "stalled", False), dtype=bool)))

    slip = engine_speed - clutch_speed
    k_lock = lockup_index(slip, lock_band)
    lockup_time = None if k_lock is None else float(time[k_lock])
    energy = dissipated_energy(time, clutch_torque, slip, end_index=k_lock)

    min_engine = float(np.min(engine_speed))
    jerk_values = jerk(time, accel, window_s=jerk_window_s)
    error = shaft_torque - reference

    post_lock_min_jerk = post_lock_p2p = rms_rel = None
    if k_lock is not None:
        post_lock_min_jerk = float(np.min(jerk_values[k_lock:]))
        post_lock = error[k_lock:][np.isfinite(error[k_lock:])]
        post_lock_p2p = float(np.ptp(post_lock)) if post_lock.size else None
        settled = (time >= lockup_time + settle_delay_s - 1e-12) & np.isfinite(error)
        finite_reference = reference[np.isfinite(reference)]
        scale = abs(float(finite_reference[-1])) if finite_reference.size else 0.0
        if np.any(settled) and scale > 0.0:
            rms_rel = float(np.sqrt(np.mean(error[settled] ** 2)) / scale)

    compute = getattr(trace, "compute_time_us", None)
    compute_median = compute_p99 = None
    if compute is not None:
        values = np.asarray(compute, dtype=float)
        values = values[np.isfinite(values)]
        if values.size:
            compute_median = float(np.median(values))
            compute_p99 = float(np.percentile(values, 99.0))

    lock_engine = None if k_lock is None else float(engine_speed[k_lock] / RPM)
    floor_time, floor_rpm = floor_violation(time, engine_speed, engine_floor)
    result: dict[str, Any] = {
        "lockup_time_s": lockup_time,
        "dissipated_energy_kJ": energy * 1e-3,
        "min_engine_rpm": min_engine / RPM,
        "stalled": bool(min_engine < stall or flagged_stall),
        "max_accel_mps2": float(np.max(accel)),
        "max_abs_jerk_mps3": float(np.max(np.abs(jerk_values))),
        "post_lock_min_jerk_mps3": post_lock_min_jerk,
        "ts_tracking_rms_Nm": _rms(error[np.isfinite(error)]),
        "post_lock_ts_p2p_Nm": post_lock_p2p,
        "compute_time_median_us": compute_median,
        "compute_time_p99_us": compute_p99,
        "infeasible_steps": _count(trace, "infeasible"),
        "fallback_steps": _count(trace, "fallback"),
        "engine_floor_violation_s": floor_time,
        "engine_floor_violation_max_rpm": floor_rpm,
        "slack_active_steps": _count(trace, "slack_active"),
        "stall_margin_rpm": (min_engine - stall) / RPM,
        "final_slip_rpm": float(slip[-1] / RPM),
        "lockup_engine_rpm": lock_engine,
        "ts_tracking_rms_rel": rms_rel,
        "max_clutch_torque_Nm": float(np.max(clutch_torque)),
        "final_vehicle_speed_mps": float(vehicle_speed[-1]),
        "duration_s": float(time[-1] - time[0]),
    }
    for key, value in result.items():
        if isinstance(value, float):
            result[key] = _finite_or_none(value)
    foreign = foreign_commands(trace)
    if foreign is not None:  # a launch recorded from the plant node
        result["foreign_commands"] = foreign
    return result


def format_metrics_table(runs: Mapping[str, Mapping[str, Any]]) -> str:
    """A text table: one row per metric, one column per run (``name -> metrics``).

    Floats are shown to four significant digits, ``None`` as ``null``.
    """
    names = list(runs)
    keys: list[str] = []
    for metrics in runs.values():
        keys += [k for k in metrics if k not in keys]

    def text(value: Any) -> str:
        if value is None:
            return "null"
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    rows = [["metric", *names]] + [[key, *(text(runs[n].get(key)) for n in names)] for key in keys]
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) if c == 0 else cell.rjust(w) for c, (cell, w) in enumerate(zip(row, widths)))
             for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
