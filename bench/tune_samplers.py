"""Which Optuna sampler tunes ``pi`` better: TPE or CMA-ES, on the default tuning study.

    python bench/tune_samplers.py [--trials 30] [--seeds 0 1 2] [--out bench/results/tune_samplers.json]

Runs :func:`clutch_ros.analysis.tune.tune` for ``pi`` with each sampler and
seed (trial 0 is the shipped defaults in every run) and records the best
objective after every trial, so the samplers compare at equal budgets.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from clutch_ros.analysis.tune import TuneStudy, tune  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=30)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--samplers", nargs="+", default=["tpe", "cmaes"])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "tune_samplers.json")
    args = parser.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    study = TuneStudy()
    runs = []
    for sampler in args.samplers:
        for seed in args.seeds:
            started = time.process_time()
            result = tune("pi", study, trials=args.trials, seed=seed, sampler=sampler)
            best_so_far = np.minimum.accumulate(result["history"]).tolist()
            runs.append({"sampler": sampler, "seed": seed, "default_objective": result["default_objective"],
                         "best_objective": result["best_objective"], "best_trial": result["best_trial"],
                         "best_so_far": best_so_far, "cpu_s": time.process_time() - started})
            print(f"{sampler} seed {seed}: {result['default_objective']:.4f} -> {result['best_objective']:.4f} "
                  f"(trial {result['best_trial']})", file=sys.stderr)
    summary = {}
    for sampler in args.samplers:
        best = [r["best_objective"] for r in runs if r["sampler"] == sampler]
        at_half = [r["best_so_far"][args.trials // 2 - 1] for r in runs if r["sampler"] == sampler]
        summary[sampler] = {"mean_best": float(np.mean(best)), "worst_best": float(np.max(best)),
                            "mean_best_at_half_budget": float(np.mean(at_half))}
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    document = {"controller": "pi", "study": study.name, "trials": args.trials, "seeds": args.seeds,
                "commit": commit, "measured_at": datetime.datetime.now(datetime.timezone.utc).isoformat(
                    timespec="seconds"), "summary": summary, "runs": runs}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
