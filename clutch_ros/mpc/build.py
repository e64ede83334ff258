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
from numpy.typing import NDArray

from clutch_ros.core.distributed import run_map
from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc.locate import build_search_tree
from clutch_ros.mpc.mpqp import CriticalRegion, explore_sequence
from clutch_ros.mpc.partition import SOLVER_VERSION, Partition, SearchTree
from clutch_ros.mpc.problem import NTHETA, NU, PARAMETER_NAMES, EmpcConfig, MpcProblem, SequenceProgram

__all__ = ["build_partition", "assemble_partition"]


def build_partition(plant: DrivelineParams, config: EmpcConfig, *, progress: bool = True,
                    samples: int = 20000, rounds: int = 40, seed: int = 0, jobs: int = 0,
                    log: Callable[[str], None] | None = None, scheduler: str | None = None) -> Partition:
    """Solve the launch MPC of ``config`` for ``plant`` explicitly.

    One mpQP per realisable mode sequence (:func:`~clutch_ros.mpc.mpqp.explore_sequence`);
    overlaps between sequences stay in the partition and are resolved online
    by the smallest region cost. ``progress`` shows tqdm bars over sequences
    and regions. The sequences are independent and seeded apart, so ``jobs``
    worker processes (0: one per CPU, 1: none) explore them side by side, the
    largest first, and the partition is the same for any ``jobs``. With
    ``scheduler`` (a Dask scheduler address) the sequences are explored on that
    cluster's workers instead (:func:`clutch_ros.core.distributed.run_map`),
    the same partition again; ``jobs`` is then ignored.
    """
    from tqdm import tqdm

    problem = MpcProblem(plant, config)
    start = time.perf_counter()
    load_before = os.getloadavg()
    count = len(problem.sequences)
    jobs = 0 if scheduler is not None else min(jobs if jobs > 0 else (os.cpu_count() or 1), count)
    found: list[_Pieces | None] = [None] * count
    per_sequence: list[dict[str, object]] = [{} for _ in range(count)]
    with tqdm(total=count, desc=f"N={config.horizon} mode sequences", unit="seq",
              disable=not progress, dynamic_ncols=True) as bar_seq, \
            tqdm(desc="critical regions", unit="reg", disable=not progress, dynamic_ncols=True) as bar_reg:

        def finished(index: int, pieces: _Pieces, completion: dict[str, float], seconds: float) -> None:
            found[index] = pieces
            per_sequence[index] = {"modes": [("slip", "stick")[m] for m in problem.sequences[index].modes],
                                   "regions": pieces.count, "seconds": round(seconds, 3), **completion}
            bar_seq.update(1)
            if log is not None:
                log(f"sequence {index} {per_sequence[index]['modes']}: {pieces.count} regions in {seconds:.1f} s")

        if scheduler is not None:
            _explore_on_cluster(problem, scheduler, samples, rounds, seed, bar_reg, finished)
        elif jobs <= 1:
            for index, prog in enumerate(problem.sequences):
                finished(index, *_explore(prog, index, samples, rounds, seed, problem.quadratic, bar_reg.update))
        else:
            _explore_in_parallel(problem, jobs, samples, rounds, seed, bar_reg, finished)
    pieces = _Pieces.joined([part for part in found if part is not None])
    region_seconds = time.perf_counter() - start
    tree = None
    if problem.quadratic:
        assert pieces.points is not None and pieces.point_offsets is not None
        points = np.split(pieces.points, pieces.point_offsets[1:-1])
        with tqdm(desc="search tree leaves", unit="leaf", disable=not progress, leave=True, dynamic_ncols=True) as bar:
            tree = build_search_tree(pieces.A, pieces.b, pieces.offsets, points, pieces.lower, pieces.upper,
                                     seed=seed, tick=bar.update)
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
        **({"build_scheduler": scheduler} if scheduler is not None else {}),
        "python": platform.python_version(),
        "built_at_unix": int(time.time()),
    }
    return assemble_partition(problem, pieces, tree, header)


