r"""``clutch_ros tune``: calibrate one strategy's tunables against one objective over a scenario set.

Every strategy is tuned against the same objective on the same scenarios, so
a comparison of strategies at their tuned optimum is fair. A scenario changes
the plant only (true friction, mass, grade, initial engine speed, plant
model) and the pedal the driver holds; each controller keeps its nominal
design model (:class:`~clutch_ros.core.params.DrivelineParams` defaults), as
``clutch_ros sim --mu`` does.

The objective is the mean over the scenarios of a per-launch cost

.. math::

    J = \frac{t_{lock}}{1\,\mathrm{s}} + \frac{E}{5\,\mathrm{kJ}} + \frac{\max |\dddot x|}{10\,\mathrm{m/s^3}}
        + \frac{\Delta T_{s,post}}{200\,\mathrm{Nm}} + P,

with the lock-up time :math:`t_{lock}` (the launch duration when the clutch
does not lock), the energy :math:`E` the clutch dissipates, the peak vehicle
jerk and the peak-to-peak drive-shaft torque error after lock-up
:math:`\Delta T_{s,post}` (:func:`~clutch_ros.analysis.metrics.launch_metrics`),
and the hard penalties :math:`P` of :data:`PENALTIES`: a stall, no lock-up, any
time below the engine floor of the MPC design (1100 rpm) and any infeasible
MPC step.

What is tuned (:data:`SPACES`): the supervisor's stall guard and post-lock
clamp ramp for every strategy; the PI gains and the reference's launch-speed
map for ``pi``; for ``pwlq`` and ``pwlq_integral`` four synthesis weights
(factors on the slip-speed, twist-rate and shaft-torque weights and the clutch
input weight of the slip cell), each candidate synthesised by
:func:`~clutch_ros.control.pwlq_synthesis.synthesize_discrete` (about 0.3 s).
The MPC weights are not tuned: they shape a partition that takes minutes to
build and the online MPC reads them from its design file, which no node
parameter names.

Scenario evaluation goes through one function, :func:`evaluate`, of a
candidate and a list of scenarios, so that a map over candidates or over
chunks of scenarios can call it. The reduced-plant launches of ``pi``,
``pwlq`` and ``pwlq_integral`` run together through
:func:`~clutch_ros.analysis.batch.simulate_batch`; the others through
:func:`~clutch_ros.analysis.sim.simulate`.

Study file (YAML)::

    name: tuning
    duration: 4.0              # s per launch
    scenarios:                 # the keys of 'clutch_ros sweep' axes
      - {mu: 0.15, mass: 1374, grade: 0.0798, pedal: 1.0, engine_rpm: 2000, plant: reduced}
      - {mu: 0.4, pedal: 0.3}  # omitted keys take the plant defaults, pedal 0.85
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import hashlib
import json
import math
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from clutch_ros import __version__
from clutch_ros.analysis.batch import batch_metrics, simulate_batch
from clutch_ros.analysis.configuration import check_duration
from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import load_configuration, simulate
from clutch_ros.control.base import strategy_names
from clutch_ros.control.batch import BATCH_STRATEGIES
from clutch_ros.control.pi import PiParams
from clutch_ros.control.reference import ReferenceParams
from clutch_ros.control.supervisor import ControllerParams
from clutch_ros.core.distributed import DistributedError, cluster_threads, run_map
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError
from clutch_ros.core.provenance import git_revision
from clutch_ros.plant.sensors import SensorParams

__all__ = ["TuneError", "Scenario", "TuneStudy", "Candidate", "Tunable", "SPACES", "OBJECTIVE_SCALES", "PENALTIES",
           "DEFAULT_SCENARIOS", "scenario_cost", "evaluate", "objective", "load_study", "default_candidate",
           "candidate_from_files", "candidate_from_params", "tune", "write_params_file", "main"]

OBJECTIVE_SCALES: dict[str, float] = {"lockup_time_s": 1.0, "dissipated_energy_kJ": 5.0, "max_abs_jerk_mps3": 10.0,
                                      "post_lock_ts_p2p_Nm": 200.0}
"""Metric -> the value that costs 1 in the per-launch cost."""

PENALTIES: dict[str, float] = {"stall": 100.0, "no_lockup": 50.0, "engine_floor": 10.0, "engine_floor_per_s": 20.0,
                               "infeasible": 10.0, "infeasible_per_step": 0.1}
"""Hard penalties added to a launch's cost: a stall; no lock-up within the launch; any time below the engine
floor (a fixed part and a part per second below it); any infeasible MPC step (fixed and per step)."""


class TuneError(ValueError):
    """A tuning study or configuration is malformed; the message names the offending entry."""


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One launch condition: what the plant is and the pedal the driver holds.

    ``mu`` is the true friction coefficient, ``mass`` the vehicle mass (kg),
    ``grade`` the road grade (rad), ``engine_rpm`` the initial engine speed,
    ``plant`` the plant model. ``None`` keeps the plant default.
    """

    mu: float | None = None
    mass: float | None = None
    grade: float | None = None
    pedal: float = 0.85
    engine_rpm: float | None = None
    plant: str = "reduced"

    def __post_init__(self) -> None:
        if self.plant not in ("reduced", "extended"):
            raise TuneError(f"scenario plant {self.plant!r} is not 'reduced' or 'extended'")
        if not 0.0 <= self.pedal <= 1.0:
            raise TuneError(f"scenario pedal {self.pedal!r} is outside 0..1")

    def plant_params(self, base: DrivelineParams | None = None) -> DrivelineParams:
        """The true plant of this scenario, from ``base`` (default the nominal car)."""
        changes: dict[str, Any] = {"plant_model": self.plant}
        for field, value in (("clutch_mu", self.mu), ("vehicle_mass", self.mass), ("grade", self.grade)):
            if value is not None:
                changes[field] = float(value)
        if self.engine_rpm is not None:
            changes["initial_engine_speed"] = float(self.engine_rpm) * RPM
        return (base or DrivelineParams()).replace(**changes)

    def label(self) -> str:
        parts = [f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                 for k, v in dataclasses.asdict(self).items() if v is not None and k != "plant"]
        return " ".join(parts + ([self.plant] if self.plant != "reduced" else []))


