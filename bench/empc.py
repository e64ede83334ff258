"""Benchmark of the explicit launch MPC: build, point location, and the online solves it replaces.

For every horizon it reports the build (time, regions, distinct first-move
laws, mode sequences) and, at the same parameter points, the time of

* the explicit lookup the controller uses (:class:`~clutch_ros.mpc.kernel.TreeLocator`,
  compiled, first move included, with the feasible-set halfspaces of the problem), and its numpy reference
  (:class:`~clutch_ros.mpc.locate.ValueLocator`), both cold at points uniform over the box
  and warm-started along launches in time order,
* the online solve with DAQP called directly (the regularised QP, every admissible sequence),
* the online solve with HiGHS called directly (the plain LP, every admissible sequence),
* the same LPs through cvxpy (parameters, default solver), on a subset of the box points,

and the ratios of their medians. A horizon is built in this run unless
``--partition N=FILE`` names a partition built earlier by ``clutch_ros build-empc``;
its build figures then come from that file's header, which records when, how
long and under what load it was built.

Run: ``python bench/empc.py [--horizons 2 3 4] [--partition 3=bags/empc_n3.npz] [--out bench/results/empc.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

from clutch_ros.analysis.sim import mpc_launch as launch
from clutch_ros.control.empc import design_config
from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc.build import build_partition
from clutch_ros.mpc.kernel import TreeLocator
from clutch_ros.mpc.locate import ValueLocator
from clutch_ros.mpc.online import OnlineSolver, pick_cheapest
from clutch_ros.mpc.partition import SOLVER_VERSION, Partition, load_partition, save_partition
from clutch_ros.mpc.problem import MpcProblem


def parameter_points(problem: MpcProblem, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniform over the parameter box, and ``count`` consecutive samples of
    online-MPC launches (mu 0.1-0.3, +/-10 Nm, in time order)."""
    cfg = problem.config
    rng = np.random.default_rng(seed)
    box = rng.uniform(cfg.parameter_min, cfg.parameter_max, (count, len(cfg.parameter_min)))
    rows = []
    i = problem.plant.gear_ratio
    for mu, d in ((0.1, 0.0), (0.15, 10.0), (0.2, 0.0), (0.25, -10.0), (0.3, 10.0), (0.3, -10.0)):
        tr = launch("mpc", clutch_mu=mu, engine_disturbance=d, duration=2.0, options={"horizon": cfg.horizon})
        rows.append(np.column_stack([tr.engine_speed, tr.engine_speed - tr.clutch_speed,
                                     tr.clutch_speed / i - tr.wheel_speed, tr.shaft_torque,
                                     np.r_[0.0, tr.clutch_demand[:-1]], np.r_[0.0, tr.engine_request[:-1]],
                                     tr.reference, tr.reference_d1])[1:])
    traj = np.clip(np.vstack(rows)[:count], cfg.parameter_min, cfg.parameter_max)
    return box, traj


