"""``clutch_ros build-empc``: build the explicit launch MPC partition offline.

Example::

    clutch_ros build-empc --config config/empc.yaml --out bags/empc_n3.npz --horizon 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from clutch_ros.control.empc import design_config
from clutch_ros.core.distributed import DistributedError
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.mpc import region_tree
from clutch_ros.mpc.build import build_partition
from clutch_ros.mpc.kernel import TreeLocator
from clutch_ros.mpc.partition import save_partition
from clutch_ros.mpc.problem import MpcProblem

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros build-empc", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="", help="MPC design file (ROS parameter YAML, section /** or empc_build); "
                                                     "default: the built-in design, equal to config/empc.yaml")
    parser.add_argument("--plant", default="", help="driveline parameter file (section /** or plant); default: Table 1")
    parser.add_argument("--out", required=True, help="partition file to write (.npz)")
    parser.add_argument("--horizon", type=int, default=None, help="override the horizon N of the config")
    parser.add_argument("--cost", choices=("inf", "quadratic"), default=None, help="override the stage cost")
    parser.add_argument("--samples", type=int, default=20000,
                        help="random points per completion round of each sequence")
    parser.add_argument("--rounds", type=int, default=40, help="at most this many completion rounds per sequence")
    parser.add_argument("--seed", type=int, default=0, help="seed of the completion sampling")
    parser.add_argument("--jobs", type=int, default=0,
                        help="worker processes exploring mode sequences side by side (0: one per CPU)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="explore the sequences on the Dask cluster of this scheduler, e.g. tcp://127.0.0.1:8786 "
                             "(extra 'cluster'; --jobs is then ignored)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--json", action="store_true", help="print the build summary as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    overrides = {k: v for k, v in (("horizon", args.horizon), ("cost", args.cost)) if v is not None}
    try:
        config = design_config(args.config, **overrides)
        plant = DrivelineParams.from_yaml(args.plant) if args.plant else DrivelineParams()
    except ParameterError as exc:
        print(f"clutch_ros build-empc: {exc}", file=sys.stderr)
        return 2
    try:
        partition = build_partition(plant, config, progress=not args.quiet, samples=args.samples, rounds=args.rounds,
                                    seed=args.seed, jobs=args.jobs, scheduler=args.scheduler,
                                    log=None if args.quiet else (lambda text: print(text, file=sys.stderr)))
    except DistributedError as exc:
        print(f"clutch_ros build-empc: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("clutch_ros build-empc: interrupted; no partition written", file=sys.stderr)
        return 130
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_partition(out, partition)
    h = partition.header
    locator_seconds = None
    if partition.cost_quadratic is None and region_tree.cache_dir() is not None:
        # The controller's point-location arrays, kept in the cache directory for its first start
        # (without a cache directory they would die with this process).
        started = time.perf_counter()
        TreeLocator(partition, problem=MpcProblem(plant, config))
        locator_seconds = round(time.perf_counter() - started, 2)
    summary = {
        "file": str(out), "bytes": out.stat().st_size, "horizon": h["horizon"], "cost": h["cost"],
        "regions": h["regions"], "distinct_laws": h["distinct_laws"], "mode_sequences": h["mode_sequences"],
        "halfspaces": h["halfspaces"], "build_seconds": h["build_seconds"], "region_seconds": h["region_seconds"],
        "load_average_at_start": h["build_load_average"], "digest": h["digest"],
        "locator_seconds": locator_seconds, "locator_cache": str(region_tree.cache_dir() or ""),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"N={summary['horizon']} ({summary['cost']} norm): {summary['regions']} regions, "
              f"{summary['distinct_laws']} distinct first-move laws, {summary['mode_sequences']} mode sequences, "
              f"built in {summary['build_seconds']:.1f} s (load average {summary['load_average_at_start'][0]:.2f}); "
              f"wrote {out} ({summary['bytes'] / 1e6:.2f} MB)")
        if locator_seconds is not None:
            print(f"point location built in {locator_seconds:.1f} s, kept in {summary['locator_cache']}")
    return 0
