"""Headless closed-loop launches on the core objects the ROS nodes use.

:func:`simulate` wires :class:`~clutch_ros.plant.driveline.Driveline`,
:class:`~clutch_ros.control.reference.ReferenceGenerator` and a controller from
:func:`~clutch_ros.control.base.make_controller` behind a
:class:`~clutch_ros.control.supervisor.Supervisor`, in the order of a
lock-step run through the nodes. At sample ``k``:

1. the plant publishes its sample at ``t_k``;
2. the reference is generated for ``t_k`` (``sample(stamp_k)``, stamps in
   increasing order, as the reference node does);
3. the supervised controller answers that sample and that reference;
4. the plant steps with that command to ``t_{k+1}``.

Row ``k`` of the trace holds the sample at ``t_k``, the reference for ``t_k``
and the command that answered it. The plant publishes one last sample when its
duration is reached, and the controller answers it, so a launch of duration
``D`` has ``round(D / t_s) + 1`` rows.

What the controller reads. With ``sensors`` ideal and ``state_source``
``measured`` (the defaults) it reads the true plant values. ``sensors``
production measures each sample with a
:class:`~clutch_ros.plant.sensors.SensorModel` (the plant node's
``/driveline/sensors``); ``state_source`` ``estimated`` feeds those readings
and the command applied since the last sample to a
:class:`~clutch_ros.estimation.hybrid.DrivelineEstimator` (the estimator
node), and the controller reads its estimate for the sample
(:meth:`~clutch_ros.estimation.hybrid.DrivelineEstimator.measurement`). The
trace always holds the true states, and the estimate where there is one.

Which parameters the controller sees. The launcher gives the true friction
coefficient, the plant model and the initial conditions to the plant node
alone; the controller and reference nodes read the other driveline
parameters of their nominal model
(:data:`~clutch_ros.analysis.configuration.DESIGN_MODEL_FIELDS`).
:func:`simulate` does the same unless ``design`` says otherwise
(:func:`design_parameters`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time as _time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from clutch_ros import __version__
from clutch_ros.analysis.configuration import check_duration, check_params_files
from clutch_ros.control.base import Controller, make_controller, strategy_names
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams
from clutch_ros.control.supervisor import ControllerParams, Supervisor, controller_options
from clutch_ros.core.params import RPM, DrivelineParams, load_ros_params_file
from clutch_ros.core.signals import Command
from clutch_ros.core.trace import RunTrace
from clutch_ros.estimation.hybrid import DrivelineEstimator, EstimatorParams
from clutch_ros.plant.driveline import Driveline
from clutch_ros.plant.sensors import SensorFault, SensorModel, SensorParams

__all__ = ["PLANT_ONLY_FIELDS", "STATE_SOURCES", "Disturbance", "StepDisturbance", "simulate", "design_parameters",
           "mpc_launch", "main"]

PLANT_ONLY_FIELDS = ("clutch_mu", "plant_model", "initial_engine_speed", "initial_vehicle_speed")
"""Driveline parameters only the plant knows: the controller design keeps their defaults."""

STATE_SOURCES = ("measured", "estimated")
"""What the controller reads: the sensor values themselves, or the estimator's estimate from them."""

Disturbance = Callable[[float, Command], Command]
"""``disturbance(t, command) -> command`` acts between the supervisor and the plant (t in s)."""


@dataclasses.dataclass(frozen=True)
class StepDisturbance:
    """Torque offsets added to the applied command from ``start`` (s) on, for ``duration`` (s).

    ``clutch_torque`` is added to the clutch torque demand (the result is kept
    >= 0), ``engine_torque`` to the engine torque request (Nm). A duration of
    ``inf`` keeps the offset to the end.
    """

    start: float
    clutch_torque: float = 0.0
    engine_torque: float = 0.0
    duration: float = float("inf")

    def __call__(self, t: float, command: Command) -> Command:
        if not self.start <= t < self.start + self.duration:
            return command
        return Command(clutch_torque=max(0.0, command.clutch_torque + self.clutch_torque),
                       engine_torque=command.engine_torque + self.engine_torque)


