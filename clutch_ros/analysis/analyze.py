"""``clutch_ros analyze BAG...``: launch metrics (docs/metrics.md) and figures from recorded bags.

One bag prints a metrics table (or, with ``--json``, one JSON object); several
bags print side by side (or a JSON list). A bag with ``/driveline/estimate``
adds the estimation errors of :func:`~clutch_ros.analysis.sensing.estimation_errors`.
``--plot out.png`` writes the launch figure, and with several bags one figure per bag (``out_<bag>.png``) plus an
overlay comparison at ``out.png``. ``--csv`` writes the metrics, one row per
bag; ``--samples-csv`` the aligned samples of each bag.

A bag that cannot be evaluated (missing, empty, corrupt, cut short, or
without a topic the metrics need) is reported in one line naming the problem,
and the exit code is 1.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from clutch_ros.bag import ANALYSIS_TOPICS, BagError, BagReader, load_trace
from clutch_ros.core.trace import RunTrace

__all__ = ["main", "analyze_bag", "load_trace_or_exit", "AnalysisError"]


class AnalysisError(Exception):
    """A bag cannot be analysed; the message names the bag and the problem."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros analyze", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+", type=Path, help="bag directories or .mcap files")
    parser.add_argument("--json", action="store_true", help="print JSON (an object for one bag, else a list)")
    parser.add_argument("--plot", type=Path, metavar="OUT.png", help="write the launch figure(s)")
    parser.add_argument("--csv", type=Path, metavar="OUT.csv", help="write the metrics, one row per bag")
    parser.add_argument("--samples-csv", type=Path, metavar="OUT.csv",
                        help="write the aligned samples (OUT_<bag>.csv for several bags)")
    parser.add_argument("--lock-band", type=float, metavar="RAD_S",
                        help="stick band on |w_e - w_c| in rad/s (default: the recorded controller's)")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="analyse what a bag cut short still holds instead of refusing it")
    return parser


def _label(path: Path) -> str:
    return path.stem if path.suffix == ".mcap" else path.name


def read_trace(path: Path, *, allow_truncated: bool = False, lock_band: float | None = None) -> RunTrace:
    """The trace of one bag, or :class:`AnalysisError` with a one-line reason."""
    try:
        reader = BagReader(path)
        if reader.truncated and not allow_truncated:
            raise AnalysisError(f"{path}: bag is truncated: {reader.problem}; rerun with --allow-truncated "
                                f"to analyse the {reader.message_count} messages it still holds")
        if reader.message_count == 0:
            raise AnalysisError(f"{path}: bag holds no messages")
        return load_trace(reader, require=ANALYSIS_TOPICS, lock_band=lock_band)
    except BagError as exc:
        raise AnalysisError(f"{path}: {exc}") from None


def analyze_bag(path: Path, *, allow_truncated: bool = False,
                lock_band: float | None = None) -> tuple[RunTrace, dict[str, Any]]:
    """Trace and launch metrics (docs/metrics.md) of one bag."""
    from clutch_ros.analysis.metrics import MetricsError, launch_metrics

    trace = read_trace(path, allow_truncated=allow_truncated, lock_band=lock_band)
    from clutch_ros.analysis.sensing import estimation_errors

    try:
        metrics = launch_metrics(trace)
    except MetricsError as exc:
        raise AnalysisError(f"{path}: cannot evaluate the launch: {exc}") from None
    # with an estimate in the bag: the estimation error per state, over the launch, in slip and after lock-up
    metrics.update(estimation_errors(trace, metrics["lockup_time_s"]))
    return trace, metrics


def load_trace_or_exit(path: str | Path) -> RunTrace | None:
    """The trace of a bag, or None after printing why it cannot be read (for the launcher)."""
    try:
        return read_trace(Path(path), allow_truncated=False)
    except AnalysisError as exc:
        print(f"clutch_ros: {exc}", file=sys.stderr)
        return None


def _plain(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _suffixed(path: Path, label: str) -> Path:
    return path.with_name(f"{path.stem}_{label}{path.suffix}")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    results: dict[str, tuple[Path, RunTrace, dict[str, Any]]] = {}
    failed = False
    for path in args.bags:
        label = _label(path)
        while label in results:
            label += "'"
        try:
            trace, metrics = analyze_bag(path, allow_truncated=args.allow_truncated, lock_band=args.lock_band)
        except AnalysisError as exc:
            print(f"clutch_ros analyze: {exc}", file=sys.stderr)
            failed = True
            continue
        from clutch_ros.analysis.metrics import foreign_warning

        if foreign_warning(trace):
            print(f"clutch_ros analyze: {path}: {foreign_warning(trace)}", file=sys.stderr)
        if trace.metadata.get("truncated"):
            print(f"clutch_ros analyze: {path}: analysing a truncated bag ({trace.metadata['problem']})",
                  file=sys.stderr)
        results[label] = (path, trace, metrics)

    if results:
        _report(args, results)
    return 1 if failed or not results else 0


def _report(args: argparse.Namespace, results: dict[str, tuple[Path, RunTrace, dict[str, Any]]]) -> None:
    from clutch_ros.analysis.metrics import format_metrics_table

    if args.json:
        objects = [{"bag": str(path), **{k: _plain(v) for k, v in metrics.items()}}
                   for path, _, metrics in results.values()]
        print(json.dumps(objects[0] if len(objects) == 1 and len(args.bags) == 1 else objects, indent=2))
    else:
        print(format_metrics_table({label: metrics for label, (_, _, metrics) in results.items()}))

    if args.csv:
        keys: list[str] = []
        for _, _, metrics in results.values():
            keys += [k for k in metrics if k not in keys]
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with args.csv.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["bag", *keys])
            for path, _, metrics in results.values():
                writer.writerow([str(path), *("" if metrics.get(k) is None else metrics[k] for k in keys)])
        print(f"metrics: {args.csv}", file=sys.stderr)

    if args.samples_csv:
        for label, (_, trace, _) in results.items():
            out = args.samples_csv if len(results) == 1 else _suffixed(args.samples_csv, label)
            out.parent.mkdir(parents=True, exist_ok=True)
            trace.to_pandas().to_csv(out)
            print(f"samples: {out}", file=sys.stderr)

    if args.plot:
        from clutch_ros.analysis.plots import comparison_figure, launch_figure

        if len(results) == 1:
            label, (_, trace, _) = next(iter(results.items()))
            launch_figure(trace, args.plot, title=label)
            print(f"figure: {args.plot}", file=sys.stderr)
        else:
            for label, (_, trace, _) in results.items():
                out = _suffixed(args.plot, label)
                launch_figure(trace, out, title=label)
                print(f"figure: {out}", file=sys.stderr)
            comparison_figure({label: trace for label, (_, trace, _) in results.items()}, args.plot,
                              title="comparison")
            print(f"figure: {args.plot}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
