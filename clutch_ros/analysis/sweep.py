"""``clutch_ros sweep``: headless parameter studies over many launches.

A study is a set of launches, each a point in parameter space run through
:func:`clutch_ros.analysis.sim.simulate` and scored with
:func:`clutch_ros.analysis.metrics.launch_metrics`. The result is one table row per
launch (its parameters, then its metrics) written to CSV or Parquet, and one
summary figure per swept parameter.

Study file (YAML)::

    name: robustness
    duration: 3.0                      # s
    controllers: [pi, pwlq, pwlq_integral]
    grid:                              # full factorial over every axis
      mu: 0.1:0.5:9                    # start:stop:count, or a list, or one value
    random:                            # or: independent uniform draws
      n: 200
      seed: 1
      mass: [1000, 1600]               # low, high
    fixed:                             # the same for every launch
      plant: reduced
      reference.profile: s_curve
    metrics: [lockup_time_s, dissipated_energy_kJ]   # plotted (all are tabulated)

On the command line, ``--set mu=0.1:0.5:9`` adds a grid axis and
``--random mu=0.1:0.5 --draws 200 --seed 1`` a random one, to a file or
without one.

Axis names: ``mu`` (true clutch friction), ``mass`` (kg), ``grade`` (rad),
``pedal`` (0..1, held for the launch), ``engine_rpm`` (initial engine speed,
rpm), ``plant`` (``reduced`` or ``extended``), ``controller``; and any field
as ``plant.<field>``, ``design.<field>``, ``reference.<field>`` or
``controller.<field>`` (:class:`~clutch_ros.control.supervisor.ControllerParams`).
Every axis but ``pedal`` and ``reference.*``/``controller.*`` sets a field of
the plant. The controller sees the plant's fields except the true friction,
the plant model and the initial speeds (:func:`clutch_ros.analysis.sim.design_parameters`):
``mu``, ``plant`` and ``engine_rpm`` change only the plant, while ``mass`` and
``grade`` change the car the controller knows. ``design.<field>`` sets what the
controller sees, for studies of a controller designed for another car.
``pi.<field>`` sets the PI tuning (:class:`~clutch_ros.control.pi.PiParams`)
of the ``pi`` launches. ``sensors`` (``ideal`` or ``production``) and
``state_source`` (``measured`` or ``estimated``) choose what the controller reads,
as in ``clutch_ros sim`` (``--sensors`` and ``--state-source`` fix them for
every launch). ``--params-file`` starts every launch from a ROS
parameter file (a tuned configuration of ``clutch_ros tune``); see
:func:`params_file_fixed`.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import itertools
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from clutch_ros.analysis.configuration import DESIGN_MODEL_FIELDS, check_duration, nearest_name
from clutch_ros.analysis.metrics import METRIC_KEYS, launch_metrics
from clutch_ros.control.base import strategy_names
from clutch_ros.control.pi import PiParams
from clutch_ros.control.reference import ReferenceParams
from clutch_ros.control.supervisor import ControllerParams
from clutch_ros.core.distributed import DistributedError, cluster_threads, run_map
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError
from clutch_ros.plant.sensors import SensorParams

__all__ = ["SweepError", "Study", "parse_values", "load_study", "unread_axes", "launch_points", "run_launch",
           "run_study", "params_file_fixed", "write_table", "summary_plots", "main"]

SHORT_AXES = {
    "mu": ("plant", "clutch_mu"),
    "mass": ("plant", "vehicle_mass"),
    "grade": ("plant", "grade"),
    "engine_rpm": ("plant", "initial_engine_speed"),
    "plant": ("plant", "plant_model"),
    "pedal": ("pedal", "pedal"),
    "controller": ("controller", "strategy"),
    "sensors": ("sensing", "sensor_model"),
    "state_source": ("sensing", "state_source"),
}
"""Short axis name -> (target, field)."""

_TARGETS = {"plant": DrivelineParams, "design": DrivelineParams, "reference": ReferenceParams,
            "controller": ControllerParams, "pi": PiParams}

DEFAULT_PLOT_METRICS = ("lockup_time_s", "dissipated_energy_kJ", "min_engine_rpm", "max_abs_jerk_mps3",
                        "final_slip_rpm", "ts_tracking_rms_Nm")


class SweepError(ValueError):
    """A study specification is malformed; the message names the offending entry."""


@dataclasses.dataclass(frozen=True)
class Study:
    """A parsed study: what to vary, what to hold, and for how long."""

    name: str = "sweep"
    duration: float = 3.0
    controllers: tuple[str, ...] = ("pwlq",)
    grid: Mapping[str, tuple[Any, ...]] = dataclasses.field(default_factory=dict)
    random: Mapping[str, tuple[float, float]] = dataclasses.field(default_factory=dict)
    draws: int = 0
    seed: int = 0
    fixed: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    metrics: tuple[str, ...] = DEFAULT_PLOT_METRICS

    @property
    def axes(self) -> list[str]:
        """Names of the varied parameters (controller last)."""
        return [*self.grid, *self.random, "controller"]

    def size(self) -> int:
        points = self.draws if self.random else math.prod(len(v) for v in self.grid.values())
        return points * len(self.controllers)


def _check_axis(name: str) -> None:
    if name in SHORT_AXES:
        return
    target, _, field = name.partition(".")
    if target not in _TARGETS or not field:
        raise SweepError(f"unknown parameter {name!r}; use one of {', '.join(SHORT_AXES)} or "
                         f"plant.<field>, design.<field>, reference.<field>, controller.<field>, pi.<field>")
    names = {f.name for f in dataclasses.fields(_TARGETS[target])}
    if field not in names:
        nearest = nearest_name(field, names)
        hint = f"; did you mean '{target}.{nearest}'?" if nearest else ""
        raise SweepError(f"unknown parameter {name!r}: {_TARGETS[target].__name__} has no field {field!r}{hint}")


def unread_axes(study: Study) -> list[str]:
    """Why each ``design.<field>`` axis of ``study`` changes nothing: the controller does not read that field.

    The controller, its supervisor and the reference read only
    :data:`~clutch_ros.analysis.configuration.DESIGN_MODEL_FIELDS` of the design model.
    """
    return [f"{name}: the controller does not read {name.partition('.')[2]!r} of its design model"
            for name in [*study.grid, *study.random, *study.fixed]
            if name.startswith("design.") and name.partition(".")[2] not in DESIGN_MODEL_FIELDS]


def _check_study_duration(duration: float) -> float:
    try:
        return check_duration(duration)
    except ParameterError as exc:
        raise SweepError(str(exc)) from None


def parse_values(name: str, value: Any) -> tuple[Any, ...]:
    """Grid values from ``start:stop:count`` (inclusive, linear), a list, or a single value."""
    if isinstance(value, str) and value.count(":") == 2:
        start, stop, count = value.split(":")
        try:
            n = int(count)
            values = np.linspace(float(start), float(stop), n)
        except ValueError:
            raise SweepError(f"{name}: {value!r} is not start:stop:count") from None
        if n < 1:
            raise SweepError(f"{name}: count must be at least 1, got {n}")
        return tuple(float(v) for v in values)
    if isinstance(value, Mapping):
        try:
            return tuple(float(v) for v in np.linspace(float(value["start"]), float(value["stop"]), int(value["num"])))
        except KeyError as exc:
            raise SweepError(f"{name}: a range needs start, stop and num (missing {exc})") from None
    if isinstance(value, (list, tuple)):
        if not value:
            raise SweepError(f"{name}: empty list of values")
        return tuple(_scalar(v) for v in value)
    if isinstance(value, str) and "," in value:
        return tuple(_scalar(v.strip()) for v in value.split(","))
    return (_scalar(value),)


def _scalar(value: Any) -> Any:
    if isinstance(value, str):
        for cast in (int, float):
            try:
                return cast(value)
            except ValueError:
                pass
    return value


def load_study(path: Path | None = None, *, overrides: Sequence[str] = (), random_overrides: Sequence[str] = (),
               draws: int | None = None, seed: int | None = None,
               controllers: Sequence[str] | None = None) -> Study:
    """Read a study file, then apply command-line overrides.

    ``overrides`` are grid axes ``name=values``; ``random_overrides`` are
    uniform ranges ``name=low:high`` for random draws, ``draws`` and ``seed``
    their count and seed.
    """
    document: dict[str, Any] = {}
    if path is not None:
        try:
            document = yaml.safe_load(Path(path).read_text()) or {}
        except FileNotFoundError:
            raise SweepError(f"no such study file {str(path)!r}") from None
        except yaml.YAMLError as exc:
            raise SweepError(f"{str(path)!r} is not valid YAML: {exc}") from None
        if not isinstance(document, dict):
            raise SweepError(f"{str(path)!r} must be a mapping")
    unknown = sorted(set(document) - {"name", "duration", "controllers", "grid", "random", "fixed", "metrics"})
    if unknown:
        raise SweepError(f"unknown study key {unknown[0]!r}")
    grid = {str(k): parse_values(str(k), v) for k, v in (document.get("grid") or {}).items()}
    for item in overrides:
        name, sep, value = item.partition("=")
        if not sep:
            raise SweepError(f"--set {item!r}: expected name=values")
        grid[name.strip()] = parse_values(name.strip(), value.strip())
    random_spec = dict(document.get("random") or {})
    draws = int(random_spec.pop("n", 0)) if draws is None else int(draws)
    seed = int(random_spec.pop("seed", 0)) if seed is None else int(seed)
    random_spec.pop("n", None)
    random_spec.pop("seed", None)
    for item in random_overrides:
        name, sep, value = item.partition("=")
        low, colon, high = value.partition(":")
        if not sep or not colon:
            raise SweepError(f"--random {item!r}: expected name=low:high")
        try:
            random_spec[name.strip()] = [float(low), float(high)]
        except ValueError:
            raise SweepError(f"--random {item!r}: low and high must be numbers") from None
    ranges: dict[str, tuple[float, float]] = {}
    for name, bounds in random_spec.items():
        if not (isinstance(bounds, (list, tuple)) and len(bounds) == 2):
            raise SweepError(f"random.{name}: expected [low, high], got {bounds!r}")
        ranges[str(name)] = (float(bounds[0]), float(bounds[1]))
    if ranges and draws < 1:
        raise SweepError("random: needs n >= 1 draws")
    if ranges and grid:
        raise SweepError("a study is either a grid or random draws, not both")
    names = list(controllers or document.get("controllers") or grid.pop("controller", None) or ["pwlq"])
    for name in names:
        if name not in strategy_names():
            raise SweepError(f"unknown controller {name!r}; valid are {', '.join(strategy_names())}")
    fixed = dict(document.get("fixed") or {})
    for axis in [*grid, *ranges, *fixed]:
        if axis == "controller":
            raise SweepError("list controllers under 'controllers', not as an axis")
        _check_axis(axis)
    metrics = tuple(document.get("metrics") or DEFAULT_PLOT_METRICS)
    duration = _check_study_duration(float(document.get("duration", 3.0)))
    name = str(document.get("name") or (Path(path).stem if path else "sweep"))
    return Study(name=name, duration=duration, controllers=tuple(names), grid=grid, random=ranges, draws=draws,
                 seed=seed, fixed=fixed, metrics=metrics)


def params_file_fixed(files: Sequence[Path]) -> dict[str, Any]:
    """The values of ROS parameter ``files`` (later files win) as fixed study entries.

    The controller section's supervisor fields become ``controller.<field>``, its
    ``pi_*`` tuning ``pi.<field>`` (given to the ``pi`` launches only) and its
    nominal vehicle fields ``design.<field>``; the reference section's fields
    ``reference.<field>``, the plant section's ``plant.<field>``. The strategy
    stays the study's. Keys no node reads are left out, as the nodes ignore them.
    """
    from clutch_ros.analysis.sim import load_configuration

    fixed: dict[str, Any] = {}
    names = {target: {f.name for f in dataclasses.fields(cls)} for target, cls in _TARGETS.items()}
    for name, value in load_configuration(files, "controller").items():
        for target in ("controller", "pi"):
            if name in names[target] and name != "strategy":
                fixed[f"{target}.{name}"] = value
        if name in DESIGN_MODEL_FIELDS:
            fixed[f"design.{name}"] = value
    for node, target in (("reference", "reference"), ("plant", "plant")):
        for name, value in load_configuration(files, node).items():
            if name in names[target]:
                fixed[f"{target}.{name}"] = value
    return fixed


def launch_points(study: Study) -> Iterator[dict[str, Any]]:
    """Every launch of the study as ``{axis: value}``, controller varying fastest."""
    if study.random:
        rng = np.random.default_rng(study.seed)
        names = list(study.random)
        low = np.array([study.random[n][0] for n in names])
        high = np.array([study.random[n][1] for n in names])
        draws = rng.uniform(low, high, size=(study.draws, len(names)))
        points: Iterable[dict[str, Any]] = ({n: float(v) for n, v in zip(names, row)} for row in draws)
    else:
        names = list(study.grid)
        points = (dict(zip(names, combo)) for combo in itertools.product(*(study.grid[n] for n in names)))
    for point in points:
        for controller in study.controllers:
            yield {**study.fixed, **point, "controller": controller}


def _split(point: Mapping[str, Any]) -> tuple[dict[str, dict[str, Any]], float | None]:
    groups: dict[str, dict[str, Any]] = {"plant": {}, "design": {}, "reference": {}, "controller": {}, "pi": {},
                                         "sensing": {}}
    pedal = None
    for name, value in point.items():
        if name in SHORT_AXES:
            target, field = SHORT_AXES[name]
            if name == "engine_rpm":
                value = float(value) * RPM
            if target == "pedal":
                pedal = float(value)
                continue
        else:
            target, _, field = name.partition(".")
        groups[target][field] = value
    return groups, pedal


def _params(cls: type, values: Mapping[str, Any]) -> Any:
    """A validated parameter set, built once per distinct set of values in this process."""
    try:
        return _cached_params(cls, tuple(sorted(values.items())))
    except TypeError:  # a value that cannot be a cache key (a list)
        return cls.from_mapping(values)


@functools.lru_cache(maxsize=64)
def _cached_params(cls: type, items: tuple[tuple[str, Any], ...]) -> Any:
    return cls.from_mapping(dict(items))


def run_launch(point: Mapping[str, Any], duration: float) -> dict[str, Any]:
    """Simulate one launch of a study and return its parameters and metrics as one row.

    The row ends with ``error`` (empty when the launch ran), ``wall_time_s`` and
    ``cpu_time_s``, the wall-clock and processor time of the launch and its metrics.
    """
    from clutch_ros.analysis.sim import design_parameters, simulate

    row: dict[str, Any] = dict(point)
    started, cpu_started = time.perf_counter(), time.process_time()
    try:
        groups, pedal = _split(point)
        plant = DrivelineParams.from_mapping(groups["plant"])
        design = design_parameters(plant).replace(**groups["design"]) if groups["design"] else None
        settings = _params(ControllerParams, groups["controller"])
        reference = _params(ReferenceParams, groups["reference"])
        options = groups["pi"] if settings.strategy == "pi" else None
        sensing = groups["sensing"]
        sensors = SensorParams(sensor_model=sensing["sensor_model"]) if "sensor_model" in sensing else None
        trace = simulate(controller=settings.strategy, plant=plant, reference=reference,
                         controller_params=settings, duration=duration, design=design, pedal=pedal, reuse=True,
                         options=options, sensors=sensors, state_source=sensing.get("state_source", "measured"))
        row.update(launch_metrics(trace))
        row["error"] = ""
    except Exception as exc:  # one failed launch is a row of the study, not the end of it
        row.update({key: None for key in METRIC_KEYS})
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_time_s"] = time.perf_counter() - started
    row["cpu_time_s"] = time.process_time() - cpu_started
    return row


def _run_chunk(args: tuple[list[dict[str, Any]], float]) -> list[dict[str, Any]]:
    points, duration = args
    return [run_launch(point, duration) for point in points]


def run_study(study: Study, *, jobs: int | None = None, chunk_size: int | None = None,
              progress: bool = True, scheduler: str | None = None) -> list[dict[str, Any]]:
    """Run every launch of ``study`` on ``jobs`` processes (all cores by default), in chunks.

    Rows come back in the order of :func:`launch_points`. The worker processes
    are fresh interpreters (``spawn``) with one BLAS thread each, so a script
    that calls this with ``jobs > 1`` must guard its top level with
    ``if __name__ == "__main__":``. With ``scheduler`` (a Dask scheduler
    address) the chunks run on that cluster's workers instead
    (:func:`clutch_ros.core.distributed.run_map`); every launch is simulated
    on its own, so the rows are the same wherever and in whatever chunks
    they ran, but for their timing columns. There ``jobs`` sets only the
    chunk size, by default from the cluster's number of worker threads.

    Every launch runs on :func:`~clutch_ros.analysis.sim.simulate`, also for the
    strategies :func:`~clutch_ros.analysis.batch.simulate_batch` covers: on 40
    random 3 s launches (friction 0.1-0.5, mass 1000-1600 kg, 1500-2300 rpm,
    pedal 0.3-1) the batch's metrics of one ``pwlq`` launch differed by
    1.7e-9 relative, and those of ``pi`` agreed to 1.3e-13 but only 102 of
    320 values to the bit; the batch records no compute time either. A table
    on the batch would not be the one-by-one table.
    """
    points = list(launch_points(study))
    if scheduler is not None and not jobs:
        jobs = cluster_threads(scheduler)  # chunks for every worker thread of the cluster
    jobs = jobs or os.cpu_count() or 1
    chunk = chunk_size or max(1, min(64, math.ceil(len(points) / (jobs * 8))))
    chunks = [(points[k:k + chunk], study.duration) for k in range(0, len(points), chunk)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(points), unit="launch", desc=study.name, file=sys.stderr)

    def done(_: int, rows: list[dict[str, Any]]) -> None:
        if bar is not None:
            bar.update(len(rows))

    try:
        # Fresh interpreters that inherit a one-thread BLAS setting: the plant's small matrix
        # exponentials slow down many times over when every worker also spawns BLAS threads.
        blocks = run_map(_run_chunk, chunks, scheduler=scheduler, jobs=min(jobs, max(1, len(chunks))),
                         environment=SINGLE_THREAD_ENV, on_result=done, name=f"sweep-{study.name}")
    finally:
        if bar is not None:
            bar.close()
    return [row for block in blocks for row in block]


SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Environment of the worker processes: one BLAS thread each, the processes give the parallelism."""


