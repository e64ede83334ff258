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
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc.problem import MpcProblem, SequenceProgram

__all__ = ["OnlineSolution", "OnlineSolver", "TIE_TOLERANCE", "pick_cheapest"]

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
        import daqp

        self._solve = daqp.solve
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


class _HighsSequence:
    def __init__(self, prog: SequenceProgram) -> None:
        import highspy

        if np.any(prog.cost_quadratic):
            raise ValueError("the highs back end solves the infinity-norm (LP) cost only; use daqp for cost 'quadratic'")
        self.prog = prog
        self.highs = highspy.Highs()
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


class OnlineSolver:
    """Solve the MPC of ``problem`` at a parameter point, over every admissible mode sequence.

    Parameters
    ----------
    problem:
        The problem (weights, constraints, sequences).
    backend:
        ``"daqp"`` (regularised QP, the explicit solution's program) or ``"highs"`` (plain LP).
    """

    def __init__(self, problem: MpcProblem, *, backend: str = "daqp") -> None:
        if backend not in ("daqp", "highs"):
            raise ValueError(f"unknown online back end {backend!r}; valid are daqp, highs")
        self.problem = problem
        self.backend = backend
        cls = _DaqpSequence if backend == "daqp" else _HighsSequence
        self._solvers = [cls(p) for p in problem.sequences]

    def reset(self) -> None:
        """Forget the warm starts (active sets, simplex bases) of previous calls."""
        for s in self._solvers:
            s.reset()

    def solve_normalised(self, th: NDArray[np.float64]) -> OnlineSolution:
        """Solve at the normalised parameter ``th``."""
        n = len(self._solvers)
        costs = np.full(n, np.inf)
        zs: list[NDArray[np.float64] | None] = [None] * n
        for k, s in enumerate(self._solvers):
            if s.prog.admits(th, 1e-12):
                zs[k], costs[k] = s.solve(th)
        best = pick_cheapest(costs)
        if best < 0:
            nz = self.problem.nz
            return OnlineSolution(u=np.full(2, np.nan), z=np.full(nz, np.nan), sequence=-1, cost=np.inf, costs=costs)
        z = zs[best]
        assert z is not None
        return OnlineSolution(u=z[:2].copy(), z=z, sequence=best, cost=float(costs[best]), costs=costs)

    def solve(self, theta: NDArray[np.float64]) -> OnlineSolution:
        """Solve at the parameter ``theta`` (physical units, see ``PARAMETER_NAMES``)."""
        return self.solve_normalised(self.problem.normalize(theta))
