"""``clutch_ros paper``: the experiments of the source paper rerun on this package, with figures and a report.

The paper (van der Heijden et al., "Hybrid optimal control of dry clutch
engagement") shows four launch figures and makes a handful of qualitative
claims. This module reruns each figure twice, once in the paper's
configuration and once in ours, and writes into one directory

* one PNG per experiment in the panels of :mod:`clutch_ros.plots`, and
  comparison overlays;
* ``REPORT.md``: the SPEC section 6 metrics of every run
  (:func:`clutch_ros.metrics.launch_metrics`), and for each claim of the
  paper the measured evidence for or against it, with a verdict computed
  from the measured numbers by the rule stated next to it;
* ``metrics.json``: the same metrics and evidence, machine readable.

Every closed-loop run on the 100 Hz loop is :func:`clutch_ros.sim.simulate`,
the headless path whose traces equal a lock-step run through the ROS nodes.
The published PWLQ gains are continuous-time gains; besides their 100 Hz run
they are run in :func:`continuous_reference`, where the law acts continuously
on the reduced driveline (fixed-step RK4 at 10 kHz, the law evaluated inside
every stage).

Experiments (``--only`` takes their names):

``fig4``
    Launch MPC, explicit with the paper's horizon N = 2, the same problem
    solved online with N = 2, and every longer horizon available (packaged
    explicit partitions, and online with the largest horizon
    :class:`~clutch_ros.mpc.problem.EmpcConfig` accepts).
``fig5``, ``fig6``
    PWLQ at mu = 0.2 and 0.4: the gains synthesized for 100 Hz (``pwlq``),
    the published gains at 100 Hz (``pwlq_paper``), and the published gains
    in the continuous-time reference.
``fig8``
    The PI baseline at mu = 0.2, against the PWLQ runs of ``fig5``.
``low_mu``
    mu = 0.15, below the design value: ``pwlq`` against ``pwlq_integral``.
``disturbance``
    Explicit MPC at mu = 0.3 with +10 Nm and -10 Nm engine torque steps
    (:class:`~clutch_ros.sim.StepDisturbance`), counting infeasible and
    fallback steps; the online MPC and the PWLQ under the same steps.
``stability``
    Spectral radii of the published and the synthesized PWLQ loops under
    zero-order hold, and the continuous-time poles of the published ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .control.base import make_controller
from .control.supervisor import ControllerParams
from .driveline_base import engine_request
from .driveline_reduced import reduced_mechanics, stuck_clutch_torque
from .metrics import EXTRA_KEYS, METRIC_KEYS, launch_metrics
from .params import RPM, DrivelineParams, ParameterError
from .reference import ReferenceGenerator, ReferenceParams, launch_speed
from .signals import Measurement, ReferenceSample
from .sim import StepDisturbance, design_parameters, simulate
from .trace import RunTrace

__all__ = ["EXPERIMENTS", "CONTINUOUS_STRATEGIES", "Run", "RunResult", "Evidence", "continuous_reference",
           "plan_runs", "execute", "evaluate_claims", "spectral_radii", "write_report", "main"]

EXPERIMENTS: tuple[str, ...] = ("fig4", "fig5", "fig6", "fig8", "low_mu", "disturbance", "stability")
"""Experiment names, in report order (the values ``--only`` accepts)."""

CONTINUOUS_STRATEGIES: tuple[str, ...] = ("pwlq_paper",)
"""Strategies :func:`continuous_reference` accepts: static laws on the four-state PWLQ measurement."""

NOMINAL_MU = 0.2
LOW_MU = 0.15
DISTURBANCE_MU = 0.3
DISTURBANCE_TORQUE = 10.0
"""Engine torque step of the disturbance runs (Nm), applied with both signs."""
DISTURBANCE_START = 0.2
"""Start of the engine torque steps (s after the launch start)."""
ZOH_RATES_HZ: tuple[int, ...] = (100, 200, 1000, 10000)
CONTINUOUS_STEP = 1e-4
"""RK4 step of :func:`continuous_reference` (s)."""
COMFORT_JERK = 10.0
"""Usual comfort bound on the vehicle jerk (m/s^3, SPEC section 6)."""


class PaperError(ValueError):
    """A bad ``clutch_ros paper`` argument; names the value."""


# ---------------------------------------------------------------------------- runs
@dataclasses.dataclass(frozen=True)
class Run:
    """One closed-loop launch of the report.

    ``key`` names it in the tables and file names; ``continuous`` selects
    :func:`continuous_reference` instead of :func:`clutch_ros.sim.simulate`;
    ``options`` are strategy options (``horizon``, ``partition_file``, ...);
    ``engine_step`` (Nm) adds a :class:`~clutch_ros.sim.StepDisturbance` on the
    engine torque from :data:`DISTURBANCE_START` on; ``plant_model`` is the
    plant's ``reduced`` or ``extended`` driveline.
    """

    key: str
    label: str
    controller: str
    mu: float
    duration: float
    continuous: bool = False
    options: tuple[tuple[str, Any], ...] = ()
    engine_step: float = 0.0
    plant_model: str = "reduced"

    @property
    def plant(self) -> DrivelineParams:
        return DrivelineParams(clutch_mu=self.mu, plant_model=self.plant_model)

    @property
    def disturbance(self) -> StepDisturbance | None:
        if not self.engine_step:
            return None
        return StepDisturbance(start=DISTURBANCE_START, engine_torque=self.engine_step)

    def describe(self) -> str:
        rate = 1.0 / (CONTINUOUS_STEP if self.continuous else self.plant.sample_time)
        path = f"continuous-time reference, RK4 at {rate:g} Hz" if self.continuous else f"simulate(), {rate:g} Hz loop"
        parts = [f"`{self.controller}`", f"{self.plant_model} plant", f"mu {self.mu:g}", f"{self.duration:g} s", path]
        parts += [f"{name} {value}" for name, value in self.options if name != "partition_file"]
        if self.engine_step:
            parts.append(f"engine torque step {self.engine_step:+g} Nm from {DISTURBANCE_START:g} s")
        return ", ".join(parts)


@dataclasses.dataclass
class RunResult:
    """What one run produced: the trace and its metrics, or (``trace`` None, ``metrics`` empty) why it could not run."""

    run: Run
    trace: RunTrace | None
    metrics: dict[str, Any]
    error: str | None
    wall_s: float

    @property
    def ok(self) -> bool:
        return self.trace is not None


@dataclasses.dataclass(frozen=True)
class Durations:
    launch: float
    continuous: float
    mpc: float


FULL = Durations(launch=3.0, continuous=6.0, mpc=3.0)
QUICK = Durations(launch=1.5, continuous=1.0, mpc=0.6)


def _horizon_limit() -> int:
    """The largest horizon :class:`~clutch_ros.mpc.problem.EmpcConfig` accepts (its ``hi``)."""
    from .mpc.problem import EmpcConfig

    field = {f.name: f for f in dataclasses.fields(EmpcConfig)}["horizon"]
    return int(field.metadata["hi"])


def explicit_partitions() -> dict[int, Path]:
    """Explicit MPC partitions shipped with the package: ``horizon -> path`` (``data/empc_n<N>.npz``)."""
    data = Path(__file__).resolve().parent / "data"
    found: dict[int, Path] = {}
    for path in sorted(data.glob("empc_n*.npz")):
        digits = path.stem.removeprefix("empc_n")
        if digits.isdigit():
            found[int(digits)] = path
    return found


def plan_runs(*, quick: bool) -> dict[str, list[Run]]:
    """The runs of every experiment (``experiment -> runs``); a run may appear in several."""
    d = QUICK if quick else FULL
    runs: dict[str, list[Run]] = {name: [] for name in EXPERIMENTS}

    def pwlq_set(mu: float, figure: str) -> list[Run]:
        tag = f"mu {mu:g}"
        return [
            Run(f"{figure}_pwlq", f"pwlq 100 Hz ({tag})", "pwlq", mu, d.launch),
            Run(f"{figure}_pwlq_paper_ct", f"paper gains, continuous ({tag})", "pwlq_paper", mu, d.continuous,
                continuous=True),
            Run(f"{figure}_pwlq_paper_100hz", f"paper gains, 100 Hz ({tag})", "pwlq_paper", mu, d.launch),
            Run(f"{figure}_pwlq_extended", f"pwlq 100 Hz, extended plant ({tag})", "pwlq", mu, d.launch,
                plant_model="extended"),
        ]

    explicit = explicit_partitions()
    longest = _horizon_limit()
    fig4 = [Run("fig4_empc_n2", "explicit MPC N=2 (paper)", "empc", NOMINAL_MU, d.mpc, options=(("horizon", 2),))]
    fig4 += [Run(f"fig4_empc_n{n}", f"explicit MPC N={n}", "empc", NOMINAL_MU, d.mpc,
                 options=(("horizon", n), ("partition_file", str(path))))
             for n, path in explicit.items() if n > 2]
    fig4.append(Run("fig4_mpc_n2", "online MPC N=2", "mpc", NOMINAL_MU, d.mpc, options=(("horizon", 2),)))
    fig4.append(Run(f"fig4_mpc_n{longest}", f"online MPC N={longest}", "mpc", NOMINAL_MU, d.mpc,
                    options=(("horizon", longest),)))
    # The paper tested its explicit MPC on the extended vehicle model (section 3.3.2).
    fig4 += [Run(f"fig4_{name}_n2_extended", f"{word} MPC N=2, extended plant", name, NOMINAL_MU, d.mpc,
                 options=(("horizon", 2),), plant_model="extended")
             for name, word in (("empc", "explicit"), ("mpc", "online"))]
    runs["fig4"] = fig4
    runs["fig5"] = pwlq_set(NOMINAL_MU, "fig5")
    runs["fig6"] = pwlq_set(0.4, "fig6")
    runs["fig8"] = [Run("fig8_pi", "PI (mu 0.2)", "pi", NOMINAL_MU, d.launch), runs["fig5"][0], runs["fig5"][1]]
    runs["low_mu"] = [Run("low_mu_pwlq", "pwlq (mu 0.15)", "pwlq", LOW_MU, d.launch),
                      Run("low_mu_pwlq_integral", "pwlq_integral (mu 0.15)", "pwlq_integral", LOW_MU, d.launch)]
    dist = [Run("dist_empc", "explicit MPC, no step", "empc", DISTURBANCE_MU, d.mpc)]
    for controller, name, duration in (("empc", "explicit MPC", d.mpc), ("mpc", "online MPC", d.mpc),
                                       ("pwlq", "pwlq", d.launch)):
        for sign, word in ((1.0, "plus"), (-1.0, "minus")):
            step = sign * DISTURBANCE_TORQUE
            dist.append(Run(f"dist_{controller}_{word}{DISTURBANCE_TORQUE:g}", f"{name}, {step:+g} Nm",
                            controller, DISTURBANCE_MU, duration, engine_step=step))
    runs["disturbance"] = dist
    return runs


def continuous_reference(*, controller: str = "pwlq_paper", plant: DrivelineParams, duration: float,
                         reference: ReferenceParams | None = None, controller_params: ControllerParams | None = None,
                         step: float = CONTINUOUS_STEP) -> RunTrace:
    """The closed loop with the control law acting continuously: no sampling, no hold.

    The reduced driveline of :func:`clutch_ros.driveline_reduced.reduced_mechanics`
    with the engine lag of the PWLQ design model, :math:`\\dot T_e = (\\hat T_e - T_e)/\\tau`,
    is integrated by fixed-step RK4 with step ``step`` (s), and the law is
    evaluated at every RK4 stage. The clutch actuator is ideal: the capacity
    equals the demand, so the transmitted slip torque is

    .. math::

        T_c = u_1 \\frac{\\mu}{\\mu_{nom}} \\mathrm{sign}(\\omega_e - \\omega_c).

    The clutch sticks when the slip enters the stick band
    :math:`|\\omega_e - \\omega_c| < \\eta` (paper eq 19, where the band stands
    for the stick mode) or crosses zero, with the torque a stuck clutch carries
    (paper eq 16) inside :math:`u_1 \\mu_0 / \\mu_{nom}`; the two speeds then
    merge into the one that keeps the angular momentum,
    :math:`\\omega = (J_e \\omega_e + J_d \\omega_c / i^2) / (J_e + J_d / i^2)`.
    It breaks away when the carried torque exceeds the static capacity.
    (Locking only at the zero crossing, the published stick law, whose clutch
    row is zero, drops the demand to the feedforward as soon as the slip
    enters the band, and the slip chatters along the band edge instead of
    closing.) The supervisor's limits act
    continuously as well: ``0 <= u_1 <= T_c,max``, the engine request through
    the engine controller (:func:`~clutch_ros.driveline_base.engine_request`),
    and, once the slip has stayed inside the stick band for
    ``lock_confirm_samples`` sample times, the clutch demand rises to full
    clamp at ``clamp_rate``.

    Parameters
    ----------
    controller : str
        A static law on the four-state PWLQ measurement (:data:`CONTINUOUS_STRATEGIES`).
    plant : DrivelineParams
        The true plant (friction coefficient, initial engine speed); the law
        and the reference see :func:`clutch_ros.sim.design_parameters` of it.
    duration : float
        Simulated time (s).
    reference : ReferenceParams, optional
        Reference profile (``s_curve`` or ``step``); the default S-curve.
    controller_params : ControllerParams, optional
        Lock band, lock confirmation and clamp rate.
    step : float
        RK4 step (s); rows are recorded every ``plant.sample_time``.

    Returns
    -------
    RunTrace
        One row per ``plant.sample_time``, in the layout of :func:`clutch_ros.sim.simulate`;
        ``compute_time_us`` is not recorded.
    """
    if controller not in CONTINUOUS_STRATEGIES:
        raise ParameterError("controller", f"{controller!r} is not one of {', '.join(CONTINUOUS_STRATEGIES)}")
    if not duration > 0.0:
        raise ParameterError("duration", f"must be positive, got {duration!r}")
    ratio = plant.sample_time / step
    record_every = int(round(ratio))
    if record_every < 1 or abs(ratio - record_every) > 1e-9:
        raise ParameterError("step", f"{step!r} s must divide the sample time {plant.sample_time!r} s")
    reference = reference or ReferenceParams()
    settings = controller_params or ControllerParams()
    design = design_parameters(plant)
    law = make_controller(controller, design)
    generator = ReferenceGenerator(reference, design)
    p = plant
    gain = p.clutch_mu / p.clutch_mu_nominal
    static_gain = p.static_mu / p.clutch_mu_nominal
    load = p.vehicle_mass * p.gravity * math.sin(p.grade) * p.wheel_radius
    confirm = settings.lock_confirm_samples * p.sample_time
    band = settings.lock_band
    clutch_side = p.driveline_inertia / p.gear_ratio**2  # J_d referred to the clutch shaft (kg m^2)
    launch_speed_value = launch_speed(reference, reference.pedal)

    # state [w_e, w_c, w_v, T_s, T_e]
    x = [p.initial_engine_speed, p.initial_vehicle_speed * p.gear_ratio / p.wheel_radius,
         p.initial_vehicle_speed / p.wheel_radius, 0.0, 0.0]
    stuck = False
    band_since: float | None = None
    clamp_start: tuple[float, float] | None = None  # (time, demand) when the lock was confirmed
    transmitted = 0.0

    def command(t: float, s: Sequence[float]) -> tuple[float, float, ReferenceSample, int]:
        w_e, w_c, w_v, T_s, T_e = s
        r = generator.evaluate(t)
        stamp = int(round(t * 1e9))
        ref = ReferenceSample(stamp, *r, engine_launch_speed=launch_speed_value, pedal=reference.pedal)
        out = law.step(Measurement(stamp, w_e, w_c, w_v, T_e, transmitted, T_s), ref)
        demand = out.command.clutch_torque
        if clamp_start is not None:
            demand = max(demand, min(p.clutch_torque_max, clamp_start[1] + settings.clamp_rate * (t - clamp_start[0])))
        demand = min(max(demand, 0.0), p.clutch_torque_max)
        request = engine_request(p, out.command.engine_torque, w_e)
        return demand, request, ref, out.mode

    def rhs(t: float, s: Sequence[float]) -> list[float]:
        demand, request, _, _ = command(t, s)
        w_e, w_c, w_v, T_s, T_e = s
        slip_torque = 0.0 if stuck else gain * demand * (1.0 if w_e > w_c else -1.0)
        dw_e, dw_c, dw_v, dT_s = reduced_mechanics(w_e, w_c, w_v, T_s, clutch_torque=slip_torque, engine_torque=T_e,
                                                   load_torque=load, stuck=stuck, engine_stopped=False, p=p)
        return [dw_e, dw_c, dw_v, dT_s, (request - T_e) / p.engine_tau]

    rows: list[tuple[float, ...]] = []
    steps = int(round(duration / step))
    h = step
    for n in range(steps + 1):
        t = n * h
        if n % record_every == 0:
            demand, request, ref, mode = command(t, x)
            w_e, w_c, w_v, T_s, T_e = x
            if stuck:
                transmitted = stuck_clutch_torque(w_c, w_v, T_s, engine_torque=T_e, engine_stopped=False, p=p)
            else:
                transmitted = gain * demand * (1.0 if w_e > w_c else -1.0)
            accel = rhs(t, x)[2] * p.wheel_radius
            rows.append((t, w_e, w_c, w_v, T_e, transmitted, T_s, w_v * p.wheel_radius, accel,
                         ref.r, ref.r_d1, ref.r_d2, ref.r_d3, demand, request, float(stuck), float(mode),
                         float(w_e < p.stall_speed), ref.engine_launch_speed))
        if n == steps:
            break
        k1 = rhs(t, x)
        k2 = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(x, k1)])
        k3 = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(x, k2)])
        k4 = rhs(t + h, [a + h * b for a, b in zip(x, k3)])
        before = x[0] - x[1]
        x = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        t_next = t + h
        demand = command(t_next, x)[0]
        w_e, w_c, w_v, T_s, T_e = x
        carried = stuck_clutch_torque(w_c, w_v, T_s, engine_torque=T_e, engine_stopped=False, p=p)
        if stuck and abs(carried) > static_gain * demand:
            stuck = False
        elif (not stuck and (abs(w_e - w_c) < band or before * (w_e - w_c) <= 0.0)
              and abs(carried) <= static_gain * demand):
            x[0] = x[1] = (p.engine_inertia * w_e + clutch_side * w_c) / (p.engine_inertia + clutch_side)
            stuck = True
        if stuck:
            transmitted = carried
        else:
            transmitted = gain * demand * (1.0 if x[0] > x[1] else -1.0)
        if abs(x[0] - x[1]) < band:
            band_since = t_next if band_since is None else band_since
            if clamp_start is None and t_next - band_since >= confirm - 1e-12:
                clamp_start = (t_next, demand)
        else:
            band_since = clamp_start = None

    table = np.array(rows)
    names = ("time", "engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque",
             "shaft_torque", "vehicle_speed", "vehicle_accel", "reference", "reference_d1", "reference_d2",
             "reference_d3", "clutch_demand", "engine_request", "locked", "controller_mode", "stalled",
             "engine_launch_speed")
    columns: dict[str, Any] = {name: table[:, j] for j, name in enumerate(names)}
    for name in ("locked", "stalled"):
        columns[name] = columns[name] != 0.0
    columns["controller_mode"] = columns["controller_mode"].astype(np.int64)
    columns["strategy"] = np.full(len(rows), controller, dtype=object)
    metadata = {"source": "clutch_ros.paper.continuous_reference", "version": __version__,
                "controller": controller, "duration": duration, "step": step,
                "plant": dict(plant.__dict__), "reference": dict(reference.__dict__)}
    return RunTrace.from_columns(columns, metadata=metadata, lock_band=band)


def _missing_from_build(exc: BaseException) -> bool:
    """Whether ``exc`` says a strategy's module or data file is not in this build."""
    if isinstance(exc, (ImportError, FileNotFoundError)):
        return True
    return any(cls.__name__ == "PartitionError" for cls in type(exc).__mro__)


