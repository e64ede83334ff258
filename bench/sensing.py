"""Benchmark: launch quality on ideal sensors vs production sensors with the estimator in the loop.

Every launch is headless (:func:`clutch_ros.analysis.sim.simulate`, 3 s, defaults
otherwise): strategies pi, pwlq and empc; true friction mu 0.15, 0.3 and 0.4; the
reduced and the extended plant; and two sensings, ``ideal`` (the controller reads
the true states) and ``production`` (``SensorParams(sensor_model='production')``,
seed 0, the controller reads the estimator's estimate). Per launch: lock-up time,
minimum engine speed, largest jerk, dissipated energy, any sensor fault the
estimator reported (the sensors are healthy: a fault here is a false alarm, and the
supervisor then opens the clutch), and on production
sensors the RMS of the T_s estimate after lock-up, in % of the final r
(:func:`clutch_ros.analysis.sensing.estimation_errors`).

    python bench/sensing.py                  # writes bench/results/sensing.json
    python bench/sensing.py --markdown       # also prints the table of docs/estimation.md
"""

from __future__ import annotations

import argparse
import json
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

from clutch_ros import __version__  # noqa: E402
from clutch_ros.analysis.metrics import launch_metrics  # noqa: E402
from clutch_ros.analysis.sensing import estimation_errors  # noqa: E402
from clutch_ros.analysis.sim import simulate  # noqa: E402
from clutch_ros.core.params import DrivelineParams  # noqa: E402
from clutch_ros.plant.sensors import SensorParams  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "sensing.json"
STRATEGIES = ("pi", "pwlq", "empc")
MUS = (0.15, 0.3, 0.4)
PLANTS = ("reduced", "extended")
SENSINGS = {"ideal": (SensorParams(), "measured"),
            "production": (SensorParams(sensor_model="production"), "estimated")}
DURATION = 3.0


def one(strategy: str, mu: float, plant: str, sensing: str) -> dict[str, Any]:
    sensors, source = SENSINGS[sensing]
    trace = simulate(controller=strategy, plant=DrivelineParams(clutch_mu=mu, plant_model=plant), duration=DURATION,
                     sensors=sensors, state_source=source, reuse=True)
    m = launch_metrics(trace)
    errors = estimation_errors(trace, m["lockup_time_s"])
    rel = errors.get("estimation_ts_rms_locked_rel")
    return {"strategy": strategy, "mu": mu, "plant": plant, "sensing": sensing,
            "lockup_time_s": m["lockup_time_s"], "min_engine_rpm": round(m["min_engine_rpm"], 1),
            "stalled": m["stalled"], "max_abs_jerk_mps3": round(m["max_abs_jerk_mps3"], 2),
            "dissipated_energy_kJ": round(m["dissipated_energy_kJ"], 3),
            "ts_estimate_rms_locked_pct_r": None if rel is None else round(100.0 * rel, 2),
            "sensor_faults": dict(trace.metadata.get("detected_faults") or {})}


def markdown(rows: list[dict[str, Any]]) -> str:
    def text(value: Any, fmt: str) -> str:
        return "no lock" if value is None else format(value, fmt)

    lines = ["| strategy | plant | mu | lock-up ideal / production (s) | min engine speed (rpm) | max jerk (m/s³) "
             "| energy (kJ) | T_s estimate RMS after lock-up (% of r) | fault reported (production) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    index = {(r["strategy"], r["plant"], r["mu"], r["sensing"]): r for r in rows}
    for strategy in STRATEGIES:
        for plant in PLANTS:
            for mu in MUS:
                a, b = index[(strategy, plant, mu, "ideal")], index[(strategy, plant, mu, "production")]
                lines.append(
                    f"| {strategy} | {plant} | {mu:g} | {text(a['lockup_time_s'], '.2f')} / "
                    f"{text(b['lockup_time_s'], '.2f')} | {a['min_engine_rpm']:.0f} / {b['min_engine_rpm']:.0f} | "
                    f"{a['max_abs_jerk_mps3']:.1f} / {b['max_abs_jerk_mps3']:.1f} | "
                    f"{a['dissipated_energy_kJ']:.1f} / {b['dissipated_energy_kJ']:.1f} | "
                    f"{text(b['ts_estimate_rms_locked_pct_r'], '.1f')} | "
                    f"{', '.join(f'{c} {k}' for c, k in b['sensor_faults'].items()) or '-'} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--markdown", action="store_true", help="print the table of docs/estimation.md")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    rows = [one(s, mu, plant, sensing) for s in STRATEGIES for plant in PLANTS for mu in MUS for sensing in SENSINGS]
    figures = {
        "benchmark": "bench/sensing.py", "version": __version__, "duration_s": DURATION,
        "sensors": SensorParams(sensor_model="production").to_dict(), "launches": rows,
        "faults_on_healthy_sensors": sum(bool(r["sensor_faults"]) for r in rows),
        "wall_time_s": round(time.perf_counter() - started, 1),
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                    "numpy": np.__version__, "load_average_1min": round(os.getloadavg()[0], 2),
                    "cores": os.cpu_count()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(figures, indent=2) + "\n")
    print(f"{len(rows)} launches in {figures['wall_time_s']} s; {figures['faults_on_healthy_sensors']} with a fault; "
          f"{args.out}")
    if args.markdown:
        print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