def timed(fn, points: np.ndarray, repeat: int = 1) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Per-call wall times (us) of ``fn(theta)`` over ``points`` (best of ``repeat`` passes per point)."""
    clock = time.perf_counter_ns
    best = np.full(len(points), np.inf)
    for _ in range(repeat):
        for k, theta in enumerate(points):
            t0 = clock()
            fn(theta)
            best[k] = min(best[k], (clock() - t0) * 1e-3)
    return best


def stats(us: np.ndarray) -> dict[str, float]:
    return {"median_us": round(float(np.median(us)), 2), "p99_us": round(float(np.percentile(us, 99)), 2),
            "mean_us": round(float(np.mean(us)), 2), "calls": int(len(us))}


class CvxpyLp:
    """The plain LP of every sequence as a parametric cvxpy problem (solver: cvxpy's default for LPs)."""

    def __init__(self, problem: MpcProblem) -> None:
        import cvxpy as cp

        self.problem = problem
        self.items = []
        for prog in problem.sequences:
            z = cp.Variable(prog.nz)
            th = cp.Parameter(len(problem.center))
            objective = cp.Minimize(prog.cost_linear[:prog.nz] @ z)
            lp = cp.Problem(objective, [prog.G @ z <= prog.w + prog.S @ th])
            self.items.append((prog, th, lp, z))

    def solve(self, theta: np.ndarray) -> float:
        th_n = self.problem.normalize(theta)
        costs = np.full(len(self.items), np.inf)
        for k, (prog, th, lp, _) in enumerate(self.items):
            if prog.admits(th_n, 1e-12):
                th.value = th_n
                lp.solve()
                if lp.status == "optimal":
                    costs[k] = lp.value
        return float(costs[pick_cheapest(costs)])


def bench_horizon(horizon: int, partition_file: str | None, points_count: int, cvxpy_count: int,
                  seed: int, save_dir: Path | None) -> dict[str, object]:
    plant = DrivelineParams()
    config = design_config(horizon=horizon)
    problem = MpcProblem(plant, config)
    identity = problem.identity(SOLVER_VERSION)
    if partition_file:
        partition: Partition = load_partition(partition_file, expected_digest=str(identity["digest"]),
                                              expected_header=identity)
        built_here = False
    else:
        partition = build_partition(plant, config, progress=False)
        built_here = True
        if save_dir is not None:
            save_partition(save_dir / f"empc_n{horizon}.npz", partition)
    h = partition.header
    started = time.perf_counter()
    tree = TreeLocator(partition, warm_start=False, problem=problem)
    tree_seconds = time.perf_counter() - started
    tree_warm = TreeLocator(partition, warm_start=True, problem=problem)
    cold = ValueLocator(partition, warm_start=False)
    warm = ValueLocator(partition, warm_start=True)
    box, traj = parameter_points(problem, points_count, seed)
    daqp, highs = OnlineSolver(problem, backend="daqp"), OnlineSolver(problem, backend="highs")
    every = np.vstack([box, traj])
    moves = [tree.first_move(theta)[0] for theta in every]
    misses = sum(u is None for u in moves)
    pairs = [(tree.locate(theta), cold.locate(theta)) for theta in every]
    other_region = sum(a.region != b.region for a, b in pairs)
    disagreements = sum((a.region >= 0) != (b.region >= 0) or abs(a.cost - b.cost) > 1e-9 * (1.0 + abs(b.cost))
                        for a, b in pairs if a.region >= 0 or b.region >= 0)
    worst = max((float(np.max(np.abs(u - daqp.solve(t).u))) for u, t in zip(moves, every) if u is not None),
                default=float("nan"))
    lookup = timed(tree.first_move, box, repeat=3)
    lookup_numpy = timed(cold.first_move, box, repeat=3)
    online_daqp = timed(daqp.solve, box, repeat=3)
    online_highs = timed(highs.solve, box)
    # In time order along launches, every solver warm-started from the previous sample.
    tree_warm.reset()
    lookup_traj = timed(tree_warm.first_move, traj)
    warm.reset()
    lookup_numpy_traj = timed(warm.first_move, traj)
    daqp_traj = timed(OnlineSolver(problem, backend="daqp").solve, traj)
    highs_traj = timed(OnlineSolver(problem, backend="highs").solve, traj)
    result: dict[str, object] = {
        "horizon": horizon,
        "build": build_figures(h, built_here),
        "value_pieces": cold.npieces,
        "tree": {"nodes": tree.nodes, "leaves": tree.leaves, "build_seconds": round(tree_seconds, 2),
                 "regions_per_leaf_median": float(np.median(tree.leaf_regions)),
                 "regions_per_leaf_max": int(tree.leaf_regions.max()),
                 "leaf_entries": int(tree.leaf_regions.sum()),
                 "memory_MiB": round((tree._floats.nbytes + tree._ints.nbytes) / 2**20, 1),
                 "feasible_set_halfspaces_per_sequence": tree.domain_rows.tolist()},
        "tree_vs_full_search_cost_disagreements": int(disagreements),
        "tree_vs_full_search_other_region_on_a_face": int(other_region),
        "points": {"box_uniform": int(len(box)), "launch_samples_in_order": int(len(traj))},
        "points_outside_every_region": int(misses),
        "max_abs_u_difference_explicit_vs_daqp_Nm": worst,
        "box_points": {"lookup": stats(lookup), "lookup_numpy_full_search": stats(lookup_numpy),
                       "online_daqp_direct": stats(online_daqp),
                       "online_highs_direct": stats(online_highs)},
        "launch_points": {"lookup_warm_started": stats(lookup_traj),
                          "lookup_numpy_warm_started": stats(lookup_numpy_traj),
                          "online_daqp_direct": stats(daqp_traj),
                          "online_highs_direct": stats(highs_traj)},
    }
    ratios = {"box_daqp_over_lookup": float(np.median(online_daqp) / np.median(lookup)),
              "box_highs_over_lookup": float(np.median(online_highs) / np.median(lookup)),
              "launch_daqp_over_lookup": float(np.median(daqp_traj) / np.median(lookup_traj)),
              "launch_highs_over_lookup": float(np.median(highs_traj) / np.median(lookup_traj)),
              "box_numpy_over_lookup": float(np.median(lookup_numpy) / np.median(lookup))}
    if cvxpy_count > 0:
        cv = CvxpyLp(problem)
        sub = box[:: max(1, len(box) // cvxpy_count)][:cvxpy_count]
        cv.solve(sub[0])            # compile once, outside the timing
        cvx = timed(cv.solve, sub)
        result["box_points"]["online_cvxpy"] = stats(cvx)  # type: ignore[index]
        sampled = lookup[:: max(1, len(box) // cvxpy_count)][:cvxpy_count]
        ratios["box_cvxpy_over_lookup"] = float(np.median(cvx) / np.median(sampled))
    result["ratios_of_medians"] = {k: round(v, 1) for k, v in ratios.items()}
    return result


def build_figures(h: dict, built_here: bool) -> dict[str, object]:
    """The build's figures from a partition header."""
    return {"finished": True,
            "seconds": h["build_seconds"], "regions": h["regions"], "distinct_first_move_laws": h["distinct_laws"],
            "mode_sequences": h["mode_sequences"], "halfspaces": h["halfspaces"],
            "load_average_at_build_start": h["build_load_average"], "workers": h.get("build_jobs"),
            "built_in_this_run": built_here, "built_at_unix": h["built_at_unix"], "sequences": h["sequences"]}


def finished_build(horizon: int, partition_file: str) -> dict[str, object]:
    """Figures of a build that finished outside this run, from its partition file (checked against the problem)."""
    identity = MpcProblem(DrivelineParams(), design_config(horizon=horizon)).identity(SOLVER_VERSION)
    partition = load_partition(partition_file, expected_digest=str(identity["digest"]), expected_header=identity)
    return {"horizon": horizon, "build": {**build_figures(partition.header, False), "file": partition_file}}


def unfinished_build(horizon: int, log_file: str) -> dict[str, object]:
    """Figures of a build still running (or stopped): its completed sequences and last region count.

    ``log_file`` is the standard error of ``clutch_ros build-empc`` (progress bars and one line per
    finished mode sequence).
    """
    text = Path(log_file).read_text(errors="replace").replace("\r", "\n")
    done = [{"sequence": int(m.group(1)), "modes": m.group(2), "regions": int(m.group(3)), "seconds": float(m.group(4))}
            for m in re.finditer(r"sequence (\d+) (\[[^\]]*\]): (\d+) regions in ([\d.]+) s", text)]
    progress = re.findall(r"(?:critical )?regions: (\d+)reg \[(\d+):(\d+)(?::(\d+))?", text)
    last = progress[-1] if progress else None
    elapsed = None
    if last is not None:
        parts = [int(x) for x in last[1:] if x]
        elapsed = parts[0] * 60 + parts[1] if len(parts) == 2 else parts[0] * 3600 + parts[1] * 60 + parts[2]
    return {"horizon": horizon, "build": {"finished": False, "sequences_finished": done,
                                          "regions_found_so_far": int(last[0]) if last else None,
                                          "elapsed_seconds_so_far": elapsed, "log": log_file}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="*", default=[2, 3, 4])
    parser.add_argument("--partition", action="append", default=[], metavar="N=FILE",
                        help="use a partition built earlier for horizon N")
    parser.add_argument("--unfinished", action="append", default=[], metavar="N=LOG",
                        help="report the progress of a build of horizon N that has not finished, from its log")
    parser.add_argument("--build-only", action="append", default=[], metavar="N=FILE",
                        help="report the build of horizon N from its partition file, without timing lookups")
    parser.add_argument("--points", type=int, default=1000, help="box points, and as many launch samples")
    parser.add_argument("--cvxpy-points", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--save-dir", default="", help="keep partitions built in this run here")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "empc.json"))
    args = parser.parse_args(argv)
    os.environ["CLUTCH_ROS_CACHE_DIR"] = ""    # time the locator's build, never a cached copy
    files = {}
    for item in args.partition:
        n, _, path = item.partition("=")
        files[int(n)] = path
    save_dir = Path(args.save_dir) if args.save_dir else None
    if save_dir is not None:
        save_dir.mkdir(parents=True, exist_ok=True)
    started = time.time()
    report: dict[str, object] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_average_at_start": [round(x, 2) for x in os.getloadavg()]},
        "started_unix": int(started),
        "horizons": [],
    }
    for n in args.horizons:
        print(f"horizon {n} ...", file=sys.stderr, flush=True)
        entry = bench_horizon(n, files.get(n), args.points, args.cvxpy_points, args.seed, save_dir)
        report["horizons"].append(entry)  # type: ignore[union-attr]
        print(json.dumps(entry, indent=2), file=sys.stderr, flush=True)
    for item in args.build_only:
        n, _, path = item.partition("=")
        report["horizons"].append(finished_build(int(n), path))  # type: ignore[union-attr]
    for item in args.unfinished:
        n, _, log = item.partition("=")
        report["horizons"].append(unfinished_build(int(n), log))  # type: ignore[union-attr]
    report["machine"]["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]  # type: ignore[index]
    report["wall_seconds"] = round(time.time() - started, 1)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