def design_parameters(plant: DrivelineParams) -> DrivelineParams:
    """The driveline parameters the controller and the reference see for ``plant``.

    Every field of ``plant`` except :data:`PLANT_ONLY_FIELDS`, which take their
    defaults: the controller knows the car, not the lining's true friction, the
    plant model or how the launch starts.
    """
    defaults = DrivelineParams()
    return plant.replace(**{name: getattr(defaults, name) for name in PLANT_ONLY_FIELDS})


_COLUMNS = ("", "engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque",
            "vehicle_speed", "vehicle_accel", "reference", "reference_d1", "reference_d2", "reference_d3",
            "engine_launch_speed", "pedal", "clutch_demand", "engine_request", "locked", "stalled",
            "controller_mode", "controller_region", "infeasible", "fallback", "compute_time_us", "slack_active")
"""Trace fields in the order of one recorded row; the first entry is the stamp (ns)."""


def simulate(*, controller: str, plant: DrivelineParams, reference: ReferenceParams | None = None,
             controller_params: ControllerParams | None = None, duration: float = 3.0,
             disturbance: Disturbance | None = None, design: DrivelineParams | None = None,
             options: dict[str, Any] | None = None, pedal: float | None = None,
             reuse: bool = False, sensors: SensorParams | None = None, state_source: str = "measured",
             estimator: EstimatorParams | None = None, faults: Sequence[SensorFault] = ()) -> RunTrace:
    """One closed-loop launch, headless, in the loop order of the lock-step nodes.

    Parameters
    ----------
    controller : str
        Strategy name (a key of :data:`~clutch_ros.control.base.STRATEGIES`).
    plant : DrivelineParams
        The true plant: model, friction, initial speeds.
    reference : ReferenceParams, optional
        Reference profile; defaults to :class:`ReferenceParams`.
    controller_params : ControllerParams, optional
        Supervisor settings and the gains and partition files.
    duration : float
        Simulated time (s); rounded to whole samples.
    disturbance : callable, optional
        ``disturbance(t, command) -> command`` applied to the plant input only;
        the trace records the controller's command.
    design : DrivelineParams, optional
        What the controller, the supervisor and the reference see; by default
        :func:`design_parameters` of ``plant``.
    options : dict, optional
        Extra constructor options of the strategy (see :func:`~clutch_ros.control.supervisor.controller_options`).
    pedal : float, optional
        Accelerator pedal held for the whole launch, as if published on
        ``/driver/pedal`` before the start; ``None`` uses the reference's own.
    reuse : bool
        Take the controller and the plant from per-process caches of built
        objects (keyed by strategy, design parameters and options, and by the
        plant parameters) instead of building them again; both are reset
        before the launch. For sweeps: an explicit MPC partition takes a third
        of a second to load, the plant's mode maps about a millisecond.
    sensors : SensorParams, optional
        What the TCU reads; default ideal (the true values).
    state_source : str
        ``'measured'``: the controller reads the sensors; ``'estimated'``: the
        estimator's estimate from them (:data:`STATE_SOURCES`).
    estimator : EstimatorParams, optional
        Settings of the estimator (with ``state_source`` ``'estimated'``).
    faults : sequence of SensorFault, optional
        Sensor failures injected into the sensor model.

    Returns
    -------
    RunTrace
        One row per plant sample, with the reference, the command answering the
        sample and the controller's compute time (``time.perf_counter_ns``
        around the supervisor step, in us); with an estimator, its estimate
        (``estimated_*``) and whether it holds a sensor fault (``sensor_fault``).
        The metadata's ``fault_times`` maps each detected channel to its
        detection time (s), ``detected_faults`` to the kind of fault.
    """
    check_duration(duration)
    if state_source not in STATE_SOURCES:
        raise ValueError(f"state_source {state_source!r} is not one of {', '.join(STATE_SOURCES)}")
    sensors = sensors or SensorParams()
    if sensors.sensor_model == "production" and state_source == "measured":
        raise ValueError("sensor_model 'production' reads no shaft torque and gives NaN where a sensor has no "
                         "value; the controller needs state_source 'estimated' with it")
    reference = reference or ReferenceParams()
    controller_params = controller_params or ControllerParams()
    design = design or design_parameters(plant)
    steps = int(round(duration / plant.sample_time))

    driveline = _cached_driveline(plant) if reuse else Driveline(plant)
    generator = ReferenceGenerator(reference, design)
    generator.reset()
    constructor_options = controller_options(controller, controller_params, options)
    if reuse:
        law = _cached_controller(controller, design, constructor_options)
    else:
        law = make_controller(controller, design, constructor_options)
    supervisor = Supervisor(law, design, controller_params)
    sensing = sensors.sensor_model != "ideal" or bool(faults) or bool(sensors.injected())
    sensor_model = SensorModel(sensors, plant, faults=tuple(faults)) if sensing else None
    filt = DrivelineEstimator(estimator, design, sensors) if state_source == "estimated" else None
    estimates: list[tuple[float, ...]] = []
    sent: Command | None = None  # the command the estimator saw on /clutch/command at the last sample

    records: list[tuple[Any, ...]] = []
    record = records.append
    clock = _time.perf_counter_ns
    step = supervisor.step
    sample = driveline.reset()
    for k in range(steps + 1):
        stamp = sample.stamp_ns
        y = sample.measurement()
        sensed = sensor_model.measure(sample) if sensor_model is not None else y
        read = sensed
        if filt is not None:
            estimate = filt.step(sensed, sent)
            read = filt.measurement(estimate, sensed)
            if estimate.health.faults:
                supervisor.sensor_fault()
            estimates.append((read.engine_speed, read.clutch_speed, read.wheel_speed, read.shaft_torque,
                              read.engine_torque, estimate.clutch_mu, float(bool(estimate.health.faults))))
        ref = generator.sample(stamp, pedal=pedal)
        start = clock()
        out = step(read, ref)
        elapsed = clock() - start
        command = out.command
        record((stamp, y.engine_speed, y.clutch_speed, y.wheel_speed, y.engine_torque, y.clutch_torque,
                y.shaft_torque, sample.vehicle_speed, sample.vehicle_accel,
                ref.r, ref.r_d1, ref.r_d2, ref.r_d3, ref.engine_launch_speed, ref.pedal,
                command.clutch_torque, command.engine_torque, sample.locked, sample.stalled,
                out.mode, out.region, out.infeasible, out.fallback, elapsed * 1e-3, out.slack_active))
        if k < steps:
            applied = command if disturbance is None else disturbance(stamp * 1e-9, command)
            sample = driveline.step(applied)
            sent = command

    table = np.array(records, dtype=float)
    columns: dict[str, Any] = {name: table[:, j] for j, name in enumerate(_COLUMNS) if name}
    columns["time"] = table[:, 0].astype(np.int64) * 1e-9
    for name in ("locked", "stalled", "infeasible", "fallback", "slack_active"):
        columns[name] = columns[name] != 0.0
    for name in ("controller_mode", "controller_region"):
        columns[name] = columns[name].astype(np.int64)
    columns["strategy"] = np.full(len(records), controller, dtype=object)
    if filt is not None:
        est = np.array(estimates, dtype=float)
        for j, name in enumerate(("estimated_engine_speed", "estimated_clutch_speed", "estimated_wheel_speed",
                                  "estimated_shaft_torque", "estimated_engine_torque", "estimated_clutch_mu")):
            columns[name] = est[:, j]
        columns["sensor_fault"] = est[:, 6] != 0.0
    metadata = {
        "source": "clutch_ros.analysis.sim", "version": __version__, "controller": controller, "duration": duration,
        "plant": _values(plant), "design": _values(design), "reference": _values(reference),
        "controller_params": _values(controller_params), "options": dict(options or {}),
        "pedal": pedal, "disturbance": repr(disturbance) if disturbance is not None else None,
        "sensors": _values(sensors), "state_source": state_source,
        "estimator": _values(filt.params) if filt is not None else None,
        "faults": [dataclasses.asdict(f) for f in faults],
        "fault_times": dict(filt.fault_times) if filt is not None else {},
        "detected_faults": dict(filt.faults) if filt is not None else {},
    }
    return RunTrace.from_columns(columns, metadata=metadata, lock_band=controller_params.lock_band)


