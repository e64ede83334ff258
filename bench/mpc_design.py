"""Design comparisons of the launch MPC (docs/mpc_design.md): costs and weights, the engine floor, horizons,
hard against soft state constraints. Headless ``simulate`` runs with the online ``mpc`` strategy (the explicit
one gives the same launches at N = 2, test_mpc_launch), 3 s at the default reference.

Per launch: lock-up time, minimum engine speed, max |jerk|, dissipated energy, T_s at lock-up, the T_s sag (the
largest fall of T_s below its running maximum before lock-up), the floor accounting and the compute time.

Run: ``python bench/mpc_design.py [--only designs,floor,horizon,hard] [--out bench/results/mpc_design.json]``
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

from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import StepDisturbance, simulate
from clutch_ros.core.params import RPM, DrivelineParams

MUS = (0.15, 0.2, 0.3, 0.4)
PLANTS = ("reduced", "extended")

DESIGNS: dict[str, dict[str, Any]] = {
    "paper: inf, Q = P = (0, 1, 300, 0.1)": {"cost": "inf", "state_weight": (0, 1, 300, 0.1),
                                            "terminal_weight": (0, 1, 300, 0.1)},
    "paper weights, no friction estimate": {"cost": "inf", "state_weight": (0, 1, 300, 0.1),
                                            "terminal_weight": (0, 1, 300, 0.1), "clutch_gain_adaptation": False},
    "inf, Q = P = (0, 1, 10, 0.1)": {"cost": "inf", "state_weight": (0, 1, 10, 0.1),
                                     "terminal_weight": (0, 1, 10, 0.1)},
    "one, Q = P = (0, 1, 300, 0.1)": {"cost": "one", "state_weight": (0, 1, 300, 0.1),
                                      "terminal_weight": (0, 1, 300, 0.1)},
    "one, Q = P = (0, 1, 3, 0.1)": {"cost": "one", "state_weight": (0, 1, 3, 0.1),
                                    "terminal_weight": (0, 1, 3, 0.1)},
    "one, Q = P = (0, 1, 10, 0.1)": {"cost": "one", "state_weight": (0, 1, 10, 0.1),
                                     "terminal_weight": (0, 1, 10, 0.1)},
    "one, Q = (0, 1, 10, 0.1), P = 3Q (default)": {},
    "default, no friction estimate": {"clutch_gain_adaptation": False},
    "one, Q = (0, 1, 20, 0.1), P = 3Q": {"state_weight": (0, 1, 20, 0.1), "terminal_weight": (0, 3, 60, 0.3)},
    "one, Q = (0, 2, 10, 0.1), P = 3Q": {"state_weight": (0, 2, 10, 0.1), "terminal_weight": (0, 6, 30, 0.3)},
    "quadratic, Q = (0, 1, 10, 0.1), P = 3Q": {"cost": "quadratic"},
}


def launch(plant: str, mu: float, options: dict[str, Any], *, disturbance: Any = None) -> dict[str, Any]:
    started = time.perf_counter()
    trace = simulate(controller="mpc", plant=DrivelineParams(clutch_mu=mu, plant_model=plant), duration=3.0,
                     options=options, disturbance=disturbance)
    wall = time.perf_counter() - started
    m = launch_metrics(trace)
    slip = ~trace.locked
    k_lock = int(np.argmax(trace.locked)) if trace.locked.any() else len(trace.time) - 1
    ts = trace.shaft_torque[: k_lock + 1]
    sag = float(np.max(np.maximum.accumulate(ts) - ts)) if ts.size else 0.0
    keys = ("lockup_time_s", "min_engine_rpm", "max_abs_jerk_mps3", "dissipated_energy_kJ", "stalled",
            "engine_floor_violation_s", "engine_floor_violation_max_rpm", "slack_active_steps", "infeasible_steps",
            "fallback_steps", "compute_time_median_us", "compute_time_p99_us")
    row = {k: m[k] for k in keys}
    row.update(ts_at_lock_Nm=float(trace.shaft_torque[k_lock]), ts_sag_Nm=sag, wall_s=round(wall, 2),
               clutch_rate_limited_share=_rate_limited_share(trace, slip))
    return row


def _rate_limited_share(trace: Any, slip: np.ndarray) -> float:
    """Share of the slip samples at which the clutch demand rises at its rate limit (7.8 Nm per sample)."""
    rises = np.diff(trace.clutch_demand)[slip[1:]]
    return float(np.mean(rises >= 7.8 - 1e-6)) if rises.size else 0.0


def designs() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, options in DESIGNS.items():
        out[name] = {"options": {k: list(v) if isinstance(v, tuple) else v for k, v in options.items()},
                     "runs": {f"{plant} mu {mu:g}": launch(plant, mu, options) for plant in PLANTS for mu in MUS}}
        print(name, file=sys.stderr, flush=True)
    return out


def floor() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for floor_rpm in (800.0, 1000.0, 1100.0, 1200.0):
        for margin_rpm in (0.0, 30.0, 60.0):
            for label, weights in (("default", {}),
                                   ("paper", {"cost": "inf", "state_weight": (0, 1, 300, 0.1),
                                              "terminal_weight": (0, 1, 300, 0.1)})):
                options = {"engine_speed_min": floor_rpm * RPM, "engine_speed_margin": margin_rpm * RPM, **weights}
                key = f"{label} floor {floor_rpm:g} margin {margin_rpm:g}"
                out[key] = {f"{plant} mu {mu:g}": launch(plant, mu, options)
                            for plant in PLANTS for mu in (0.2, 0.3)}
        print(f"floor {floor_rpm:g}", file=sys.stderr, flush=True)
    return out


def horizon() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for n in (2, 8, 20, 50):
        out[f"N={n}"] = {f"{plant} mu {mu:g}": launch(plant, mu, {"horizon": n})
                         for plant in PLANTS for mu in (0.2,)}
        print(f"N={n}", file=sys.stderr, flush=True)
    return out


def hard() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for offset in (10.0, -10.0):
        step = StepDisturbance(start=0.2, engine_torque=offset)
        for label, options in (("soft", {}), ("hard", {"soft_constraints": False}),
                               ("paper soft", {"cost": "inf", "state_weight": (0, 1, 300, 0.1),
                                               "terminal_weight": (0, 1, 300, 0.1)}),
                               ("paper hard", {"cost": "inf", "state_weight": (0, 1, 300, 0.1),
                                               "terminal_weight": (0, 1, 300, 0.1), "soft_constraints": False})):
            out[f"{label} {offset:+g} Nm"] = {f"{plant} mu 0.3": launch(plant, 0.3, options, disturbance=step)
                                              for plant in PLANTS}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="designs,floor,horizon,hard")
    parser.add_argument("--out", type=Path, default=Path("bench/results/mpc_design.json"))
    args = parser.parse_args()
    started = time.time()
    result: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                          "load_average_at_start": [round(v, 2) for v in os.getloadavg()]},
                              "started_unix": int(started)}
    previous = json.loads(args.out.read_text()) if args.out.exists() else {}
    for name in args.only.split(","):
        result[name] = {"designs": designs, "floor": floor, "horizon": horizon, "hard": hard}[name]()
    for name in ("designs", "floor", "horizon", "hard"):
        if name not in result and name in previous:
            result[name] = previous[name]
    result["machine"]["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]
    result["seconds"] = round(time.time() - started, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
