"""Benchmark: how long does one controller step take, in process?

Sections, one per controller family, each a function that returns a dict of
figures; ``main()`` runs the chosen ones and merges their results into
``bench/results/controllers.json`` (sections already in the file are kept, so
other families add their own function to :data:`SECTIONS`):

* ``pwlq``: ``pwlq``, ``pwlq_paper`` and ``pwlq_integral``. The inputs are the
  measurements and references of a recorded 3 s closed-loop launch of ``pwlq``
  on the reduced plant core (slip and stick phases both), replayed through a
  fresh controller ``repeats`` times; per-step wall time with
  ``time.perf_counter_ns``, median and p99 in us. Target: median <= 10 us.

    python bench/controllers.py                  # every section
    python bench/controllers.py --sections pwlq --repeats 50
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from clutch_ros.control.base import make_controller  # noqa: E402
from clutch_ros.control.reference import ReferenceGenerator  # noqa: E402
from clutch_ros.control.supervisor import ControllerParams, Supervisor  # noqa: E402
from clutch_ros.core.params import DrivelineParams  # noqa: E402
from clutch_ros.core.signals import Measurement, ReferenceSample  # noqa: E402
from clutch_ros.plant.driveline import Driveline  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "controllers.json"
LAUNCH_DURATION = 3.0  # s
STEP_TARGET_US = 10.0


def recorded_launch(strategy: str = "pwlq") -> list[tuple[Measurement, ReferenceSample]]:
    """The (measurement, reference) pairs of one supervised closed-loop launch on the reduced core."""
    plant = DrivelineParams()
    driveline = Driveline(plant)
    generator = ReferenceGenerator(plant=plant)
    supervisor = Supervisor(make_controller(strategy, plant), plant, ControllerParams(strategy=strategy))
    sample = driveline.reset()
    pairs = []
    for _ in range(round(LAUNCH_DURATION / plant.sample_time)):
        y = sample.measurement()
        ref = generator.sample(y.stamp_ns)
        pairs.append((y, ref))
        sample = driveline.step(supervisor.step(y, ref).command)
    return pairs


def step_times(strategy: str, pairs: list[tuple[Measurement, ReferenceSample]], repeats: int) -> np.ndarray:
    """Per-step times (ns) of ``strategy`` over ``pairs``, ``repeats`` passes with a fresh controller each."""
    plant = DrivelineParams()
    clock = time.perf_counter_ns
    times = np.empty((repeats, len(pairs)), dtype=np.int64)
    for r in range(repeats):
        controller = make_controller(strategy, plant)
        step = controller.step
        for k, (y, ref) in enumerate(pairs):
            start = clock()
            step(y, ref)
            times[r, k] = clock() - start
    return times


def _figures(times_ns: np.ndarray) -> dict[str, Any]:
    us = times_ns.ravel() * 1e-3
    return {
        "median_us": round(float(np.median(us)), 3),
        "p99_us": round(float(np.percentile(us, 99)), 3),
        "max_us": round(float(us.max()), 3),
        "steps": int(us.size),
        "target_median_us": STEP_TARGET_US,
        "meets_target": bool(np.median(us) <= STEP_TARGET_US),
    }


def bench_pwlq(repeats: int) -> dict[str, Any]:
    """Step time of the three PWLQ strategies on the inputs of a recorded launch."""
    pairs = recorded_launch("pwlq")
    slip_share = float(np.mean([abs(y.engine_speed - y.clutch_speed) > 0.5 for y, _ in pairs]))
    out: dict[str, Any] = {"inputs": f"pwlq closed-loop launch, {len(pairs)} samples, {slip_share:.0%} slipping",
                           "repeats": repeats}
    for strategy in ("pwlq", "pwlq_paper", "pwlq_integral"):
        step_times(strategy, pairs[:50], 1)  # warm-up
        out[strategy] = _figures(step_times(strategy, pairs, repeats))
    return out


SECTIONS: dict[str, Callable[[int], dict[str, Any]]] = {
    "pwlq": bench_pwlq,
}
"""Section name -> function(repeats) returning its figures."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", nargs="+", choices=sorted(SECTIONS), default=sorted(SECTIONS))
    parser.add_argument("--repeats", type=int, default=30, help="passes over the recorded launch (default 30)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON file to merge the results into")
    args = parser.parse_args(argv)
    merged: dict[str, Any] = {}
    if args.out.exists():
        merged = json.loads(args.out.read_text())
    for name in args.sections:
        figures = SECTIONS[name](args.repeats)
        figures["machine"] = {"python": platform.python_version(), "implementation": platform.python_implementation(),
                              "processor": platform.processor() or platform.machine()}
        merged[name] = figures
        for strategy, values in figures.items():
            if isinstance(values, dict) and "median_us" in values:
                print(f"{strategy:>14}: median {values['median_us']:.2f} us, p99 {values['p99_us']:.2f} us "
                      f"({values['steps']} steps)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(merged, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