_CONTROLLER_CACHE: OrderedDict[tuple[Any, ...], Controller] = OrderedDict()
_CONTROLLER_CACHE_SIZE = 16


def _cached_controller(name: str, design: DrivelineParams, options: dict[str, Any]) -> Controller:
    """A controller built once per (strategy, design, options) in this process, least recently used dropped."""
    key = (name, design, tuple(sorted((k, repr(v)) for k, v in options.items())))
    law = _CONTROLLER_CACHE.get(key)
    if law is None:
        law = make_controller(name, design, options)
        _CONTROLLER_CACHE[key] = law
        while len(_CONTROLLER_CACHE) > _CONTROLLER_CACHE_SIZE:
            _CONTROLLER_CACHE.popitem(last=False)
    _CONTROLLER_CACHE.move_to_end(key)
    return law


_DRIVELINE_CACHE: OrderedDict[DrivelineParams, Driveline] = OrderedDict()


def _cached_driveline(plant: DrivelineParams) -> Driveline:
    """A plant built once per parameter set in this process (``simulate`` resets it), a few kept."""
    driveline = _DRIVELINE_CACHE.get(plant)
    if driveline is None:
        driveline = _DRIVELINE_CACHE[plant] = Driveline(plant)
        while len(_DRIVELINE_CACHE) > 4:
            _DRIVELINE_CACHE.popitem(last=False)
    _DRIVELINE_CACHE.move_to_end(plant)
    return driveline