def _scenarios(rows: Sequence[Mapping[str, Any]]) -> tuple[Scenario, ...]:
    names = {f.name for f in dataclasses.fields(Scenario)}
    out = []
    for k, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise TuneError(f"scenario {k} must be a mapping, got {row!r}")
        unknown = sorted(set(row) - names)
        if unknown:
            raise TuneError(f"scenario {k} has unknown key {unknown[0]!r}; known: {', '.join(sorted(names))}")
        out.append(Scenario(**dict(row)))
    return tuple(out)


_MASS = DrivelineParams().vehicle_mass
_PERCENT_8 = math.atan(0.08)
_PERCENT_4 = math.atan(0.04)

DEFAULT_SCENARIOS: tuple[Scenario, ...] = _scenarios([
    {"mu": 0.2, "pedal": 0.85},
    {"mu": 0.15, "pedal": 0.6},
    {"mu": 0.3, "pedal": 0.85},
    {"mu": 0.4, "pedal": 1.0},
    {"mu": 0.2, "mass": 0.8 * _MASS, "pedal": 0.3},
    {"mu": 0.2, "mass": 1.2 * _MASS, "grade": _PERCENT_4, "pedal": 0.85},
    {"mu": 0.3, "grade": _PERCENT_8, "pedal": 0.6},
    {"mu": 0.15, "mass": 1.1 * _MASS, "grade": _PERCENT_4, "pedal": 1.0},
    {"mu": 0.35, "mass": 0.9 * _MASS, "pedal": 0.45},
    {"mu": 0.25, "pedal": 0.3, "engine_rpm": 1600.0},
    {"mu": 0.2, "pedal": 1.0, "engine_rpm": 2400.0},
    {"mu": 0.4, "mass": 0.8 * _MASS, "pedal": 0.6, "engine_rpm": 1800.0},
    {"mu": 0.2, "pedal": 0.85, "plant": "extended"},
    {"mu": 0.35, "mass": 1.1 * _MASS, "pedal": 0.6, "plant": "extended"},
    {"mu": 0.15, "grade": _PERCENT_4, "pedal": 1.0, "plant": "extended"},
    {"mu": 0.25, "mass": 1.2 * _MASS, "grade": _PERCENT_8, "pedal": 0.85, "engine_rpm": 2200.0,
     "plant": "extended"},
])
"""The default tuning set: true mu 0.15-0.4 (nominal 0.2), mass -20..+20 %, grade 0-8 %, pedal 0.3-1.0,
initial engine speed 1600-2400 rpm, 12 reduced and 4 extended plants."""


