"""The launch MPC solved online: one convex program per admissible mode sequence, cheapest wins.

Two back ends, both called directly (no modelling layer in the loop):

* ``daqp``: the regularised program of :class:`~clutch_ros.mpc.problem.SequenceProgram`
  (a strictly convex QP), the same program the explicit solution stores, so
  both give the same input to solver precision. Warm-started from the active
  set of the previous call of the same sequence.
* ``highs``: the plain LP of the infinity-norm cost (no regularisation) through
  highspy, with the model kept between calls so that the simplex restarts
  from the previous basis. Its optimal value equals the explicit one; its
  minimiser may differ where the LP has several.

Two searches over the mode sequences:

* ``all``: every admissible sequence is solved and the cheapest wins (the
  exact hybrid optimum; the explicit solution stores the same choice).
* ``local``: for long horizons. The sequences that can occur are "slip for
  ``k`` steps, then stick" (``k = 0 .. N``). The search starts at the lock
  step ``k`` of the previous solution, shifted by the one sample that has
  passed, solves it and its two neighbours, and walks towards the cheaper
  neighbour until neither improves; the all-slip sequence is always solved as
  well. It solves 4 programs in the typical step instead of ``N + 1``; it
  finds the global optimum whenever the cost is unimodal in ``k``
  (docs/mpc_design.md compares both at N = 20).
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc.problem import MpcProblem, SequenceProgram
from clutch_ros.plant.pwa import SLIP

__all__ = ["DAQP_TOLERANCE", "OnlineSolution", "OnlineSolver", "SEARCHES", "TIE_TOLERANCE", "pick_cheapest"]

DAQP_TOLERANCE = 1e-10
"""Primal and dual feasibility tolerance of the DAQP solves."""

TIE_TOLERANCE = 1e-9
"""Relative tolerance under which two sequence costs count as equal; the lower sequence index wins."""

_INF = 1e30


@dataclasses.dataclass(frozen=True)
class OnlineSolution:
    """Result of one online solve at a parameter point.

    ``u`` the first move (Nm), ``z`` the full minimiser of the chosen sequence,
    ``sequence`` its index in ``problem.sequences`` (-1 if none was feasible),
    ``cost`` its comparison value, ``costs`` that of every sequence (inf where
    not admissible or infeasible).
    """

    u: NDArray[np.float64]
    z: NDArray[np.float64]
    sequence: int
    cost: float
    costs: NDArray[np.float64]

    @property
    def feasible(self) -> bool:
        return self.sequence >= 0


def pick_cheapest(costs: NDArray[np.float64]) -> int:
    """Index of the smallest cost; costs within :data:`TIE_TOLERANCE` go to the lower index (-1 if none is finite)."""
    finite = np.isfinite(costs)
    if not finite.any():
        return -1
    best = float(np.min(costs[finite]))
    tol = TIE_TOLERANCE * (1.0 + abs(best))
    return int(np.flatnonzero(finite & (costs <= best + tol))[0])


class _DaqpSequence:
    def __init__(self, prog: SequenceProgram) -> None:
        import functools

        import daqp

        # DAQP's default feasibility tolerances (1e-6 on the unit-norm rows) let the optimum drift by up to
        # 5e-3 Nm in the first move where the 1-norm's epigraph rows are nearly parallel; these match the
        # explicit solution to about 1e-9 Nm.
        self._solve = functools.partial(daqp.solve, primal_tol=DAQP_TOLERANCE, dual_tol=DAQP_TOLERANCE)
        self.prog = prog
        self.H = np.ascontiguousarray(prog.H)
        self.G = np.ascontiguousarray(prog.G)
        self.lower = np.full(prog.G.shape[0], -_INF)
        self.sense = np.zeros(prog.G.shape[0], dtype=np.int32)

    def reset(self) -> None:
        self.sense[:] = 0

    def solve(self, th: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, float]:
        p = self.prog
        f = p.f + p.F @ th
        upper = p.w + p.S @ th
        x, _, flag, info = self._solve(self.H, f, self.G, upper, self.lower, self.sense)
        if flag < 1:
            self.sense[:] = 0
            return None, np.inf
        self.sense[:] = (np.abs(info["lam"]) > 0).astype(np.int32)
        return x, p.value(x, th)


def _quiet_highs() -> Any:
    """A ``highspy.Highs`` object, its start-up banner (written to file descriptor 1) discarded."""
    import highspy

    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        return highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class _HighsSequence:
    def __init__(self, prog: SequenceProgram) -> None:
        import highspy

        if np.any(prog.cost_quadratic):
            raise ValueError("the highs back end solves the norm (LP) costs only; use daqp for cost 'quadratic'")
        self.prog = prog
        self.highs = _quiet_highs()
        self.highs.setOptionValue("output_flag", False)
        self.highs.setOptionValue("presolve", "off")
        self.ok = highspy.HighsModelStatus.kOptimal
        m, n = prog.G.shape
        inf = highspy.kHighsInf
        self.highs.addVars(n, np.full(n, -inf), np.full(n, inf))
        self.highs.changeColsCost(n, np.arange(n, dtype=np.int32), prog.cost_linear[:n])
        G = prog.G
        starts, index, value = [], [], []
        for i in range(m):
            nz = np.flatnonzero(G[i])
            starts.append(len(index))
            index.extend(nz.tolist())
            value.extend(G[i, nz].tolist())
        self.m = m
        self.highs.addRows(m, np.full(m, -inf), prog.w, len(index), np.asarray(starts, dtype=np.int32),
                           np.asarray(index, dtype=np.int32), np.asarray(value, dtype=float))
        self.rows = np.arange(m, dtype=np.int32)
        self.lower = np.full(m, -inf)

    def reset(self) -> None:
        self.highs.clearSolver()

    def solve(self, th: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, float]:
        p = self.prog
        upper = p.w + p.S @ th
        self.highs.changeRowsBounds(self.m, self.rows, self.lower, upper)
        self.highs.run()
        if self.highs.getModelStatus() != self.ok:
            return None, np.inf
        x = np.asarray(self.highs.getSolution().col_value)
        return x, p.value(x, th)


SEARCHES = ("all", "local")
"""Searches over the mode sequences (module docstring)."""


class OnlineSolver:
    """Solve the MPC of ``problem`` at a parameter point, over the admissible mode sequences.

    Parameters
    ----------
    problem:
        The problem (weights, constraints, sequences).
    backend:
        ``"daqp"`` (regularised QP, the explicit solution's program) or ``"highs"`` (plain LP).
    search:
        ``"all"`` (every admissible sequence, the exact hybrid optimum) or ``"local"``
        (a walk over the lock step from the previous solution's, module docstring).
    """

    def __init__(self, problem: MpcProblem, *, backend: str = "daqp", search: str = "all") -> None:
        if backend not in ("daqp", "highs"):
            raise ValueError(f"unknown online back end {backend!r}; valid are daqp, highs")
        if search not in SEARCHES:
            raise ValueError(f"unknown sequence search {search!r}; valid are {', '.join(SEARCHES)}")
        self.problem = problem
        self.backend = backend
        self.search = search
        cls = _DaqpSequence if backend == "daqp" else _HighsSequence
        self._solvers = [cls(p) for p in problem.sequences]
        # Lock step k (number of leading slip steps) of every sequence, and the sequence of each k.
        self._lock_step = [sum(1 for m in p.modes if m == SLIP) for p in problem.sequences]
        self._by_lock_step = {k: j for j, k in enumerate(self._lock_step)}
        self._previous_lock_step: int | None = None
        self.solved_programs = 0

    def reset(self) -> None:
        """Forget the warm starts (active sets, simplex bases) of previous calls."""
        for s in self._solvers:
            s.reset()
        self._previous_lock_step = None

    def _candidates_local(self, th: NDArray[np.float64], costs: NDArray[np.float64],
                          zs: list[NDArray[np.float64] | None]) -> None:
        N = self.problem.N

        def evaluate(k: int) -> float:
            j = self._by_lock_step.get(k)
            if j is None:
                return np.inf
            if zs[j] is None and np.isinf(costs[j]) and not np.isnan(costs[j]):
                s = self._solvers[j]
                if s.prog.admits(th, 1e-12):
                    zs[j], costs[j] = s.solve(th)
                    self.solved_programs += 1
                costs[j] = costs[j] if zs[j] is not None else np.nan   # nan: tried, not feasible
            value = costs[j]
            return np.inf if np.isnan(value) else float(value)

        evaluate(N)
        start = N if self._previous_lock_step is None else min(max(self._previous_lock_step - 1, 0), N)
        here = evaluate(start)
        while True:
            below, above = evaluate(start - 1) if start > 0 else np.inf, evaluate(start + 1) if start < N else np.inf
            if below < here and below <= above:
                start, here = start - 1, below
            elif above < here:
                start, here = start + 1, above
            else:
                break
        costs[np.isnan(costs)] = np.inf

    def solve_normalised(self, th: NDArray[np.float64]) -> OnlineSolution:
        """Solve at the normalised parameter ``th``."""
        n = len(self._solvers)
        costs = np.full(n, np.inf)
        zs: list[NDArray[np.float64] | None] = [None] * n
        if self.search == "local":
            self._candidates_local(th, costs, zs)
        else:
            for k, s in enumerate(self._solvers):
                if s.prog.admits(th, 1e-12):
                    zs[k], costs[k] = s.solve(th)
                    self.solved_programs += 1
        best = pick_cheapest(costs)
        self._previous_lock_step = self._lock_step[best] if best >= 0 else None
        if best < 0:
            nz = self.problem.nz
            return OnlineSolution(u=np.full(2, np.nan), z=np.full(nz, np.nan), sequence=-1, cost=np.inf, costs=costs)
        z = zs[best]
        assert z is not None
        return OnlineSolution(u=z[:2].copy(), z=z, sequence=best, cost=float(costs[best]), costs=costs)

    def solve(self, theta: NDArray[np.float64]) -> OnlineSolution:
        """Solve at the parameter ``theta`` (physical units, see ``PARAMETER_NAMES``)."""
        return self.solve_normalised(self.problem.normalize(theta))