def _failure(exc: BaseException) -> str:
    what = "not available in this build" if _missing_from_build(exc) else "failed"
    return f"{what} ({type(exc).__name__}: {exc})"


def execute(run: Run) -> RunResult:
    """Run one launch; a strategy whose module or data is missing gives an error text, not an exception."""
    started = time.perf_counter()
    try:
        if run.continuous:
            trace = continuous_reference(controller=run.controller, plant=run.plant, duration=run.duration)
        else:
            trace = simulate(controller=run.controller, plant=run.plant, duration=run.duration,
                             disturbance=run.disturbance, options=dict(run.options))
    except Exception as exc:  # reported in the run's row and in the claims that need it, never hidden
        return RunResult(run, None, {}, _failure(exc), time.perf_counter() - started)
    return RunResult(run, trace, launch_metrics(trace), None, time.perf_counter() - started)


# ---------------------------------------------------------------------------- linear analysis
def _regulated_radius(closed: np.ndarray) -> float:
    """Spectral radius of a stick-mode loop over the states the stick law regulates.

    In stick the slip speed (state 0) has no dynamics: nothing drives it, so it
    contributes the eigenvalue 1 under ZOH whatever the law. The clutch
    actuator state (state 4, when the design has one) drives nothing in stick,
    where the controller counts its error as zero. The loop is therefore block
    triangular, and the block of the shaft twist rate, shaft torque and engine
    torque (states 1-3) holds the eigenvalues that decide stability.
    """
    return float(max(abs(np.linalg.eigvals(closed[1:4, 1:4]))))


