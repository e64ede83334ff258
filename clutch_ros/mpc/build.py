"""Offline build of the explicit MPC: explore every mode sequence, collect the regions into a :class:`Partition`."""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from ..params import DrivelineParams
from .locate import SearchTree, build_search_tree
from .mpqp import CriticalRegion, explore_sequence
from .partition import SOLVER_VERSION, Partition
from .problem import PARAMETER_NAMES, EmpcConfig, MpcProblem

__all__ = ["build_partition", "assemble_partition"]


def build_partition(plant: DrivelineParams, config: EmpcConfig, *, progress: bool = True,
                    samples: int = 20000, rounds: int = 40, seed: int = 0,
                    log: Callable[[str], None] | None = None) -> Partition:
    """Solve the launch MPC of ``config`` for ``plant`` explicitly.

    One mpQP per realisable mode sequence (:func:`~clutch_ros.mpc.mpqp.explore_sequence`);
    overlaps between sequences stay in the partition and are resolved online
    by the smallest region cost. ``progress`` shows tqdm bars over sequences
    and regions.
    """
    from tqdm import tqdm

    problem = MpcProblem(plant, config)
    start = time.perf_counter()
    load_before = os.getloadavg()
    regions: list[CriticalRegion] = []
    per_sequence = []
    with tqdm(total=len(problem.sequences), desc=f"N={config.horizon} mode sequences", unit="seq",
              disable=not progress, dynamic_ncols=True) as bar_seq, \
            tqdm(desc="critical regions", unit="reg", disable=not progress, dynamic_ncols=True) as bar_reg:
        for index, prog in enumerate(problem.sequences):
            t0 = time.perf_counter()
            completion: dict[str, float] = {}
            found = explore_sequence(prog, index, samples=samples, rounds=rounds, seed=seed, tick=bar_reg.update,
                                     report=completion)
            regions.extend(found)
            per_sequence.append({"modes": [("slip", "stick")[m] for m in prog.modes], "regions": len(found),
                                 "seconds": round(time.perf_counter() - t0, 3), **completion})
            bar_seq.update(1)
            if log is not None:
                log(f"sequence {index} {per_sequence[-1]['modes']}: {len(found)} regions "
                    f"in {per_sequence[-1]['seconds']:.1f} s")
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
        "python": platform.python_version(),
        "built_at_unix": int(time.time()),
    }
    return assemble_partition(problem, regions, tree, header)


def assemble_partition(problem: MpcProblem, regions: list[CriticalRegion], tree: SearchTree | None,
                       header: dict[str, object]) -> Partition:
    """Pack ``regions`` of ``problem`` into the arrays of a :class:`Partition`."""
    n = len(regions)
    if n == 0:
        raise ValueError("no critical region was found; the parameter box admits no feasible point")
    sizes = np.array([r.A.shape[0] for r in regions], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    law = np.stack([np.hstack([r.Z[:2], r.z0[:2, None]]) for r in regions])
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
