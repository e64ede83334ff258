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
  the same near-tie fallback), the cheapest sequence, its first-move law. With
  the warm start, each sequence first tests the region it returned on the
  previous call, as ValueLocator does, and searches only if that test fails.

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
(_N, _NU, _ROOT0, _ROOT1, _R0, _R1, _R2, _I_RPIECE, _I_SPLIT_DIM, _I_LEFT, _I_RIGHT, _I_LEAF_PTR, _I_ITEMS,
 _I_GPTR, _I_GREGIONS, _I_RLO, _I_RHI, _F_SPLIT, _F_P, _F_PB, _F_ROWS_A, _F_ROWS_B, _F_LAW_K, _F_LAW_k,
 _F_LOWER, _F_UPPER, _F_ETA) = range(27)
_HEADER = 27


def available() -> bool:
    return numba is not None


def build_piece_tree(A: NDArray[np.float64], d: NDArray[np.float64], sequences: list[NDArray[np.int64]],
                     lo: NDArray[np.float64], hi: NDArray[np.float64], *, leaf_pieces: int = 32,
                     max_depth: int = 14) -> tuple[int, NDArray[np.int64], NDArray[np.float64], NDArray[np.int64],
                                                   NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The pruning tree of pieces ``A[k] th + d[k]`` (normalised ``th``) over the box ``[lo, hi]``.

    ``sequences`` lists each sequence's piece indices. Returns the root (a node
    index, or ``-l - 1`` for leaf ``l``), per node its ``dimension``, split
    ``value`` (``th[dim] <= value`` goes left), ``left`` and ``right`` child
    (the same encoding as the root), and the leaves: leaf ``l`` is
    ``items[leaf_ptr[l]:leaf_ptr[l + 1]]``, which holds, for each sequence in
    turn, the number of pieces it kept followed by those pieces.
    """
    members = [np.asarray(k, np.int64) for k in sequences]
    counts = np.array([k.size for k in members], np.int64)
    kept = np.concatenate([np.r_[c, k] for c, k in zip(counts, members)]).astype(np.int64)
    return _grow(np.ascontiguousarray(A, dtype=np.float64), np.ascontiguousarray(d, dtype=np.float64), kept,
                 len(members), np.asarray(lo, np.float64).copy(), np.asarray(hi, np.float64).copy(),
                 leaf_pieces, max_depth, PRUNE_MARGIN)


def _grow(A, d, kept0, nseq, lo0, hi0, leaf_pieces, max_depth, margin):  # type: ignore[no-untyped-def]
    """Depth-first growth of :func:`build_piece_tree`, on an explicit stack."""
    n = A.shape[1]
    dims, values, lefts, rights = [0], [0.0], [0], [0]  # typed by their first entry, dropped at the end
    leaf_ptr = [0]
    items = [0]
    stack_lo, stack_hi, stack_kept = [lo0], [hi0], [kept0]
    stack_depth, stack_parent, stack_side = [0], [-1], [0]
    root = 0
    scratch_c = np.empty(A.shape[0])
    scratch_s = np.empty(A.shape[0])
    while len(stack_lo) > 0:
        lo, hi, kept = stack_lo.pop(), stack_hi.pop(), stack_kept.pop()
        depth, parent, side = stack_depth.pop(), stack_parent.pop(), stack_side.pop()
        mid, rad = 0.5 * (lo + hi), 0.5 * (hi - lo)
        out = np.empty(kept.size, np.int64)
        weight = np.zeros(n)
        q, pos, total = 0, 0, 0
        for _ in range(nseq):
            count = kept[q]
            q += 1
            floor = -np.inf
            for t in range(count):
                k = kept[q + t]
                c, sp = d[k], 0.0
                for j in range(n):
                    c += A[k, j] * mid[j]
                    sp += abs(A[k, j]) * rad[j]
                scratch_c[k], scratch_s[k] = c, sp
                floor = max(floor, c - sp)
            threshold = floor - margin * (1.0 + abs(floor))
            at = pos
            pos += 1
            m = 0
            for t in range(count):
                k = kept[q + t]
                if count == 1 or scratch_c[k] + scratch_s[k] >= threshold:
                    out[pos] = k
                    pos += 1
                    m += 1
            out[at] = m
            total += m
            if m > 1:
                for t in range(at + 1, pos):
                    k = out[t]
                    for j in range(n):
                        weight[j] += abs(A[k, j]) * rad[j]
            q += count
        out = out[:pos]
        if total <= leaf_pieces or depth >= max_depth or weight.max() <= 0.0:
            ref = -len(leaf_ptr)
            for t in range(out.size):
                items.append(out[t])
            leaf_ptr.append(len(items) - 1)
        else:
            j = int(np.argmax(weight))
            ref = len(dims) - 1
            dims.append(j)
            values.append(mid[j])
            lefts.append(0)
            rights.append(0)
            hi_left, lo_right = hi.copy(), lo.copy()
            hi_left[j] = mid[j]
            lo_right[j] = mid[j]
            for branch in range(2):
                stack_lo.append(lo_right if branch == 0 else lo)
                stack_hi.append(hi if branch == 0 else hi_left)
                stack_kept.append(out)
                stack_depth.append(depth + 1)
                stack_parent.append(ref)
                stack_side.append(1 - branch)
        if parent < 0:
            root = ref
        elif side == 0:
            lefts[parent + 1] = ref
        else:
            rights[parent + 1] = ref
    return (root, np.array(dims[1:], np.int64), np.array(values[1:]), np.array(lefts[1:], np.int64),
            np.array(rights[1:], np.int64), np.array(leaf_ptr, np.int64), np.array(items[1:], np.int64))


def _lookup(theta: NDArray[np.float64], F: NDArray[np.float64], I: NDArray[np.int64],  # noqa: E741
            last: NDArray[np.int64], warm: bool, u: NDArray[np.float64]) -> tuple[int, float]:
    """Region (-1 if none) and cost at the physical parameter ``theta``; the first move goes to ``u``.

    With ``warm``, ``last[i]`` is the region sequence ``i`` returned on the previous call: if it
    still contains ``theta`` it is the answer for that sequence (a sequence's regions do not
    overlap), and the search is skipped. ``last`` is updated either way.
    """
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
    for ri in range(I[_R0 + block], I[_R0 + block + 1]):
        r = last[ri] if warm else -1
        if r >= 0 and _inside(theta, F, I, r, n, groups):
            top = _piece_value(theta, F, P, Pb, I[I[_I_RPIECE] + r], n)
            pos += 1 + I[pos]
            if top < best_cost - TIE_TOLERANCE * (1.0 + abs(top)):
                best_region, best_cost = r, top
            continue
        count = I[pos]
        first = pos + 1
        pos += 1 + count
        g, top = -1, -np.inf
        for q in range(first, first + count):
            k = I[q]
            v = _piece_value(theta, F, P, Pb, k, n)
            if v > top:
                g, top = k, v
        if g < 0:
            last[ri] = -1
            continue
        r = _in_group(theta, F, I, g, n, groups)
        if r < 0:
            # Pieces within round-off of the largest (near-copies from neighbouring regions), largest first.
            floor = top - VALUE_TOL * (1.0 + abs(top))
            m = 0
            for q in range(first, first + count):
                k = I[q]
                if k != g and _piece_value(theta, F, P, Pb, k, n) >= floor:
                    m += 1
            if m:
                near = np.empty(m)
                ks = np.empty(m, np.int64)
                m = 0
                for q in range(first, first + count):
                    k = I[q]
                    v = _piece_value(theta, F, P, Pb, k, n)
                    if k != g and v >= floor:
                        near[m], ks[m] = -v, k
                        m += 1
                order = np.argsort(near)
                for q in range(m):
                    r = _in_group(theta, F, I, ks[order[q]], n, groups)
                    if r >= 0:
                        top = -near[order[q]]
                        break
        last[ri] = r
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


def _piece_value(theta, F, P, Pb, k, n):  # type: ignore[no-untyped-def]
    """Value of piece ``k`` at ``theta``."""
    v = F[Pb + k]
    row = P + k * n
    for j in range(n):
        v += F[row + j] * theta[j]
    return v


def _inside(theta, F, I, r, n, groups):  # type: ignore[no-untyped-def]  # noqa: E741
    """Whether region ``r`` contains ``theta``: its bounding box, then its halfspaces."""
    _, _, rlo, rhi, rows_A, rows_b, lower, upper = groups
    box = r * n
    for j in range(n):
        x = theta[j]
        if x < F[lower + box + j] or x > F[upper + box + j]:
            return False
    for row in range(I[rlo + r], I[rhi + r]):
        excess = -F[rows_b + row]
        base = rows_A + row * n
        for j in range(n):
            excess += F[base + j] * theta[j]
        if excess > INSIDE_TOL:
            return False
    return True


def _in_group(theta, F, I, g, n, groups):  # type: ignore[no-untyped-def]  # noqa: E741
    """The first region of piece ``g`` that contains ``theta``, or -1."""
    gptr, gregions = groups[0], groups[1]
    for q in range(I[gptr + g], I[gptr + g + 1]):
        r = I[gregions + q]
        if _inside(theta, F, I, r, n, groups):
            return r
    return -1


if numba is not None:
    _grow = numba.njit(cache=True)(_grow)
    _piece_value = numba.njit(cache=True, nogil=True, inline="always")(_piece_value)
    _inside = numba.njit(cache=True, nogil=True)(_inside)
    _in_group = numba.njit(cache=True, nogil=True)(_in_group)
    lookup = numba.njit(cache=True, nogil=True)(_lookup)
else:  # pragma: no cover
    lookup = _lookup


class TreeLocator:
    """The value-function point location of :class:`~clutch_ros.mpc.locate.ValueLocator` on a pruning tree, compiled.

    Same interface: ``theta`` is the physical parameter and must lie in the box
    (:meth:`in_box`). See the module doc for the method.
    """

    def __init__(self, partition: Partition, *, warm_start: bool = True, leaf_pieces: int = 32,
                 max_depth: int = 14) -> None:
        if numba is None:  # pragma: no cover
            raise RuntimeError("the compiled locator needs numba")
        values = ValueLocator(partition, warm_start=False)
        self.warm_start = warm_start
        self.partition = p = partition
        c, h = p.center, p.halfwidth
        self._lo, self._hi = values._lo, values._hi
        n = c.size
        nu = values._law_K.shape[1]
        # Pieces in the normalised parameter for the tree: a.theta + b = (a * h).th + (a.c + b).
        P, Pb = values._P, values._b
        A_n, d_n = P * h, P @ c + Pb
        eta_n = float(np.clip((values._eta - c[1]) / h[1], -1.0, 1.0))
        roots, ranges, block_ranges = [], [], [0]
        dims_parts, value_parts, left_parts, right_parts, ptr_parts, item_parts = [], [], [], [], [], []
        nodes = leaves = items = 0
        for block, (_, _, spans) in enumerate(values._blocks):
            lo, hi = -np.ones(n), np.ones(n)
            if block == 0:
                lo[1] = eta_n
            else:
                hi[1] = eta_n
            sequences = [np.arange(offset, offset + (b - a)) for _, a, b, offset in spans]
            ranges.extend(sequences)
            block_ranges.append(len(ranges))
            root, dims, split, left, right, leaf_ptr, leaf_items = build_piece_tree(
                A_n, d_n, sequences, lo, hi, leaf_pieces=leaf_pieces, max_depth=max_depth)

            def moved(ref: NDArray[np.int64] | int) -> NDArray[np.int64]:
                ref = np.asarray(ref, np.int64)
                return np.where(ref >= 0, ref + nodes, ref - leaves)

            roots.append(int(moved(root)))
            dims_parts.append(dims)
            value_parts.append(split)
            left_parts.append(moved(left))
            right_parts.append(moved(right))
            ptr_parts.append(leaf_ptr[:-1] + items)
            item_parts.append(leaf_items)
            nodes, leaves, items = nodes + dims.size, leaves + leaf_ptr.size - 1, items + leaf_items.size
        self.nodes, self.leaves = nodes, leaves
        leaf_ptr = np.concatenate([*ptr_parts, [items]]).astype(np.int64)
        all_items = np.concatenate(item_parts).astype(np.int64)
        # Pieces per leaf: every entry but the per-sequence counts.
        counts_per_leaf = np.diff(leaf_ptr)
        self.leaf_pieces = counts_per_leaf - np.repeat(np.diff(block_ranges), [part.size for part in ptr_parts])
        node_dims = np.concatenate(dims_parts).astype(np.int64)
        node_values = np.concatenate(value_parts)
        node_left, node_right = np.concatenate(left_parts), np.concatenate(right_parts)
        gptr, gregions, rpiece = [0], [], np.full(p.nregions, -1, np.int64)
        rlo, rhi = np.zeros(p.nregions, np.int64), np.zeros(p.nregions, np.int64)
        rows_A, rows_b, at = [], [], 0
        volume = np.prod(p.upper - p.lower, axis=1)
        for regions, A, b, starts, _ in values._groups:
            ends = list(starts[1:].tolist()) + [A.shape[0]]
            for r, a, e in zip(regions, starts.tolist(), ends):
                rlo[r], rhi[r] = at + a, at + e
                rpiece[r] = len(gptr) - 1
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
        int_parts = [rpiece, node_dims, node_left, node_right, leaf_ptr, all_items,
                     np.asarray(gptr, np.int64), np.asarray(gregions, np.int64), rlo, rhi]
        float_parts = [c[node_dims] + h[node_dims] * node_values, P.ravel(), Pb, np.vstack(rows_A).ravel(),
                       np.concatenate(rows_b), values._law_K.ravel(), values._law_k.ravel(),
                       lower.ravel(), upper.ravel(), np.array([values._eta])]
        header = np.zeros(_HEADER, np.int64)
        header[[_N, _NU, _ROOT0, _ROOT1, _R0, _R1, _R2]] = [n, nu, *roots, *block_ranges]
        offset = _HEADER
        for slot, part in zip(range(_I_RPIECE, _I_RHI + 1), int_parts):
            header[slot] = offset
            offset += part.size
        offset = 0
        for slot, part in zip(range(_F_SPLIT, _F_ETA + 1), float_parts):
            header[slot] = offset
            offset += part.size
        self._ints = np.ascontiguousarray(np.concatenate([header, *int_parts]), dtype=np.int64)
        self._floats = np.ascontiguousarray(np.concatenate(float_parts), dtype=np.float64)
        self._u = np.zeros(nu)
        self._last = np.full(len(ranges), -1, np.int64)
        self.npieces = values.npieces
        lookup(np.ascontiguousarray(c, dtype=np.float64), self._floats, self._ints, self._last, False, self._u)
        # (that first call compiled the lookup, or loaded it from numba's cache)

    def reset(self) -> None:
        """Forget the regions of the previous call (the warm start)."""
        self._last[:] = -1

    def in_box(self, theta: NDArray[np.float64]) -> bool:
        return bool((theta >= self._lo).all() and (theta <= self._hi).all())

    def locate(self, theta: NDArray[np.float64]) -> Location:
        """Region of least cost containing ``theta`` (region -1 if none), and its cost."""
        region, cost = lookup(theta, self._floats, self._ints, self._last, self.warm_start, self._u)
        return Location(region, cost)

    def first_move(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64] | None, Location]:
        """First move ``u_0`` (Nm) at ``theta``, and where it was found."""
        region, cost = lookup(theta, self._floats, self._ints, self._last, self.warm_start, self._u)
        return (self._u.copy() if region >= 0 else None), Location(region, cost)