def _values(params: Any) -> dict[str, Any]:
    """Field values of a frozen parameter set (a cheap shallow ``to_dict``; tuples stay tuples)."""
    return dict(params.__dict__)


# ---------------------------------------------------------------------------- command line
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros sim", description="One headless launch on the core, no ROS.")
    parser.add_argument("--controller", default="pwlq", choices=strategy_names(), help="strategy (default pwlq)")
    parser.add_argument("--mu", type=float, help="true clutch friction coefficient of the plant")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated time in s (default 3)")
    parser.add_argument("--plant", choices=("reduced", "extended"), default="reduced", help="plant model")
    parser.add_argument("--engine-rpm", type=float, help="initial engine speed in rpm (default 2000)")
    parser.add_argument("--pedal", type=float, help="accelerator pedal held during the launch, 0..1")
    parser.add_argument("--sensors", choices=("ideal", "production"), default="ideal",
                        help="what the TCU reads: the true values (ideal, default) or production sensors")
    parser.add_argument("--state-source", choices=STATE_SOURCES, default="measured",
                        help="the controller reads the sensors (measured, default) or the estimator's estimate")
    parser.add_argument("--params-file", type=Path, action="append", default=[],
                        help="ROS parameter file (repeatable; later files win), as passed to the nodes")
    parser.add_argument("--strict", action="store_true",
                        help="refuse a params-file key no node reads (default: warn and ignore it)")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    parser.add_argument("--plot", type=Path, help="write a figure of the launch to this PNG")
    parser.add_argument("--csv", type=Path, help="write the trace to this CSV")
    return parser


def load_configuration(files: Sequence[Path], node: str) -> dict[str, Any]:
    """Merged parameters of ``node`` from ROS parameter files (later files win)."""
    merged: dict[str, Any] = {}
    for path in files:
        merged.update(load_ros_params_file(path, node))
    return merged


def _known(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in values.items() if k in names}