def spectral_radii(plant: DrivelineParams | None = None, *, rates_hz: Sequence[int] = ZOH_RATES_HZ) -> dict[str, Any]:
    """Closed-loop eigenvalues of the PWLQ laws, continuous and under zero-order hold.

    For the published gains L_i (on ``[x - x_ref; 1]``, affine column left
    out) and the PWLQ model of :func:`clutch_ros.pwa.pwlq_model`:
    the poles of :math:`A_1 + B_1 L_1` and, per rate f, the spectral radius of
    :math:`A_{d,i} + B_{d,i} L_i` with the ZOH model at :math:`1/f` (in stick
    over the regulated states, :func:`_regulated_radius`). For the
    synthesized gains the same at their own sample time, on the design model
    they were synthesized for (with the clutch actuator state when the gains
    file has one).
    """
    from .control.pwlq import DEFAULT_GAINS_FILE, PAPER_GAINS_FILE, load_gains
    from .control.pwlq_synthesis import design_model
    from .pwa import pwlq_model

    p = plant or DrivelineParams()
    paper = load_gains(PAPER_GAINS_FILE)
    slip, stick = (np.asarray(g)[:, :-1] for g in (paper.slip, paper.stick))
    continuous = pwlq_model(p)
    poles = np.linalg.eigvals(continuous.slip.A + continuous.slip.B @ slip)
    result: dict[str, Any] = {
        "paper_slip_poles": poles,
        "paper_slip_radius": {},
        "paper_stick_radius": {},
    }
    for rate in rates_hz:
        model = pwlq_model(p, 1.0 / rate)
        result["paper_slip_radius"][rate] = float(max(abs(np.linalg.eigvals(model.slip.A + model.slip.B @ slip))))
        result["paper_stick_radius"][rate] = _regulated_radius(model.stick.A + model.stick.B @ stick)
    ours = load_gains(DEFAULT_GAINS_FILE)
    n = ours.nstates
    rate = round(1.0 / p.sample_time)
    model = design_model(p, p.sample_time, actuator=n == 5)
    own_slip, own_stick = (np.asarray(g)[:, :n] for g in (ours.slip, ours.stick))
    result["ours_rate_hz"] = rate
    result["ours_slip_radius"] = float(max(abs(np.linalg.eigvals(model.slip.A + model.slip.B @ own_slip))))
    result["ours_stick_radius"] = _regulated_radius(model.stick.A + model.stick.B @ own_stick)
    return result


# ---------------------------------------------------------------------------- evidence
@dataclasses.dataclass(frozen=True)
class Evidence:
    """The verdict on one claim, and the measured numbers behind it."""

    claim_id: str
    claim: str
    verdict: str
    rule: str
    evidence: str


SUPPORTED, CONTRADICTED, PARTLY, NOT_AVAILABLE, NOT_RUN, FAILED = (
    "supported", "contradicted", "partly supported", "not available in this build", "not run", "run failed")


def _f(value: Any, digits: int = 4) -> str:
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value)).lower()
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return f"{float(value):.{digits}g}"


def _t(value: float | None) -> str:
    """A time in s, or "none" for a lock-up that did not happen."""
    return "none" if value is None else f"{value:.4g} s"


def _pct(value: float | None) -> str:
    return "null" if value is None else f"{100 * value:.3g} %"


class _Results:
    """Lookup of run results by key, with the reason a run is missing."""

    def __init__(self, results: Mapping[str, RunResult]) -> None:
        self.results = results

    def get(self, key: str) -> RunResult | None:
        result = self.results.get(key)
        return result if result is not None and result.ok else None

    def why_missing(self, key: str) -> str:
        result = self.results.get(key)
        if result is None:
            return f"run {key} not selected (--only)"
        return f"run {key}: {(result.error or '').split(' (', 1)[0]}"

    def missing_verdict(self, *keys: str) -> str:
        """The verdict of a claim whose runs ``keys`` did not all produce a trace (the first missing one decides)."""
        for key in keys:
            result = self.results.get(key)
            if result is None:
                return NOT_RUN
            if not result.ok:
                return NOT_AVAILABLE if (result.error or "").startswith(NOT_AVAILABLE) else FAILED
        return NOT_RUN


def _window(trace: RunTrace, start: float, stop: float) -> np.ndarray:
    return (trace.time >= start - 1e-9) & (trace.time <= stop + 1e-9)


def _first_time(trace: RunTrace, condition: np.ndarray) -> float | None:
    index = np.flatnonzero(condition)
    return float(trace.time[index[0]]) if index.size else None


