"""Benchmark of the headless simulator: one launch against real time, and a 10,000-launch sweep.

    python bench/sim.py [--launches 10000] [--jobs 2] [--repeats 30] [--out bench/results/sim.json]

Figures (medians where repeated):

* one 3 s closed-loop launch (plant, reference, supervised controller and the
  trace, as :func:`clutch_ros.analysis.sim.simulate` runs it), wall time and multiple of
  real time, per strategy that can be built here, with a split into plant
  steps, supervised controller steps and the rest;
* a sweep of ``--launches`` launches (uniform random mu in 0.1..0.5, metrics of
  each) on ``--jobs`` processes through :func:`clutch_ros.analysis.sweep.run_study`:
  wall time and launches per minute, and the processor time the launches took,
  which divided by the processes is the wall time the sweep needs when its
  cores are not shared.

Targets: at least 300x real time for one launch, 10,000 launches within 60 s.
The machine may be shared: the load average before and after each part is
recorded with the figures.
"""

from __future__ import annotations

import os

# One BLAS thread, set before NumPy loads: the plant's small matrix exponentials
# slow down many times over when BLAS threads compete for the cores.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from clutch_ros.analysis.sim import simulate  # noqa: E402
from clutch_ros.analysis.sweep import Study, run_study  # noqa: E402
from clutch_ros.control.base import strategy_names  # noqa: E402
from clutch_ros.core.params import DrivelineParams  # noqa: E402
from clutch_ros.core.signals import Command  # noqa: E402
from clutch_ros.plant.driveline import Driveline  # noqa: E402

DURATION = 3.0
ROOT = Path(__file__).resolve().parents[1]


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def one_launch(controller: str, repeats: int) -> dict[str, object]:
    """Median wall time of a 3 s launch and its split into plant, controller and the rest."""
    plant = DrivelineParams()
    trace = simulate(controller=controller, plant=plant, duration=DURATION)
    commands = [Command(clutch_torque=float(c), engine_torque=float(e))
                for c, e in zip(trace.clutch_demand[:-1], trace.engine_request[:-1])]
    walls, cpus, controls, plants = [], [], [], []
    for _ in range(repeats):  # interleaved, so that both see the same load
        start, cpu_start = time.perf_counter(), time.process_time()
        trace = simulate(controller=controller, plant=plant, duration=DURATION)
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu_start)
        controls.append(float(np.sum(trace.compute_time_us)) * 1e-6)
        start = time.perf_counter()
        driveline = Driveline(plant)  # the plant alone: built, reset and stepped with the same commands
        driveline.reset()
        for command in commands:
            driveline.step(command)
        plants.append(time.perf_counter() - start)
    wall = statistics.median(walls)
    return {
        "controller": controller,
        "wall_ms": wall * 1e3,
        "real_time_factor": DURATION / wall,
        "cpu_ms": statistics.median(cpus) * 1e3,
        "real_time_factor_cpu": DURATION / statistics.median(cpus),
        "plant_ms": statistics.median(plants) * 1e3,
        "controller_ms": statistics.median(controls) * 1e3,
        "other_ms": (wall - statistics.median(plants) - statistics.median(controls)) * 1e3,
        "steps": len(trace),
        "repeats": repeats,
        "wall_ms_min": min(walls) * 1e3,
        "wall_ms_max": max(walls) * 1e3,
    }


def sweep(launches: int, jobs: int, controller: str) -> dict[str, object]:
    study = Study(name="bench", duration=DURATION, controllers=(controller,), random={"mu": (0.1, 0.5)},
                  draws=launches, seed=1)
    start = time.perf_counter()
    rows = run_study(study, jobs=jobs, progress=False)
    wall = time.perf_counter() - start
    failed = sum(1 for r in rows if r.get("error"))
    per_launch = [r["wall_time_s"] for r in rows]
    cpu = sum(r["cpu_time_s"] for r in rows)
    return {
        "controller": controller,
        "launches": len(rows),
        "jobs": jobs,
        "wall_s": wall,
        "launches_per_minute": len(rows) / wall * 60.0,
        "time_for_10000_s": wall / len(rows) * 10_000,
        "per_launch_median_ms": statistics.median(per_launch) * 1e3,
        "per_launch_cpu_median_ms": statistics.median(r["cpu_time_s"] for r in rows) * 1e3,
        "cpu_s": cpu,
        # the processor time of every launch spread over the processes: the wall time with free cores
        "time_for_10000_s_on_free_cores": cpu / len(rows) * 10_000 / jobs,
        "failed": failed,
        "locked_fraction": sum(1 for r in rows if r.get("lockup_time_s") is not None) / len(rows),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--launches", type=int, default=10_000)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--controller", default="pi", help="strategy of the sweep (default pi)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "sim.json")
    args = parser.parse_args()

    result: dict[str, object] = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        "commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                 text=True).stdout.strip(),
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "targets": {"real_time_factor": 300.0, "time_for_10000_s": 60.0},
    }
    singles = []
    load_before = load()
    for name in strategy_names():
        try:
            figures = one_launch(name, args.repeats)
        except Exception as exc:  # a strategy that cannot be built here (missing gains or partition file)
            print(f"{name:14s} not measured: {type(exc).__name__}: {exc}")
            continue
        singles.append(figures)
        print(f"{name:14s} one {DURATION:g} s launch: {figures['wall_ms']:7.2f} ms median "
              f"= {figures['real_time_factor']:6.0f}x real time "
              f"(processor time {figures['cpu_ms']:.2f} ms = {figures['real_time_factor_cpu']:.0f}x) "
              f"(plant {figures['plant_ms']:.2f} ms, controller {figures['controller_ms']:.2f} ms, "
              f"rest {figures['other_ms']:.2f} ms)")
    result["one_launch"] = {"load_before": load_before, "load_after": load(), "runs": singles}

    load_before = load()
    figures = sweep(args.launches, args.jobs, args.controller)
    result["sweep"] = {**figures, "load_before": load_before, "load_after": load()}
    print(f"sweep of {figures['launches']} launches ({args.controller}) on {args.jobs} processes: "
          f"{figures['wall_s']:.1f} s, {figures['launches_per_minute']:.0f} launches/min, "
          f"10,000 launches in {figures['time_for_10000_s']:.1f} s; load {load_before} -> {load()}")
    print(f"  processor time {figures['per_launch_cpu_median_ms']:.2f} ms per launch (median, wall "
          f"{figures['per_launch_median_ms']:.2f} ms): 10,000 launches on {args.jobs} free cores would take "
          f"{figures['time_for_10000_s_on_free_cores']:.1f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
