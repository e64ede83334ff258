"""Offline build of the explicit MPC: explore every mode sequence, collect the regions into a :class:`Partition`."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..params import DrivelineParams
from .locate import SearchTree, build_search_tree
from .mpqp import CriticalRegion, explore_sequence
from .partition import SOLVER_VERSION, Partition
from .problem import NU, PARAMETER_NAMES, EmpcConfig, MpcProblem, SequenceProgram

__all__ = ["build_partition", "assemble_partition"]


def build_partition(plant: DrivelineParams, config: EmpcConfig, *, progress: bool = True,
                    samples: int = 20000, rounds: int = 40, seed: int = 0, jobs: int = 0,
                    log: Callable[[str], None] | None = None) -> Partition:
    """Solve the launch MPC of ``config`` for ``plant`` explicitly.

    One mpQP per realisable mode sequence (:func:`~clutch_ros.mpc.mpqp.explore_sequence`);
    overlaps between sequences stay in the partition and are resolved online
    by the smallest region cost. ``progress`` shows tqdm bars over sequences
    and regions. The sequences are independent and seeded apart, so ``jobs``
    worker processes (0: one per CPU, 1: none) explore them side by side, the
    largest first, and the partition is the same for any ``jobs``.
    """
    from tqdm import tqdm

    problem = MpcProblem(plant, config)
    start = time.perf_counter()
    load_before = os.getloadavg()
    count = len(problem.sequences)
    jobs = min(jobs if jobs > 0 else (os.cpu_count() or 1), count)
    found: list[list[CriticalRegion]] = [[] for _ in range(count)]
    per_sequence: list[dict[str, object]] = [{} for _ in range(count)]
    with tqdm(total=count, desc=f"N={config.horizon} mode sequences", unit="seq",
              disable=not progress, dynamic_ncols=True) as bar_seq, \
            tqdm(desc="critical regions", unit="reg", disable=not progress, dynamic_ncols=True) as bar_reg:

        def finished(index: int, regions: list[CriticalRegion], completion: dict[str, float], seconds: float) -> None:
            found[index] = regions
            per_sequence[index] = {"modes": [("slip", "stick")[m] for m in problem.sequences[index].modes],
                                   "regions": len(regions), "seconds": round(seconds, 3), **completion}
            bar_seq.update(1)
            if log is not None:
                log(f"sequence {index} {per_sequence[index]['modes']}: {len(regions)} regions in {seconds:.1f} s")

        if jobs <= 1:
            for index, prog in enumerate(problem.sequences):
                finished(index, *_explore(prog, index, samples, rounds, seed, problem.quadratic, bar_reg.update))
        else:
            _explore_in_parallel(problem, jobs, samples, rounds, seed, bar_reg, finished)
    regions = [r for part in found for r in part]
    region_seconds = time.perf_counter() - start
    tree = None
    if problem.quadratic:
        with tqdm(desc="search tree leaves", unit="leaf", disable=not progress, leave=True, dynamic_ncols=True) as bar:
            tree = build_search_tree(np.vstack([r.A for r in regions]), np.concatenate([r.b for r in regions]),
                                     np.concatenate([[0], np.cumsum([r.A.shape[0] for r in regions])]).astype(np.int64),
                                     [r.points for r in regions], np.stack([r.lower for r in regions]),
                                     np.stack([r.upper for r in regions]), seed=seed, tick=bar.update)
    seconds = time.perf_counter() - start
    header = {
        **problem.identity(SOLVER_VERSION),
        "parameter_names": list(PARAMETER_NAMES),
        "horizon": config.horizon,
        "cost": config.cost,
        "sequences": per_sequence,
        "build_seconds": round(seconds, 3),
        "completion_samples": samples,
        "region_seconds": round(region_seconds, 3),
        "build_load_average": [round(x, 2) for x in load_before],
        "build_host_cpus": os.cpu_count(),
        "build_jobs": jobs,
        "python": platform.python_version(),
        "built_at_unix": int(time.time()),
    }
    return assemble_partition(problem, regions, tree, header)


def _explore(prog: SequenceProgram, index: int, samples: int, rounds: int, seed: int, quadratic: bool,
             tick: Callable[[int], object] | None) -> tuple[list[CriticalRegion], dict[str, float], float]:
    t0 = time.perf_counter()
    completion: dict[str, float] = {}
    regions = explore_sequence(prog, index, samples=samples, rounds=rounds, seed=seed, tick=tick, report=completion)
    return [_kept(r, quadratic) for r in regions], completion, time.perf_counter() - t0


def _kept(region: CriticalRegion, quadratic: bool) -> CriticalRegion:
    """What the partition keeps of ``region`` (:func:`assemble_partition`), so that a worker sends back less.

    The first move of the optimiser; the value's quadratic term and the facet
    points only for the quadratic cost, which needs them.
    """
    return dataclasses.replace(region, Z=region.Z[:NU].copy(), z0=region.z0[:NU].copy(),
                               Cq=region.Cq if quadratic else np.zeros((0, 0)),
                               points=region.points if quadratic else region.points[:1].copy(),
                               neighbours=[], faces=[], backs=[])


_counter: Any = None


def _tick(n: int) -> None:
    with _counter.get_lock():
        _counter.value += n


def _worker(counter: Any) -> None:
    global _counter
    _counter = counter


def _explore_counted(prog: SequenceProgram, index: int, samples: int, rounds: int, seed: int,
                     quadratic: bool) -> tuple[list[CriticalRegion], dict[str, float], float]:
    return _explore(prog, index, samples, rounds, seed, quadratic, _tick)


def _explore_in_parallel(problem: MpcProblem, jobs: int, samples: int, rounds: int, seed: int, bar: Any,
                         finished: Callable[[int, list[CriticalRegion], dict[str, float], float], None]) -> None:
    """Explore the sequences in ``jobs`` processes; a shared counter feeds the region bar.

    Leaving early (an error, Ctrl-C) terminates the workers.
    """
    context = multiprocessing.get_context("spawn")
    counter = context.Value("q", 0)
    # The longest first: more steps in slip keep more constraints apart, and more regions.
    order = sorted(range(len(problem.sequences)), key=lambda k: -sum(m == 0 for m in problem.sequences[k].modes))
    with context.Pool(jobs, initializer=_worker, initargs=(counter,)) as pool:
        pending = {k: pool.apply_async(_explore_counted, (problem.sequences[k], k, samples, rounds, seed,
                                                            problem.quadratic)) for k in order}
        shown = 0
        while pending:
            time.sleep(0.2)
            bar.update(counter.value - shown)
            shown = counter.value
            for k in [k for k, result in pending.items() if result.ready()]:
                finished(k, *pending.pop(k).get())


def assemble_partition(problem: MpcProblem, regions: list[CriticalRegion], tree: SearchTree | None,
                       header: dict[str, object]) -> Partition:
    """Pack ``regions`` of ``problem`` into the arrays of a :class:`Partition`."""
    n = len(regions)
    if n == 0:
        raise ValueError("no critical region was found; the parameter box admits no feasible point")
    sizes = np.array([r.A.shape[0] for r in regions], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    law = np.stack([np.hstack([r.Z[:NU], r.z0[:NU, None]]) for r in regions])
    quadratic = problem.quadratic
    partition = Partition(
        center=problem.center.copy(),
        halfwidth=problem.halfwidth.copy(),
        offsets=offsets,
        A=np.vstack([r.A for r in regions]),
        b=np.concatenate([r.b for r in regions]),
        law=law,
        cost_linear=np.stack([r.c for r in regions]),
        cost_constant=np.array([r.c0 for r in regions]),
        sequence=np.array([r.sequence for r in regions], dtype=np.int32),
        lower=np.stack([r.lower for r in regions]),
        upper=np.stack([r.upper for r in regions]),
        modes=np.array([p.modes for p in problem.sequences], dtype=np.int32),
        header=dict(header),
        tree=tree,
        cost_quadratic=np.stack([r.Cq for r in regions]) if quadratic else None,
    )
    header = dict(header)
    header["regions"] = n
    header["distinct_laws"] = partition.distinct_laws()
    header["mode_sequences"] = len(problem.sequences)
    header["halfspaces"] = int(offsets[-1])
    return dataclasses.replace(partition, header=header)