def build_inputs(args: argparse.Namespace) -> dict[str, Any]:
    """The :func:`simulate` keywords for parsed command-line arguments."""
    from clutch_ros.control.pi import PiParams

    controller_values = load_configuration(args.params_file, "controller")
    design = DrivelineParams.from_mapping(_known(DrivelineParams, controller_values))
    plant_values = _known(DrivelineParams, load_configuration(args.params_file, "plant"))
    plant_values["plant_model"] = args.plant
    if args.mu is not None:
        plant_values["clutch_mu"] = args.mu
    if args.engine_rpm is not None:
        plant_values["initial_engine_speed"] = args.engine_rpm * RPM
    plant = DrivelineParams.from_mapping(plant_values)
    reference = ReferenceParams.from_mapping(_known(ReferenceParams, load_configuration(args.params_file, "reference")))
    settings = ControllerParams.from_mapping(_known(ControllerParams, controller_values)).replace(
        strategy=args.controller)
    extra = _known(PiParams, controller_values) if args.controller == "pi" else {}
    plant_node = load_configuration(args.params_file, "plant")
    sensors = SensorParams.from_mapping({**_known(SensorParams, plant_node), "sensor_model": args.sensors})
    estimator_values = _known(EstimatorParams, load_configuration(args.params_file, "estimator"))
    estimator = EstimatorParams.from_mapping(estimator_values)
    return {"sensors": sensors, "state_source": args.state_source, "estimator": estimator,
            "controller": args.controller, "plant": plant, "design": design, "reference": reference,
            "controller_params": settings, "duration": args.duration, "options": extra, "pedal": args.pedal}


def mpc_launch(strategy: str = "empc", *, clutch_mu: float = 0.2, engine_disturbance: float = 0.0,
           disturbance_start: float = 0.0, duration: float = 2.0, options: dict[str, Any] | None = None,
           plant: DrivelineParams | None = None) -> Any:
    """One headless launch of ``strategy`` ('empc' or 'mpc') on the reduced plant, behind the supervisor.

    ``clutch_mu`` is the true friction coefficient; ``engine_disturbance`` (Nm)
    is added to the applied engine torque from ``disturbance_start`` (s) on.
    Returns the :class:`~clutch_ros.core.trace.RunTrace` of :func:`simulate`.
    """
    plant = (plant or DrivelineParams()).replace(clutch_mu=clutch_mu, plant_model="reduced")
    disturbance = StepDisturbance(start=disturbance_start, engine_torque=engine_disturbance) \
        if engine_disturbance else None
    return simulate(controller=strategy, plant=plant, duration=duration, disturbance=disturbance,
                    options=options)


def main(argv: Sequence[str] | None = None) -> int:
    """``clutch_ros sim``: one headless launch; metrics as a table or JSON, optional figure."""
    from clutch_ros.analysis.metrics import format_metrics_table, launch_metrics
    from clutch_ros.analysis.sensing import estimation_errors

    args = _parser().parse_args(argv)
    try:
        check_duration(args.duration)
        check_params_files(args.params_file, strict=args.strict,
                           warn=lambda text: print(f"clutch_ros sim: {text}", file=sys.stderr))
        inputs = build_inputs(args)
        started = _time.perf_counter()
        trace = simulate(**inputs)
        wall = _time.perf_counter() - started
    except Exception as exc:  # bad parameters, missing gains or partition files, a model not in the build
        print(f"clutch_ros sim: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    metrics = launch_metrics(trace)
    metrics.update(estimation_errors(trace, metrics["lockup_time_s"]))
    metrics["wall_time_s"] = wall
    metrics["real_time_factor"] = args.duration / wall if wall > 0 else None
    if args.json:
        print(json.dumps(metrics))
    else:
        print(f"sim: controller {args.controller}, plant {args.plant}, mu {inputs['plant'].clutch_mu:g}, "
              f"sensors {args.sensors}, state {args.state_source}, {args.duration:g} s in {wall * 1e3:.0f} ms")
        print(format_metrics_table({args.controller: metrics}))
    if args.csv:
        trace.to_pandas().to_csv(args.csv)
    if args.plot:
        from clutch_ros.analysis.plots import launch_figure

        launch_figure(trace, args.plot, title=f"{args.controller} ({args.plant}, mu {inputs['plant'].clutch_mu:g})")
        if not args.json:
            print(f"figure: {args.plot}")
    return 0
