"""Benchmark of the batched closed loop against one launch after another.

    python bench/batch.py [--sizes 1000 5000 10000] [--repeats 3] [--single 200] [--out bench/results/batch.json]

For ``pwlq`` and ``pi``, 3 s launches of the reduced plant with the true
friction coefficient drawn uniformly from 0.1..0.5 for every launch (as the
sweep of bench/sim.py), in one run:

* one by one: :func:`clutch_ros.analysis.sim.simulate` on ``--single`` launches
  (with ``reuse=True``, as the sweeps call it), one process;
* batched: :func:`clutch_ros.analysis.batch.simulate_batch` on ``--sizes``
  launches at once, in one process and split over two processes; alone, and
  with the metrics of every launch (:func:`~clutch_ros.analysis.batch.batch_metrics`),
  and for the smallest size with a :class:`~clutch_ros.core.trace.RunTrace` and
  :func:`~clutch_ros.analysis.metrics.launch_metrics` per launch.

Every figure is the median of ``--repeats`` runs, as launches per minute of
wall time and of processor time (the processes' own, so a shared machine's
other load shows in the wall figures only). The target is 100,000 launches a
minute on this 2-core machine; the load average before and after is recorded.
The parameter sets are built before the clock starts, for both ways.
"""

from __future__ import annotations

import os

# One BLAS thread, set before NumPy loads (as bench/sim.py): the two processes must not compete with BLAS threads.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import multiprocessing  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from clutch_ros.analysis.batch import batch_metrics, simulate_batch  # noqa: E402
from clutch_ros.analysis.metrics import launch_metrics  # noqa: E402
from clutch_ros.analysis.sim import simulate  # noqa: E402
from clutch_ros.core.params import DrivelineParams  # noqa: E402

DURATION = 3.0
TARGET = 100_000.0
STRATEGIES = ("pwlq", "pi")


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def plants(n: int, seed: int) -> list[DrivelineParams]:
    rng = np.random.default_rng(seed)
    base = DrivelineParams()
    return [base.replace(clutch_mu=float(mu)) for mu in rng.uniform(0.1, 0.5, n)]


def timed(work: Callable[..., Any], *args: Any) -> tuple[float, float]:
    """Wall and processor time (s) of ``work(*args)`` in this process."""
    wall, cpu = time.perf_counter(), time.process_time()
    work(*args)
    return time.perf_counter() - wall, time.process_time() - cpu


def one_by_one(controller: str, launches: list[DrivelineParams]) -> None:
    for plant in launches:
        simulate(controller=controller, plant=plant, duration=DURATION, reuse=True)


def batched(controller: str, launches: list[DrivelineParams], metrics: bool) -> None:
    result = simulate_batch(controller=controller, plants=launches, duration=DURATION)
    if metrics:
        batch_metrics(result)


def per_launch_traces(controller: str, launches: list[DrivelineParams]) -> None:
    result = simulate_batch(controller=controller, plants=launches, duration=DURATION)
    for k in range(result.n):
        launch_metrics(result.trace(k))


def _worker(args: tuple[str, list[DrivelineParams], bool]) -> float:
    controller, launches, metrics = args
    cpu = time.process_time()
    batched(controller, launches, metrics)
    return time.process_time() - cpu


def two_processes(pool: Any, controller: str, launches: list[DrivelineParams], metrics: bool) -> tuple[float, float]:
    """Wall time of the batch split in two halves on the pool, and the processor time the workers spent."""
    half = len(launches) // 2
    wall = time.perf_counter()
    cpus = pool.map(_worker, [(controller, launches[:half], metrics), (controller, launches[half:], metrics)])
    return time.perf_counter() - wall, sum(cpus)