def _explore(prog: SequenceProgram, index: int, samples: int, rounds: int, seed: int, quadratic: bool,
             tick: Callable[[int], object] | None) -> tuple[_Pieces, dict[str, float], float]:
    t0 = time.perf_counter()
    completion: dict[str, float] = {}
    regions = explore_sequence(prog, index, samples=samples, rounds=rounds, seed=seed, tick=tick, report=completion)
    return _Pieces.of(regions, quadratic), completion, time.perf_counter() - t0


@dataclasses.dataclass
class _Pieces:
    """What the partition keeps of a list of regions (:func:`assemble_partition`), in a few flat arrays.

    Region ``r`` is rows ``offsets[r]:offsets[r + 1]`` of ``A th <= b``, with the
    first move ``law[r]`` (columns ``[th | 1]``), the value's linear and constant
    terms, its sequence and bounding box. The value's quadratic term and the
    facet points (rows ``point_offsets[r]:point_offsets[r + 1]`` of ``points``)
    only for the quadratic cost, which needs them. A worker sends these arrays
    back instead of one object per region, which would take longer to pickle
    than some sequences take to explore.
    """

    offsets: NDArray[np.int64]
    A: NDArray[np.float64]
    b: NDArray[np.float64]
    law: NDArray[np.float64]
    cost_linear: NDArray[np.float64]
    cost_constant: NDArray[np.float64]
    sequence: NDArray[np.int32]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    cost_quadratic: NDArray[np.float64] | None = None
    points: NDArray[np.float64] | None = None
    point_offsets: NDArray[np.int64] | None = None

    @property
    def count(self) -> int:
        return int(self.offsets.shape[0] - 1)

    @classmethod
    def of(cls, regions: list[CriticalRegion], quadratic: bool) -> _Pieces:
        d = NTHETA
        if not regions:
            return cls(offsets=np.zeros(1, dtype=np.int64), A=np.zeros((0, d)), b=np.zeros(0),
                       law=np.zeros((0, NU, d + 1)), cost_linear=np.zeros((0, d)), cost_constant=np.zeros(0),
                       sequence=np.zeros(0, dtype=np.int32), lower=np.zeros((0, d)), upper=np.zeros((0, d)),
                       cost_quadratic=np.zeros((0, d, d)) if quadratic else None,
                       points=np.zeros((0, d)) if quadratic else None,
                       point_offsets=np.zeros(1, dtype=np.int64) if quadratic else None)
        return cls(
            offsets=_offsets([r.A.shape[0] for r in regions]),
            A=np.vstack([r.A for r in regions]),
            b=np.concatenate([r.b for r in regions]),
            law=np.stack([np.hstack([r.Z[:NU], r.z0[:NU, None]]) for r in regions]),
            cost_linear=np.stack([r.c for r in regions]),
            cost_constant=np.array([r.c0 for r in regions]),
            sequence=np.array([r.sequence for r in regions], dtype=np.int32),
            lower=np.stack([r.lower for r in regions]),
            upper=np.stack([r.upper for r in regions]),
            cost_quadratic=np.stack([r.Cq for r in regions]) if quadratic else None,
            points=np.vstack([r.points for r in regions]) if quadratic else None,
            point_offsets=_offsets([r.points.shape[0] for r in regions]) if quadratic else None,
        )

    @classmethod
    def joined(cls, parts: list[_Pieces]) -> _Pieces:
        """The regions of ``parts``, in order."""
        def cat(name: str) -> NDArray | None:
            arrays = [getattr(part, name) for part in parts]
            return None if arrays[0] is None else np.concatenate(arrays)

        def shifted(name: str) -> NDArray[np.int64] | None:
            if getattr(parts[0], name) is None:
                return None
            return _offsets(np.concatenate([np.diff(getattr(part, name)) for part in parts]))

        return cls(offsets=shifted("offsets"), A=cat("A"), b=cat("b"), law=cat("law"), cost_linear=cat("cost_linear"),
                   cost_constant=cat("cost_constant"), sequence=cat("sequence"), lower=cat("lower"),
                   upper=cat("upper"), cost_quadratic=cat("cost_quadratic"), points=cat("points"),
                   point_offsets=shifted("point_offsets"))


