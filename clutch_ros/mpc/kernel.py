"""Compiled point location for the infinity-norm partition: a tree over the parameter box that prunes value pieces.

:class:`~clutch_ros.mpc.locate.ValueLocator` finds, for each admissible mode
sequence, the affine value piece of largest value at the point, and then the
region of that piece that contains it. It evaluates every piece of the
admissible sequences at each call (3644 pieces at N = 2): tens of thousands of
multiply-adds that cost about 11 us even compiled, since the pieces do not fit
in the first-level cache. Most of those pieces cannot be the largest anywhere
near the point.

:class:`TreeLocator` does the same search on far fewer pieces:

* Offline (when it is made), each first mode gets a tree of boxes that halve
  the parameter box, one coordinate at a time. In a box, a piece ranges over
  ``a.mid + d -/+ |a|.rad``; a piece whose top is below the largest bottom of
  its sequence's pieces is never the largest in that box and is dropped from
  it. A box is split while it keeps more than ``leaf_pieces`` pieces, along the
  coordinate with the largest spread of the pieces it keeps, down to
  ``max_depth``. Each leaf lists, per sequence, the pieces it kept.
* Online, one descent of the tree (scalar comparisons) to the leaf, then the
  :class:`~clutch_ros.mpc.locate.ValueLocator` steps on the leaf's pieces only:
  the largest piece of each sequence, the halfspace test of its regions (with
  the same near-tie fallback), the cheapest sequence, its first-move law.

Dropping a piece only where it is provably not the maximum keeps the answer of
the full search. The lookup is one machine-code function (numba, cached on disk
after the first compilation) over two flat arrays, one of floats and one of
integers, so that a call passes four arrays and allocates nothing on its usual
path. Everything is in the physical parameter ``theta``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .locate import Location, ValueLocator
from .online import TIE_TOLERANCE
from .partition import Partition

try:
    import numba
except ImportError:  # pragma: no cover - numba is a pinned dependency
    numba = None

__all__ = ["TreeLocator", "available", "build_piece_tree"]

INSIDE_TOL = 1e-9
"""Halfspace slack under which a point counts as inside a region (as in :mod:`~clutch_ros.mpc.locate`)."""
VALUE_TOL = 1e-10
"""Relative round-off under which two value pieces count as equal (as in :mod:`~clutch_ros.mpc.locate`)."""
PRUNE_MARGIN = 1e-8
"""Relative margin a piece's top must fall below the largest bottom before it is dropped from a box."""

# Integer header: sizes, then the offsets of each array in the integer and the float arrays.
(_N, _NU, _ROOT0, _ROOT1, _R0, _R1, _R2, _I_RANGES, _I_SPLIT_DIM, _I_LEFT, _I_RIGHT, _I_LEAF_PTR, _I_ITEMS,
 _I_GPTR, _I_GREGIONS, _I_RLO, _I_RHI, _F_SPLIT, _F_P, _F_PB, _F_ROWS_A, _F_ROWS_B, _F_LAW_K, _F_LAW_k,
 _F_LOWER, _F_UPPER, _F_ETA) = range(27)
_HEADER = 27


def available() -> bool:
    return numba is not None


