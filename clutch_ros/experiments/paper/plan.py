"""The paper rerun's runs: which launches each experiment needs, and how one is executed."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from clutch_ros.analysis.continuous import CONTINUOUS_STEP, continuous_reference
from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import StepDisturbance, simulate
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.provenance import DATA_DIR
from clutch_ros.core.trace import RunTrace
from clutch_ros.mpc.problem import PAPER_DESIGN

EXPERIMENTS: tuple[str, ...] = ("fig4", "fig5", "fig6", "fig8", "low_mu", "disturbance", "stability")
"""Experiment names, in report order (the values ``--only`` accepts)."""


NOMINAL_MU = 0.2
LOW_MU = 0.15
DISTURBANCE_MU = 0.3
DISTURBANCE_TORQUE = 10.0
"""Engine torque step of the disturbance runs (Nm), applied with both signs."""
DISTURBANCE_START = 0.2

ONLINE_HORIZONS = (8, 20, 50)
"""Horizons of the online MPC compared with N = 2 in Fig. 4's horizon remark (the paper names N = 50)."""

PAPER_PARTITION = "empc_n2_paper.npz"
"""The packaged explicit partition of the paper's weights (:data:`~clutch_ros.mpc.problem.PAPER_DESIGN`)."""
"""Start of the engine torque steps (s after the launch start)."""
ZOH_RATES_HZ: tuple[int, ...] = (100, 200, 1000, 10000)
COMFORT_JERK = 10.0
"""Usual comfort bound on the vehicle jerk (m/s^3, docs/metrics.md)."""


class PaperError(ValueError):
    """A bad ``clutch_ros paper`` argument; names the value."""


# ---------------------------------------------------------------------------- runs
@dataclasses.dataclass(frozen=True)
class Run:
    """One closed-loop launch of the report.

    ``key`` names it in the tables and file names; ``continuous`` selects
    :func:`continuous_reference` instead of :func:`clutch_ros.analysis.sim.simulate`;
    ``options`` are strategy options (``horizon``, ``partition_file``, ...);
    ``engine_step`` (Nm) adds a :class:`~clutch_ros.analysis.sim.StepDisturbance` on the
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
    from clutch_ros.mpc.problem import EmpcConfig

    field = {f.name: f for f in dataclasses.fields(EmpcConfig)}["horizon"]
    return int(field.metadata["hi"])


def explicit_partitions() -> dict[int, Path]:
    """Explicit MPC partitions shipped with the package: ``horizon -> path`` (``data/empc_n<N>.npz``)."""
    data = DATA_DIR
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
    fig4 = [Run("fig4_empc_n2", "explicit MPC N=2", "empc", NOMINAL_MU, d.mpc, options=(("horizon", 2),))]
    paper_file = DATA_DIR / PAPER_PARTITION
    if paper_file.exists():
        fig4.append(Run("fig4_empc_n2_paper", "explicit MPC N=2, paper weights", "empc", NOMINAL_MU, d.mpc,
                        options=(("horizon", 2), *sorted(PAPER_DESIGN.items()), ("partition_file", str(paper_file)))))
    fig4 += [Run(f"fig4_empc_n{n}", f"explicit MPC N={n}", "empc", NOMINAL_MU, d.mpc,
                 options=(("horizon", n), ("partition_file", str(path))))
             for n, path in explicit.items() if n > 2]
    fig4.append(Run("fig4_mpc_n2", "online MPC N=2", "mpc", NOMINAL_MU, d.mpc, options=(("horizon", 2),)))
    fig4 += [Run(f"fig4_mpc_n{n}", f"online MPC N={n}", "mpc", NOMINAL_MU, d.mpc, options=(("horizon", n),))
             for n in sorted({*ONLINE_HORIZONS, longest}) if n <= longest]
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
    # The paper's formulation has hard state constraints: the same online MPC with the slack off.
    for sign, word in ((1.0, "plus"), (-1.0, "minus")):
        step = sign * DISTURBANCE_TORQUE
        dist.append(Run(f"dist_mpc_hard_{word}{DISTURBANCE_TORQUE:g}", f"online MPC, hard constraints, {step:+g} Nm",
                        "mpc", DISTURBANCE_MU, d.mpc, engine_step=step, options=(("soft_constraints", False),)))
    runs["disturbance"] = dist
    return runs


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
    out) and the PWLQ model of :func:`clutch_ros.plant.pwa.pwlq_model`:
    the poles of :math:`A_1 + B_1 L_1` and, per rate f, the spectral radius of
    :math:`A_{d,i} + B_{d,i} L_i` with the ZOH model at :math:`1/f` (in stick
    over the regulated states, :func:`_regulated_radius`). For the
    synthesized gains the same at their own sample time, on the design model
    they were synthesized for (with the clutch actuator state when the gains
    file has one).
    """
    from clutch_ros.control.pwlq import DEFAULT_GAINS_FILE, PAPER_GAINS_FILE, load_gains
    from clutch_ros.control.pwlq_synthesis import design_model
    from clutch_ros.plant.pwa import pwlq_model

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


