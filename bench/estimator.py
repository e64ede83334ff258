"""Benchmark: how long does one step of the driveline estimator take, in process?

The inputs are the production measurements (``SensorParams(sensor_model='production')``,
seed 0) of a 3 s closed-loop launch of ``pwlq`` on the reduced plant at mu 0.2
(slip and stick phases both), with the commands of that launch, replayed
through the estimator (reset before each pass) ``repeats`` times; per-step wall
time with ``time.perf_counter_ns``, median and p99 in us. Target: median
<= 1000 us, a tenth of the 10 ms sample of a 100 Hz node. The estimation
errors of the same launch are recorded beside the timings.

    python bench/estimator.py                # writes bench/results/estimator.json
    python bench/estimator.py --repeats 50
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from clutch_ros.analysis.sim import simulate  # noqa: E402
from clutch_ros.core.params import DrivelineParams  # noqa: E402
from clutch_ros.core.signals import Command, Measurement  # noqa: E402
from clutch_ros.estimation import DrivelineEstimator, estimate_trace  # noqa: E402
from clutch_ros.plant.sensors import SensorParams  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "estimator.json"
LAUNCH_DURATION = 3.0  # s
CLUTCH_MU = 0.2
STEP_TARGET_US = 1000.0


def recorded_inputs() -> tuple[list[Measurement], list[Command | None], dict[str, Any]]:
    """The production measurements and held commands of one launch, and the estimation errors on it."""
    plant = DrivelineParams(clutch_mu=CLUTCH_MU)
    trace = simulate(controller="pwlq", plant=plant, duration=LAUNCH_DURATION)
    sensors = SensorParams(sensor_model="production")
    measurements, estimates = estimate_trace(trace, plant, sensors=sensors)
    commands: list[Command | None] = [None] + [Command(float(trace.clutch_demand[k]), float(trace.engine_request[k]))
                                               for k in range(len(trace) - 1)]
    lock = int(np.argmax(trace.locked))
    shaft = np.array([e.shaft_torque for e in estimates]) - trace.shaft_torque
    start = int(round(0.2 / plant.sample_time))
    errors = {
        "shaft_torque_rms_after_lock_nm": round(math.sqrt(float(np.mean(shaft[lock:] ** 2))), 2),
        "final_reference_nm": float(trace.reference[-1]),
        "clutch_mu_end_of_slip": round(estimates[lock - 1].clutch_mu, 5),
        "clutch_mu_true": CLUTCH_MU,
    }
    for name in ("engine_speed", "clutch_speed", "wheel_speed"):
        e = np.array([getattr(x, name) for x in estimates]) - getattr(trace, name)
        errors[f"{name}_max_abs_after_0.2s_rad_s"] = round(float(np.max(np.abs(e[start:]))), 3)
    return measurements, commands, errors


def step_times(measurements: list[Measurement], commands: list[Command | None], repeats: int) -> np.ndarray:
    """Per-step times (ns) over the launch, ``repeats`` passes of one estimator reset before each."""
    estimator = DrivelineEstimator(sensors=SensorParams(sensor_model="production"))
    clock = time.perf_counter_ns
    step = estimator.step
    times = np.empty((repeats, len(measurements)), dtype=np.int64)
    for r in range(repeats):
        estimator.reset()
        for k, (y, u) in enumerate(zip(measurements, commands)):
            start = clock()
            step(y, u)
            times[r, k] = clock() - start
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="passes over the recorded launch (default 20)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON file to write")
    args = parser.parse_args(argv)
    measurements, commands, errors = recorded_inputs()
    step_times(measurements[:50], commands[:50], 1)  # warm-up
    us = step_times(measurements, commands, args.repeats).ravel() * 1e-3
    figures = {
        "inputs": f"pwlq closed-loop launch at mu {CLUTCH_MU}, {len(measurements)} production samples (seed 0)",
        "repeats": args.repeats,
        "estimator": {
            "median_us": round(float(np.median(us)), 3),
            "p99_us": round(float(np.percentile(us, 99)), 3),
            "max_us": round(float(us.max()), 3),
            "steps": int(us.size),
            "target_median_us": STEP_TARGET_US,
            "meets_target": bool(np.median(us) <= STEP_TARGET_US),
        },
        "errors": errors,
        "machine": {"python": platform.python_version(), "implementation": platform.python_implementation(),
                    "processor": platform.processor() or platform.machine(), "numpy": np.__version__,
                    "load_average_1min": round(os.getloadavg()[0], 2), "cores": os.cpu_count()},
    }
    values = figures["estimator"]
    print(f"estimator: median {values['median_us']:.2f} us, p99 {values['p99_us']:.2f} us ({values['steps']} steps)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(figures, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
