"""Point location in an explicit MPC partition.

Two locators, neither of which loops over regions in Python:

* :class:`ValueLocator`, for the infinity-norm cost (the default). Within one
  mode sequence the LP value is convex and piecewise affine and each region's
  affine cost supports it, so the region containing a point belongs to the
  piece of largest value there: one vector-matrix product over the distinct
  pieces of the admissible sequences, an ``argmax`` per sequence, and a
  halfspace test of that piece's one to few regions. Warm-started from the
  regions of the previous call.
* :class:`PointLocator`, for the quadratic cost (whose value is not piecewise
  affine): a binary search tree over the regions' hyperplanes, built offline by
  :func:`build_search_tree`. The set of regions is split recursively by one of
  the hyperplanes that bound them (or an axis-aligned plane), chosen as the
  split that leaves the smaller larger side; a region goes to the side(s) it
  meets, decided by its facets, its sample points, its bounding box or, failing
  those, one LP. Online, the tree's hyperplanes are evaluated in one product,
  the descent is scalar comparisons, and the leaf's regions are tested with one
  product over their stacked halfspaces (bounding boxes first in large leaves).
  Measured on the N = 2 infinity-norm partition, its leaves stay large (the
  regions are thin slivers that most planes cut), which is why the infinity norm
  uses the value function instead.

Among the regions that contain the point, the one with the smallest cost wins,
ties to the lower sequence index, as in :func:`~clutch_ros.mpc.online.pick_cheapest`.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc.lp import solve_lp
from clutch_ros.mpc.online import TIE_TOLERANCE
from clutch_ros.mpc.partition import Partition, SearchTree, box_rows

__all__ = ["PointLocator", "ValueLocator", "Location", "build_search_tree"]

_INSIDE_TOL = 1e-9
_VALUE_TOL = 1e-10
"""Relative round-off under which two value pieces count as equal at a point."""
_SIDE_TOL = 1e-9
_PREFILTER = 24
"""Leaves with more regions than this test the bounding boxes first."""


class _Leaf:
    """Regions of one leaf with their stacked non-box halfspaces and bounding boxes."""

    __slots__ = ("regions", "A", "b", "starts", "counts", "sequences", "lower_t", "upper_t", "order")

    def __init__(self, regions: NDArray[np.int64], A: NDArray[np.float64], b: NDArray[np.float64],
                 starts: NDArray[np.int64], counts: NDArray[np.int64], sequences: NDArray[np.int32],
                 lower: NDArray[np.float64], upper: NDArray[np.float64]) -> None:
        self.regions, self.A, self.b, self.starts, self.counts = regions, A, b, starts, counts
        self.sequences = sequences
        self.lower_t = np.ascontiguousarray(lower.T)
        self.upper_t = np.ascontiguousarray(upper.T)
        self.order = np.argsort((upper - lower).mean(axis=0)).tolist() if len(regions) else []


class Location(NamedTuple):
    """Where a parameter point fell: ``region`` (-1 outside every region) and its ``cost``.

    A named tuple: made once per lookup, where a frozen dataclass would cost more than
    the compiled lookup's own work."""

    region: int
    cost: float


