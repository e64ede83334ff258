"""Multiparametric QP by exploration of critical regions: DAQP for the QPs, compiled LPs for the regions.

For one mode sequence the program (see :class:`~clutch_ros.mpc.problem.SequenceProgram`)

.. math::

    \\min_z \\tfrac12 z^T H z + (f + F\\theta)^T z \\quad \\text{s.t.} \\quad G z \\le w + S\\theta

is strictly convex, so its minimiser is a continuous piecewise-affine function
of ``theta``. On the critical region of an active set ``A`` the KKT conditions
give, with :math:`M = G_A H^{-1} G_A^T`,

.. math::

    \\lambda_A(\\theta) = -M^{-1}\\left(w_A + S_A\\theta + G_A H^{-1}(f + F\\theta)\\right),
    \\qquad z(\\theta) = -H^{-1}\\left(f + F\\theta + G_A^T\\lambda_A(\\theta)\\right),

and the region is ``{theta : lambda_A(theta) >= 0, G_I z(theta) <= w_I + S_I theta}``
inside the parameter box (its rows come from the compiled null-space solution
of :mod:`~clutch_ros.mpc.affine`). The exploration starts from feasible points, solves the
QP there (DAQP, one workspace per sequence) to get the optimal active set, builds its region, and steps across
every facet to a point just outside, where the next QP names the neighbour. The
facets, the region's Chebyshev ball and bounding box come from the compiled LPs
of :mod:`~clutch_ros.mpc.polytope` (DAQP solves the region again if one of them
fails): a row is a facet if the largest ball inside it has a radius, and is
dropped as redundant otherwise. Active sets already met are not built twice,
and a step needs no QP when its point lies well inside a region already built
across that facet: the one found there before, the one the region was entered
from, or one that has the same hyperplane reversed among its facets. A final
pass samples the box at random and restarts the exploration from any point
whose active set is new, until a pass finds none.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc import affine
from clutch_ros.mpc.lp import solve_lp
from clutch_ros.mpc.polytope import BLOCK, OK, distinct_rows, facet_probes, first_holding, region_facets
from clutch_ros.mpc.problem import NTHETA, SequenceProgram

__all__ = ["CriticalRegion", "explore_sequence", "chebyshev_ball"]

_INF = 1e30
_LAMBDA_TOL = 1e-9
_RADIUS_MIN = 1e-6
_FACET_MIN = 1e-7
_STEP = 1e-5
_JITTER = 1e-4
_RETRIES = 2
_INSIDE = 1e-7
_SEARCHED = 4096
_DISTINCT = 1e-9
_KEY_WEIGHTS = np.random.default_rng(20261215).integers(1, 2**62, NTHETA + 1) | 1


@dataclasses.dataclass(frozen=True)
class CriticalRegion:
    """One critical region ``A th <= b`` (normalised parameter) with its affine optimiser and value.

    ``Z th + z0`` is the optimiser; ``1/2 th' Cq th + c th + c0`` the sequence cost;
    ``center`` and ``radius`` the Chebyshev ball; ``lower``/``upper`` the bounding box;
    ``points`` the centre and the relative Chebyshev centres of the facets (points of the closed region;
    ``points[1 + k]`` lies on row ``k``); ``crossable[k]`` whether row ``k`` borders another region
    rather than the parameter box or the mode of step 0, and ``neighbours[k]`` the number of the
    region last found across it (before a QP there: of the region it was entered from, or -1);
    ``faces[k]`` and ``backs[k]`` its hyperplane, and the reversed one, rounded to 1e-6 and hashed as keys
    (0 if not crossable).
    """

    sequence: int
    active: tuple[int, ...]
    A: NDArray[np.float64]
    b: NDArray[np.float64]
    Z: NDArray[np.float64]
    z0: NDArray[np.float64]
    Cq: NDArray[np.float64]
    c: NDArray[np.float64]
    c0: float
    center: NDArray[np.float64]
    radius: float
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    points: NDArray[np.float64]
    crossable: NDArray[np.bool_]
    neighbours: list[int] = dataclasses.field(default_factory=list)
    faces: list[int] = dataclasses.field(default_factory=list)
    backs: list[int] = dataclasses.field(default_factory=list)


def chebyshev_ball(A: NDArray[np.float64], b: NDArray[np.float64], *,
                   on_row: int | None = None) -> tuple[NDArray[np.float64], float]:
    """Centre and radius of the largest ball in ``A th <= b`` (rows of unit norm).

    With ``on_row`` the ball lies in the hyperplane of that row (the facet's
    relative Chebyshev ball). The radius is capped at 2 (the box has half-width 1)
    and is negative for an empty set.
    """
    d = A.shape[1]
    if on_row is None:
        norms = np.linalg.norm(A, axis=1)
        rows, rhs, eq = A, b, None
    else:
        a = A[on_row]
        keep = np.arange(A.shape[0]) != on_row
        rows, rhs = A[keep], b[keep]
        projected = rows - np.outer(rows @ a, a) / (a @ a)
        norms = np.linalg.norm(projected, axis=1)
        eq = (np.concatenate([a, [0.0]]), float(b[on_row]))
    M = np.hstack([rows, norms[:, None]])
    M = np.vstack([M, np.concatenate([np.zeros(d), [1.0]])])
    rhs = np.concatenate([rhs, [2.0]])
    cost = np.zeros(d + 1)
    cost[-1] = -1.0
    x = solve_lp(cost, M, rhs, equality=eq)
    if x is None:
        return np.zeros(d), -1.0
    return x[:d], float(x[-1])


def _bounding_box(A: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    d = A.shape[1]
    lower, upper = np.full(d, -1.0), np.full(d, 1.0)
    for j in range(d):
        e = np.zeros(d)
        e[j] = 1.0
        lo = solve_lp(e, A, b)
        hi = solve_lp(-e, A, b)
        if lo is not None:
            lower[j] = lo[j]
        if hi is not None:
            upper[j] = hi[j]
    return lower, upper


def _facets(A: NDArray[np.float64], b: NDArray[np.float64], start: NDArray[np.float64] | None
            ) -> tuple[NDArray[np.float64], float, NDArray[np.float64], NDArray[np.float64], list[int],
                       NDArray[np.float64]] | None:
    """Chebyshev ball, bounding box, facet rows and points (centre, then each facet's centre) of ``A th <= b``.

    None if the region is thinner than :data:`_RADIUS_MIN`. The compiled LPs
    of :mod:`~clutch_ros.mpc.polytope` answer; if one of them fails, DAQP
    solves the whole region again (:func:`_facets_daqp`).
    """
    status, center, radius, lower, upper, radii, points = region_facets(
        A, b, np.zeros(A.shape[1]) if start is None else start)
    if status != OK:
        return _facets_daqp(A, b)
    if radius < _RADIUS_MIN:
        return None
    keep = np.flatnonzero(radii > _FACET_MIN).tolist()
    return center, float(radius), lower, upper, keep, np.vstack([center[None, :], points[keep]])


def _facets_daqp(A: NDArray[np.float64], b: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64], float, NDArray[np.float64], NDArray[np.float64], list[int],
                            NDArray[np.float64]] | None:
    """:func:`_facets` with one DAQP call per LP.

    The ball, the 14 ends of the box, and one relative ball per row the box cannot rule out.
    """
    center, radius = chebyshev_ball(A, b)
    if radius < _RADIUS_MIN:
        return None
    lower, upper = _bounding_box(A, b)
    box_c, box_h = 0.5 * (lower + upper), 0.5 * (upper - lower)
    reach = A @ box_c + np.abs(A) @ box_h
    keep, facet_points = [], [center]
    for j in range(A.shape[0]):
        if reach[j] < b[j] - 1e-9:
            continue
        fc, fr = chebyshev_ball(A, b, on_row=j)
        if fr <= _FACET_MIN:
            continue
        keep.append(j)
        facet_points.append(fc)
    return center, radius, lower, upper, keep, np.array(facet_points)


class _SequenceExplorer:
    """Critical regions of one :class:`SequenceProgram` over the box ``[-1, 1]^d``."""

    def __init__(self, prog: SequenceProgram, index: int) -> None:
        import daqp

        self.prog = prog
        self.index = index
        self.Hinv = np.linalg.inv(prog.H)
        self.grad = np.hstack([prog.F, prog.f[:, None]])  # the QP's linear term f + F th, columns [th | 1]
        d = NTHETA
        box_A = np.vstack([np.eye(d), -np.eye(d)])
        box_b = np.ones(2 * d)
        Tn = np.linalg.norm(prog.T, axis=1)
        self.fixed_A = np.vstack([box_A, prog.T / Tn[:, None]])
        self.fixed_b = np.concatenate([box_b, prog.t / Tn])
        self.bounds_A = np.vstack([box_A, prog.T])
        self.bounds_b = np.concatenate([box_b, prog.t])
        # One DAQP workspace for the sequence: H and G stay, each QP changes the linear term and the bounds.
        self._cold = np.zeros(prog.G.shape[0], dtype=np.int32)
        self._qp = daqp.Model()
        # Set up where every row holds at z = 0 (at th = 0 a row of G may be zero with a negative bound).
        flag, _ = self._qp.setup(prog.H, prog.f.copy(), prog.G, np.abs(prog.w) + 1.0, np.full(prog.G.shape[0], -_INF),
                                 self._cold)
        if flag < 0:
            raise RuntimeError(f"DAQP set-up of mode sequence {index} failed (exit flag {flag})")
        self.rhs = np.hstack([prog.S, prog.w[:, None]])  # the right-hand side w + S th of G z <= ..., columns [th | 1]
        self.seen: set[tuple[int, ...]] = set()
        self.built: dict[tuple[int, ...], int] = {}  # active set -> index in regions
        self.packed = _Packed(d)
        self.rng = np.random.default_rng(index)
        self.regions: list[CriticalRegion] = []

    def admits(self, th: NDArray[np.float64]) -> bool:
        """Whether ``th`` is in the box and in the mode of step 0 of the sequence."""
        return bool(np.all(self.bounds_A @ th <= self.bounds_b))

    def solve(self, th: NDArray[np.float64]) -> tuple[NDArray[np.float64], int, NDArray[np.float64]]:
        """DAQP's minimiser, exit flag and multipliers at ``th``, from a cold start (no constraint marked active)."""
        point = np.append(th, 1.0)
        self._qp.update(f=self.grad @ point, bupper=self.rhs @ point, sense=self._cold)
        x, _, flag, info = self._qp.solve()
        return x, flag, info["lam"]

    def active_set(self, th: NDArray[np.float64]) -> tuple[int, ...] | None:
        """The optimal active set at ``th`` (DAQP, from a cold start).

        A start from a neighbour's active set is faster per call but can end on
        another optimal active set of a degenerate point, whose region then
        duplicates one already built.
        """
        _, flag, lam = self.solve(th)
        if flag < 1:
            return None
        return tuple(np.flatnonzero(lam > _LAMBDA_TOL).tolist())

    def rows(self, active: tuple[int, ...]) -> tuple[int, NDArray[np.float64], NDArray[np.float64], int,
                                                     NDArray[np.float64], NDArray[np.float64]]:
        """:func:`~clutch_ros.mpc.affine.active_set_rows` through LAPACK (numpy): for when the compiled one fails."""
        p = self.prog
        act = list(active)
        d = NTHETA
        free = np.ones(p.G.shape[0], dtype=bool)
        free[act] = False
        inact = np.flatnonzero(free)
        grad = self.grad
        degenerate = affine.no_region(affine.DEGENERATE, p.H.shape[0], d)
        if act:
            Q, R = np.linalg.qr(p.G[act].T, mode="complete")
            k = len(act)
            if k > Q.shape[0] or np.min(np.abs(np.diag(R[:k, :k]))) < 1e-10:
                return degenerate
            Q1, Q2, R1 = Q[:, :k], Q[:, k:], R[:k, :k]
            zt = Q1 @ np.linalg.solve(R1.T, self.rhs[act])  # G_A z = w_A + S_A th
            if Q2.shape[1]:
                zt = zt - Q2 @ np.linalg.solve(Q2.T @ p.H @ Q2, Q2.T @ (p.H @ zt + grad))
            lam = -np.linalg.solve(R1, Q1.T @ (p.H @ zt + grad))
        else:
            zt = -self.Hinv @ grad
            lam = np.zeros((0, d + 1))
        Z, z0 = zt[:, :d], zt[:, d]
        # Region rows: -lam th <= lam0 ; (G_I Z - S_I) th <= w_I - G_I z0
        A = np.vstack([-lam[:, :d], p.G[inact] @ Z - p.S[inact]])
        b = np.concatenate([lam[:, d], p.w[inact] - p.G[inact] @ z0])
        norms = np.linalg.norm(A, axis=1)
        trivial = norms < 1e-10
        if np.any(trivial & (b < -1e-9)):
            return degenerate
        A, b = A[~trivial] / norms[~trivial, None], b[~trivial] / norms[~trivial]
        return affine.OK, np.vstack([A, self.fixed_A]), np.concatenate([b, self.fixed_b]), A.shape[0], Z, z0

    def region(self, active: tuple[int, ...], start: NDArray[np.float64] | None = None,
               source: tuple[CriticalRegion, int] | None = None) -> tuple[CriticalRegion | None, list[_Step]]:
        """Build the region of ``active``.

        ``start`` is a point near it, reached across facet ``k`` of ``region`` in ``source``.

        Also return the points just across its crossable facets (:class:`_Step`).
        """
        p = self.prog
        status, A, b, n_cross, Z, z0 = affine.active_set_rows(
            p.H, p.G, self.rhs, self.grad, np.array(active, dtype=np.int64), self.fixed_A, self.fixed_b)
        if status == affine.FAILED:
            status, A, b, n_cross, Z, z0 = self.rows(active)
        if status != affine.OK:
            return None, []
        A, b, n_cross = distinct_rows(A, b, n_cross, _DISTINCT)
        facets = _facets(A, b, start)
        if facets is None:
            return None, []
        center, radius, lower, upper, keep, facet_points = facets
        crossable = np.array(keep, dtype=np.int64) < n_cross
        A, b = A[keep], b[keep]
        # Each facet's hyperplane rounded to 1e-6, hashed: the key of the regions across it is its negative.
        hashed = np.rint(np.column_stack([A, b]) * 1e6).astype(np.int64) @ _KEY_WEIGHTS
        faces = np.where(crossable, hashed, 0).tolist()
        backs = np.where(crossable, -hashed, 0).tolist()
        neighbours = [-1] * len(keep)
        cross = np.flatnonzero(crossable)
        if source is not None:
            # The facet it was entered through leads back.
            face = source[0].faces[source[1]]
            for i in cross.tolist():
                if backs[i] == face:
                    neighbours[i] = self.built[source[0].active]
        points = facet_points[1 + cross] + _STEP * A[cross]
        Cq, cq = p.cost_quadratic, p.cost_linear
        # V(z, th) with z = Z th + z0: quadratic in th.
        W = np.vstack([Z, np.eye(NTHETA)])
        w0 = np.concatenate([z0, np.zeros(NTHETA)])
        Cth = W.T @ Cq @ W
        cth = W.T @ (Cq @ w0 + cq)
        c0 = float(0.5 * w0 @ Cq @ w0 + cq @ w0 + p.cost_constant)
        region = CriticalRegion(sequence=self.index, active=active, A=A, b=b, Z=Z, z0=z0, Cq=Cth, c=cth, c0=c0,
                                center=center, radius=radius, lower=lower, upper=upper, points=facet_points,
                                crossable=crossable, neighbours=neighbours, faces=faces, backs=backs)
        return region, [_Step(points[j], i, region) for j, i in enumerate(cross.tolist())]

    def probe(self, region: CriticalRegion, rng: np.random.Generator, per_facet: int) -> list[_Step]:
        """Points just across each crossable facet, near extreme points of the facet.

        A facet can border several regions; stepping across its centre finds
        only one of them. These extra steps start a quarter of the way from an
        extreme point of the facet (an LP in a random direction) to its centre.
        """
        rows = np.repeat(np.flatnonzero(region.crossable), per_facet)
        if rows.shape[0] == 0:
            return []
        directions = rng.normal(size=(rows.shape[0], region.A.shape[1]))
        points, ok = facet_probes(region.A, region.b, rows, region.points[1 + rows], directions, 0.25, _STEP)
        seeds = []
        for j, k in enumerate(rows.tolist()):
            if not ok[j]:
                a, fc = region.A[k], region.points[1 + k]
                d = directions[j] - (directions[j] @ a) * a
                x = solve_lp(-d, region.A, region.b, equality=(a, float(region.b[k])))
                if x is None:
                    continue
                points[j] = x + 0.25 * (fc - x) + _STEP * a
            seeds.append(_Step(points[j], k, region))
        return seeds

    def known(self, step: _Step) -> bool:
        """Whether the point of ``step`` lies well inside a region already built across its facet.

        The candidates are the region last found across the facet, then the
        regions with the same hyperplane, reversed, among their facets, the
        newest :data:`_SEARCHED` of them (one compiled search of their bounding
        boxes and rows). Inside one of them
        the optimal active set is that region's own, so no QP is needed to tell
        that the point leads nowhere new.
        """
        if step.region is None:
            return False
        other = self.packed.holding(step.region.backs[step.facet], step.region.neighbours[step.facet], step.point)
        if other < 0:
            return False
        step.region.neighbours[step.facet] = other
        return True

    def explore(self, seeds: list[NDArray[np.float64]] | list[_Step], tick: Callable[[int], None] | None = None) -> int:
        """Explore from ``seeds`` (points, or steps across facets); return the number of new regions.

        A point whose optimal active set gives no full-dimensional region (it sits
        on a lower-dimensional, degenerate piece) is retried from a few nearby points.
        """
        stack = [seed if isinstance(seed, _Step) else _Step(seed) for seed in seeds]
        found = 0
        while stack:
            step = stack.pop()
            th = step.point
            if self.known(step) or not self.admits(th):
                continue
            active = self.active_set(th)
            if active is None:
                continue
            if step.region is not None and active in self.built:
                step.region.neighbours[step.facet] = self.built[active]
            if active in self.seen:
                continue
            region, steps = self.region(active, th, None if step.region is None else (step.region, step.facet))
            if region is None:
                if step.tries > 0:
                    for _ in range(3):
                        d = self.rng.normal(size=th.shape[0])
                        stack.append(_Step(th + _JITTER * d / np.linalg.norm(d), tries=step.tries - 1))
                else:
                    self.seen.add(active)
                continue
            self.seen.add(active)
            self.built[active] = len(self.regions)
            self.packed.add(region)
            self.regions.append(region)
            if step.region is not None:
                step.region.neighbours[step.facet] = self.built[active]
            found += 1
            if tick is not None:
                tick(1)
            stack.extend(steps)
        return found


class _Packed:
    """The regions built so far in flat arrays, for :func:`~clutch_ros.mpc.polytope.first_holding`.

    Region ``r`` (the ``r``-th built) is rows ``offsets[r]:offsets[r + 1]`` of
    ``A``, ``b``, with the bounding box ``boxes[r]`` (lower ends, then upper).
    ``ids[key]`` lists the regions with the hyperplane ``key`` among their
    crossable facets: their numbers, a copy of their boxes (so that a search
    reads one block of memory), the count and the boxes around each
    :data:`~clutch_ros.mpc.polytope.BLOCK` of them (NaN until first needed).
    Every array doubles when it is full.
    """

    def __init__(self, d: int) -> None:
        self.count = 0
        self.offsets = np.zeros(1025, dtype=np.int64)
        self.boxes = np.empty((1024, 2 * d))
        self.A = np.empty((16384, d))
        self.b = np.empty(16384)
        self.ids: dict[int, list] = {}

    def add(self, region: CriticalRegion) -> None:
        r = self.count
        if r + 1 == self.boxes.shape[0]:
            self.offsets, self.boxes = _doubled(self.offsets), _doubled(self.boxes)
        start = int(self.offsets[r])
        end = start + region.A.shape[0]
        while end > self.b.shape[0]:
            self.A, self.b = _doubled(self.A), _doubled(self.b)
        self.A[start:end] = region.A
        self.b[start:end] = region.b
        self.offsets[r + 1] = end
        box = self.boxes[r]
        box[:region.lower.shape[0]] = region.lower
        box[region.lower.shape[0]:] = region.upper
        self.count = r + 1
        for k in np.flatnonzero(region.crossable).tolist():
            entry = self.ids.get(region.faces[k])
            if entry is None:
                entry = self.ids[region.faces[k]] = [np.empty(4, dtype=np.int64), np.empty((4, box.shape[0])), 0,
                                                     np.full((1, box.shape[0]), np.nan)]
            elif entry[2] == entry[0].shape[0]:
                entry[0], entry[1] = _doubled(entry[0]), _doubled(entry[1])
                if entry[0].shape[0] > BLOCK * entry[3].shape[0]:
                    entry[3] = _doubled(entry[3], np.nan)
            entry[0][entry[2]] = r
            entry[1][entry[2]] = box
            entry[2] += 1

    def holding(self, key: int, hint: int, th: NDArray[np.float64]) -> int:
        """A region that holds ``th`` by more than :data:`_INSIDE`: ``hint``, else one with hyperplane ``key``.

        -1 if none holds it (a ``hint`` of -1 names no region). Only the :data:`_SEARCHED`
        regions added last with that hyperplane are searched: a longer search costs more
        than the QP it would save.
        """
        ids, boxes, count, blocks = self.ids.get(key, _NO_IDS)
        return int(first_holding(th, hint, self.boxes[max(hint, 0)], ids, boxes, blocks, max(count - _SEARCHED, 0),
                                 count, self.offsets, self.A, self.b, _INSIDE))


_NO_IDS = (np.empty(0, dtype=np.int64), np.empty((0, 0)), 0, np.empty((0, 0)))


def _doubled(x: NDArray, fill: float | None = None) -> NDArray:
    out = np.empty((2 * x.shape[0],) + x.shape[1:], dtype=x.dtype)
    out[:x.shape[0]] = x
    if fill is not None:
        out[x.shape[0]:] = fill
    return out


@dataclasses.dataclass
class _Step:
    """A point to solve at, just across facet ``facet`` of ``region`` (None for a free point)."""

    point: NDArray[np.float64]
    facet: int = -1
    region: CriticalRegion | None = None
    tries: int = _RETRIES


def explore_sequence(prog: SequenceProgram, index: int, *, samples: int = 20000, rounds: int = 40,
                     per_facet: int = 1, seed: int = 0, tick: Callable[[int], None] | None = None,
                     report: dict[str, float] | None = None) -> list[CriticalRegion]:
    """All critical regions of ``prog`` (sequence number ``index``) over the normalised box.

    ``samples`` random points per completion round (at most ``rounds`` rounds,
    stopping at the first that finds no new region) seed the exploration.
    Every region found is then probed across each facet from ``per_facet``
    further points (:meth:`_SequenceExplorer.probe`), until no probe finds a new one.
    ``report``, if given, receives the number of rounds and the share of the
    last round's admissible samples whose active set was new (an estimate of
    the volume still uncovered when the rounds ran out; 0 when they converged).
    """
    rng = np.random.default_rng(seed + 7919 * index)
    ex = _SequenceExplorer(prog, index)
    probed = 0
    used = 0
    uncovered = 1.0
    for used in range(1, rounds + 1):  # noqa: B007 - the rounds used are reported after the loop
        points = [th for th in rng.uniform(-1.0, 1.0, (samples, NTHETA)) if ex.admits(th)]
        new_seeds = []
        for th in points:
            active = ex.active_set(th)
            if active is not None and active not in ex.seen:
                new_seeds.append(th)
        uncovered = len(new_seeds) / max(len(points), 1)
        before = len(ex.regions)
        ex.explore(new_seeds, tick)
        while probed < len(ex.regions):
            seeds = [p for region in ex.regions[probed:] for p in ex.probe(region, rng, per_facet)]
            probed = len(ex.regions)
            ex.explore(seeds, tick)
        if len(ex.regions) == before:
            break
    if report is not None:
        report["rounds"] = used
        report["uncovered_share_of_last_round"] = round(uncovered, 6)
    return ex.regions