def build_piece_tree(A: NDArray[np.float64], d: NDArray[np.float64], sequences: list[NDArray[np.int64]],
                     lo: NDArray[np.float64], hi: NDArray[np.float64], *, leaf_pieces: int = 32,
                     max_depth: int = 12, nodes: list[tuple[int, float, int, int]] | None = None,
                     leaves: list[list[NDArray[np.int64]]] | None = None) -> int:
    """Grow the pruning tree of pieces ``A[k] th + d[k]`` (normalised ``th``) over the box ``[lo, hi]``.

    ``sequences`` lists each sequence's piece indices. Nodes are appended to
    ``nodes`` as ``(dimension, split value, left, right)`` (``th[dim] <= value``
    goes left; a child ``c < 0`` is leaf ``-c - 1``) and leaves to ``leaves``
    (the kept pieces of each sequence). Returns the root (a node index, or a
    negative leaf reference).
    """
    nodes = [] if nodes is None else nodes
    leaves = [] if leaves is None else leaves
    absA = np.abs(A)

    def grow(lo: NDArray[np.float64], hi: NDArray[np.float64], keeps: list[NDArray[np.int64]], depth: int) -> int:
        mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        kept = []
        for keep in keeps:
            if keep.size > 1:
                centre, spread = A[keep] @ mid + d[keep], absA[keep] @ rad
                floor = float((centre - spread).max())
                keep = keep[centre + spread >= floor - PRUNE_MARGIN * (1.0 + abs(floor))]
            kept.append(keep)
        total = sum(k.size for k in kept)
        if total <= leaf_pieces or depth >= max_depth:
            leaves.append(kept)
            return -len(leaves)
        weight = sum(absA[k].sum(axis=0) for k in kept if k.size > 1) * rad
        j = int(np.argmax(weight))
        value = float(mid[j])
        node = len(nodes)
        nodes.append((j, value, 0, 0))
        hi_left, lo_right = hi.copy(), lo.copy()
        hi_left[j] = lo_right[j] = value
        left = grow(lo, hi_left, kept, depth + 1)
        right = grow(lo_right, hi, kept, depth + 1)
        nodes[node] = (j, value, left, right)
        return node

    return grow(lo.astype(float), hi.astype(float), [np.asarray(k, np.int64) for k in sequences], 0)


def _lookup(theta: NDArray[np.float64], F: NDArray[np.float64], I: NDArray[np.int64],  # noqa: E741
            u: NDArray[np.float64]) -> tuple[int, float]:
    """Region (-1 if none) and cost at the physical parameter ``theta``; the first move goes to ``u``."""
    n, nu = I[_N], I[_NU]
    split_dim, left, right, split = I[_I_SPLIT_DIM], I[_I_LEFT], I[_I_RIGHT], I[_F_SPLIT]
    block = 0 if theta[1] >= F[I[_F_ETA]] else 1
    node = I[_ROOT0 + block]
    while node >= 0:
        node = I[left + node] if theta[I[split_dim + node]] <= F[split + node] else I[right + node]
    pos = I[_I_ITEMS] + I[I[_I_LEAF_PTR] - node - 1]
    P, Pb = I[_F_P], I[_F_PB]
    groups = (I[_I_GPTR], I[_I_GREGIONS], I[_I_RLO], I[_I_RHI], I[_F_ROWS_A], I[_F_ROWS_B], I[_F_LOWER], I[_F_UPPER])
    best_region, best_cost = -1, np.inf
    for _ in range(I[_R0 + block], I[_R0 + block + 1]):
        count = I[pos]
        first = pos + 1
        pos += 1 + count
        g, top = -1, -np.inf
        for q in range(first, first + count):
            k = I[q]
            v = F[Pb + k]
            row = P + k * n
            for j in range(n):
                v += F[row + j] * theta[j]
            if v > top:
                g, top = k, v
        if g < 0:
            continue
        r = _in_group(theta, F, I, g, n, groups)
        if r < 0:
            # Pieces within round-off of the largest (near-copies from neighbouring regions), largest first.
            floor = top - VALUE_TOL * (1.0 + abs(top))
            m = 0
            for q in range(first, first + count):
                k = I[q]
                v = F[Pb + k]
                row = P + k * n
                for j in range(n):
                    v += F[row + j] * theta[j]
                if v >= floor and k != g:
                    m += 1
            if m:
                near = np.empty(m)
                ks = np.empty(m, np.int64)
                m = 0
                for q in range(first, first + count):
                    k = I[q]
                    v = F[Pb + k]
                    row = P + k * n
                    for j in range(n):
                        v += F[row + j] * theta[j]
                    if v >= floor and k != g:
                        near[m], ks[m] = -v, k
                        m += 1
                order = np.argsort(near)
                for q in range(m):
                    r = _in_group(theta, F, I, ks[order[q]], n, groups)
                    if r >= 0:
                        top = -near[order[q]]
                        break
        if r >= 0 and top < best_cost - TIE_TOLERANCE * (1.0 + abs(top)):
            best_region, best_cost = r, top
    if best_region >= 0:
        oK = I[_F_LAW_K] + best_region * nu * n
        ok = I[_F_LAW_k] + best_region * nu
        for i in range(nu):
            acc = F[ok + i]
            for j in range(n):
                acc += F[oK + i * n + j] * theta[j]
            u[i] = acc
    return best_region, best_cost