def _mpc_config(run: Run) -> Any:
    """The :class:`~clutch_ros.mpc.problem.EmpcConfig` the MPC of ``run`` was built with."""
    from .mpc.problem import EmpcConfig

    names = {f.name for f in dataclasses.fields(EmpcConfig)}
    return EmpcConfig().replace(**{k: v for k, v in run.options if k in names})


def _mpc_stages(result: RunResult) -> dict[str, Any]:
    """The three stages of paper Fig. 4 measured on one MPC run.

    ``bound_rpm`` w_e,min; ``lowest_rpm`` the lowest engine speed before
    lock-up and ``reached_s`` when it first came within 2 % of the bound;
    ``rate_share`` the share of slip-phase samples in which the clutch demand
    rose by its full rate limit (``step_Nm`` per sample); ``torque_before`` and
    ``torque_after`` the mean engine torque (Nm) in the 0.2 s before and after
    lock-up (None without lock-up).
    """
    config = _mpc_config(result.run)
    trace, lock = result.trace, result.metrics["lockup_time_s"]
    assert trace is not None
    end = lock if lock is not None else float(trace.time[-1])
    slip_phase = trace.time < end - 1e-9
    bound = config.engine_speed_min
    step = float(config.step_max[0])
    moves = np.diff(trace.clutch_demand)[slip_phase[1:]]
    stages: dict[str, Any] = {
        "bound_rpm": bound / RPM,
        "lowest_rpm": float(np.min(trace.engine_speed[slip_phase])) / RPM if slip_phase.any() else None,
        "reached_s": _first_time(trace, slip_phase & (trace.engine_speed <= 1.02 * bound)),
        "step_Nm": step,
        "rate_share": float(np.mean(moves >= 0.99 * step)) if moves.size else None,
        "torque_before": None,
        "torque_after": None,
    }
    if lock is not None:
        stages["torque_before"] = float(np.mean(trace.engine_torque[_window(trace, lock - 0.2, lock)]))
        stages["torque_after"] = float(np.mean(trace.engine_torque[_window(trace, lock, lock + 0.2)]))
    return stages


def _stages_text(result: RunResult) -> str:
    s = _mpc_stages(result)
    reached = "never within 2 % of it" if s["reached_s"] is None else f"within 2 % of it from {_t(s['reached_s'])}"
    text = (f"w_e,min {s['bound_rpm']:.0f} rpm, lowest engine speed before lock-up {_f(s['lowest_rpm'])} rpm, "
            f"{reached}; clutch demand rising at its rate limit ({s['step_Nm']:g} Nm per sample) in "
            f"{_pct(s['rate_share'])} of the slip-phase samples")
    if s["torque_before"] is None:
        return text + "; no lock-up, so no stick stage"
    return text + (f"; engine torque {s['torque_before']:.1f} Nm in the 0.2 s before lock-up, "
                   f"{s['torque_after']:.1f} Nm in the 0.2 s after")


def _stages_verdict(result: RunResult) -> str:
    s = _mpc_stages(result)
    met = sum((s["reached_s"] is not None, s["rate_share"] is not None and s["rate_share"] >= 0.5,
               s["torque_before"] is not None and s["torque_after"] > s["torque_before"]))
    return SUPPORTED if met == 3 else PARTLY if met else CONTRADICTED


def _drop_after_launch_speed(trace: RunTrace) -> tuple[float | None, float, float | None]:
    """(time w_c first reaches w_launch, peak T_s before it, mean T_s over the 0.5 s after it)."""
    crossing = _first_time(trace, trace.clutch_speed >= trace.engine_launch_speed)
    if crossing is None:
        return None, float(np.max(trace.shaft_torque)), None
    before = float(np.max(trace.shaft_torque[trace.time < crossing]))
    after_window = _window(trace, crossing, crossing + 0.5)
    return crossing, before, float(np.mean(trace.shaft_torque[after_window]))


def _delay(trace: RunTrace, share: float = 0.5) -> float | None:
    """Time by which T_s reaches ``share`` of the final reference later than r does (s)."""
    level = share * float(trace.reference[-1])
    t_ref = _first_time(trace, trace.reference >= level)
    t_shaft = _first_time(trace, trace.shaft_torque >= level)
    return None if t_ref is None or t_shaft is None else t_shaft - t_ref


def _post_lock_decay(result: RunResult, share: float = 0.05) -> tuple[float | None, float | None, float | None]:
    """After lock-up: peak-to-peak of T_s - r in the first 0.3 s and in the last 0.3 s of the run (Nm),
    and the settling time (s after lock-up) from which |T_s - r| stays within ``share`` of the final r
    (None if it never settles)."""
    trace, lock = result.trace, result.metrics["lockup_time_s"]
    assert trace is not None
    if lock is None:
        return None, None, None
    error = trace.shaft_torque - trace.reference
    end = float(trace.time[-1])
    early = error[_window(trace, lock, min(lock + 0.3, end))]
    late = error[_window(trace, max(lock, end - 0.3), end)]
    after = trace.time >= lock - 1e-9
    outside = np.flatnonzero(after & (np.abs(error) > share * abs(float(trace.reference[-1]))))
    if outside.size == 0:
        settle: float | None = 0.0
    elif outside[-1] + 1 < len(trace):
        settle = float(trace.time[outside[-1] + 1]) - lock
    else:
        settle = None
    return float(np.ptp(early)), float(np.ptp(late)), settle


def _passive_settling(result: RunResult, share: float = 0.05) -> float | None:
    """Time (s) the locked driveline's own shaft damping would take to bring the first post-lock
    amplitude of T_s - r within ``share`` of the final r.

    The locked driveline's shaft mode has
    :math:`s^2 + b_s (1/J_{tot} + 1/J_v) s + k_s (1/J_{tot} + 1/J_v)`, so its
    envelope decays as :math:`e^{-\\zeta\\omega t}` with
    :math:`\\zeta\\omega = b_s (1/J_{tot} + 1/J_v) / 2`.
    """
    trace, lock = result.trace, result.metrics["lockup_time_s"]
    assert trace is not None
    if lock is None:
        return None
    p = result.run.plant
    decay = 0.5 * p.shaft_damping * (1.0 / p.locked_inertia + 1.0 / p.vehicle_inertia)
    after = trace.time >= lock - 1e-9
    amplitude = float(np.max(np.abs(trace.shaft_torque[after] - trace.reference[after])))
    band = share * abs(float(trace.reference[-1]))
    return math.log(amplitude / band) / decay if amplitude > band else 0.0


def _demand_at_limits(trace: RunTrace, plant: DrivelineParams) -> float:
    demand = trace.clutch_demand[trace.time >= 0.1]
    return float(np.mean((demand <= 0.0) | (demand >= plant.clutch_torque_max)))


def _launch_summary(res: _Results, key: str) -> str:
    result = res.get(key)
    assert result is not None and result.trace is not None
    m = result.metrics
    top = float(np.max(result.trace.engine_speed)) / RPM
    return (f"{key}: lock-up {_t(m['lockup_time_s'])}, max |jerk| {_f(m['max_abs_jerk_mps3'])} m/s^3, "
            f"post-lock min jerk {_f(m['post_lock_min_jerk_mps3'])} m/s^3, T_s tracking RMS "
            f"{_f(m['ts_tracking_rms_Nm'])} Nm ({_pct(m['ts_tracking_rms_rel'])} "
            f"of r after lock-up + 0.2 s), peak T_c {_f(m['max_clutch_torque_Nm'])} Nm, "
            f"engine {_f(m['min_engine_rpm'])} to {_f(top)} rpm (full-load curve ends at "
            f"{max(result.run.plant.engine_curve_speed) / RPM:.0f} rpm)")


def _smooth(m: Mapping[str, Any]) -> bool:
    rel = m["ts_tracking_rms_rel"]
    return (m["lockup_time_s"] is not None and m["max_abs_jerk_mps3"] <= COMFORT_JERK
            and rel is not None and rel <= 0.05)


ClaimFunction = Callable[[_Results, dict[str, Any]], tuple[str, str]]