def _offsets(sizes: list[int] | NDArray[np.int64]) -> NDArray[np.int64]:
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


_counter: Any = None


def _tick(n: int) -> None:
    with _counter.get_lock():
        _counter.value += n


def _worker(counter: Any) -> None:
    global _counter
    _counter = counter


def _explore_counted(prog: SequenceProgram, index: int, samples: int, rounds: int, seed: int,
                     quadratic: bool) -> tuple[_Pieces, dict[str, float], float]:
    return _explore(prog, index, samples, rounds, seed, quadratic, _tick)


def _explore_in_parallel(problem: MpcProblem, jobs: int, samples: int, rounds: int, seed: int, bar: Any,
                         finished: Callable[[int, _Pieces, dict[str, float], float], None]) -> None:
    """Explore the sequences in ``jobs`` processes; a shared counter feeds the region bar.

    Leaving early (an error, Ctrl-C) terminates the workers.
    """
    context = multiprocessing.get_context("spawn")
    counter = context.Value("q", 0)
    order = _largest_first(problem)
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


def _largest_first(problem: MpcProblem) -> list[int]:
    """Sequence indices, the longest to explore first: more steps in slip keep more constraints apart."""
    return sorted(range(len(problem.sequences)), key=lambda k: -sum(m == 0 for m in problem.sequences[k].modes))


def _explore_task(task: tuple[SequenceProgram, int, int, int, int, bool]) -> tuple[_Pieces, dict[str, float], float]:
    prog, index, samples, rounds, seed, quadratic = task
    return _explore(prog, index, samples, rounds, seed, quadratic, None)


def _explore_on_cluster(problem: MpcProblem, scheduler: str, samples: int, rounds: int, seed: int, bar: Any,
                        finished: Callable[[int, _Pieces, dict[str, float], float], None]) -> None:
    """Explore the sequences on the Dask cluster of ``scheduler``, the largest first; the region bar moves
    as each sequence comes back."""
    order = _largest_first(problem)
    tasks = [(problem.sequences[k], k, samples, rounds, seed, problem.quadratic) for k in order]

    def done(position: int, result: tuple[_Pieces, dict[str, float], float]) -> None:
        bar.update(result[0].count)
        finished(order[position], *result)

    run_map(_explore_task, tasks, scheduler=scheduler, on_result=done, name="build-empc")


def assemble_partition(problem: MpcProblem, pieces: _Pieces, tree: SearchTree | None,
                       header: dict[str, object]) -> Partition:
    """Pack the regions ``pieces`` of ``problem`` into a :class:`Partition`."""
    n = pieces.count
    if n == 0:
        raise ValueError("no critical region was found; the parameter box admits no feasible point")
    partition = Partition(
        center=problem.center.copy(),
        halfwidth=problem.halfwidth.copy(),
        offsets=pieces.offsets,
        A=pieces.A,
        b=pieces.b,
        law=pieces.law,
        cost_linear=pieces.cost_linear,
        cost_constant=pieces.cost_constant,
        sequence=pieces.sequence,
        lower=pieces.lower,
        upper=pieces.upper,
        modes=np.array([p.modes for p in problem.sequences], dtype=np.int32),
        header=dict(header),
        tree=tree,
        cost_quadratic=pieces.cost_quadratic if problem.quadratic else None,
    )
    header = dict(header)
    header["regions"] = n
    header["distinct_laws"] = partition.distinct_laws()
    header["mode_sequences"] = len(problem.sequences)
    header["halfspaces"] = int(pieces.offsets[-1])
    return dataclasses.replace(partition, header=header)
