"""Benchmark of a sweep on a Dask cluster of 1 and 2 worker processes against the local run.

    python bench/distributed.py [--launches 1000] [--repeats 3] [--out bench/results/distributed.json]

One study: ``--launches`` 3 s ``pi`` launches with the true friction drawn
uniformly from 0.1..0.5 (as bench/sim.py), run by
:func:`clutch_ros.analysis.sweep.run_study`:

* locally, on 1 and on 2 processes (``jobs``);
* on a Dask cluster on this machine (:class:`~clutch_ros.core.distributed.LocalProcessCluster`:
  a ``dask scheduler`` and 1 or 2 ``dask worker`` processes of one thread each),
  through ``scheduler=``, with the same chunks as the local 2-process run.

The cluster is started, and each worker has run one small study (imports,
compiled kernels), before the clock starts. Every figure is the median of
``--repeats`` runs, as launches per minute of wall time and the launches'
own processor time (``cpu_time_s`` of the rows, wherever they ran); the load
average before and after is recorded, and whether every run's rows (but the
timing columns) equal those of the local 1-process run.
"""

from __future__ import annotations

import os

# One BLAS thread, set before NumPy loads (as bench/sim.py); the cluster's workers get the same.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# This file's folder leaves the path: its name would hide the 'distributed' package from 'import distributed'.
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from clutch_ros.analysis.sweep import Study, run_study  # noqa: E402
from clutch_ros.core.distributed import LocalProcessCluster  # noqa: E402

DURATION = 3.0
TIMING = ("wall_time_s", "cpu_time_s", "compute_time_median_us", "compute_time_p99_us")


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in row.items() if k not in TIMING} for row in rows]


def measure(study: Study, repeats: int, reference: list[dict[str, Any]] | None, **options: Any) -> dict[str, Any]:
    walls, cpus = [], []
    identical = True
    load_before = load()
    for _ in range(repeats):
        start = time.perf_counter()
        rows = run_study(study, progress=False, **options)
        walls.append(time.perf_counter() - start)
        cpus.append(sum(row["cpu_time_s"] for row in rows))
        if reference is not None:
            identical &= _rows(rows) == reference
    wall = statistics.median(walls)
    return {"wall_s": wall, "wall_s_all": [round(w, 3) for w in walls],
            "launches_per_minute": study.size() / wall * 60.0,
            # the launches' own processor time, in whichever process they ran: the other load does not count
            "cpu_ms_per_launch": statistics.median(cpus) / study.size() * 1e3,
            "rows_equal_local": identical, "load_before": load_before, "load_after": load(), "rows": rows}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--launches", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "distributed.json")
    args = parser.parse_args()

    study = Study(name="bench", duration=DURATION, controllers=("pi",), random={"mu": (0.1, 0.5)},
                  draws=args.launches, seed=1)
    warm = Study(name="warm", duration=DURATION, controllers=("pi",), random={"mu": (0.1, 0.5)}, draws=8, seed=2)
    runs: list[dict[str, Any]] = []

    def report(name: str, figures: dict[str, Any]) -> None:
        rows = figures.pop("rows")
        runs.append({"run": name, **figures})
        print(f"{name:22s} {figures['wall_s']:7.2f} s median, {figures['launches_per_minute']:7.0f} launches/min "
              f"({figures['cpu_ms_per_launch']:.2f} ms processor time per launch); "
              f"rows equal to local: {figures['rows_equal_local']}; load {figures['load_before']} -> "
              f"{figures['load_after']}", flush=True)
        del rows

    first = measure(study, args.repeats, None, jobs=1)
    reference = _rows(first["rows"])
    first["rows_equal_local"] = True
    report("local, 1 process", first)
    report("local, 2 processes", measure(study, args.repeats, reference, jobs=2))
    for workers in (1, 2):
        with LocalProcessCluster(workers=workers) as cluster:
            run_study(warm, progress=False, jobs=2, chunk_size=1, scheduler=cluster.address)
            report(f"dask, {workers} worker{'s' * (workers > 1)}",
                   measure(study, args.repeats, reference, jobs=2, scheduler=cluster.address))
    base = {r["run"]: r["launches_per_minute"] for r in runs}
    result = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        "commit": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                                 text=True).stdout.strip(),
        "study": {"controller": "pi", "launches": args.launches, "duration_s": DURATION, "repeats": args.repeats},
        "runs": runs,
        "speedup_over_local_1_process": {name: round(rate / base["local, 1 process"], 3)
                                         for name, rate in base.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
