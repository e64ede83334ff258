"""Many headless closed-loop launches at once: the batched counterpart of :func:`clutch_ros.analysis.sim.simulate`.

:func:`simulate_batch` steps ``n`` launches of the reduced plant
(:class:`~clutch_ros.plant.batch.DrivelineBatch`) behind the batched reference,
controller and supervisor of :mod:`clutch_ros.control.batch`, in the loop order
of :func:`~clutch_ros.analysis.sim.simulate`: at sample ``k`` the plant's
sample at ``t_k``, the reference for ``t_k``, the supervised command answering
them, then the plant's step to ``t_{k+1}``. Each launch may have its own plant
parameters (friction, mass, grade, initial speeds; the reduced model) and its
own pedal; its controller sees :func:`~clutch_ros.analysis.sim.design_parameters`
of its plant, as ``simulate`` does.

The result, :class:`BatchTrace`, holds every recorded column as an array of
shape ``(samples, n)``; :meth:`BatchTrace.trace` gives one launch as the
:class:`~clutch_ros.core.trace.RunTrace` that ``simulate`` returns, and
:func:`batch_metrics` the launch metrics of every launch at once, equal to
:func:`~clutch_ros.analysis.metrics.launch_metrics` of each launch's trace.
The controller's compute time per step is not recorded (``compute_time_us`` is
NaN in the traces): one step serves every launch.

Agreement with ``simulate``. The batched reference, controllers and supervisor
give the scalar ones' floats bit for bit; the batched plant agrees with the
scalar plant to rounding (about 1e-12 relative). Most launches stay that close.
A launch whose closed loop amplifies rounding drifts further: of 40 random
launches (friction 0.1-0.6, mass 900-2000 kg, grade -0.05-0.12 rad, 700-2500
rpm, pedal 0.2-1) 11 ``pwlq`` and 14 ``pwlq_integral`` launches ended more than
1e-9 apart (at most 3e-4 and 2e-3 relative), no ``pi`` launch (at most 2e-12).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import ArrayLike, NDArray

from clutch_ros import __version__
from clutch_ros.analysis.metrics import ENGINE_FLOOR
from clutch_ros.analysis.sim import PLANT_ONLY_FIELDS, design_parameters
from clutch_ros.control.batch import DesignBatch, ReferenceBatch, SupervisorBatch, make_batch_controller
from clutch_ros.control.reference import ReferenceParams
from clutch_ros.control.supervisor import ControllerParams, controller_options
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError
from clutch_ros.core.trace import RunTrace
from clutch_ros.plant.batch import DrivelineBatch

__all__ = ["BatchTrace", "simulate_batch", "batch_metrics", "RECORDED"]

RECORDED = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque",
            "vehicle_speed", "vehicle_accel", "reference", "reference_d1", "reference_d2", "reference_d3",
            "engine_launch_speed", "pedal", "clutch_demand", "engine_request", "locked", "stalled",
            "controller_mode")
"""Columns :func:`simulate_batch` records per sample and launch. ``controller_region`` (-1), ``infeasible``
and ``fallback`` (False) are constant for the batched strategies; ``compute_time_us`` is not recorded."""

_PLANT_COLUMNS = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque",
                  "vehicle_speed", "vehicle_accel", "locked", "stalled")
_REFERENCE_COLUMNS = (("reference", "r"), ("reference_d1", "r_d1"), ("reference_d2", "r_d2"),
                      ("reference_d3", "r_d3"), ("engine_launch_speed", "engine_launch_speed"), ("pedal", "pedal"))


@dataclasses.dataclass(frozen=True, eq=False)
class BatchTrace:
    """``n`` launches as aligned arrays.

    Attributes
    ----------
    time : array, shape (samples,)
        Sample times (s), the same for every launch.
    columns : dict of arrays, shape (samples, n)
        The columns of :data:`RECORDED` (SI units); columns every launch shares
        (an s-curve reference) are read-only broadcast views.
    controller : str
        Strategy name.
    plants, designs : lists of DrivelineParams
        Each launch's true plant and what its controller saw.
    pedal : array, shape (n,), or None
        Pedal held in each launch (``None``: the reference's own).
    metadata : dict
        The run configuration every launch shares.
    lock_band : float
        The supervisor's stick band (rad/s), as ``simulate`` passes it to the trace.
    """

    time: NDArray[np.float64]
    columns: dict[str, NDArray[Any]]
    controller: str
    plants: list[DrivelineParams]
    designs: list[DrivelineParams]
    pedal: NDArray[np.float64] | None
    metadata: dict[str, Any]
    lock_band: float

    @property
    def n(self) -> int:
        """Number of launches."""
        return len(self.plants)

    def __len__(self) -> int:
        return self.n

    def __getattr__(self, name: str) -> NDArray[Any]:
        columns = self.__dict__.get("columns", {})
        if name in columns:
            return columns[name]
        raise AttributeError(name)

    def trace(self, launch: int) -> RunTrace:
        """Launch ``launch`` as the :class:`RunTrace` :func:`~clutch_ros.analysis.sim.simulate` would return."""
        if not 0 <= launch < self.n:
            raise IndexError(f"launch {launch!r} is outside 0..{self.n - 1}")
        samples = self.time.size
        columns: dict[str, Any] = {name: np.ascontiguousarray(values[:, launch])
                                   for name, values in self.columns.items()}
        columns["time"] = self.time
        columns["controller_region"] = np.full(samples, -1, dtype=np.int64)
        columns["infeasible"] = np.zeros(samples, dtype=bool)
        columns["fallback"] = np.zeros(samples, dtype=bool)
        columns["compute_time_us"] = np.full(samples, np.nan)
        columns["strategy"] = np.full(samples, self.controller, dtype=object)
        metadata = {**self.metadata, "plant": dict(self.plants[launch].__dict__),
                    "design": dict(self.designs[launch].__dict__),
                    "pedal": None if self.pedal is None else float(self.pedal[launch])}
        return RunTrace.from_columns(columns, metadata=metadata, lock_band=self.lock_band)


def simulate_batch(*, controller: str, plants: Sequence[DrivelineParams], reference: ReferenceParams | None = None,
                   controller_params: ControllerParams | None = None, duration: float = 3.0,
                   designs: Sequence[DrivelineParams] | None = None, options: Mapping[str, Any] | None = None,
                   pedal: float | ArrayLike | None = None) -> BatchTrace:
    """``len(plants)`` closed-loop launches stepped together, each as :func:`~clutch_ros.analysis.sim.simulate`.

    Parameters
    ----------
    controller : str
        Strategy name; one of :data:`~clutch_ros.control.batch.BATCH_STRATEGIES`.
    plants : sequence of DrivelineParams
        The true plant of each launch; ``plant_model`` must be ``'reduced'``
        and every launch must have the same ``sample_time``.
    reference : ReferenceParams, optional
        Reference profile, the same for every launch.
    controller_params : ControllerParams, optional
        Supervisor settings and the gains file, the same for every launch.
    duration : float
        Simulated time (s); rounded to whole samples.
    designs : sequence of DrivelineParams, optional
        What each launch's controller, supervisor and reference see; by default
        :func:`~clutch_ros.analysis.sim.design_parameters` of each plant.
    options : mapping, optional
        Extra constructor options of the strategy, as for ``simulate``.
    pedal : float or array_like of shape (n,), optional
        Accelerator pedal held for each launch; ``None`` uses the reference's own.

    Returns
    -------
    BatchTrace
        ``round(duration / sample_time) + 1`` samples of every launch.
    """
    if not duration > 0.0:
        raise ParameterError("duration", f"must be positive, got {duration!r}")
    plants = list(plants)
    if not plants:
        raise ParameterError("plants", "needs at least one launch")
    reference = reference or ReferenceParams()
    controller_params = controller_params or ControllerParams()
    designs = _designs(plants) if designs is None else list(designs)
    if len(designs) != len(plants):
        raise ParameterError("designs", f"has {len(designs)} entries for {len(plants)} plants")
    n = len(plants)
    driveline = DrivelineBatch(plants, energy=False)
    design_batch = DesignBatch(designs)
    generator = ReferenceBatch(reference, design_batch, pedal)
    law = make_batch_controller(controller, design_batch, controller_options(controller, controller_params,
                                                                             dict(options or {})))
    supervisor = SupervisorBatch(law, design_batch, controller_params)
    steps = int(round(duration / plants[0].sample_time))
    samples = steps + 1

    columns: dict[str, NDArray[Any]] = {}
    for name in _PLANT_COLUMNS + ("clutch_demand", "engine_request", "controller_mode"):
        dtype = bool if name in ("locked", "stalled") else np.int64 if name == "controller_mode" else float
        columns[name] = np.empty((samples, n), dtype=dtype)
    stamps = np.empty(samples, dtype=np.int64)
    plant_rows = [(columns[name], name) for name in _PLANT_COLUMNS]
    reference_rows: list[tuple[NDArray[Any], str]] = []
    demand, request, mode_row = columns["clutch_demand"], columns["engine_request"], columns["controller_mode"]

    sample = driveline.reset()
    for k in range(samples):
        stamps[k] = sample.stamp_ns
        ref = generator.sample(sample.stamp_ns)
        clutch, engine, mode = supervisor.step(sample, ref)
        if k == 0:
            for name, field in _REFERENCE_COLUMNS:
                shared = isinstance(getattr(ref, field), float)
                columns[name] = np.empty(samples if shared else (samples, n))
                reference_rows.append((columns[name], field))
        for row, name in plant_rows:
            row[k] = getattr(sample, name)
        for row, field in reference_rows:
            row[k] = getattr(ref, field)
        demand[k], request[k], mode_row[k] = clutch, engine, mode
        if k < steps:
            sample = driveline.step(clutch, engine)

    for name, _ in _REFERENCE_COLUMNS:
        if columns[name].ndim == 1:
            columns[name] = np.broadcast_to(columns[name][:, None], (samples, n))
    metadata = {
        "source": "clutch_ros.analysis.batch", "version": __version__, "controller": controller,
        "duration": duration, "reference": dict(reference.__dict__),
        "controller_params": dict(controller_params.__dict__), "options": dict(options or {}), "disturbance": None,
    }
    pedals = None if pedal is None else generator.pedal
    return BatchTrace(time=stamps * 1e-9, columns=columns, controller=controller, plants=plants, designs=designs,
                      pedal=pedals, metadata=metadata, lock_band=controller_params.lock_band)


def _designs(plants: list[DrivelineParams]) -> list[DrivelineParams]:
    """:func:`design_parameters` of each plant, built once per distinct design (one object each)."""
    built: dict[tuple[Any, ...], DrivelineParams] = {}
    designs = []
    for plant in plants:
        key = tuple(v for name, v in plant.__dict__.items() if name not in PLANT_ONLY_FIELDS)
        design = built.get(key)
        if design is None:
            design = built[key] = design_parameters(plant)
        designs.append(design)
    return designs


@functools.lru_cache(maxsize=8)
def _derivative_weights(window: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The cubic Savitzky-Golay derivative weights of :func:`clutch_ros.analysis.metrics.jerk`."""
    half = window // 2
    k = np.arange(window, dtype=float) - half
    fit = np.linalg.pinv(np.vander(k, 4, increasing=True))
    derivative = np.column_stack([np.zeros(window), np.ones(window), 2.0 * k, 3.0 * k**2]) @ fit
    return derivative[half], derivative[:half], derivative[half + 1:]


def _jerk(time: NDArray[np.float64], accel: NDArray[np.float64], window_s: float) -> NDArray[np.float64]:
    """:func:`clutch_ros.analysis.metrics.jerk` of every column of ``accel`` (samples, n)."""
    samples = accel.shape[0]
    dt = float(np.median(np.diff(time)))
    window = max(5, int(round(window_s / dt)) | 1)
    if samples < window:
        return np.gradient(accel, time, axis=0)
    centre, head, tail = _derivative_weights(window)
    half = window // 2
    out = np.empty_like(accel)
    out[half:samples - half] = sliding_window_view(accel, window, axis=0) @ centre
    out[:half] = head @ accel[:window]
    out[samples - half:] = tail @ accel[samples - window:]
    return out / dt


def batch_metrics(result: BatchTrace, *, jerk_window_s: float = 0.09,
                  settle_delay_s: float = 0.2) -> dict[str, NDArray[Any]]:
    """:func:`~clutch_ros.analysis.metrics.launch_metrics` of every launch of ``result``, as arrays of shape ``(n,)``.

    Keys and units as ``launch_metrics``; NaN where it gives ``None``. The lock
    band is the trace's, the stall speed each launch's plant's. The compute
    time metrics are NaN (not recorded).
    """
    time = result.time
    if time.size < 2:
        raise ParameterError("result", f"needs at least two samples, has {time.size}")
    c = result.columns
    we, wc, tc, ts = c["engine_speed"], c["clutch_speed"], c["clutch_torque"], c["shaft_torque"]
    reference, accel, speed = c["reference"], c["vehicle_accel"], c["vehicle_speed"]
    samples, n = we.shape
    stall = np.array([p.stall_speed for p in result.plants])
    launches = np.arange(n)

    slip = we - wc
    inside = np.abs(slip) < result.lock_band
    outside_reversed = ~inside[::-1]
    last_outside = samples - 1 - np.argmax(outside_reversed, axis=0)
    k_lock = np.where(outside_reversed.any(axis=0), last_outside + 1, 0)
    locks = inside[-1]
    k_lock = np.where(locks, k_lock, samples - 1)
    lockup_time = np.where(locks, time[k_lock], np.nan)

    power = tc * slip
    terms = np.diff(time)[:, None] * (power[1:] + power[:-1]) / 2.0
    keep = np.arange(samples - 1)[:, None] < k_lock[None, :]
    energy = np.where(keep, terms, 0.0).sum(axis=0)

    min_engine = we.min(axis=0)
    jerk = _jerk(time, accel, jerk_window_s)
    error = ts - reference
    after = np.arange(samples)[:, None] >= k_lock[None, :]
    post_lock_min_jerk = np.where(locks, np.where(after, jerk, np.inf).min(axis=0), np.nan)
    post_lock_p2p = np.where(locks, np.where(after, error, -np.inf).max(axis=0)
                             - np.where(after, error, np.inf).min(axis=0), np.nan)
    settled = time[:, None] >= (lockup_time + settle_delay_s - 1e-12)[None, :]
    count = settled.sum(axis=0)
    scale = np.abs(reference[-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        rms_rel = np.sqrt(np.where(settled, error**2, 0.0).sum(axis=0) / count) / scale
    rms_rel = np.where(locks & (count > 0) & (scale > 0.0), rms_rel, np.nan)
    metrics: dict[str, NDArray[Any]] = {
        "lockup_time_s": lockup_time,
        "dissipated_energy_kJ": energy * 1e-3,
        "min_engine_rpm": min_engine / RPM,
        "stalled": (min_engine < stall) | c["stalled"].any(axis=0),
        "max_accel_mps2": accel.max(axis=0),
        "max_abs_jerk_mps3": np.abs(jerk).max(axis=0),
        "post_lock_min_jerk_mps3": post_lock_min_jerk,
        "ts_tracking_rms_Nm": np.sqrt(np.mean(error**2, axis=0)),
        "post_lock_ts_p2p_Nm": post_lock_p2p,
        "compute_time_median_us": np.full(n, np.nan),
        "compute_time_p99_us": np.full(n, np.nan),
        "infeasible_steps": np.zeros(n, dtype=np.int64),
        "fallback_steps": np.zeros(n, dtype=np.int64),
        "engine_floor_violation_s": (we < ENGINE_FLOOR).sum(axis=0) * float(np.median(np.diff(time))),
        "engine_floor_violation_max_rpm": np.maximum(ENGINE_FLOOR - min_engine, 0.0) / RPM,
        "slack_active_steps": np.zeros(n, dtype=np.int64),
        "stall_margin_rpm": (min_engine - stall) / RPM,
        "final_slip_rpm": slip[-1] / RPM,
        "lockup_engine_rpm": np.where(locks, we[k_lock, launches] / RPM, np.nan),
        "ts_tracking_rms_rel": rms_rel,
        "max_clutch_torque_Nm": tc.max(axis=0),
        "final_vehicle_speed_mps": speed[-1].copy(),
        "duration_s": np.full(n, float(time[-1] - time[0])),
    }
    for key, value in metrics.items():
        if value.dtype.kind == "f":
            metrics[key] = np.where(np.isfinite(value), value, np.nan)
    return metrics
