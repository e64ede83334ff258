"""The launch MPC solved online: one convex program per admissible mode sequence, cheapest wins.

Two back ends, both called directly (no modelling layer in the loop):

* ``daqp``: the regularised program of :class:`~clutch_ros.mpc.problem.SequenceProgram`
  (a strictly convex QP), the same program the explicit solution stores, so
  both give the same input to solver precision. Warm-started from the active
  set of the previous call of the same sequence.
* ``highs``: the plain LP of the infinity-norm or 1-norm cost (no regularisation) through
  highspy, with the model kept between calls so that the dual simplex restarts
  from the previous basis. Its optimal value equals the explicit one; its
  minimiser may differ where the LP has several. Optionally with input blocks
  (:func:`block_matrix`): the input is held over each block, cost and
  constraints stay at every predicted step (the blocked problem; the long-horizon
  default of :class:`~clutch_ros.control.empc.OnlineMpcController`).

Three searches over the mode sequences:

* ``all``: every admissible sequence is solved and the cheapest wins (the
  exact hybrid optimum; the explicit solution stores the same choice).
* ``bound`` (highs only): exact as well. Each sequence's program changes with
  the parameter only in its bounds, so the last dual solution of a sequence
  bounds its value from below at any parameter (weak duality), and the last
  Farkas ray of an infeasible one proves it infeasible again while the ray's
  certificate stays positive. The sequence of the previous lock step, shifted
  by one sample, is solved first, then the others in the order of their lower
  bounds, until no bound is below the best value found (within
  :data:`TIE_TOLERANCE`, so ties go to the lower index as in ``all``).
* ``local``: a heuristic for long horizons. The sequences that can occur are
  "slip for ``k`` steps, then stick" (``k = 0 .. N``). The search starts at the
  lock step ``k`` of the previous solution, shifted by the one sample that has
  passed, solves it and its two neighbours, and walks towards the cheaper
  neighbour until neither improves; the all-slip sequence is always solved as
  well, and every admissible sequence when the walk finds none feasible. It
  finds the global optimum when the cost is unimodal in ``k``, which it is not
  everywhere: at N = 50 with the default blocks, started from a stale lock step
  it stopped at the all-slip sequence 3.8 % above the optimum (test_mpc_blocks).
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc.problem import NU, MpcProblem, SequenceProgram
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


def block_matrix(N: int, blocks: tuple[int, ...] | None) -> NDArray[np.float64]:
    """The ``2 N x 2 len(blocks)`` map from the blocked inputs to ``u_0 .. u_{N-1}`` (each block's input held).

    ``None`` is no blocking (the identity).
    """
    if blocks is None:
        return np.eye(NU * N)
    if any(b < 1 for b in blocks) or sum(blocks) != N:
        raise ValueError(f"input blocks {blocks!r} must be positive lengths summing to the horizon {N}")
    M = np.zeros((NU * N, NU * len(blocks)))
    k = 0
    for b, length in enumerate(blocks):
        for _ in range(length):
            M[NU * k:NU * (k + 1), NU * b:NU * (b + 1)] = np.eye(NU)
            k += 1
    return M


_PIVOT = 1e-12
"""Coefficients below this are structural zeros of the (blocked) constraint rows."""


class _HighsSequence:
    """The LP of one sequence in highspy, kept between calls (the dual simplex restarts from the last basis).

    With input blocks the inputs are replaced by one input per block (``u = M v``,
    :func:`block_matrix`); the other variables stay. Rows with one structural
    non-zero become column bounds, rows with none parameter-only checks; the
    column bounds implied by the move limits (block ``b`` lies within ``b + 1``
    moves of the previous input) are added, which leaves the feasible set as it
    is. The last dual solution gives a lower bound on the optimal value at any
    parameter (weak duality: the rows and columns do not depend on it, only
    their bounds do), :meth:`lower_bound`.
    """

    def __init__(self, prog: SequenceProgram, problem: MpcProblem, blocks: tuple[int, ...] | None = None) -> None:
        import highspy

        if np.any(prog.cost_quadratic):
            raise ValueError("the highs back end solves the norm (LP) costs only; use daqp for cost 'quadratic'")
        self.prog = prog
        N, nz = problem.N, prog.nz
        Mu = block_matrix(N, blocks)
        nb = Mu.shape[1] // NU
        M = np.zeros((nz, Mu.shape[1] + nz - NU * N))
        M[:NU * N, :Mu.shape[1]] = Mu
        M[NU * N:, Mu.shape[1]:] = np.eye(nz - NU * N)
        self.M = M
        G = prog.G @ M
        G[np.abs(G) < _PIVOT] = 0.0
        nnz = np.count_nonzero(G, axis=1)
        self.check_rows = np.flatnonzero(nnz == 0)
        single = np.flatnonzero(nnz == 1)
        self.lp_rows = np.flatnonzero(nnz > 1)
        col = np.argmax(G[single] != 0, axis=1)
        g = G[single, col]
        self.upper_rows, self.upper_cols, self.upper_gain = single[g > 0], col[g > 0], g[g > 0]
        self.lower_rows, self.lower_cols, self.lower_gain = single[g < 0], col[g < 0], g[g < 0]
        self.A = G[self.lp_rows]
        n = M.shape[1]
        self.n, self.m = n, self.lp_rows.size
        self.c = prog.cost_linear[:nz] @ M
        # Implied bounds on the blocked inputs: input limits, and b + 1 moves from the previous input (a parameter).
        cfg = problem.config
        self.nu_cols = NU * nb
        reach = np.repeat(np.arange(1, nb + 1, dtype=float), NU)
        self.u_lo = np.tile(np.asarray(cfg.input_min, dtype=float), nb)
        self.u_hi = np.tile(np.asarray(cfg.input_max, dtype=float), nb)
        self.move_lo = reach * np.tile(cfg.step_min, nb)
        self.move_hi = reach * np.tile(cfg.step_max, nb)
        self.prev_center = np.tile(problem.center[4:6], nb)
        self.prev_half = np.tile(problem.halfwidth[4:6], nb)
        self.base_lo = np.full(n, -np.inf)
        self.base_hi = np.full(n, np.inf)
        # The epigraph variables bound absolute values and the slacks are non-negative: both at least 0.
        self.base_lo[self.nu_cols:] = 0.0
        self.highs = _quiet_highs()
        self.highs.setOptionValue("output_flag", False)
        self.highs.setOptionValue("presolve", "off")
        # The serial dual simplex: the default choice may start parallel workers, which cost more than these
        # small LPs on a loaded two-core machine.
        self.highs.setOptionValue("simplex_strategy", 1)
        self.ok = highspy.HighsModelStatus.kOptimal
        self.infeasible = highspy.HighsModelStatus.kInfeasible
        inf = highspy.kHighsInf
        self.highs.addVars(n, np.full(n, -inf), np.full(n, inf))
        self.highs.changeColsCost(n, np.arange(n, dtype=np.int32), self.c)
        starts, index, value = [], [], []
        for i in range(self.m):
            nzs = np.flatnonzero(self.A[i])
            starts.append(len(index))
            index.extend(nzs.tolist())
            value.extend(self.A[i, nzs].tolist())
        self.highs.addRows(self.m, np.full(self.m, -inf), np.zeros(self.m), len(index),
                           np.asarray(starts, dtype=np.int32), np.asarray(index, dtype=np.int32),
                           np.asarray(value, dtype=float))
        self.rows = np.arange(self.m, dtype=np.int32)
        self.cols = np.arange(n, dtype=np.int32)
        self.row_lower = np.full(self.m, -inf)
        self.kinf = inf
        self.dual: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None   # (y, c - A'y)
        self.ray: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None    # (y, -A'y), a Farkas certificate

    def reset(self) -> None:
        self.highs.clearSolver()

    def bounds(self, th: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                       NDArray[np.float64]] | None:
        """Row upper bounds and column bounds at ``th``; ``None`` if a parameter-only row or a bound pair fails."""
        p = self.prog
        rhs = p.w + p.S @ th
        if self.check_rows.size and np.any(rhs[self.check_rows] < -1e-9):
            return None
        lo, hi = self.base_lo.copy(), self.base_hi.copy()
        u_prev = self.prev_center + self.prev_half * np.tile(th[4:6], self.nu_cols // NU)
        lo[:self.nu_cols] = np.maximum(self.u_lo, u_prev + self.move_lo)
        hi[:self.nu_cols] = np.minimum(self.u_hi, u_prev + self.move_hi)
        np.minimum.at(hi, self.upper_cols, rhs[self.upper_rows] / self.upper_gain)
        np.maximum.at(lo, self.lower_cols, rhs[self.lower_rows] / self.lower_gain)
        if np.any(lo > hi + 1e-9):
            return None
        hi = np.maximum(hi, lo)
        return rhs[self.lp_rows], lo, hi

    @staticmethod
    def _dual_value(y: NDArray[np.float64], d: NDArray[np.float64], bounds: tuple[NDArray[np.float64], ...]) -> float:
        """``y'rhs + sum_j min(d_j lo_j, d_j hi_j)``: Lagrangian bound of rows ``y <= 0`` and reduced costs ``d``."""
        rhs, lo, hi = bounds
        with np.errstate(invalid="ignore"):
            terms = np.where(d > 0, d * lo, d * hi)
        terms[np.abs(d) <= 1e-9] = 0.0
        if np.isnan(terms).any():
            return -np.inf
        return float(y @ rhs + terms.sum())

    def lower_bound(self, th: NDArray[np.float64], bounds: tuple[NDArray[np.float64], ...]) -> float:
        """A lower bound on this sequence's value at ``th``: ``inf`` where the last Farkas ray proves the program
        infeasible, else from the last dual solution (-inf if none)."""
        if self.ray is not None and self._dual_value(*self.ray, bounds) > 1e-7:
            return np.inf
        if self.dual is None:
            return -np.inf
        p = self.prog
        return self._dual_value(*self.dual, bounds) + float(p.cost_linear[p.nz:] @ th + p.cost_constant)

    def _store_ray(self, bounds: tuple[NDArray[np.float64], ...]) -> None:
        _, has_ray, ray = self.highs.getDualRay()
        if not has_ray:
            return
        ray = np.asarray(ray)
        for y in (np.minimum(ray, 0.0), np.minimum(-ray, 0.0)):
            scale = np.abs(y).max()
            if scale > 0:
                y = y / scale
                if self._dual_value(y, -(self.A.T @ y), bounds) > 1e-7:
                    self.ray = (y, -(self.A.T @ y))
                    return

    def solve(self, th: NDArray[np.float64],
              bounds: tuple[NDArray[np.float64], ...] | None = None) -> tuple[NDArray[np.float64] | None, float]:
        if bounds is None:
            bounds = self.bounds(th)
            if bounds is None:
                return None, np.inf
        rhs, lo, hi = bounds
        self.highs.changeRowsBounds(self.m, self.rows, self.row_lower, rhs)
        self.highs.changeColsBounds(self.n, self.cols, np.where(np.isfinite(lo), lo, -self.kinf),
                                    np.where(np.isfinite(hi), hi, self.kinf))
        self.highs.run()
        status = self.highs.getModelStatus()
        if status != self.ok:
            if status == self.infeasible:
                self._store_ray(bounds)
            return None, np.inf
        sol = self.highs.getSolution()
        v = np.asarray(sol.col_value)
        y = np.minimum(np.asarray(sol.row_dual), 0.0)
        self.dual = (y, self.c - self.A.T @ y)
        z = self.M @ v
        return z, self.prog.value(z, th)


SEARCHES = ("all", "local", "bound")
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
        ``"all"`` (every admissible sequence, the exact hybrid optimum), ``"bound"`` (exact, sequences
        pruned by their dual lower bounds; highs only) or ``"local"`` (a walk over the lock step from the
        previous solution's, a heuristic), module docstring.
    blocks:
        Input block lengths summing to the horizon (highs only), or ``None`` for one input per step.
    """

    def __init__(self, problem: MpcProblem, *, backend: str = "daqp", search: str = "all",
                 blocks: tuple[int, ...] | None = None) -> None:
        if backend not in ("daqp", "highs"):
            raise ValueError(f"unknown online back end {backend!r}; valid are daqp, highs")
        if search not in SEARCHES:
            raise ValueError(f"unknown sequence search {search!r}; valid are {', '.join(SEARCHES)}")
        if backend != "highs" and (blocks is not None or search == "bound"):
            raise ValueError("input blocks and the bound search need the highs back end")
        self.problem = problem
        self.backend = backend
        self.search = search
        self.blocks = None if blocks is None else tuple(int(b) for b in blocks)
        block_matrix(problem.N, self.blocks)
        self._solvers: list[_DaqpSequence] | list[_HighsSequence]
        if backend == "daqp":
            self._solvers = [_DaqpSequence(p) for p in problem.sequences]
        else:
            self._solvers = [_HighsSequence(p, problem, self.blocks) for p in problem.sequences]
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
        stuck = self._solvers[self._by_lock_step[0]].prog.admits(th, 1e-12) if 0 in self._by_lock_step else False
        start = N if self._previous_lock_step is None else min(max(self._previous_lock_step - 1, 0), N)
        # Step 0's mode admits either the all-stick sequence alone or every sequence that slips first.
        start = 0 if stuck else max(start, 1)
        here = evaluate(start)
        while True:
            below, above = evaluate(start - 1) if start > 0 else np.inf, evaluate(start + 1) if start < N else np.inf
            if below < here and below <= above:
                start, here = start - 1, below
            elif above < here:
                start, here = start + 1, above
            else:
                break
        if not np.isfinite(here):
            # The walk found no feasible sequence near its start: try every admissible one.
            for k in range(N + 1):
                evaluate(k)
        costs[np.isnan(costs)] = np.inf

    def _candidates_bound(self, th: NDArray[np.float64], costs: NDArray[np.float64],
                          zs: list[NDArray[np.float64] | None]) -> None:
        """Exact search: a sequence is solved only if its dual lower bound does not exceed the best value found."""
        solvers = [s for s in self._solvers if isinstance(s, _HighsSequence)]
        bounds: dict[int, tuple[NDArray[np.float64], ...]] = {}
        lower: dict[int, float] = {}
        for j, s in enumerate(solvers):
            if not s.prog.admits(th, 1e-12):
                continue
            b = s.bounds(th)
            if b is None:
                continue
            bounds[j] = b
            lower[j] = s.lower_bound(th, b)
        order = sorted(lower, key=lambda j: (lower[j], j))
        if self._previous_lock_step is not None:
            first = self._by_lock_step.get(max(self._previous_lock_step - 1, 0))
            if first in lower:
                order.remove(first)
                order.insert(0, first)
        best = np.inf
        for j in order:
            if lower[j] > best + TIE_TOLERANCE * (1.0 + abs(best)):
                continue
            zs[j], costs[j] = solvers[j].solve(th, bounds[j])
            self.solved_programs += 1
            best = min(best, costs[j])

    def solve_normalised(self, th: NDArray[np.float64]) -> OnlineSolution:
        """Solve at the normalised parameter ``th``."""
        n = len(self._solvers)
        costs = np.full(n, np.inf)
        zs: list[NDArray[np.float64] | None] = [None] * n
        if self.search == "local":
            self._candidates_local(th, costs, zs)
        elif self.search == "bound":
            self._candidates_bound(th, costs, zs)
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