@dataclasses.dataclass(frozen=True)
class TuneStudy:
    """A named scenario set and the launch duration (s)."""

    name: str = "default"
    duration: float = 4.0
    scenarios: tuple[Scenario, ...] = DEFAULT_SCENARIOS

    def __post_init__(self) -> None:
        check_duration(self.duration)
        if not self.scenarios:
            raise TuneError("a study needs at least one scenario")


def load_study(path: Path | None = None) -> TuneStudy:
    """The study in YAML file ``path``, or the default study."""
    if path is None:
        return TuneStudy()
    try:
        document = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise TuneError(f"study file {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    if not isinstance(document, Mapping):
        raise TuneError(f"study file {str(path)!r} must be a mapping with 'scenarios'")
    unknown = sorted(set(document) - {"name", "duration", "scenarios"})
    if unknown:
        raise TuneError(f"study file {str(path)!r} has unknown key {unknown[0]!r}")
    rows = document.get("scenarios")
    if not isinstance(rows, list):
        raise TuneError(f"study file {str(path)!r} needs a list 'scenarios'")
    return TuneStudy(name=str(document.get("name", Path(path).stem)),
                     duration=float(document.get("duration", TuneStudy.duration)), scenarios=_scenarios(rows))


# ---------------------------------------------------------------------------- candidates
@dataclasses.dataclass(frozen=True, eq=False)
class Candidate:
    """One configuration of a strategy: what the controller and reference nodes would be given.

    ``options`` are the strategy's own node parameters (the ``pi_*`` tuning);
    ``gains`` a PWLQ gains document, written to a file for the launch (its
    path replaces ``controller_params.pwlq_gains_file``).
    """

    controller: str
    controller_params: ControllerParams = dataclasses.field(default_factory=ControllerParams)
    reference: ReferenceParams = dataclasses.field(default_factory=ReferenceParams)
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    gains: Mapping[str, Any] | None = None


@dataclasses.dataclass(frozen=True)
class Tunable:
    """One tuned quantity: ``target`` is ``controller`` (:class:`ControllerParams`), ``pi`` (:class:`PiParams`),
    ``reference`` (:class:`ReferenceParams`) or ``synthesis`` (a factor on a PWLQ synthesis weight)."""

    target: str
    field: str
    low: float
    high: float
    log: bool = False

    @property
    def name(self) -> str:
        return f"{self.target}.{self.field}"


_SUPERVISOR = (
    Tunable("controller", "stall_guard_speed", 50.0, 160.0),
    Tunable("controller", "stall_guard_horizon", 0.02, 0.5, log=True),
    Tunable("controller", "stall_guard_gain", 0.5, 10.0, log=True),
    Tunable("controller", "clamp_rate", 100.0, 3000.0, log=True),
)
_SYNTHESIS = (
    Tunable("synthesis", "q_slip_slip", 0.1, 10.0, log=True),
    Tunable("synthesis", "q_slip_twist_rate", 0.1, 10.0, log=True),
    Tunable("synthesis", "q_slip_shaft_torque", 0.1, 10.0, log=True),
    Tunable("synthesis", "r_slip_clutch", 0.1, 10.0, log=True),
)
_SYNTHESIS_ENTRIES = {"q_slip_slip": ("q_slip", 0), "q_slip_twist_rate": ("q_slip", 1),
                      "q_slip_shaft_torque": ("q_slip", 2), "r_slip_clutch": ("r_slip", 0)}

SPACES: dict[str, tuple[Tunable, ...]] = {
    "pi": (
        Tunable("pi", "pi_speed_kp", 0.2, 10.0, log=True),
        Tunable("pi", "pi_speed_ki", 0.5, 100.0, log=True),
        Tunable("pi", "pi_launch_speed_slew", 5.0, 500.0, log=True),
        Tunable("pi", "pi_torque_feedforward", 0.0, 1.0),
        Tunable("reference", "launch_speed_min", 1100 * RPM, 1900 * RPM),
        Tunable("reference", "launch_speed_span", 0.0, 1000 * RPM),
        *_SUPERVISOR,
    ),
    "pwlq": (*_SYNTHESIS, *_SUPERVISOR),
    "pwlq_integral": (*_SYNTHESIS, *_SUPERVISOR),
    "pwlq_paper": _SUPERVISOR,
    "empc": _SUPERVISOR,
    "mpc": _SUPERVISOR,
}
"""Strategy -> what ``tune`` varies (ranges in SI units; synthesis entries are factors on the packaged weights;
``reference.launch_speed_span`` is ``launch_speed_max - launch_speed_min``)."""


def default_point(controller: str) -> dict[str, float]:
    """The study parameters of the shipped defaults (clipped to the search ranges)."""
    settings, reference, pi = ControllerParams(), ReferenceParams(), PiParams()
    point: dict[str, float] = {}
    for t in SPACES[controller]:
        if t.target == "controller":
            value = float(getattr(settings, t.field))
        elif t.target == "pi":
            value = float(getattr(pi, t.field))
        elif t.field == "launch_speed_span":
            value = reference.launch_speed_max - reference.launch_speed_min
        elif t.target == "reference":
            value = float(getattr(reference, t.field))
        else:
            value = 1.0
        point[t.name] = min(max(value, t.low), t.high)
    return point


def _packaged_synthesis(controller: str) -> dict[str, Any]:
    """The synthesis parameters recorded in the packaged gains file of ``controller``."""
    from clutch_ros.control.pwlq import DEFAULT_GAINS_FILE

    document = json.loads(Path(DEFAULT_GAINS_FILE).read_text())
    return dict(document["provenance"]["synthesis_parameters"])


def synthesis_params(controller: str, factors: Mapping[str, float]) -> Any:
    """The PWLQ synthesis parameters of the packaged gains with the weight ``factors`` applied."""
    from clutch_ros.control.pwlq_synthesis import PwlqSynthesisParams

    values = _packaged_synthesis(controller)
    lists = {key: list(values[key]) for key in ("q_slip", "r_slip")}
    for name, factor in factors.items():
        key, index = _SYNTHESIS_ENTRIES[name]
        lists[key][index] *= float(factor)
    changed = any(float(f) != 1.0 for f in factors.values())
    reason = str(values.get("retune_reason") or "")
    if changed:
        reason = ("clutch_ros tune: the packaged weights scaled by "
                  + ", ".join(f"{k} x{float(v):.4g}" for k, v in factors.items()) + ". " + reason).strip()
    return PwlqSynthesisParams.from_mapping({**values, **{k: tuple(v) for k, v in lists.items()},
                                             "retune_reason": reason})


def gains_for(controller: str, factors: Mapping[str, float], *, full: bool = False,
              command: str = "") -> dict[str, Any]:
    """A gains document for the synthesis weights scaled by ``factors``.

    ``full`` runs :func:`~clutch_ros.control.pwlq_synthesis.gains_document` (every synthesis of the
    configuration, with provenance, about 2 s); otherwise only the discrete syntheses the controller needs.
    Raises :class:`~clutch_ros.control.pwlq_synthesis.SynthesisError` if a synthesis fails.
    """
    from clutch_ros.control.pwlq import GAINS_FORMAT
    from clutch_ros.control.pwlq_synthesis import gains_document, synthesize_discrete, synthesize_integral

    params = synthesis_params(controller, factors)
    plant = DrivelineParams()
    if full:
        return gains_document(plant, params, command=command)
    discrete = synthesize_discrete(plant, params)
    gains: dict[str, Any] = {"slip": discrete.slip_gain.tolist(), "stick": discrete.stick_gain.tolist()}
    if controller == "pwlq_integral":
        gains["integral"] = {"slip": synthesize_integral(plant, params).slip_gain.tolist()}
    return {"format": GAINS_FORMAT, "format_version": 1, "strategy": "pwlq", "dt": params.sample_time,
            "lock_band": params.lock_band, "actuator_model": params.actuator_model,
            "clutch_actuator_tau": plant.clutch_actuator_tau if params.actuator_model else None,
            "weights": {k: list(v) for k, v in params.weights().items()}, "gains": gains}


def candidate_from_params(controller: str, values: Mapping[str, float], *, full_gains: bool = False,
                          command: str = "") -> Candidate:
    """The candidate of study parameters ``values`` (names of :attr:`Tunable.name`); missing ones take defaults."""
    if controller not in SPACES:
        raise TuneError(f"strategy {controller!r} cannot be tuned; choose one of {', '.join(SPACES)}")
    point = {**default_point(controller), **values}
    unknown = sorted(set(point) - {t.name for t in SPACES[controller]})
    if unknown:
        raise TuneError(f"{unknown[0]!r} is not a tunable of {controller!r}")
    settings: dict[str, Any] = {}
    pi: dict[str, Any] = {}
    reference: dict[str, Any] = {}
    factors: dict[str, float] = {}
    for t in SPACES[controller]:
        value = float(point[t.name])
        {"controller": settings, "pi": pi, "reference": reference, "synthesis": factors}[t.target][t.field] = value
    if "launch_speed_span" in reference:
        reference["launch_speed_max"] = reference["launch_speed_min"] + reference.pop("launch_speed_span")
    gains = gains_for(controller, factors, full=full_gains, command=command) if factors else None
    return Candidate(controller=controller, controller_params=ControllerParams().replace(strategy=controller,
                                                                                         **settings),
                     reference=ReferenceParams().replace(**reference), options=pi, gains=gains)


def default_candidate(controller: str) -> Candidate:
    """The shipped defaults of ``controller`` (packaged gains and partition files)."""
    return Candidate(controller=controller, controller_params=ControllerParams().replace(strategy=controller))


def candidate_from_files(controller: str, files: Sequence[Path]) -> Candidate:
    """The candidate the controller and reference nodes would run with ROS parameter ``files`` (later win)."""
    controller_values = load_configuration(files, "controller")
    known = {f.name for f in dataclasses.fields(ControllerParams)}
    settings = ControllerParams.from_mapping({k: v for k, v in controller_values.items() if k in known})
    settings = settings.replace(strategy=controller)
    pi_names = {f.name for f in dataclasses.fields(PiParams)}
    options = {k: v for k, v in controller_values.items() if k in pi_names} if controller == "pi" else {}
    ref_names = {f.name for f in dataclasses.fields(ReferenceParams)}
    reference = ReferenceParams.from_mapping({k: v for k, v in load_configuration(files, "reference").items()
                                              if k in ref_names})
    return Candidate(controller=controller, controller_params=settings, reference=reference, options=options)


# ---------------------------------------------------------------------------- the objective
def scenario_cost(metrics: Mapping[str, Any], duration: float) -> float:
    """The per-launch cost :math:`J` of the module docstring for ``launch_metrics``-style ``metrics``."""

    def number(key: str) -> float | None:
        value = metrics.get(key)
        if value is None:
            return None
        value = float(value)
        return value if math.isfinite(value) else None

    lockup = number("lockup_time_s")
    cost = (duration if lockup is None else lockup) / OBJECTIVE_SCALES["lockup_time_s"]
    for key in ("dissipated_energy_kJ", "max_abs_jerk_mps3", "post_lock_ts_p2p_Nm"):
        cost += (number(key) or 0.0) / OBJECTIVE_SCALES[key]
    if bool(metrics.get("stalled")):
        cost += PENALTIES["stall"]
    if lockup is None:
        cost += PENALTIES["no_lockup"]
    below = number("engine_floor_violation_s") or 0.0
    if below > 0.0:
        cost += PENALTIES["engine_floor"] + PENALTIES["engine_floor_per_s"] * below
    infeasible = int(metrics.get("infeasible_steps") or 0)
    if infeasible > 0:
        cost += PENALTIES["infeasible"] + PENALTIES["infeasible_per_step"] * infeasible
    return cost


_SUMMARY_KEYS = ("lockup_time_s", "dissipated_energy_kJ", "max_abs_jerk_mps3", "post_lock_ts_p2p_Nm",
                 "min_engine_rpm", "stalled", "engine_floor_violation_s", "infeasible_steps")


_GAINS_DIR: tempfile.TemporaryDirectory[str] | None = None


def _gains_directory() -> Path:
    global _GAINS_DIR
    if _GAINS_DIR is None:
        _GAINS_DIR = tempfile.TemporaryDirectory(prefix="clutch_ros_tune_")
    return Path(_GAINS_DIR.name)


def _gains_file(gains: Mapping[str, Any]) -> str:
    """A file holding ``gains``, named by its content (so a cached controller never sees other gains)."""
    text = json.dumps(gains, sort_keys=True)
    path = _gains_directory() / f"{hashlib.sha256(text.encode()).hexdigest()[:24]}.json"
    if not path.exists():
        path.write_text(text)
    return str(path)


def evaluate(params: Candidate, scenarios: Sequence[Scenario], *, duration: float = 4.0, sensors: str = "ideal",
             state_source: str = "measured") -> list[dict[str, Any]]:
    """Run candidate ``params`` on every scenario; one dict per scenario, in order.

    Each dict holds the metrics of :data:`_SUMMARY_KEYS` and ``cost``
    (:func:`scenario_cost`). Every controller sees the nominal design model.
    Reduced-plant launches of a batched strategy run in one
    :func:`~clutch_ros.analysis.batch.simulate_batch`. ``sensors`` and
    ``state_source`` choose what the controller reads, as in ``clutch_ros sim``
    (launches on production sensors or on the estimate run one by one).
    """
    sensing = SensorParams(sensor_model=sensors)
    settings = params.controller_params.replace(strategy=params.controller)
    if params.gains is not None:
        settings = settings.replace(pwlq_gains_file=_gains_file(params.gains))
    nominal = DrivelineParams()
    plants = [s.plant_params() for s in scenarios]
    results: list[dict[str, Any] | None] = [None] * len(scenarios)
    batched = [k for k, s in enumerate(scenarios) if s.plant == "reduced" and params.controller in BATCH_STRATEGIES
               and sensors == "ideal" and state_source == "measured"]
    if batched:
        trace = simulate_batch(controller=params.controller, plants=[plants[k] for k in batched],
                               reference=params.reference, controller_params=settings, duration=duration,
                               designs=[nominal] * len(batched), options=dict(params.options),
                               pedal=np.array([scenarios[k].pedal for k in batched]))
        metrics = batch_metrics(trace)
        for j, k in enumerate(batched):
            results[k] = {key: _plain(metrics[key][j]) for key in _SUMMARY_KEYS}
    for k, scenario in enumerate(scenarios):
        if results[k] is not None:
            continue
        run = simulate(controller=params.controller, plant=plants[k], reference=params.reference,
                       controller_params=settings, duration=duration, design=nominal, options=dict(params.options),
                       pedal=scenario.pedal, reuse=True, sensors=sensing, state_source=state_source)
        single = launch_metrics(run)
        results[k] = {key: _plain(single.get(key)) for key in _SUMMARY_KEYS}
    out: list[dict[str, Any]] = []
    for row in results:
        assert row is not None
        row["cost"] = scenario_cost(row, duration)
        out.append(row)
    return out


def _evaluate_part(work: tuple[Candidate, list[Scenario], float, str, str]) -> list[dict[str, Any]]:
    candidate, scenarios, duration, sensors, state_source = work
    return evaluate(candidate, scenarios, duration=duration, sensors=sensors, state_source=state_source)


def evaluate_on_cluster(params: Candidate, scenarios: Sequence[Scenario], *, scheduler: str, duration: float = 4.0,
                        parts: int | None = None, sensors: str = "ideal",
                        state_source: str = "measured") -> list[dict[str, Any]]:
    """:func:`evaluate` with the scenarios split into ``parts`` consecutive runs on the Dask cluster of ``scheduler``.

    ``parts`` defaults to the cluster's worker threads. A part batches fewer
    launches than the local run, which can round a metric otherwise in its last
    bit (relative 1e-15); the rows, and so the trials, are the local ones.
    """
    count = max(1, min(len(scenarios), parts or cluster_threads(scheduler)))
    bounds = np.linspace(0, len(scenarios), count + 1).round().astype(int)
    work = [(params, list(scenarios[a:b]), duration, sensors, state_source)
            for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    return [row for part in run_map(_evaluate_part, work, scheduler=scheduler, name="clutch_ros-tune") for row in part]


def _plain(value: Any) -> Any:
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


def objective(rows: Sequence[Mapping[str, Any]]) -> float:
    """The study objective: the mean cost of the scenario rows of :func:`evaluate`."""
    return float(np.mean([row["cost"] for row in rows]))


# ---------------------------------------------------------------------------- the study
FAILED_COST = PENALTIES["infeasible"] * 10.0
"""Objective of a candidate whose PWLQ synthesis fails."""


def _sampler(name: str, seed: int | None) -> Any:
    import optuna

    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True)
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise TuneError(f"sampler {name!r} is not one of tpe, cmaes, random")


def tune(controller: str, study: TuneStudy, *, trials: int = 30, seed: int | None = 0, sampler: str = "tpe",
         storage: str | None = None, progress: bool = False, scheduler: str | None = None,
         sensors: str = "ideal", state_source: str = "measured",
         evaluator: Callable[[Candidate, Sequence[Scenario]], list[dict[str, Any]]] | None = None) -> dict[str, Any]:
    """Minimise the objective of ``controller`` over ``study``; ``trials`` is the study's total.

    The first trial of a new study is the shipped defaults. With ``storage``
    (an Optuna URL such as ``sqlite:///tune.db``) the study named
    ``<study>-<controller>`` is created or continued: only the trials it lacks
    are run. With ``scheduler`` (a Dask scheduler address) each trial's
    scenarios run on that cluster (:func:`evaluate_on_cluster`), with the same
    trials. Returns the summary :func:`main` prints with ``--json``.
    """
    import optuna

    if controller not in SPACES:
        raise TuneError(f"strategy {controller!r} cannot be tuned; choose one of {', '.join(SPACES)}")
    if trials < 1:
        raise TuneError(f"--trials must be at least 1, got {trials!r}")
    if sensors == "production" and state_source == "measured":
        raise TuneError("--sensors production needs --state-source estimated: production sensors give no state")
    if evaluator is not None:
        run = evaluator
    elif scheduler is not None:
        threads = cluster_threads(scheduler)

        def run(candidate: Candidate, scenarios: Sequence[Scenario]) -> list[dict[str, Any]]:
            return evaluate_on_cluster(candidate, scenarios, scheduler=scheduler, duration=study.duration,
                                       parts=threads, sensors=sensors, state_source=state_source)
    else:
        def run(candidate: Candidate, scenarios: Sequence[Scenario]) -> list[dict[str, Any]]:
            return evaluate(candidate, scenarios, duration=study.duration, sensors=sensors,
                            state_source=state_source)
    default_rows = run(default_candidate(controller), study.scenarios)
    space = SPACES[controller]

    def trial_objective(trial: Any) -> float:
        values = {t.name: trial.suggest_float(t.name, t.low, t.high, log=t.log) for t in space}
        try:
            candidate = candidate_from_params(controller, values)
        except Exception as exc:  # a synthesis that fails is a poor candidate, not an error of the study
            if type(exc).__name__ != "SynthesisError":
                raise
            trial.set_user_attr("failed", str(exc))
            return FAILED_COST
        rows = run(candidate, study.scenarios)
        trial.set_user_attr("stalls", sum(bool(r["stalled"]) for r in rows))
        trial.set_user_attr("no_lockup", sum(r["lockup_time_s"] is None for r in rows))
        return objective(rows)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = f"{study.name}-{controller}"
    optuna_study = optuna.create_study(study_name=name, storage=storage, load_if_exists=storage is not None,
                                       direction="minimize", sampler=_sampler(sampler, seed))
    done = [t for t in optuna_study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not optuna_study.trials:
        optuna_study.enqueue_trial(default_point(controller))
    remaining = max(0, trials - len(done))
    if remaining:
        optuna_study.optimize(trial_objective, n_trials=remaining, show_progress_bar=progress)
    best = optuna_study.best_trial
    best_candidate = candidate_from_params(controller, best.params)
    best_rows = run(best_candidate, study.scenarios)
    return {
        "controller": controller, "study": study.name, "study_name": name, "duration_s": study.duration,
        "scenarios": [dataclasses.asdict(s) for s in study.scenarios],
        "sampler": sampler, "seed": seed, "storage": storage, "sensors": sensors, "state_source": state_source,
        "trials": len([t for t in optuna_study.trials if t.state == optuna.trial.TrialState.COMPLETE]),
        "default_objective": objective(default_rows), "best_objective": objective(best_rows),
        "best_trial": best.number, "best_params": dict(best.params),
        "default_scenarios": default_rows, "best_scenarios": best_rows,
        "history": [t.value for t in optuna_study.trials if t.value is not None],
    }


def _yaml_value(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_params_file(path: Path, candidate: Candidate, summary: Mapping[str, Any], *, command: str = "",
                      gains_path: Path | None = None) -> list[Path]:
    """Write ``candidate`` as a ROS parameter file the nodes, ``sim``, ``sweep`` and ``launch`` accept.

    The study, the objective and the provenance go in comments. A PWLQ
    candidate's gains document goes to ``gains_path`` (default: next to
    ``path``, ``<stem>_gains.json``), which the file names as
    ``pwlq_gains_file`` (the path as given, so relative to where the command runs).
    Returns the files written.
    """
    written = []
    lines = [
        f"# Tuned '{candidate.controller}' configuration from 'clutch_ros tune' (docs/tuning.md).",
        f"#   clutch_ros sim --controller {candidate.controller} --params-file {path}",
        f"# study: {summary['study']} ({len(summary['scenarios'])} scenarios, {summary['duration_s']} s launches), "
        f"{summary['trials']} trials, sampler {summary['sampler']}, seed {summary['seed']}",
        "# objective: mean per-launch cost (lock-up time/1 s + energy/5 kJ + peak jerk/10 m/s^3",
        "#   + post-lock T_s peak-to-peak/200 Nm + penalties for stall, no lock-up, engine floor, infeasible steps)",
        f"# default objective: {summary['default_objective']:.6g}; tuned objective: {summary['best_objective']:.6g}",
        f"# tuned: {json.dumps(summary['best_params'], sort_keys=True)}",
        f"# provenance: clutch_ros {__version__}, git {git_revision() or 'unknown'}, "
        f"{datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}",
    ]
    if command:
        lines.append(f"# command: {command}")
    space = SPACES[candidate.controller]
    controller_fields = [t.field for t in space if t.target == "controller"]
    body = [("strategy", candidate.controller)]
    body += [(name, getattr(candidate.controller_params, name)) for name in controller_fields]
    body += [(name, candidate.options[name]) for name in sorted(candidate.options)]
    if candidate.gains is not None:
        gains_path = gains_path or path.with_name(path.stem + "_gains.json")
        gains_path.parent.mkdir(parents=True, exist_ok=True)
        gains_path.write_text(json.dumps(candidate.gains, indent=2) + "\n")
        written.append(gains_path)
        body.append(("pwlq_gains_file", str(gains_path)))
    lines += ["controller:", "  ros__parameters:"] + [f"    {k}: {_yaml_value(v)}" for k, v in body]
    if any(t.target == "reference" for t in space):
        lines += ["reference:", "  ros__parameters:"]
        lines += [f"    {name}: {_yaml_value(getattr(candidate.reference, name))}"
                  for name in ("launch_speed_min", "launch_speed_max")]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return [path, *written]


# ---------------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros tune",
                                     description="Tune one strategy's parameters against the common objective.")
    parser.add_argument("--controller", required=True, choices=[s for s in strategy_names() if s in SPACES])
    parser.add_argument("--study", type=Path, help="scenario set (YAML); default the built-in tuning set")
    parser.add_argument("--trials", type=int, default=30, help="trials in the study, counted with a resumed "
                        "study's (default 30)")
    parser.add_argument("--out", type=Path, help="write the tuned configuration as a ROS parameter file")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object, no progress bar")
    parser.add_argument("--storage", help="Optuna storage URL (sqlite:///tune.db): the same study continues")
    parser.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    parser.add_argument("--sampler", choices=("tpe", "cmaes", "random"), default="tpe", help="default tpe")
    parser.add_argument("--sensors", choices=("ideal", "production"), default="ideal",
                        help="what the controller reads in every scenario (default ideal)")
    parser.add_argument("--state-source", choices=("measured", "estimated"), default="measured",
                        help="the sensors or the estimator's estimate (default measured); production needs estimated")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="evaluate each trial's scenarios on the Dask cluster of this scheduler, e.g. "
                             "tcp://127.0.0.1:8786 (pip install 'clutch_ros[cluster]'); the same result as here")
    return parser


@contextlib.contextmanager
def _quiet_warnings() -> Iterator[None]:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        yield


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(args_in)
    command = "clutch_ros tune " + " ".join(args_in)
    try:
        study = load_study(args.study)
        with _quiet_warnings():
            summary = tune(args.controller, study, trials=args.trials, seed=args.seed, sampler=args.sampler,
                           storage=args.storage, progress=not args.json, scheduler=args.scheduler,
                           sensors=args.sensors, state_source=args.state_source)
            if args.out is not None:
                best = candidate_from_params(args.controller, summary["best_params"], full_gains=True,
                                             command=command)
                summary["written"] = [str(p) for p in write_params_file(args.out, best, summary, command=command)]
    except (TuneError, ParameterError, DistributedError) as exc:
        print(f"tune: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['study_name']}: {summary['trials']} trials; objective {summary['default_objective']:.4g} "
              f"(defaults) -> {summary['best_objective']:.4g} (trial {summary['best_trial']})")
        for key, value in summary["best_params"].items():
            print(f"  {key} = {value:.6g}")
        for path in summary.get("written", []):
            print(f"wrote {path}")
    return 0