def _in_group(theta, F, I, g, n, groups):  # type: ignore[no-untyped-def]  # noqa: E741
    """The first region of piece ``g`` that contains ``theta``, or -1."""
    gptr, gregions, rlo, rhi, rows_A, rows_b, lower, upper = groups
    for q in range(I[gptr + g], I[gptr + g + 1]):
        r = I[gregions + q]
        box = r * n
        inside = True
        for j in range(n):
            x = theta[j]
            if x < F[lower + box + j] or x > F[upper + box + j]:
                inside = False
                break
        if not inside:
            continue
        for row in range(I[rlo + r], I[rhi + r]):
            excess = -F[rows_b + row]
            base = rows_A + row * n
            for j in range(n):
                excess += F[base + j] * theta[j]
            if excess > INSIDE_TOL:
                inside = False
                break
        if inside:
            return r
    return -1


if numba is not None:
    _in_group = numba.njit(cache=True, nogil=True)(_in_group)
    lookup = numba.njit(cache=True, nogil=True)(_lookup)
else:  # pragma: no cover
    lookup = _lookup


class TreeLocator:
    """The value-function point location of :class:`~clutch_ros.mpc.locate.ValueLocator` on a pruning tree, compiled.

    Same interface: ``theta`` is the physical parameter and must lie in the box
    (:meth:`in_box`). See the module doc for the method.
    """

    def __init__(self, partition: Partition, *, leaf_pieces: int = 32, max_depth: int = 12) -> None:
        if numba is None:  # pragma: no cover
            raise RuntimeError("the compiled locator needs numba")
        values = ValueLocator(partition, warm_start=False)
        self.partition = p = partition
        c, h = p.center, p.halfwidth
        self._lo, self._hi = values._lo, values._hi
        n = c.size
        nu = values._law_K.shape[1]
        # Pieces in the normalised parameter for the tree: a.theta + b = (a * h).th + (a.c + b).
        P, Pb = values._P, values._b
        A_n, d_n = P * h, P @ c + Pb
        eta_n = float(np.clip((values._eta - c[1]) / h[1], -1.0, 1.0))
        nodes: list[tuple[int, float, int, int]] = []
        leaves: list[list[NDArray[np.int64]]] = []
        roots, ranges, block_ranges = [], [], [0]
        for block, (_, _, spans) in enumerate(values._blocks):
            lo, hi = -np.ones(n), np.ones(n)
            if block == 0:
                lo[1] = eta_n
            else:
                hi[1] = eta_n
            sequences = [np.arange(offset, offset + (b - a)) for _, a, b, offset in spans]
            ranges.extend(sequences)
            block_ranges.append(len(ranges))
            roots.append(build_piece_tree(A_n, d_n, sequences, lo, hi, leaf_pieces=leaf_pieces,
                                          max_depth=max_depth, nodes=nodes, leaves=leaves))
        self.nodes, self.leaves = len(nodes), len(leaves)
        self.leaf_pieces = np.array([sum(k.size for k in leaf) for leaf in leaves])
        leaf_items = [np.concatenate([np.r_[k.size, k] for k in leaf]).astype(np.int64) if leaf else
                      np.zeros(0, np.int64) for leaf in leaves]
        leaf_ptr = np.concatenate([[0], np.cumsum([x.size for x in leaf_items])]).astype(np.int64)
        node_arr = np.array(nodes, dtype=float).reshape(-1, 4)
        gptr, gregions = [0], []
        rlo, rhi = np.zeros(p.nregions, np.int64), np.zeros(p.nregions, np.int64)
        rows_A, rows_b, at = [], [], 0
        volume = np.prod(p.upper - p.lower, axis=1)
        for regions, A, b, starts, _ in values._groups:
            ends = list(starts[1:].tolist()) + [A.shape[0]]
            for r, a, e in zip(regions, starts.tolist(), ends):
                rlo[r], rhi[r] = at + a, at + e
            # Larger regions first: a point inside the piece's regions is found after fewer tests.
            gregions.extend(sorted((int(r) for r in regions), key=lambda r: -volume[r]))
            gptr.append(len(gregions))
            rows_A.append(A)
            rows_b.append(b)
            at += A.shape[0]
        # Bounding boxes in the physical parameter, widened by the halfspace tolerance.
        lower, upper = c + h * p.lower, c + h * p.upper
        slack = 1e-7 * (1.0 + np.abs(lower) + np.abs(upper))
        lower, upper = lower - slack, upper + slack
        # Split values in the physical parameter: th[j] <= v  <=>  theta[j] <= c[j] + h[j] v.
        dims = node_arr[:, 0].astype(np.int64)
        int_parts = [np.zeros(0, np.int64), dims, node_arr[:, 2].astype(np.int64), node_arr[:, 3].astype(np.int64),
                     leaf_ptr, np.concatenate(leaf_items) if leaf_items else np.zeros(0, np.int64),
                     np.asarray(gptr, np.int64), np.asarray(gregions, np.int64), rlo, rhi]
        float_parts = [c[dims] + h[dims] * node_arr[:, 1], P.ravel(), Pb, np.vstack(rows_A).ravel(),
                       np.concatenate(rows_b), values._law_K.ravel(), values._law_k.ravel(),
                       lower.ravel(), upper.ravel(), np.array([values._eta])]
        header = np.zeros(_HEADER, np.int64)
        header[[_N, _NU, _ROOT0, _ROOT1, _R0, _R1, _R2]] = [n, nu, *roots, *block_ranges]
        offset = _HEADER
        for slot, part in zip(range(_I_RANGES, _I_RHI + 1), int_parts):
            header[slot] = offset
            offset += part.size
        offset = 0
        for slot, part in zip(range(_F_SPLIT, _F_ETA + 1), float_parts):
            header[slot] = offset
            offset += part.size
        self._ints = np.ascontiguousarray(np.concatenate([header, *int_parts]), dtype=np.int64)
        self._floats = np.ascontiguousarray(np.concatenate(float_parts), dtype=np.float64)
        self._u = np.zeros(nu)
        self.npieces = values.npieces
        lookup(np.ascontiguousarray(c, dtype=np.float64), self._floats, self._ints, self._u)  # compile (or load) now

    def reset(self) -> None:
        """Nothing to forget: every call starts from the root."""

    def in_box(self, theta: NDArray[np.float64]) -> bool:
        return bool((theta >= self._lo).all() and (theta <= self._hi).all())

    def locate(self, theta: NDArray[np.float64]) -> Location:
        """Region of least cost containing ``theta`` (region -1 if none), and its cost."""
        region, cost = lookup(theta, self._floats, self._ints, self._u)
        return Location(region, cost)

    def first_move(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, Location]:
        """First move ``u_0`` (Nm) at ``theta``, and where it was found."""
        region, cost = lookup(theta, self._floats, self._ints, self._u)
        return (self._u.copy() if region >= 0 else None), Location(region, cost)