def _claim_fig4_lockup(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    online = res.get("fig4_mpc_n2")
    side = ""
    if online is not None:
        side = f" Online MPC of the same problem (N=2): lock-up {_t(online.metrics['lockup_time_s'])}."
    for key in ("fig4_empc_n2_extended", "fig4_mpc_n2_extended"):
        extended = res.get(key)
        side += f" {key}: lock-up {_t(extended.metrics['lockup_time_s'])}." if extended is not None else ""
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2") + "." + side
    if online is not None:
        d_speed, d_shaft, _ = _trace_difference(explicit, online)
        side += (f" Explicit against online N=2: max engine speed difference {_f(d_speed)} rpm, RMS T_s difference "
                 f"{_f(d_shaft)} Nm.")
    lock = explicit.metrics["lockup_time_s"]
    verdict = SUPPORTED if lock is not None and abs(lock - 0.8) <= 0.2 else CONTRADICTED
    return verdict, (f"explicit MPC N=2, reduced plant: lock-up {_t(lock)} within a {explicit.run.duration:g} s "
                     f"run.{side}")


def _claim_fig4_stages(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    online = res.get("fig4_mpc_n2")
    side = "" if online is None else f" Online MPC N=2: {_stages_text(online)}."
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2") + "." + side
    return _stages_verdict(explicit), f"explicit MPC N=2: {_stages_text(explicit)}.{side}"


def _claim_fig4_regions(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2")
    trace = explicit.trace
    assert trace is not None
    used = np.unique(trace.controller_region[trace.controller_region >= 0])
    controller = make_controller("empc", DrivelineParams(), dict(explicit.run.options))
    partition = controller.partition  # type: ignore[attr-defined]
    total, laws = int(partition.nregions), int(partition.distinct_laws())
    verdict = SUPPORTED if used.size <= 0.1 * total else CONTRADICTED
    fallback = int(np.count_nonzero(trace.fallback))
    return verdict, (f"{used.size} distinct regions visited in {len(trace)} steps, of {total} regions "
                     f"({laws} distinct laws) in the partition; {fallback} steps outside it (fallback law)")


def _trace_difference(a: RunResult, b: RunResult) -> tuple[float, float, float]:
    """Max engine speed difference (rpm), RMS drive-shaft torque difference (Nm) and max |r| (Nm) of two runs."""
    ta, tb = a.trace, b.trace
    assert ta is not None and tb is not None
    n = min(len(ta), len(tb))
    d_speed = float(np.max(np.abs(ta.engine_speed[:n] - tb.engine_speed[:n]))) / RPM
    d_shaft = float(np.sqrt(np.mean((ta.shaft_torque[:n] - tb.shaft_torque[:n]) ** 2)))
    return d_speed, d_shaft, float(np.max(np.abs(ta.reference[:n])))


def _claim_fig4_horizon(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pairs = [("fig4_empc_n2", k) for k in res.results
             if k.startswith("fig4_empc_n") and k != "fig4_empc_n2" and not k.endswith("_extended")]
    pairs += [("fig4_mpc_n2", k) for k in res.results
              if k.startswith("fig4_mpc_n") and k != "fig4_mpc_n2" and not k.endswith("_extended")]
    lines, verdicts = [], []
    for short, long in pairs:
        a, b = res.get(short), res.get(long)
        if a is None or b is None:
            lines.append(res.why_missing(short if a is None else long))
            continue
        d_speed, d_shaft, scale = _trace_difference(a, b)
        verdicts.append(d_speed <= 50.0 and d_shaft <= 0.05 * scale)
        lines.append(f"{short} vs {long}: lock-up {_t(a.metrics['lockup_time_s'])} vs "
                     f"{_t(b.metrics['lockup_time_s'])}, max engine speed difference {_f(d_speed)} rpm, "
                     f"RMS T_s difference {_f(d_shaft)} Nm ({_pct(d_shaft / scale if scale else None)} of max r)")
    if not verdicts:
        return res.missing_verdict(*(key for pair in pairs for key in pair)), "; ".join(lines)
    verdict = SUPPORTED if all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig5(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    keys = [k for k in ("fig5_pwlq", "fig5_pwlq_extended", "fig5_pwlq_paper_ct") if res.get(k) is not None]
    if not keys:
        return res.missing_verdict("fig5_pwlq"), res.why_missing("fig5_pwlq")
    smooth = [_smooth(res.get(k).metrics) for k in keys]  # type: ignore[union-attr]
    verdict = SUPPORTED if all(smooth) else CONTRADICTED if not any(smooth) else PARTLY
    return verdict, "; ".join(_launch_summary(res, k) for k in keys)


def _claim_fig6_earlier(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    lines, verdicts = [], []
    for ours, other in (("fig5_pwlq", "fig6_pwlq"), ("fig5_pwlq_extended", "fig6_pwlq_extended"),
                        ("fig5_pwlq_paper_ct", "fig6_pwlq_paper_ct")):
        a, b = res.get(ours), res.get(other)
        if a is None or b is None:
            lines.append(res.why_missing(ours if a is None else other))
            continue
        la, lb = a.metrics["lockup_time_s"], b.metrics["lockup_time_s"]
        ja, jb = a.metrics["max_abs_jerk_mps3"], b.metrics["max_abs_jerk_mps3"]
        earlier = la is not None and lb is not None and lb < la
        verdicts.append(earlier and jb > ja)
        lines.append(f"{ours.removeprefix('fig5_')}: lock-up {_t(la)} at mu 0.2, "
                     f"{_t(lb)} at mu 0.4; max |jerk| {_f(ja)} vs {_f(jb)} m/s^3")
    if not verdicts:
        return res.missing_verdict("fig5_pwlq", "fig6_pwlq"), "; ".join(lines)
    verdict = SUPPORTED if all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig6_attenuated(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    lines, verdicts = [], []
    for key in ("fig6_pwlq", "fig6_pwlq_extended", "fig6_pwlq_paper_ct"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        early, late, settle = _post_lock_decay(result)
        m = result.metrics
        if early is None:
            verdicts.append(False)
            lines.append(f"{key}: no lock-up within {result.run.duration:g} s")
            continue
        passive = _passive_settling(result)
        verdicts.append(settle is not None and passive is not None and settle <= 0.5 * passive)
        lines.append(f"{key}: peak-to-peak T_s - r {_f(early)} Nm in the 0.3 s after lock-up, {_f(late)} Nm in the "
                     f"last 0.3 s; within 5 % of r from {_t(settle)} after lock-up, where the shaft damping alone "
                     f"would take {_t(passive)}; "
                     f"RMS after lock-up + 0.2 s {_pct(m['ts_tracking_rms_rel'])} of r")
    if not verdicts:
        return res.missing_verdict("fig6_pwlq", "fig6_pwlq_paper_ct"), "; ".join(lines)
    verdict = SUPPORTED if all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig8_faster(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    if pi is None:
        return res.missing_verdict("fig8_pi"), res.why_missing("fig8_pi")
    lock = pi.metrics["lockup_time_s"]
    lines, verdicts = [f"PI lock-up {_t(lock)}"], []
    for key in ("fig5_pwlq", "fig5_pwlq_paper_ct"):
        other = res.get(key)
        if other is None:
            lines.append(res.why_missing(key))
            continue
        other_lock = other.metrics["lockup_time_s"]
        faster = lock is not None and (other_lock is None or lock < other_lock)
        verdicts.append(faster)
        lines.append(f"{key} lock-up {_t(other_lock)} (run of {other.run.duration:g} s)")
    verdict = SUPPORTED if verdicts and all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig8_engine(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    if pi is None:
        return res.missing_verdict("fig8_pi"), res.why_missing("fig8_pi")
    start = DrivelineParams().initial_engine_speed / RPM
    lines, verdicts = [], []
    dip_pi = start - pi.metrics["min_engine_rpm"]
    lines.append(f"engine from {start:.0f} rpm: PI lowest {_f(pi.metrics['min_engine_rpm'])} rpm "
                 f"(dip {_f(dip_pi)} rpm)")
    for key in ("fig5_pwlq", "fig5_pwlq_paper_ct"):
        other = res.get(key)
        if other is None:
            lines.append(res.why_missing(key))
            continue
        dip = start - other.metrics["min_engine_rpm"]
        verdicts.append(dip_pi < dip)
        lines.append(f"{key} lowest {_f(other.metrics['min_engine_rpm'])} rpm (dip {_f(dip)} rpm)")
    verdict = SUPPORTED if verdicts and all(verdicts) else CONTRADICTED if not any(verdicts) else PARTLY
    return verdict, "; ".join(lines)


def _claim_fig8_drop(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    if pi is None:
        return res.missing_verdict("fig8_pi"), res.why_missing("fig8_pi")
    trace = pi.trace
    assert trace is not None
    crossing, peak, after = _drop_after_launch_speed(trace)
    if crossing is None or after is None:
        return CONTRADICTED, f"w_c never reaches w_launch in {pi.run.duration:g} s; peak T_s {_f(peak)} Nm"
    drop = peak - after
    lines = [f"PI: w_c reaches w_launch ({_f(float(trace.engine_launch_speed[0]) / RPM)} rpm) at {_f(crossing)} s; "
             f"peak T_s before {_f(peak)} Nm, mean T_s over the 0.5 s after {_f(after)} Nm (drop {_f(drop)} Nm, "
             f"{_f(100 * drop / peak, 3)} % of the peak)"]
    ours = res.get("fig5_pwlq")
    if ours is not None and ours.trace is not None:
        lock = ours.metrics["lockup_time_s"]
        if lock is not None:
            t = ours.trace
            peak_o = float(np.max(t.shaft_torque[t.time < lock]))
            after_o = float(np.mean(t.shaft_torque[_window(t, lock, lock + 0.5)]))
            lines.append(f"pwlq at its lock-up {_t(lock)}: peak T_s before {_f(peak_o)} Nm, mean over the 0.5 s "
                         f"after {_f(after_o)} Nm")
    return (SUPPORTED if drop > 0.05 * peak else CONTRADICTED), "; ".join(lines)


def _claim_fig8_delay(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    pi = res.get("fig8_pi")
    ours = res.get("fig5_pwlq")
    if pi is None or ours is None:
        return res.missing_verdict("fig8_pi", "fig5_pwlq"), res.why_missing("fig8_pi" if pi is None else "fig5_pwlq")
    d_pi, d_ours = _delay(pi.trace), _delay(ours.trace)  # type: ignore[arg-type]
    text = (f"T_s reaches half the final reference later than r by {_f(d_pi)} s with PI, by {_f(d_ours)} s "
            f"with pwlq")
    paper = res.get("fig5_pwlq_paper_ct")
    if paper is not None:
        text += f", by {_f(_delay(paper.trace))} s with the paper gains in continuous time"  # type: ignore[arg-type]
    ok = d_pi is not None and d_ours is not None and d_pi > 0.0 and d_pi > d_ours
    return (SUPPORTED if ok else CONTRADICTED), text


def _claim_low_mu(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    plain, integral = res.get("low_mu_pwlq"), res.get("low_mu_pwlq_integral")
    if plain is None or integral is None:
        return (res.missing_verdict("low_mu_pwlq", "low_mu_pwlq_integral"),
                res.why_missing("low_mu_pwlq" if plain is None else "low_mu_pwlq_integral"))
    mp, mi = plain.metrics, integral.metrics
    slipping = mp["lockup_time_s"] is None
    locks = mi["lockup_time_s"] is not None
    verdict = SUPPORTED if slipping and locks else PARTLY if slipping or locks else CONTRADICTED
    return verdict, (f"mu {LOW_MU:g}, {plain.run.duration:g} s: pwlq lock-up {_t(mp['lockup_time_s'])}, "
                     f"final slip {_f(mp['final_slip_rpm'])} rpm, {_f(mp['dissipated_energy_kJ'])} kJ dissipated; "
                     f"pwlq_integral lock-up {_t(mi['lockup_time_s'])}, {_f(mi['dissipated_energy_kJ'])} kJ")


def _claim_compute(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    ours = res.get("fig5_pwlq")
    if ours is None:
        return res.missing_verdict("fig5_pwlq"), res.why_missing("fig5_pwlq")
    m = ours.metrics
    lines = [f"pwlq per step: median {_f(m['compute_time_median_us'])} us, p99 {_f(m['compute_time_p99_us'])} us"]
    online = res.get("fig4_mpc_n2")
    if online is not None:
        mo = online.metrics
        lines.append(f"online MPC N=2: median {_f(mo['compute_time_median_us'])} us, "
                     f"p99 {_f(mo['compute_time_p99_us'])} us")
    explicit = res.get("fig4_empc_n2")
    if explicit is None:
        return res.missing_verdict("fig4_empc_n2"), res.why_missing("fig4_empc_n2") + "; " + "; ".join(lines)
    me = explicit.metrics
    ratio = me["compute_time_median_us"] / m["compute_time_median_us"]
    lines.insert(1, f"explicit MPC N=2: median {_f(me['compute_time_median_us'])} us, "
                    f"p99 {_f(me['compute_time_p99_us'])} us (median ratio {_f(ratio, 3)})")
    verdict = SUPPORTED if ratio >= 10.0 else PARTLY if ratio > 1.0 else CONTRADICTED
    return verdict, "; ".join(lines) + " (wall-clock time of the Python step on this machine)"


def _flag_counts(result: RunResult) -> str:
    m = result.metrics
    steps = len(result.trace)  # type: ignore[arg-type]
    return (f"{m['infeasible_steps']} infeasible and {m['fallback_steps']} fallback steps of {steps}, "
            f"lock-up {_t(m['lockup_time_s'])}")


def _claim_disturbance(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    step = f"{DISTURBANCE_TORQUE:g}"
    lines, shares = [], []
    undisturbed = 0.0
    for key in ("dist_empc", f"dist_empc_plus{step}", f"dist_empc_minus{step}"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        lines.append(f"{key}: {_flag_counts(result)}")
        m = result.metrics
        share = (m["infeasible_steps"] + m["fallback_steps"]) / len(result.trace)
        if key == "dist_empc":
            undisturbed = share
        else:
            shares.append(share)
    for key in (f"dist_mpc_plus{step}", f"dist_mpc_minus{step}", f"dist_pwlq_plus{step}", f"dist_pwlq_minus{step}"):
        result = res.get(key)
        lines.append(f"{key}: {_flag_counts(result)}" if result is not None else res.why_missing(key))
    if not shares:
        verdict = res.missing_verdict(f"dist_empc_plus{step}", f"dist_empc_minus{step}")
        return verdict, f"mu {DISTURBANCE_MU:g}: " + "; ".join(lines)
    verdict = SUPPORTED if min(shares) >= 0.05 else PARTLY if max(shares) > undisturbed else CONTRADICTED
    return verdict, f"mu {DISTURBANCE_MU:g}: " + "; ".join(lines)


def _claim_unstable(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    radii = extra.get("stability")
    if radii is None:
        return NOT_RUN, "experiment stability not selected (--only)"
    poles = radii["paper_slip_poles"]
    fast = poles[np.argmax(np.abs(poles.imag))]
    slowest = float(max(poles.real))
    rates = ", ".join(f"{rate} Hz {_f(value)}" for rate, value in radii["paper_slip_radius"].items())
    sticks = ", ".join(f"{rate} Hz {_f(value)}" for rate, value in radii["paper_stick_radius"].items())
    lines = [f"published slip loop A_1 + B_1 L_1: continuous poles include {fast.real:.1f} +/- {abs(fast.imag):.0f}j "
             f"rad/s and {slowest:.3f} rad/s (slowest); ZOH spectral radius {rates}",
             f"published stick loop spectral radius {sticks}",
             f"synthesized pwlq at {radii['ours_rate_hz']} Hz: slip loop {_f(radii['ours_slip_radius'])}, "
             f"stick loop {_f(radii['ours_stick_radius'])}"]
    sampled = res.get("fig5_pwlq_paper_100hz")
    if sampled is not None:
        share = _demand_at_limits(sampled.trace, DrivelineParams())  # type: ignore[arg-type]
        lines.append(f"paper gains in the 100 Hz loop: clutch demand at 0 or T_c,max in {_f(100 * share, 3)} % of the "
                     f"samples after 0.1 s, max |jerk| {_f(sampled.metrics['max_abs_jerk_mps3'])} m/s^3, T_s tracking "
                     f"RMS {_f(sampled.metrics['ts_tracking_rms_Nm'])} Nm")
    unstable = radii["paper_slip_radius"].get(100, 0.0) > 1.0
    return (SUPPORTED if unstable else CONTRADICTED), "; ".join(lines)


def _claim_paper_continuous(res: _Results, extra: dict[str, Any]) -> tuple[str, str]:
    lines, verdicts, partial = [], [], []
    window = float(extra.get("launch_s", FULL.launch))
    for key in ("fig5_pwlq_paper_ct", "fig6_pwlq_paper_ct"):
        result = res.get(key)
        if result is None:
            lines.append(res.why_missing(key))
            continue
        trace, m = result.trace, result.metrics
        assert trace is not None
        lock = m["lockup_time_s"]
        end = float(trace.time[-1]) if lock is None else lock
        slipping = _window(trace, 0.8, end)
        worst = float(np.max(np.abs(trace.shaft_torque[slipping] - trace.reference[slipping]))) \
            if slipping.any() else None
        jumps = float(np.max(np.abs(np.diff(trace.clutch_demand))))
        tracks = lock is not None and worst is not None and worst <= 0.05 * float(trace.reference[-1])
        verdicts.append(tracks and lock is not None and lock <= window)
        partial.append(tracks)
        lines.append(f"{key}: max |T_s - r| from 0.8 s to lock-up {_f(worst)} Nm (final r "
                     f"{_f(float(trace.reference[-1]))} Nm), largest clutch demand change per 10 ms {_f(jumps)} Nm, "
                     f"lock-up {_t(lock)} of {result.run.duration:g} s at {_f(m['lockup_engine_rpm'])} rpm, "
                     f"min engine {_f(m['min_engine_rpm'])} rpm")
    if not verdicts:
        return res.missing_verdict("fig5_pwlq_paper_ct", "fig6_pwlq_paper_ct"), "; ".join(lines)
    lines.append(f"the 100 Hz launches run {window:g} s")
    verdict = SUPPORTED if all(verdicts) else PARTLY if any(partial) else CONTRADICTED
    return verdict, "; ".join(lines)


CLAIMS: tuple[tuple[str, str, str, ClaimFunction], ...] = (
    ("fig4-lockup", "Fig. 4: the explicit MPC (N = 2) locks the clutch up at about 0.8 s.",
     "supported if the explicit MPC N=2 locks within 0.8 +/- 0.2 s", _claim_fig4_lockup),
    ("fig4-stages", "Fig. 4: three stages - the engine is pulled down to its lower bound, the clutch speeds up as "
     "fast as the clutch torque rate allows, the engine is loaded once the clutch sticks.",
     "supported if the engine comes within 2 % of w_e,min before lock-up, the clutch demand rises at its rate "
     "limit in at least half of the slip-phase samples, and the mean engine torque is higher in the 0.2 s after "
     "lock-up than in the 0.2 s before; partly if one or two hold", _claim_fig4_stages),
    ("fig4-regions", "Fig. 4: only very few controller regions are used.",
     "supported if at most 10 % of the partition's regions are visited", _claim_fig4_regions),
    ("fig4-horizon", "Sec. 3.3.1: a longer horizon gives more or less the same responses as N = 2.",
     "supported if the engine speeds differ by at most 50 rpm and the RMS drive-shaft torque difference is at most "
     "5 % of the largest reference", _claim_fig4_horizon),
    ("fig5-smooth", "Fig. 5: at mu 0.2 the PWLQ closes the clutch very smoothly, the states follow their "
     "references and the control action is small.",
     f"supported if the run locks, max |jerk| <= {COMFORT_JERK:g} m/s^3 and the drive-shaft torque RMS error after "
     "lock-up + 0.2 s is at most 5 % of r, for our pwlq (reduced and extended plant) and for the published gains "
     "in continuous time",
     _claim_fig5),
    ("fig6-earlier", "Fig. 6: at mu 0.4 the clutch locks up somewhat earlier and more abruptly.",
     "supported if the lock-up is earlier and the peak jerk higher than at mu 0.2", _claim_fig6_earlier),
    ("fig6-attenuated", "Fig. 6: at mu 0.4 the drive-shaft oscillations are well attenuated.",
     "supported if |T_s - r| settles within 5 % of the final r after lock-up in at most half the time the shaft "
     "damping of the locked driveline alone would take from the same first amplitude", _claim_fig6_attenuated),
    ("fig8-faster", "Fig. 8: the PI engages faster than the PWLQ.",
     "supported if the PI locks earlier than each PWLQ run", _claim_fig8_faster),
    ("fig8-engine", "Fig. 8: unlike the PWLQ, the PI does not slow the engine down first.",
     "supported if the PI's engine speed dip below its start is smaller than each PWLQ run's", _claim_fig8_engine),
    ("fig8-drop", "Fig. 8: with the PI the drive-shaft torque drops to a lower value when w_c passes w_launch.",
     "supported if the mean T_s over the 0.5 s after w_c reaches w_launch is more than 5 % below the peak "
     "before", _claim_fig8_drop),
    ("fig8-delay", "Fig. 8: the PI response shows a small delay; the PWLQ does not.",
     "supported if T_s reaches half the final reference later than r does, and later than with pwlq",
     _claim_fig8_delay),
    ("low-mu", "Sec. 3.4.3: with mu below the nominal the PWLQ keeps slipping; an integrator is needed.",
     f"supported if pwlq never locks at mu {LOW_MU:g} and pwlq_integral does", _claim_low_mu),
    ("compute", "Sec. 5: PWLQ is much faster to compute than explicit MPC.",
     "supported if the explicit MPC's median step time is at least 10 times the PWLQ's", _claim_compute),
    ("disturbance", "Sec. 3.3.2: under disturbances the explicit MPC is very often infeasible.",
     f"supported if at least 5 % of the steps are infeasible or fall back in each of the +/-{DISTURBANCE_TORQUE:g} Nm "
     "engine torque step runs; contradicted if no step run has a larger share than the run without a step",
     _claim_disturbance),
    ("unstable-100hz", "SPEC 3: the published PWLQ gains are unstable when sampled at 100 Hz.",
     "supported if the ZOH spectral radius of the published slip loop at 100 Hz exceeds 1", _claim_unstable),
    ("paper-continuous", "The published gains work in continuous time (the paper's own setting).",
     "supported if, in the continuous-time reference, |T_s - r| stays within 5 % of the final reference from 0.8 s "
     "to lock-up and the clutch locks within the duration of the 100 Hz launches; partly if it tracks and locks "
     "later",
     _claim_paper_continuous),
)
"""Claim id, the claim, the verdict rule, and the function that measures it."""


def evaluate_claims(results: Mapping[str, RunResult], extra: dict[str, Any]) -> list[Evidence]:
    """One :class:`Evidence` per entry of :data:`CLAIMS`."""
    lookup = _Results(results)
    evidence = []
    for claim_id, claim, rule, function in CLAIMS:
        verdict, text = function(lookup, extra)
        evidence.append(Evidence(claim_id, claim, verdict, rule, text))
    return evidence


# ---------------------------------------------------------------------------- figures
def _span(trace: RunTrace, duration: float) -> RunTrace:
    stop = int(np.searchsorted(trace.time, duration + 1e-9, side="right"))
    return trace.slice(0, stop)


def _compact_png(path: Path) -> None:
    """Rewrite a PNG with a 256-colour palette (line plots lose nothing visible; about a third of the size)."""
    from PIL import Image

    with Image.open(path) as image:
        palette = image.convert("RGB").quantize(colors=256)
    palette.save(path, optimize=True)


def write_figures(out: Path, plan: Mapping[str, list[Run]], results: Mapping[str, RunResult],
                  selected: Sequence[str]) -> dict[str, list[Path]]:
    """Launch figures and comparison overlays of the selected experiments: ``experiment -> paths written``."""
    from .plots import comparison_figure, launch_figure

    figures: dict[str, list[Path]] = {}
    written: list[Path] = []  # the figures of the experiment being drawn (rebound per experiment)

    def single(key: str, title: str) -> None:
        result = results.get(key)
        if result is not None and result.ok:
            path = out / f"{key}.png"
            launch_figure(result.trace, path, title=title)  # type: ignore[arg-type]
            _compact_png(path)
            written.append(path)

    def overlay(name: str, keys: Sequence[str], title: str, duration: float | None = None) -> None:
        traces = {}
        for key in keys:
            result = results.get(key)
            if result is not None and result.ok:
                trace = result.trace
                traces[result.run.label] = _span(trace, duration) if duration else trace  # type: ignore[arg-type]
        if len(traces) >= 2:
            path = out / f"{name}.png"
            comparison_figure(traces, path, title=title)
            _compact_png(path)
            written.append(path)

    for experiment in selected:
        if experiment == "stability":
            continue
        written = figures.setdefault(experiment, [])
        runs = plan[experiment]
        if experiment == "fig4":
            for run in runs:
                single(run.key, f"Fig. 4 rerun: {run.label}, mu {run.mu:g}")
            overlay("fig4_comparison", [r.key for r in runs], "Fig. 4 rerun: launch MPC horizons")
        elif experiment in ("fig5", "fig6"):
            mu = runs[0].mu
            for run in runs:
                single(run.key, f"Fig. {experiment[-1]} rerun: {run.label}")
            overlay(f"{experiment}_comparison", [runs[0].key, runs[3].key, runs[1].key],
                    f"Fig. {experiment[-1]} rerun, mu {mu:g}: synthesized 100 Hz PWLQ vs published gains "
                    "(continuous)", duration=runs[0].duration)
        elif experiment == "fig8":
            single(runs[0].key, f"Fig. 8 rerun: {runs[0].label}")
            overlay("fig8_comparison", [r.key for r in runs], "Fig. 8 rerun: PI vs PWLQ, mu 0.2",
                    duration=runs[0].duration)
        elif experiment == "low_mu":
            for run in runs:
                single(run.key, f"mu {run.mu:g} below nominal: {run.label}")
            overlay("low_mu_comparison", [r.key for r in runs], f"mu {LOW_MU:g}: pwlq vs pwlq_integral")
        elif experiment == "disturbance":
            step = f"{DISTURBANCE_TORQUE:g}"
            for key in (f"dist_empc_plus{step}", f"dist_empc_minus{step}"):
                result = results.get(key)
                if result is not None:
                    single(key, f"mu {DISTURBANCE_MU:g}, {result.run.label}")
            overlay("disturbance_comparison", [r.key for r in runs if r.controller != "pwlq"],
                    f"mu {DISTURBANCE_MU:g}, engine torque steps of +/-{step} Nm: launch MPC")
            overlay("disturbance_pwlq", [r.key for r in runs if r.controller == "pwlq"],
                    f"mu {DISTURBANCE_MU:g}, engine torque steps of +/-{step} Nm: pwlq")
    return figures


# ---------------------------------------------------------------------------- report
def _git_revision(root: Path) -> str:
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip()

    try:
        revision = git("rev-parse", "HEAD")
        changed = [line for line in git("status", "--porcelain", "--", "clutch_ros").splitlines() if line]
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    if changed:
        return f"{revision} (with {len(changed)} uncommitted changes under clutch_ros/)"
    return revision


def _machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    return (f"{platform.node()}: {platform.system()} {platform.release()}, {model}, {os.cpu_count()} CPUs "
            f"(load average at the start {load}), Python {platform.python_version()}, NumPy {np.__version__}")


def _cell(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


def metrics_table(keys: Sequence[str], results: Mapping[str, RunResult]) -> str:
    """A markdown table: one row per metric (SPEC section 6 keys, then the extras), one column per run."""
    shown = [k for k in keys if k in results and results[k].ok]
    lines = ["| metric | " + " | ".join(shown) + " |", "|---|" + "---:|" * len(shown)]
    for name in (*METRIC_KEYS, *EXTRA_KEYS):
        cells = [_cell(results[k].metrics[name]) for k in shown]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out: Path, *, plan: Mapping[str, list[Run]], results: Mapping[str, RunResult],
                 evidence: Sequence[Evidence], figures: Mapping[str, Sequence[Path]], selected: Sequence[str],
                 extra: Mapping[str, Any], quick: bool, started: datetime.datetime, wall_s: float) -> Path:
    """Write ``REPORT.md`` and ``metrics.json`` into ``out``; returns the report path."""
    root = Path(__file__).resolve().parent.parent
    p = DrivelineParams()
    loop_hz = 1.0 / p.sample_time
    lines = [
        "# The paper's experiments, rerun on clutch_ros",
        "",
        "Generated by `clutch_ros paper" + (" --quick" if quick else "") + "`; every number below is computed by "
        "that run.",
        "",
        f"- date: {started.strftime('%Y-%m-%d %H:%M:%S')} UTC ({wall_s:.1f} s wall-clock)",
        f"- machine: {_machine()}",
        f"- package: clutch_ros {__version__}, git {_git_revision(root)}",
        f"- experiments: {', '.join(selected)}" + (" (quick: shortened runs)" if quick else ""),
        "",
        f"The {loop_hz:g} Hz runs are headless (`clutch_ros.sim.simulate`): the same plant, reference, supervisor "
        "and controller objects as the ROS nodes, in the loop order of a lock-step run, whose traces equal these "
        "to 1e-9 (test/test_end_to_end.py). The plant is the reduced driveline (the extended one where a run says "
        f"so) with the clutch actuator ({p.clutch_actuator_tau * 1e3:g} ms lag, {p.clutch_rate_max:g} Nm/s) and the "
        f"engine lag ({p.engine_tau:g} s); the controller sees the nominal friction coefficient "
        f"{p.clutch_mu_nominal:g} whatever the plant's is. The continuous-time reference runs the published PWLQ "
        f"gains without sampling (RK4 at {1.0 / CONTINUOUS_STEP:g} Hz, the law evaluated inside every stage, ideal "
        "clutch actuator): the paper's own setting.",
        "",
        "## Claims",
        "",
        "Each verdict follows from the measured numbers by the rule given with it.",
        "",
        "| claim | verdict |",
        "|---|---|",
        *(f"| {item.claim_id} | {item.verdict} |" for item in evidence),
        "",
    ]
    for item in evidence:
        lines.append(f"- **[{item.claim_id}]** {item.claim}")
        lines.append(f"  - verdict: **{item.verdict}** (rule: {item.rule})")
        lines.append(f"  - evidence: {item.evidence}")
    lines += ["", "## Runs and metrics", ""]
    for experiment in selected:
        if experiment == "stability":
            continue
        runs = plan[experiment]
        lines += [f"### {experiment}", ""]
        for run in runs:
            result = results[run.key]
            status = f"{result.wall_s:.1f} s wall" if result.ok else result.error
            figure = out / f"{run.key}.png"
            shown = f", figure [{figure.name}]({figure.name})" if figure in figures.get(experiment, ()) else ""
            lines.append(f"- `{run.key}`: {run.label} - {run.describe()} ({status}){shown}")
        overlays = [p.name for p in figures.get(experiment, ()) if p.stem not in {r.key for r in runs}]
        lines += ["", metrics_table([r.key for r in runs], results), ""]
        lines += [f"![{name}]({name})" for name in overlays]
        lines += [""] if overlays else []
    stability = extra.get("stability")
    if stability is not None:
        lines += ["### stability", "", "| loop | rate | spectral radius |", "|---|---:|---:|"]
        for rate, value in stability["paper_slip_radius"].items():
            lines.append(f"| published slip L_1, ZOH | {rate} Hz | {_cell(value)} |")
        for rate, value in stability["paper_stick_radius"].items():
            lines.append(f"| published stick L_2, ZOH | {rate} Hz | {_cell(value)} |")
        lines.append(f"| synthesized slip | {stability['ours_rate_hz']} Hz | {_cell(stability['ours_slip_radius'])} |")
        lines.append(f"| synthesized stick | {stability['ours_rate_hz']} Hz "
                     f"| {_cell(stability['ours_stick_radius'])} |")
        poles = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in stability["paper_slip_poles"])
        lines += ["", f"Continuous-time poles of the published slip loop (rad/s): {poles}", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")

    def jsonable(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(k): jsonable(v) for k, v in value.items()}
        if isinstance(value, np.ndarray):
            return [[float(z.real), float(z.imag)] for z in value] if np.iscomplexobj(value) else value.tolist()
        return value

    document = {
        "generated": started.isoformat(), "version": __version__, "quick": quick, "experiments": list(selected),
        "runs": {key: {"description": r.run.describe(), "metrics": r.metrics, "error": r.error}
                 for key, r in results.items()},
        "claims": [dataclasses.asdict(e) for e in evidence],
        "stability": jsonable(dict(stability)) if stability is not None else None,
    }
    (out / "metrics.json").write_text(json.dumps(document, indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------- command line
def parse_selection(text: str | None) -> list[str]:
    """Experiment names from ``--only`` (comma separated), in report order; all when ``None``."""
    if text is None:
        return list(EXPERIMENTS)
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in EXPERIMENTS]
    if unknown or not names:
        raise PaperError(f"--only {text!r}: unknown experiment {', '.join(map(repr, unknown)) or '(none given)'}; "
                         f"experiments are {', '.join(EXPERIMENTS)}")
    return [name for name in EXPERIMENTS if name in names]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros paper",
                                     description="Rerun the paper's experiments: figures, metrics and REPORT.md.")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--quick", action="store_true", help="shortened runs (about 1 s of launch each)")
    parser.add_argument("--only", help=f"comma-separated experiments out of {','.join(EXPERIMENTS)}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``clutch_ros paper --out DIR [--quick] [--only fig5,fig8]``."""
    args = _parser().parse_args(argv)
    try:
        selected = parse_selection(args.only)
    except PaperError as exc:
        print(f"clutch_ros paper: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"clutch_ros paper: cannot create {str(out)!r}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    started = datetime.datetime.now(datetime.timezone.utc)
    clock = time.perf_counter()
    plan = plan_runs(quick=args.quick)
    results: dict[str, RunResult] = {}
    for experiment in selected:
        for run in plan[experiment]:
            if run.key in results:
                continue
            result = execute(run)
            results[run.key] = result
            state = f"{result.wall_s:.1f} s" if result.ok else result.error
            print(f"paper: {run.key}: {state}", flush=True)
    extra: dict[str, Any] = {"launch_s": (QUICK if args.quick else FULL).launch}
    if "stability" in selected:
        extra["stability"] = spectral_radii()
    evidence = evaluate_claims(results, extra)
    figures = write_figures(out, plan, results, selected)
    count = sum(len(paths) for paths in figures.values())
    report = write_report(out, plan=plan, results=results, evidence=evidence, figures=figures, selected=selected,
                          extra=extra, quick=args.quick, started=started, wall_s=time.perf_counter() - clock)
    for item in evidence:
        print(f"paper: [{item.claim_id}] {item.verdict}")
    print(f"paper: {count} figures and {report}")
    return 0
