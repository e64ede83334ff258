"""Figures, ``REPORT.md`` and ``metrics.json`` of the paper rerun, and ``clutch_ros paper``."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from clutch_ros import __version__
from clutch_ros.analysis.metrics import EXTRA_KEYS, METRIC_KEYS
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.provenance import git_revision
from clutch_ros.core.trace import RunTrace
from clutch_ros.experiments.paper.claims import Evidence, evaluate_claims
from clutch_ros.experiments.paper.plan import (
    CONTINUOUS_STEP,
    DISTURBANCE_MU,
    DISTURBANCE_TORQUE,
    EXPERIMENTS,
    FULL,
    LOW_MU,
    QUICK,
    PaperError,
    Run,
    RunResult,
    execute,
    plan_runs,
    spectral_radii,
)


# ---------------------------------------------------------------------------- figures
def _span(trace: RunTrace, duration: float) -> RunTrace:
    stop = int(np.searchsorted(trace.time, duration + 1e-9, side="right"))
    return trace.slice(0, stop)


def _compact_png(path: Path) -> None:
    """Rewrite a PNG with a 256-colour palette (line plots lose nothing visible; about a third of the size)."""
    from PIL import Image

    with Image.open(path) as image:
        palette = image.convert("RGB").quantize(colors=256)
    palette.save(path, optimize=True)


def write_figures(out: Path, plan: Mapping[str, list[Run]], results: Mapping[str, RunResult],
                  selected: Sequence[str]) -> dict[str, list[Path]]:
    """Launch figures and comparison overlays of the selected experiments: ``experiment -> paths written``."""
    from clutch_ros.analysis.plots import comparison_figure, launch_figure

    figures: dict[str, list[Path]] = {}
    written: list[Path] = []  # the figures of the experiment being drawn (rebound per experiment)

    def single(key: str, title: str) -> None:
        result = results.get(key)
        if result is not None and result.ok:
            path = out / f"{key}.png"
            launch_figure(result.trace, path, title=title)  # type: ignore[arg-type]
            _compact_png(path)
            written.append(path)

    def overlay(name: str, keys: Sequence[str], title: str, duration: float | None = None) -> None:
        traces = {}
        for key in keys:
            result = results.get(key)
            if result is not None and result.ok:
                trace = result.trace
                traces[result.run.label] = _span(trace, duration) if duration else trace  # type: ignore[arg-type]
        if len(traces) >= 2:
            path = out / f"{name}.png"
            comparison_figure(traces, path, title=title)
            _compact_png(path)
            written.append(path)

    for experiment in selected:
        if experiment == "stability":
            continue
        written = figures.setdefault(experiment, [])
        runs = plan[experiment]
        if experiment == "fig4":
            for run in runs:
                single(run.key, f"Fig. 4 rerun: {run.label}, mu {run.mu:g}")
            overlay("fig4_comparison", [r.key for r in runs], "Fig. 4 rerun: launch MPC horizons")
        elif experiment in ("fig5", "fig6"):
            mu = runs[0].mu
            for run in runs:
                single(run.key, f"Fig. {experiment[-1]} rerun: {run.label}")
            overlay(f"{experiment}_comparison", [runs[0].key, runs[3].key, runs[1].key],
                    f"Fig. {experiment[-1]} rerun, mu {mu:g}: synthesized 100 Hz PWLQ vs published gains "
                    "(continuous)", duration=runs[0].duration)
        elif experiment == "fig8":
            single(runs[0].key, f"Fig. 8 rerun: {runs[0].label}")
            overlay("fig8_comparison", [r.key for r in runs], "Fig. 8 rerun: PI vs PWLQ, mu 0.2",
                    duration=runs[0].duration)
        elif experiment == "low_mu":
            for run in runs:
                single(run.key, f"mu {run.mu:g} below nominal: {run.label}")
            overlay("low_mu_comparison", [r.key for r in runs], f"mu {LOW_MU:g}: pwlq vs pwlq_integral")
        elif experiment == "disturbance":
            step = f"{DISTURBANCE_TORQUE:g}"
            for key in (f"dist_empc_plus{step}", f"dist_empc_minus{step}"):
                result = results.get(key)
                if result is not None:
                    single(key, f"mu {DISTURBANCE_MU:g}, {result.run.label}")
            overlay("disturbance_comparison", [r.key for r in runs if r.controller != "pwlq"],
                    f"mu {DISTURBANCE_MU:g}, engine torque steps of +/-{step} Nm: launch MPC")
            overlay("disturbance_pwlq", [r.key for r in runs if r.controller == "pwlq"],
                    f"mu {DISTURBANCE_MU:g}, engine torque steps of +/-{step} Nm: pwlq")
    return figures


# ---------------------------------------------------------------------------- report
def _machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    return (f"{platform.node()}: {platform.system()} {platform.release()}, {model}, {os.cpu_count()} CPUs "
            f"(load average at the start {load}), Python {platform.python_version()}, NumPy {np.__version__}")


def _cell(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


def metrics_table(keys: Sequence[str], results: Mapping[str, RunResult]) -> str:
    """A markdown table: one row per metric (docs/metrics.md keys, then the extras), one column per run."""
    shown = [k for k in keys if k in results and results[k].ok]
    lines = ["| metric | " + " | ".join(shown) + " |", "|---|" + "---:|" * len(shown)]
    for name in (*METRIC_KEYS, *EXTRA_KEYS):
        cells = [_cell(results[k].metrics[name]) for k in shown]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out: Path, *, plan: Mapping[str, list[Run]], results: Mapping[str, RunResult],
                 evidence: Sequence[Evidence], figures: Mapping[str, Sequence[Path]], selected: Sequence[str],
                 extra: Mapping[str, Any], quick: bool, started: datetime.datetime, wall_s: float) -> Path:
    """Write ``REPORT.md`` and ``metrics.json`` into ``out``; returns the report path."""
    p = DrivelineParams()
    loop_hz = 1.0 / p.sample_time
    lines = [
        "# The paper's experiments, rerun on clutch_ros",
        "",
        "Generated by `clutch_ros paper" + (" --quick" if quick else "") + "`; every number below is computed by "
        "that run.",
        "",
        f"- date: {started.strftime('%Y-%m-%d %H:%M:%S')} UTC ({wall_s:.1f} s wall-clock)",
        f"- machine: {_machine()}",
        f"- package: clutch_ros {__version__}, git {git_revision() or 'unknown (not a git checkout)'}",
        f"- experiments: {', '.join(selected)}" + (" (quick: shortened runs)" if quick else ""),
        "",
        f"The {loop_hz:g} Hz runs are headless (`clutch_ros.analysis.sim.simulate`): the same plant, reference, "
        "supervisor and controller objects as the ROS nodes, in the loop order of a lock-step run, whose traces "
        "equal these to 1e-9 (test/test_end_to_end.py). The plant is the reduced driveline (the extended one where "
        f"a run says so) with the clutch actuator ({p.clutch_actuator_tau * 1e3:g} ms lag, {p.clutch_rate_max:g} "
        f"Nm/s) and the engine lag ({p.engine_tau:g} s); the controller sees the nominal friction coefficient "
        f"{p.clutch_mu_nominal:g} whatever the plant's is. The continuous-time reference runs the published PWLQ "
        f"gains without sampling (RK4 at {1.0 / CONTINUOUS_STEP:g} Hz, the law evaluated inside every stage, ideal "
        "clutch actuator): the paper's own setting.",
        "",
        "## Claims",
        "",
        "Each verdict follows from the measured numbers by the rule given with it.",
        "",
        "| claim | verdict |",
        "|---|---|",
        *(f"| {item.claim_id} | {item.verdict} |" for item in evidence),
        "",
    ]
    for item in evidence:
        lines.append(f"- **[{item.claim_id}]** {item.claim}")
        lines.append(f"  - verdict: **{item.verdict}** (rule: {item.rule})")
        lines.append(f"  - evidence: {item.evidence}")
    lines += ["", "## Runs and metrics", ""]
    for experiment in selected:
        if experiment == "stability":
            continue
        runs = plan[experiment]
        lines += [f"### {experiment}", ""]
        for run in runs:
            result = results[run.key]
            status = f"{result.wall_s:.1f} s wall" if result.ok else result.error
            figure = out / f"{run.key}.png"
            shown = f", figure [{figure.name}]({figure.name})" if figure in figures.get(experiment, ()) else ""
            lines.append(f"- `{run.key}`: {run.label} - {run.describe()} ({status}){shown}")
        overlays = [p.name for p in figures.get(experiment, ()) if p.stem not in {r.key for r in runs}]
        lines += ["", metrics_table([r.key for r in runs], results), ""]
        lines += [f"![{name}]({name})" for name in overlays]
        lines += [""] if overlays else []
    stability = extra.get("stability")
    if stability is not None:
        lines += ["### stability", "", "| loop | rate | spectral radius |", "|---|---:|---:|"]
        for rate, value in stability["paper_slip_radius"].items():
            lines.append(f"| published slip L_1, ZOH | {rate} Hz | {_cell(value)} |")
        for rate, value in stability["paper_stick_radius"].items():
            lines.append(f"| published stick L_2, ZOH | {rate} Hz | {_cell(value)} |")
        lines.append(f"| synthesized slip | {stability['ours_rate_hz']} Hz | {_cell(stability['ours_slip_radius'])} |")
        lines.append(f"| synthesized stick | {stability['ours_rate_hz']} Hz "
                     f"| {_cell(stability['ours_stick_radius'])} |")
        poles = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in stability["paper_slip_poles"])
        lines += ["", f"Continuous-time poles of the published slip loop (rad/s): {poles}", ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")

    def jsonable(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(k): jsonable(v) for k, v in value.items()}
        if isinstance(value, np.ndarray):
            return [[float(z.real), float(z.imag)] for z in value] if np.iscomplexobj(value) else value.tolist()
        return value

    document = {
        "generated": started.isoformat(), "version": __version__, "quick": quick, "experiments": list(selected),
        "runs": {key: {"description": r.run.describe(), "metrics": r.metrics, "error": r.error}
                 for key, r in results.items()},
        "claims": [dataclasses.asdict(e) for e in evidence],
        "stability": jsonable(dict(stability)) if stability is not None else None,
    }
    (out / "metrics.json").write_text(json.dumps(document, indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------- command line
def parse_selection(text: str | None) -> list[str]:
    """Experiment names from ``--only`` (comma separated), in report order; all when ``None``."""
    if text is None:
        return list(EXPERIMENTS)
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in EXPERIMENTS]
    if unknown or not names:
        raise PaperError(f"--only {text!r}: unknown experiment {', '.join(map(repr, unknown)) or '(none given)'}; "
                         f"experiments are {', '.join(EXPERIMENTS)}")
    return [name for name in EXPERIMENTS if name in names]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros paper",
                                     description="Rerun the paper's experiments: figures, metrics and REPORT.md.")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--quick", action="store_true", help="shortened runs (about 1 s of launch each)")
    parser.add_argument("--only", help=f"comma-separated experiments out of {','.join(EXPERIMENTS)}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``clutch_ros paper --out DIR [--quick] [--only fig5,fig8]``."""
    args = _parser().parse_args(argv)
    try:
        selected = parse_selection(args.only)
    except PaperError as exc:
        print(f"clutch_ros paper: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"clutch_ros paper: cannot create {str(out)!r}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    started = datetime.datetime.now(datetime.timezone.utc)
    clock = time.perf_counter()
    plan = plan_runs(quick=args.quick)
    results: dict[str, RunResult] = {}
    for experiment in selected:
        for run in plan[experiment]:
            if run.key in results:
                continue
            result = execute(run)
            results[run.key] = result
            state = f"{result.wall_s:.1f} s" if result.ok else result.error
            print(f"paper: {run.key}: {state}", flush=True)
    extra: dict[str, Any] = {"launch_s": (QUICK if args.quick else FULL).launch}
    if "stability" in selected:
        extra["stability"] = spectral_radii()
    evidence = evaluate_claims(results, extra)
    figures = write_figures(out, plan, results, selected)
    count = sum(len(paths) for paths in figures.values())
    report = write_report(out, plan=plan, results=results, evidence=evidence, figures=figures, selected=selected,
                          extra=extra, quick=args.quick, started=started, wall_s=time.perf_counter() - clock)
    for item in evidence:
        print(f"paper: [{item.claim_id}] {item.verdict}")
    print(f"paper: {count} figures and {report}")
    return 0
