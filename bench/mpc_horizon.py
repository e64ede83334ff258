"""Benchmark of the online launch MPC over the horizon: step time, solves per step, and exactness.

For N = 2, 8, 20 and 50 it runs the headless 3 s launch (reduced plant, mu 0.2,
default reference) with the online MPC in these variants:

* ``old``: the choice before input blocking (DAQP over every sequence up to N = 8;
  above, HiGHS on the full input sequence with the local lock-step walk),
* ``new``: the controller's ``auto`` choice (up to N = 8 the same; above, HiGHS on the
  blocked inputs of :func:`~clutch_ros.control.empc.default_blocks` with the exact
  dual-bound search),
* ``blocked_local`` (above N = 8): the blocked inputs with the old local walk, a heuristic,

and reports the controller's compute time per step (p50, p99, max, from the trace; wall clock),
the process CPU time of the solver per step,
the LPs or QPs solved per step and the simplex iterations per step (p50, p99, max:
they do not depend on the machine's load, the times do), lock-up, the engine minimum
and the largest jerk, with the load average before and after. For the blocked runs
it also solves, at every parameter point the launch visited (in time order), every admissible
sequence of the same blocked problem and reports the largest relative difference of
the chosen value from that exhaustive optimum.

Run: ``PYTHONPATH=. python bench/mpc_horizon.py [--horizons 2 8 20 50] [--out bench/results/mpc_horizon.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

import clutch_ros.mpc.online as online
from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.control.empc import LONG_HORIZON
from clutch_ros.core.params import DrivelineParams


def _stats(values: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.median(values)), "p99": float(np.percentile(values, 99)), "max": float(values.max())}


def run(horizon: int, variant: str, plant: DrivelineParams) -> dict[str, Any]:
    options: dict[str, Any] = {"horizon": horizon}
    if variant == "old" and horizon > LONG_HORIZON:
        options.update(solver="highs", search="local", input_blocks=None)
    if variant == "blocked_local":
        options.update(solver="highs", search="local")
    solves: dict[int, int] = defaultdict(int)
    iterations: dict[int, int] = defaultdict(int)
    points: list[np.ndarray] = []
    cpu: list[float] = []
    solver_ref: list[online.OnlineSolver] = []
    step = [0]
    highs_solve, daqp_solve = online._HighsSequence.solve, online._DaqpSequence.solve
    normalised = online.OnlineSolver.solve_normalised

    def counted_highs(self: online._HighsSequence, *args: Any) -> Any:
        out = highs_solve(self, *args)
        solves[step[0]] += 1
        iterations[step[0]] += int(self.highs.getInfo().simplex_iteration_count)
        return out

    def counted_daqp(self: online._DaqpSequence, *args: Any) -> Any:
        solves[step[0]] += 1
        return daqp_solve(self, *args)

    def counted_step(self: online.OnlineSolver, th: np.ndarray) -> Any:
        if not solver_ref:
            solver_ref.append(self)
        points.append(np.array(th))
        started = time.process_time()
        out = normalised(self, th)
        cpu.append(1e6 * (time.process_time() - started))
        step[0] += 1
        return out

    online._HighsSequence.solve = counted_highs       # type: ignore[method-assign]
    online._DaqpSequence.solve = counted_daqp         # type: ignore[method-assign]
    online.OnlineSolver.solve_normalised = counted_step  # type: ignore[method-assign]
    load_before = os.getloadavg()
    try:
        started = time.perf_counter()
        trace = simulate(controller="mpc", plant=plant, duration=3.0, options=options)
        wall = time.perf_counter() - started
    finally:
        online._HighsSequence.solve = highs_solve      # type: ignore[method-assign]
        online._DaqpSequence.solve = daqp_solve        # type: ignore[method-assign]
        online.OnlineSolver.solve_normalised = normalised  # type: ignore[method-assign]
    load_after = os.getloadavg()
    m = launch_metrics(trace)
    steps = step[0]
    solver = solver_ref[0]
    out: dict[str, Any] = {
        "horizon": horizon, "variant": variant, "backend": solver.backend, "search": solver.search,
        "input_blocks": list(solver.blocks) if solver.blocks else None,
        "compute_time_us": _stats(np.asarray(trace.compute_time_us, dtype=float)),
        "cpu_time_us": _stats(np.asarray(cpu)),
        "solves_per_step": _stats(np.array([solves[i] for i in range(steps)], dtype=float)),
        "simplex_iterations_per_step": (_stats(np.array([iterations[i] for i in range(steps)], dtype=float))
                                        if solver.backend == "highs" else None),
        "lockup_time_s": m["lockup_time_s"], "min_engine_rpm": m["min_engine_rpm"],
        "max_abs_jerk_mps3": m["max_abs_jerk_mps3"], "infeasible_steps": m["infeasible_steps"],
        "wall_s": wall, "load_before": load_before, "load_after": load_after,
    }
    if solver.blocks is not None:
        exhaustive = online.OnlineSolver(solver.problem, backend="highs", search="all", blocks=solver.blocks)
        chosen = online.OnlineSolver(solver.problem, backend="highs", search=solver.search, blocks=solver.blocks)
        worst = 0.0
        for th in points:
            a, b = exhaustive.solve_normalised(th), chosen.solve_normalised(th)
            if a.feasible:
                worst = max(worst, (b.cost - a.cost) / (1.0 + abs(a.cost)))
        out["exhaustive_check"] = {"points": len(points), "max_relative_excess": worst}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[2, 8, 20, 50])
    ap.add_argument("--out", default="bench/results/mpc_horizon.json")
    args = ap.parse_args()
    plant = DrivelineParams(clutch_mu=0.2)
    results = []
    for horizon in args.horizons:
        for variant in ("old", "new", "blocked_local") if horizon > LONG_HORIZON else ("old", "new"):
            r = run(horizon, variant, plant)
            results.append(r)
            print(json.dumps({k: r[k] for k in ("horizon", "variant", "compute_time_us", "cpu_time_us",
                                                 "solves_per_step",
                                                 "lockup_time_s", "load_before")}), flush=True)
    doc = {"machine": platform.platform(), "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                              time.gmtime()),
           "plant": "reduced, mu 0.2", "results": results}
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