def _canonical(rows_A: NDArray[np.float64], rows_b: NDArray[np.float64]
               ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Unique hyperplanes (first nonzero coefficient positive), and for each row its plane and sign."""
    first = np.argmax(np.abs(rows_A) > 1e-12, axis=1)
    sign = np.sign(rows_A[np.arange(len(rows_A)), first])
    sign[sign == 0] = 1.0
    key = np.round(np.hstack([rows_A, rows_b[:, None]]) * sign[:, None], 9)
    _, first_index, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    planes_A = rows_A[first_index] * sign[first_index, None]
    planes_b = rows_b[first_index] * sign[first_index]
    return inverse.ravel().astype(np.int64), planes_A, planes_b, sign.astype(np.int64)


def build_search_tree(A: NDArray[np.float64], b: NDArray[np.float64], offsets: NDArray[np.int64],
                      points: Sequence[NDArray[np.float64]], lower: NDArray[np.float64], upper: NDArray[np.float64],
                      *, leaf_regions: int = 8, shrink: float = 0.9, candidates: int = 16, max_depth: int = 40,
                      seed: int = 0, tick: Callable[[int], None] | None = None) -> SearchTree:
    """Search tree over regions ``offsets[i]:offsets[i+1]`` of ``A th <= b``.

    ``points[i]`` are points of region ``i`` (for the quick straddle test) and
    ``lower``/``upper`` its bounding boxes (for the quick one-side test). A node
    is split while it holds more than ``leaf_regions`` regions and the best
    split leaves at most ``shrink`` of them on either side; regions that
    straddle the plane go to both sides, and the split that minimises the larger
    side plus the number of copies is taken.
    """
    rng = np.random.default_rng(seed)
    n_regions = len(offsets) - 1
    row_region = np.repeat(np.arange(n_regions), np.diff(offsets))
    box = box_rows(A, b)
    plane_of_row, planes_A, planes_b, sign = _canonical(A[~box], b[~box])
    region_of_row = row_region[~box]
    n_facet_planes = len(planes_b)
    # Axis-aligned planes th_j = q at the octiles of the region centres join the candidates.
    d = A.shape[1]
    centres = 0.5 * (lower + upper)
    axis_A, axis_b = [], []
    for j in range(d):
        for q in np.unique(np.quantile(centres[:, j], np.linspace(0.0625, 0.9375, 15))):
            e = np.zeros(d)
            e[j] = 1.0
            axis_A.append(e)
            axis_b.append(float(q))
    planes_A = np.vstack([planes_A, np.array(axis_A)])
    planes_b = np.concatenate([planes_b, np.array(axis_b)])
    axis_planes = np.arange(n_facet_planes, len(planes_b))
    # region -> planes bounding it (CSR) and plane -> (region, side) with side -1 left, +1 right.
    order = np.argsort(region_of_row, kind="stable")
    region_planes = plane_of_row[order]
    region_planes_off = np.searchsorted(region_of_row[order], np.arange(n_regions + 1))
    by_plane = np.argsort(plane_of_row, kind="stable")
    plane_regions = region_of_row[by_plane]
    plane_sides = np.where(sign[by_plane] > 0, -1, 1)
    plane_off = np.searchsorted(plane_of_row[by_plane], np.arange(len(planes_b) + 1))
    plane_off = np.concatenate([plane_off, np.full(len(axis_planes), plane_off[-1])])[:len(planes_b) + 1]

    P_all = np.vstack([np.asarray(p, dtype=float) for p in points])
    pt_off = np.concatenate([[0], np.cumsum([len(p) for p in points])]).astype(np.int64)
    box_c, box_h = 0.5 * (lower + upper), 0.5 * (upper - lower)
    position = np.full(n_regions, -1, dtype=np.int64)

    used_planes: dict[int, int] = {}
    plane_list: list[int] = []
    left: list[int] = []
    right: list[int] = []
    leaves: list[list[int]] = []

    def leaf(regions: NDArray[np.int64]) -> int:
        leaves.append([int(r) for r in regions])
        if tick is not None:
            tick(1)
        return -len(leaves)

    def quick_sides(regions: NDArray[np.int64], hs: NDArray[np.int64]) -> tuple[NDArray[np.bool_], ...]:
        """Sides met by each region (rows) for each plane (columns): (left, right, certain)."""
        Ac, bc = planes_A[hs], planes_b[hs]
        counts = pt_off[regions + 1] - pt_off[regions]
        idx = np.concatenate([np.arange(pt_off[r], pt_off[r + 1]) for r in regions.tolist()])
        V = P_all[idx] @ Ac.T - bc
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        has_left = np.minimum.reduceat(V, starts, axis=0) < -_SIDE_TOL
        has_right = np.maximum.reduceat(V, starts, axis=0) > _SIDE_TOL
        # Bounding boxes prove one side.
        centre = box_c[regions] @ Ac.T - bc
        reach = box_h[regions] @ np.abs(Ac).T
        only_left = centre + reach <= _SIDE_TOL
        only_right = centre - reach >= -_SIDE_TOL
        has_left &= ~only_right
        has_right &= ~only_left
        certain = (has_left & has_right) | only_left | only_right
        position[regions] = np.arange(len(regions))
        for k, h in enumerate(hs.tolist()):
            rs = plane_regions[plane_off[h]:plane_off[h + 1]]
            pos = position[rs]
            ok = pos >= 0
            sd = plane_sides[plane_off[h]:plane_off[h + 1]][ok]
            has_left[pos[ok], k] = sd < 0
            has_right[pos[ok], k] = sd > 0
            certain[pos[ok], k] = True
        position[regions] = -1
        return has_left, has_right, certain

    def node(regions: NDArray[np.int64], depth: int) -> int:
        if len(regions) <= leaf_regions or depth >= max_depth:
            return leaf(regions)
        member = np.concatenate([region_planes[region_planes_off[r]:region_planes_off[r + 1]]
                                 for r in regions.tolist()])
        if member.size == 0:
            return leaf(regions)
        hs, freq = np.unique(member, return_counts=True)
        ranked = hs[np.argsort(-freq, kind="stable")]
        pool = ranked[:candidates]
        if ranked.size > candidates:
            pool = np.concatenate([pool, rng.choice(ranked[candidates:], size=min(candidates, ranked.size - candidates),
                                                    replace=False)])
        pool = np.concatenate([pool, axis_planes])
        hl, hr, certain = quick_sides(regions, pool)
        n_left, n_right = hl.sum(axis=0), hr.sum(axis=0)
        score = np.maximum(n_left, n_right) + (n_left + n_right - len(regions))
        k = int(np.argmin(score))
        limit = (shrink if len(regions) <= 256 else max(shrink, 0.98)) * len(regions)
        if max(int(n_left[k]), int(n_right[k])) > limit:
            return leaf(regions)
        h = int(pool[k])
        go_left, go_right = hl[:, k].copy(), hr[:, k].copy()
        a, beta = planes_A[h], planes_b[h]
        for j in np.flatnonzero(~certain[:, k]).tolist():
            r = int(regions[j])
            Ar, br = A[offsets[r]:offsets[r + 1]], b[offsets[r]:offsets[r + 1]]
            if go_left[j] or not go_right[j]:
                x = solve_lp(-a, Ar, br)           # max a th over the region
                go_right[j] = x is None or float(a @ x - beta) > _SIDE_TOL
                go_left[j] = True
            else:
                x = solve_lp(a, Ar, br)            # min a th over the region
                go_left[j] = x is None or float(a @ x - beta) < -_SIDE_TOL
        if max(int(go_left.sum()), int(go_right.sum())) > limit:
            return leaf(regions)
        index = len(plane_list)
        if h not in used_planes:
            used_planes[h] = len(used_planes)
        plane_list.append(used_planes[h])
        left.append(0)
        right.append(0)
        left[index] = node(regions[go_left], depth + 1)
        right[index] = node(regions[go_right], depth + 1)
        return index

    root = node(np.arange(n_regions), 0)
    if root < 0:
        # A single leaf: one node whose plane (0 th <= 0) always sends the point left.
        planes_A = np.vstack([planes_A, np.zeros((1, A.shape[1]))])
        planes_b = np.append(planes_b, 0.0)
        used_planes = {len(planes_b) - 1: 0}
        plane_list, left, right = [0], [root], [root]
    order_planes = sorted(used_planes, key=used_planes.__getitem__)
    leaf_offsets = np.concatenate([[0], np.cumsum([len(x) for x in leaves])]).astype(np.int64)
    leaf_regions = np.array([r for x in leaves for r in x], dtype=np.int32)
    return SearchTree(planes_A=planes_A[order_planes], planes_b=planes_b[order_planes],
                      plane=np.array(plane_list, dtype=np.int32), left=np.array(left, dtype=np.int32),
                      right=np.array(right, dtype=np.int32), leaf_offsets=leaf_offsets, leaf_regions=leaf_regions)


class PointLocator:
    """Locate normalised parameter points in ``partition`` with its search tree."""

    def __init__(self, partition: Partition) -> None:
        p = partition
        tree = p.tree
        self.partition = p
        self.tree = tree
        self._H = np.ascontiguousarray(tree.planes_A)
        self._h = tree.planes_b.copy()
        self._plane = tree.plane.tolist()
        self._left = tree.left.tolist()
        self._right = tree.right.tolist()
        self._quadratic = p.cost_quadratic is not None
        self._laws = p.law
        # Per leaf: stacked non-box rows of its regions and their bounding boxes.
        self._leaves = []
        for k in range(len(tree.leaf_offsets) - 1):
            regions = tree.leaf_regions[tree.leaf_offsets[k]:tree.leaf_offsets[k + 1]].astype(np.int64)
            rows_A, rows_b, counts = [], [], []
            for r in regions.tolist():
                Ar, br = p.region_rows(r)
                keep = ~box_rows(Ar, br)
                if keep.any():
                    rows_A.append(Ar[keep])
                    rows_b.append(br[keep])
                else:                       # the region is the whole box: one row that always holds
                    rows_A.append(np.zeros((1, Ar.shape[1])))
                    rows_b.append(np.ones(1))
                counts.append(max(int(keep.sum()), 1))
            A = np.vstack(rows_A) if rows_A else np.zeros((0, p.A.shape[1]))
            bb = np.concatenate(rows_b) if rows_b else np.zeros(0)
            n_rows = np.array(counts, dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum(n_rows)[:-1]]).astype(np.int64) if len(counts) else n_rows
            self._leaves.append(_Leaf(regions, np.ascontiguousarray(A), bb, starts, n_rows,
                                      p.sequence[regions], p.lower[regions], p.upper[regions]))

    def locate(self, th: NDArray[np.float64]) -> Location:
        """Region of the normalised parameter ``th`` with the smallest cost, or region -1."""
        if not (np.abs(th) <= 1.0).all():
            return Location(-1, np.inf)
        v = (self._H @ th - self._h).tolist()
        plane, left, right = self._plane, self._left, self._right
        node = 0
        while node >= 0:
            node = left[node] if v[plane[node]] <= 0.0 else right[node]
        leaf = self._leaves[-node - 1]
        regions = leaf.regions
        if regions.shape[0] > _PREFILTER:
            # Bounding boxes, most selective coordinate first, on shrinking candidate sets.
            j = leaf.order[0]
            x = th[j]
            near = np.flatnonzero((leaf.lower_t[j] <= x) & (x <= leaf.upper_t[j]))
            for j in leaf.order[1:]:
                if near.shape[0] == 0:
                    return Location(-1, np.inf)
                x = th[j]
                near = near[(leaf.lower_t[j, near] <= x) & (x <= leaf.upper_t[j, near])]
            if near.shape[0] == 0:
                return Location(-1, np.inf)
            counts = leaf.counts[near]
            total = int(counts.sum())
            first = np.repeat(leaf.starts[near] - np.cumsum(counts) + counts, counts)
            rows = first + np.arange(total)
            A, b = leaf.A[rows], leaf.b[rows]
            seg_counts, sequences, regions = counts, leaf.sequences[near], regions[near]
        else:
            A, b, seg_counts, sequences = leaf.A, leaf.b, leaf.counts, leaf.sequences
        n = regions.shape[0]
        if n == 0:
            return Location(-1, np.inf)
        if A.shape[0]:
            excess = A @ th - b
            if n == 1:
                inside = excess.max(keepdims=True) <= _INSIDE_TOL
            else:
                worst = np.maximum.reduceat(excess, np.cumsum(seg_counts) - seg_counts)
                inside = worst <= _INSIDE_TOL
        else:
            inside = np.ones(n, dtype=bool)
        if n == 1:
            if not inside[0]:
                return Location(-1, np.inf)
            r = int(regions[0])
            return Location(r, self.partition.cost(r, th))
        hits = regions[inside]
        if hits.shape[0] == 0:
            return Location(-1, np.inf)
        p = self.partition
        costs = p.cost_linear[hits] @ th + p.cost_constant[hits]
        if self._quadratic:
            assert p.cost_quadratic is not None
            costs = costs + 0.5 * np.einsum("i,kij,j->k", th, p.cost_quadratic[hits], th)
        best = float(costs.min())
        tied = costs <= best + TIE_TOLERANCE * (1.0 + abs(best))
        seqs = sequences[inside]
        pick = np.flatnonzero(tied)[np.argmin(seqs[tied])]
        return Location(int(hits[pick]), float(costs[pick]))

    def first_move(self, th: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, Location]:
        """First move ``u_0`` (Nm) at the normalised parameter ``th``, and where it was found."""
        loc = self.locate(th)
        if loc.region < 0:
            return None, loc
        law = self._laws[loc.region]
        return law[:, :-1] @ th + law[:, -1], loc


class ValueLocator:
    """Point location through the LP value function, for the infinity-norm cost.

    Within one mode sequence the optimal value of the LP, :math:`V(\\theta)`, is
    convex and piecewise affine, and every region's affine cost is a supporting
    plane of it (the exact regularisation keeps the LP value). So on the
    sequence's feasible set :math:`V(\\theta) = \\max_i (c_i \\theta + d_i)`, and
    the maximising piece names the regions that can contain ``theta``: one
    vector-matrix product over the distinct pieces, one ``argmax`` per admissible
    sequence, and a halfspace test of the (one to a few) regions of that piece.
    A point outside the sequence's feasible set fails that test. The cheapest
    sequence wins; ties go to the lower sequence index, as online.

    Everything is converted to the physical parameter ``theta`` at construction,
    so a lookup needs no normalisation. With ``warm_start`` each sequence first
    tests the region it returned last time (consecutive samples of a launch
    mostly stay in it) and evaluates the pieces only when that test fails.

    Attributes
    ----------
    law_gain, law_offset : (nregions, nu, n) and (nregions, nu) arrays
        Each region's first move ``u_0 = law_gain[r] theta + law_offset[r]`` (Nm).
    piece_slopes, piece_offsets : (npieces, n) and (npieces,) arrays
        The distinct value pieces ``piece_slopes[g] theta + piece_offsets[g]``, sequence by sequence.
    piece_regions : list of tuples
        Per piece, ``(regions, A, b, starts, single)``: its regions, their halfspaces
        ``A theta <= b`` but the box faces, stacked (region ``regions[i]`` from row
        ``starts[i]``), and whether it has a single region.
    """

    def __init__(self, partition: Partition, *, warm_start: bool = True) -> None:
        p = partition
        if p.cost_quadratic is not None:
            raise ValueError("the value-function locator needs the infinity-norm (affine) cost")
        self.warm_start = warm_start
        self.partition = p
        c, h = p.center, p.halfwidth
        self._lo, self._hi = c - h, c + h
        cfg = p.header.get("config", {})
        self._eta = float(cfg.get("stick_band", 0.0))
        # th = (theta - c) / h: a th <= b  <=>  (a / h) theta <= b + (a / h) c
        cost_A = p.cost_linear / h
        cost_b = p.cost_constant - cost_A @ c
        law_K = p.law[:, :, :-1] / h
        self.law_gain = law_K
        self.law_offset = p.law[:, :, -1] - law_K @ c
        key = np.round(np.hstack([p.cost_linear, p.cost_constant[:, None]]), 9)
        pieces_A, pieces_b, piece_seq, groups = [], [], [], []
        for s in range(p.modes.shape[0]):
            members = np.flatnonzero(p.sequence == s)
            if members.size == 0:
                continue
            _, first, inverse = np.unique(key[members], axis=0, return_index=True, return_inverse=True)
            inverse = inverse.ravel()
            for g, f in enumerate(first.tolist()):
                pieces_A.append(cost_A[members[f]])
                pieces_b.append(cost_b[members[f]])
                piece_seq.append(s)
                groups.append(self._group(members[inverse == g]))
        order = np.argsort(piece_seq, kind="stable")
        self._At = np.ascontiguousarray(np.array(pieces_A)[order].T)
        self.piece_offsets = np.array(pieces_b)[order]
        self.piece_regions = [groups[k] for k in order.tolist()]
        seq_sorted = np.array(piece_seq)[order]
        bounds = np.searchsorted(seq_sorted, np.arange(p.modes.shape[0] + 1))
        first_mode = p.modes[:, 0].tolist()
        ranges = [(s, int(bounds[s]), int(bounds[s + 1])) for s in range(p.modes.shape[0]) if bounds[s + 1] > bounds[s]]
        # Per first mode: the pieces of its sequences as one block, ranges relative to the block.
        self._blocks = []
        for mode in (0, 1):
            own = [r for r in ranges if first_mode[r[0]] == mode]
            if own:
                lo, hi = own[0][1], own[-1][2]
                if any(a[2] != b[1] for a, b in zip(own, own[1:])):
                    raise AssertionError("the pieces of one first mode must be contiguous")
                self._blocks.append((np.ascontiguousarray(self._At[:, lo:hi]), self.piece_offsets[lo:hi].copy(),
                                     [(s, a - lo, b - lo, a) for s, a, b in own]))
            else:
                self._blocks.append((np.zeros((self._At.shape[0], 0)), np.zeros(0), []))
        self.npieces = len(self.piece_offsets)
        # Where each region's rows sit in its group, for the warm start.
        self.piece_slopes = np.ascontiguousarray(self._At.T)
        self._where: dict[int, tuple[int, int, int]] = {}
        for gi, (regions, A, _, starts, _) in enumerate(self.piece_regions):
            ends = list(starts[1:]) + [A.shape[0]]
            for r, a, e in zip(regions, starts.tolist(), ends):
                self._where[int(r)] = (gi, int(a), int(e))
        self._last = [-1] * p.modes.shape[0]

    def reset(self) -> None:
        """Forget the regions of the previous call (the warm start)."""
        self._last = [-1] * len(self._last)

    def _group(self, regions: NDArray[np.int64]) -> tuple[Any, ...]:
        p = self.partition
        c, h = p.center, p.halfwidth
        rows_A, rows_b, counts = [], [], []
        for r in regions.tolist():
            Ar, br = p.region_rows(r)
            keep = ~box_rows(Ar, br)
            if not keep.any():
                Ar, br, keep = np.zeros((1, Ar.shape[1])), np.ones(1), np.ones(1, dtype=bool)
            Ap = Ar[keep] / h
            rows_A.append(Ap)
            rows_b.append(br[keep] + Ap @ c)
            counts.append(int(keep.sum()))
        n = np.array(counts, dtype=np.int64)
        return (regions.tolist(), np.ascontiguousarray(np.vstack(rows_A)), np.concatenate(rows_b),
                np.cumsum(n) - n, len(regions) == 1)

    def in_box(self, theta: NDArray[np.float64]) -> bool:
        return bool((theta >= self._lo).all() and (theta <= self._hi).all())

    def _in_group(self, g: int, theta: NDArray[np.float64]) -> int:
        """The region of piece ``g`` that contains ``theta``, or -1."""
        regions, A, b, starts, single = self.piece_regions[g]
        if single:
            return regions[0] if (A @ theta - b).max() <= _INSIDE_TOL else -1
        inside = np.flatnonzero(np.maximum.reduceat(A @ theta - b, starts) <= _INSIDE_TOL)
        return regions[int(inside[0])] if inside.shape[0] else -1

    def locate(self, theta: NDArray[np.float64]) -> Location:
        """Region containing the physical parameter ``theta`` with the smallest cost, or region -1.

        ``theta`` must lie in the parameter box (see :meth:`in_box`).
        """
        At, bt, ranges = self._blocks[0 if theta[1] >= self._eta else 1]
        values = None
        best_region, best_cost = -1, np.inf
        last = self._last
        for s, lo, hi, offset in ranges:
            r, cost = last[s], 0.0
            if r >= 0:
                gi, a, e = self._where[r]
                group = self.piece_regions[gi]
                if (group[1][a:e] @ theta - group[2][a:e]).max() <= _INSIDE_TOL:
                    cost = float(self.piece_slopes[gi] @ theta + self.piece_offsets[gi])
                else:
                    r = -1
            if r < 0:
                if values is None:
                    values = theta @ At + bt
                block = values[lo:hi]
                g = int(block.argmax())
                top = float(block[g])
                regions, A, b, _, single = self.piece_regions[offset + g]
                if single:
                    r = regions[0] if (A @ theta - b).max() <= _INSIDE_TOL else -1
                else:
                    r = self._in_group(offset + g, theta)
                floor = top - _VALUE_TOL * (1.0 + abs(top))
                if r < 0 and np.count_nonzero(block >= floor) > 1:
                    # Pieces within round-off of the maximum (near-copies from neighbouring regions).
                    near = np.flatnonzero(block >= floor)
                    for k in near[np.argsort(-block[near])].tolist():
                        if k != g:
                            r = self._in_group(offset + k, theta)
                            if r >= 0:
                                g = k
                                top = float(block[k])
                                break
                cost = top
            if self.warm_start:
                last[s] = r
            if r >= 0 and cost < best_cost - TIE_TOLERANCE * (1.0 + abs(cost)):
                best_region, best_cost = r, cost
        return Location(best_region, best_cost)

    def first_move(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, Location]:
        """First move ``u_0`` (Nm) at the physical parameter ``theta`` (in the box), and where it was found."""
        loc = self.locate(theta)
        if loc.region < 0:
            return None, loc
        return self.law_gain[loc.region] @ theta + self.law_offset[loc.region], loc
