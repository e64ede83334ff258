"""The strategies at their tuned optimum on the held-out scenarios: one comparison table.

    python bench/tuned.py [--study config/tuned/held_out.yaml] [--out bench/results/tuned.json]

Each strategy runs with its tuned configuration ``config/tuned/<strategy>.yaml``
(from ``clutch_ros tune``) where one is shipped, else with its shipped defaults,
and also with the defaults, on every scenario of the held-out study, through
:func:`clutch_ros.analysis.tune.evaluate` (the tuning objective, nominal design
model, the plant changed only). Prints a Markdown table and writes the JSON
result: per strategy the objective, the means of the metrics and every
scenario's metrics, and which scenarios stall or do not lock.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from clutch_ros.analysis.tune import (  # noqa: E402
    SPACES,
    Candidate,
    candidate_from_files,
    default_candidate,
    evaluate,
    load_study,
    objective,
)

STRATEGIES = ("pi", "pwlq", "pwlq_integral", "pwlq_paper", "empc", "mpc")


def summary(rows: list[dict[str, Any]], scenarios: list[str]) -> dict[str, Any]:
    def mean(key: str) -> float | None:
        values = [r[key] for r in rows if r[key] is not None]
        return float(np.mean(values)) if values else None

    return {
        "objective": objective(rows),
        "lockup_time_s": mean("lockup_time_s"), "dissipated_energy_kJ": mean("dissipated_energy_kJ"),
        "max_abs_jerk_mps3": mean("max_abs_jerk_mps3"), "post_lock_ts_p2p_Nm": mean("post_lock_ts_p2p_Nm"),
        "min_engine_rpm": min(r["min_engine_rpm"] for r in rows),
        "stalled": [s for s, r in zip(scenarios, rows) if r["stalled"]],
        "no_lockup": [s for s, r in zip(scenarios, rows) if r["lockup_time_s"] is None],
        "below_engine_floor": [s for s, r in zip(scenarios, rows) if (r["engine_floor_violation_s"] or 0) > 0],
        "scenarios": rows,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", type=Path, default=ROOT / "config" / "tuned" / "held_out.yaml")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "tuned.json")
    args = parser.parse_args()
    warnings.simplefilter("ignore", UserWarning)
    study = load_study(args.study)
    labels = [s.label() for s in study.scenarios]
    results: dict[str, Any] = {}
    for strategy in STRATEGIES:
        tuned_file = ROOT / "config" / "tuned" / f"{strategy}.yaml"
        default = summary(evaluate(default_candidate(strategy), study.scenarios, duration=study.duration), labels)
        entry: dict[str, Any] = {"tunable": strategy in SPACES, "defaults": default}
        if tuned_file.exists():
            candidate: Candidate = candidate_from_files(strategy, [tuned_file])
            entry["tuned_file"] = str(tuned_file.relative_to(ROOT))
            entry["tuned"] = summary(evaluate(candidate, study.scenarios, duration=study.duration), labels)
        results[strategy] = entry
        print(f"{strategy}: done", file=sys.stderr)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    document = {"study": study.name, "duration_s": study.duration, "scenarios": labels,
                "machine": platform.machine(), "commit": commit,
                "measured_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "strategies": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=1) + "\n")
    print(table(document))
    return 0


def table(document: dict[str, Any]) -> str:
    """The Markdown comparison table of a result document."""
    lines = ["| strategy | config | objective (defaults) | lock-up s | energy kJ | peak jerk m/s^3 | "
             "post-lock T_s p2p Nm | min engine rpm | stall / no lock / below floor |",
             "|---|---|---|---|---|---|---|---|---|"]
    for strategy, entry in document["strategies"].items():
        row = entry.get("tuned", entry["defaults"])
        config = entry.get("tuned_file", "defaults")
        counts = f"{len(row['stalled'])} / {len(row['no_lockup'])} / {len(row['below_engine_floor'])}"
        lines.append(f"| {strategy} | {config} | {row['objective']:.2f} ({entry['defaults']['objective']:.2f}) | "
                     f"{row['lockup_time_s']:.2f} | {row['dissipated_energy_kJ']:.1f} | "
                     f"{row['max_abs_jerk_mps3']:.1f} | {row['post_lock_ts_p2p_Nm']:.0f} | "
                     f"{row['min_engine_rpm']:.0f} | {counts} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