def write_table(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """One row per launch to CSV, or to Parquet when ``path`` ends in ``.parquet``."""
    import pandas

    frame = pandas.DataFrame(list(rows))
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        try:
            frame.to_parquet(path, index=False)
        except ImportError as exc:
            raise SweepError(f"writing {str(path)!r} needs pyarrow: {exc}") from None
    elif path.suffix == ".csv":
        frame.to_csv(path, index=False)
    else:
        raise SweepError(f"output {str(path)!r}: use a .csv or .parquet file name")


def summary_plots(rows: Sequence[Mapping[str, Any]], study: Study, out: Path) -> list[Path]:
    """One PNG per numeric swept parameter: each plotted metric against it, a line per controller.

    With more than one varied parameter, the other parameters are averaged
    over (grid) or the points are scattered (random draws). Files are named
    ``<out stem>_<parameter>.png`` next to ``out``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas

    frame = pandas.DataFrame(list(rows))
    written: list[Path] = []
    varied = [a for a in study.axes if a != "controller" and a in frame and frame[a].nunique() > 1]
    metrics = [m for m in study.metrics if m in frame]
    for axis in varied:
        if not pandas.api.types.is_numeric_dtype(frame[axis]):
            continue
        ncols = min(3, len(metrics))
        nrows = math.ceil(len(metrics) / ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
        for ax, metric in zip(axes.flat, metrics):
            for controller, group in frame.groupby("controller", sort=False):
                values = pandas.to_numeric(group[metric], errors="coerce")
                if study.random:
                    ax.scatter(group[axis], values, s=8, label=str(controller))
                else:
                    mean = values.groupby(group[axis]).mean()
                    ax.plot(mean.index, mean.values, marker="o", ms=3, label=str(controller))
            ax.set_xlabel(axis)
            ax.set_title(metric, fontsize=9)
            ax.grid(True, alpha=0.3)
        for ax in list(axes.flat)[len(metrics):]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7)
        fig.suptitle(f"{study.name}: metrics against {axis}")
        fig.tight_layout()
        path = out.with_name(f"{out.stem}_{axis.replace('.', '_')}.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros sweep", description="A headless parameter study.")
    parser.add_argument("spec", nargs="?", type=Path, help="study YAML file")
    parser.add_argument("--out", type=Path, required=True, help="results table, .csv or .parquet")
    parser.add_argument("--jobs", type=int, default=0, help="worker processes (default: all cores)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run on the Dask cluster of this scheduler, e.g. tcp://127.0.0.1:8786 "
                             "(extra 'cluster'); --jobs then only sets the chunk size "
                             "(default: from the cluster's threads)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        help="grid axis, e.g. mu=0.1:0.5:9 or plant=reduced,extended (repeatable)")
    parser.add_argument("--random", dest="random_overrides", action="append", default=[],
                        help="uniform random axis, e.g. mu=0.1:0.5 (repeatable; with --draws)")
    parser.add_argument("--draws", type=int, help="number of random draws")
    parser.add_argument("--seed", type=int, help="seed of the random draws")
    parser.add_argument("--controllers", help="comma-separated strategies, replacing the file's list")
    parser.add_argument("--duration", type=float, help="simulated time per launch in s")
    parser.add_argument("--sensors", choices=("ideal", "production"),
                        help="what the controllers read in every launch (default ideal; or the axis 'sensors')")
    parser.add_argument("--state-source", choices=("measured", "estimated"),
                        help="the sensors or the estimator's estimate, in every launch (default measured; or the "
                             "axis 'state_source'); production sensors need estimated")
    parser.add_argument("--params-file", type=Path, action="append", default=[],
                        help="ROS parameter file whose controller, reference and plant values every launch starts "
                             "from (repeatable; the study's fixed values and axes win)")
    parser.add_argument("--strict", action="store_true",
                        help="refuse a design.<field> axis the controller does not read (default: warn)")
    parser.add_argument("--no-plots", action="store_true", help="skip the summary figures")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``clutch_ros sweep``: run a study, write its table and figures."""
    args = _parser().parse_args(argv)
    try:
        controllers = args.controllers.split(",") if args.controllers else None
        study = load_study(args.spec, overrides=args.overrides, random_overrides=args.random_overrides,
                           draws=args.draws, seed=args.seed, controllers=controllers)
        if args.duration is not None:
            study = dataclasses.replace(study, duration=_check_study_duration(args.duration))
        if args.params_file:
            study = dataclasses.replace(study, fixed={**params_file_fixed(args.params_file), **study.fixed})
        sensing = {k: v for k, v in (("sensors", args.sensors), ("state_source", args.state_source)) if v}
        if sensing:
            study = dataclasses.replace(study, fixed={**study.fixed, **sensing})
        for problem in unread_axes(study):
            if args.strict:
                raise SweepError(f"{problem} (--strict)")
            print(f"clutch_ros sweep: warning: {problem}; ignored", file=sys.stderr)
        if args.jobs < 0:
            raise SweepError(f"--jobs must be positive, got {args.jobs}")
        if args.out.suffix not in (".csv", ".parquet"):
            raise SweepError(f"--out {str(args.out)!r}: use a .csv or .parquet file name")
    except (SweepError, ParameterError) as exc:
        print(f"clutch_ros sweep: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    try:
        rows = run_study(study, jobs=args.jobs or None, progress=not args.quiet, scheduler=args.scheduler)
    except DistributedError as exc:
        print(f"clutch_ros sweep: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - started
    write_table(rows, args.out)
    failed = sum(1 for row in rows if row.get("error"))
    print(f"{len(rows)} launches in {wall:.1f} s ({len(rows) / wall * 60:.0f} per minute); "
          f"{failed} failed; table {args.out}")
    if not args.no_plots:
        for path in summary_plots(rows, study, args.out):
            print(f"figure: {path}")
    return 1 if failed == len(rows) else 0