def figures(n: int, walls: list[float], cpus: list[float], processes: int = 1) -> dict[str, Any]:
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    return {
        "launches": n, "processes": processes, "repeats": len(walls),
        "wall_s": wall, "cpu_s": cpu,
        "launches_per_minute": n / wall * 60.0,
        "launches_per_minute_per_cpu": n / cpu * 60.0,
        # the processor time spread over the processes: the rate with that many free cores
        "launches_per_minute_on_free_cores": n / cpu * 60.0 * processes,
        "wall_s_min": min(walls), "wall_s_max": max(walls),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 10_000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--single", type=int, default=200, help="launches of the one-by-one sample")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "batch.json")
    args = parser.parse_args()

    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    cpu_model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), platform.processor())
    result: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "model": cpu_model,
                    "platform": platform.platform()},
        "commit": commit, "measured_at": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "launch_duration_s": DURATION, "mu": [0.1, 0.5], "target_launches_per_minute": TARGET,
        "load_before": load(), "strategies": {},
    }
    context = multiprocessing.get_context("fork")
    with context.Pool(2) as pool:
        pool.map(_worker, [("pi", plants(10, 0), False)] * 2)  # imports and gains files loaded in the workers
        for controller in STRATEGIES:
            batched(controller, plants(10, 0), True)  # warm-up
            row: dict[str, Any] = {}
            sample = plants(args.single, 1)
            one_by_one(controller, sample[:5])
            runs = [timed(one_by_one, controller, sample) for _ in range(args.repeats)]
            row["one_by_one"] = figures(args.single, [w for w, _ in runs], [c for _, c in runs])
            single_rate = row["one_by_one"]["launches_per_minute"]
            single_cpu_rate = row["one_by_one"]["launches_per_minute_per_cpu"]
            print(f"{controller:5s} one by one, {args.single} launches: {single_rate:8.0f} launches/min "
                  f"({single_cpu_rate:.0f} per processor minute); load {load()}")
            row["batched"] = []
            for size in args.sizes:
                launches = plants(size, 2)
                for metrics in (False, True):
                    one = [timed(batched, controller, launches, metrics) for _ in range(args.repeats)]
                    two = [two_processes(pool, controller, launches, metrics) for _ in range(args.repeats)]
                    for processes, runs in ((1, one), (2, two)):
                        entry = {**figures(size, [w for w, _ in runs], [c for _, c in runs], processes),
                                 "metrics": metrics}
                        entry["ratio_to_one_by_one"] = entry["launches_per_minute"] / single_rate
                        entry["ratio_to_one_by_one_cpu"] = entry["launches_per_minute_per_cpu"] / single_cpu_rate
                        entry["meets_target"] = entry["launches_per_minute"] >= TARGET
                        entry["meets_target_on_free_cores"] = entry["launches_per_minute_on_free_cores"] >= TARGET
                        row["batched"].append(entry)
                        print(f"{controller:5s} batch {size:6d} x{processes}{' +metrics' if metrics else '         '}: "
                              f"{entry['launches_per_minute']:8.0f} launches/min "
                              f"({entry['ratio_to_one_by_one']:5.1f}x one by one; "
                              f"{entry['launches_per_minute_on_free_cores']:.0f} on {processes} free "
                              f"core{'s' if processes > 1 else ''}, {entry['ratio_to_one_by_one_cpu']:.1f}x "
                              f"per processor minute) target {'met' if entry['meets_target'] else 'missed'}; "
                              f"load {load()}")
            size = min(args.sizes)
            launches = plants(size, 2)
            runs = [timed(per_launch_traces, controller, launches) for _ in range(args.repeats)]
            row["per_launch_traces"] = figures(size, [w for w, _ in runs], [c for _, c in runs])
            print(f"{controller:5s} batch {size:6d} x1 with a RunTrace and launch_metrics per launch: "
                  f"{row['per_launch_traces']['launches_per_minute']:8.0f} launches/min "
                  f"({row['per_launch_traces']['launches_per_minute_per_cpu']:.0f} per processor minute)")
            result["strategies"][controller] = row
    result["load_after"] = load()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"target {TARGET:.0f} launches/min; load {result['load_before']} -> {result['load_after']}; "
          f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
