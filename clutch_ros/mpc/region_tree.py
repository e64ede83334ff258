"""Offline half of :class:`~clutch_ros.mpc.kernel.TreeLocator`: the tree of boxes, the neighbours, the feasible sets.

:func:`locator_arrays` turns a partition into the two flat arrays the compiled
lookup reads (layout in :mod:`~clutch_ros.mpc.layout`): the tree of boxes that
lists, per leaf, the regions that can hold its points (:func:`build_region_tree`),
each region's bounding box, rows and neighbours across each row
(:func:`_neighbours`), and per mode sequence the halfspaces of its feasible set
proven by LP (:func:`_domain_rows`). It takes seconds (minutes at N = 3), so the
arrays are kept for the process and in :func:`cache_dir`, under a hash of the
partition.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from clutch_ros.mpc import layout
from clutch_ros.mpc.locate import ValueLocator
from clutch_ros.mpc.lp import solve_lp
from clutch_ros.mpc.partition import Partition, box_rows
from clutch_ros.mpc.problem import MpcProblem

__all__ = ["build_region_tree", "locator_arrays", "cache_dir"]

TOUCH_TOL = 1e-7
"""Slack (normalised parameter) under which a region still counts as meeting a box of the tree."""
PRUNE_MARGIN = 1e-8
"""Relative margin a piece's top must fall below the largest bottom before its regions are dropped from a box."""
_NEIGHBOURS = 8
"""Regions listed across each row for the walk, those whose bounding boxes overlap the region's the most."""
_CACHE: dict[tuple[object, ...], tuple[NDArray[np.float64], NDArray[np.int64], dict[str, Any]]] = {}


def build_region_tree(A: NDArray[np.float64], b: NDArray[np.float64], offsets: NDArray[np.int64],
                      lower: NDArray[np.float64], upper: NDArray[np.float64], sequence: NDArray[np.int64],
                      piece: NDArray[np.int64], piece_A: NDArray[np.float64], piece_d: NDArray[np.float64], *,
                      leaf_regions: int = 1, max_depth: int = 18) -> tuple[int, NDArray[np.int64], NDArray[np.float64],
                                                                    NDArray[np.int64], NDArray[np.int64],
                                                                    NDArray[np.int64], NDArray[np.int64]]:
    """The tree of boxes over ``[-1, 1]^n`` whose leaves list the regions that can contain their points.

    Region ``r`` has the rows ``A[offsets[r]:offsets[r + 1]] th <= b[...]``, the bounding
    box ``[lower[r], upper[r]]``, the mode sequence ``sequence[r]`` and the value piece
    ``piece_A[piece[r]] th + piece_d[piece[r]]`` (all in the normalised parameter ``th``).
    A box keeps a region unless the region's bounding box misses it, one of its rows
    is violated over the whole box, or its piece's largest value in the box is below
    the smallest value there of another piece of its sequence (the sequence's value
    is the largest of its pieces, so that piece is never the value in the box).
    A box is split at its middle, along the coordinate that leaves the fewest regions
    in the fuller half, while some sequence keeps more than ``leaf_regions`` regions
    and the depth is below ``max_depth``.

    Returns the root (a node index, or ``-l - 1`` for leaf ``l``), per node its
    ``dimension``, split ``value`` (``th[dim] <= value`` goes left), ``left`` and
    ``right`` child (the same encoding as the root), and the leaves: leaf ``l`` is
    ``items[leaf_ptr[l]:leaf_ptr[l + 1]]``, its regions ordered by sequence and, within
    a sequence, by the volume of their bounding box inside the leaf, largest first.
    """
    nseq = int(sequence.max()) + 1 if sequence.size else 1
    return _grow(np.ascontiguousarray(A, np.float64), np.ascontiguousarray(b, np.float64),
                 np.ascontiguousarray(offsets, np.int64), np.ascontiguousarray(lower, np.float64),
                 np.ascontiguousarray(upper, np.float64), np.ascontiguousarray(sequence, np.int64),
                 np.ascontiguousarray(piece, np.int64), np.ascontiguousarray(piece_A, np.float64),
                 np.ascontiguousarray(piece_d, np.float64), nseq, leaf_regions, max_depth, TOUCH_TOL, PRUNE_MARGIN)


def _half(cand, lo, hi, j, side, least, row_at, pc, ps, A, offsets, lower, upper, sequence, piece, piece_A, nseq,
          tol, margin, tops, floors):  # type: ignore[no-untyped-def]
    """The regions of ``cand`` that can meet one half of the box ``[lo, hi]`` (see :func:`build_region_tree`).

    The half is ``th[j] <= mid`` (``side`` 0) or ``th[j] >= mid`` (``side`` 1). ``least[row_at[t] + i]``
    is the least value over the whole box of row ``i`` of region ``cand[t]`` (minus its bound),
    ``pc[t] -/+ ps[t]`` the range there of its piece; halving coordinate ``j`` moves each by one term.
    """
    mid, rad = 0.5 * (lo[j] + hi[j]), 0.5 * (hi[j] - lo[j])
    out = np.empty(cand.size, np.int64)
    m = 0
    floors[:] = -np.inf
    for t in range(cand.size):
        r = cand[t]
        if (lower[r, j] > mid + tol) if side == 0 else (upper[r, j] < mid - tol):
            continue
        ok = True
        base = offsets[r]
        for i in range(offsets[r + 1] - base):
            a = A[base + i, j]
            if least[row_at[t] + i] + (max(-a, 0.0) if side == 0 else max(a, 0.0)) * rad > tol:
                ok = False
                break
        if not ok:
            continue
        a = piece_A[piece[r], j]
        c = pc[t] + (0.5 * a * rad if side == 1 else -0.5 * a * rad)
        spread = ps[t] - 0.5 * abs(a) * rad
        tops[m] = c + spread
        q = sequence[r]
        floors[q] = max(floors[q], c - spread)
        out[m] = r
        m += 1
    kept = 0
    for t in range(m):
        floor = floors[sequence[out[t]]]
        if tops[t] >= floor - margin * (1.0 + abs(floor)):
            out[kept] = out[t]
            kept += 1
    return out[:kept]


def _most_per_sequence(cand, sequence, counts):  # type: ignore[no-untyped-def]
    counts[:] = 0
    for t in range(cand.size):
        counts[sequence[cand[t]]] += 1
    return counts.max()


def _grow(A, b, offsets, lower, upper, sequence, piece, piece_A, piece_d, nseq, leaf_regions, max_depth, tol,
          margin):  # type: ignore[no-untyped-def]
    """Depth-first growth of :func:`build_region_tree`, on an explicit stack."""
    n = A.shape[1]
    nregions = offsets.size - 1
    tops = np.empty(nregions)
    floors = np.empty(nseq)
    counts = np.empty(nseq, np.int64)
    dims, values, lefts, rights = [0], [0.0], [0], [0]  # typed by their first entry, dropped at the end
    leaf_ptr = [0]
    items = [0]
    lo0, hi0 = -np.ones(n), np.ones(n)
    cand0 = np.arange(nregions)
    stack_lo, stack_hi, stack_cand = [lo0], [hi0], [cand0]
    stack_depth, stack_parent, stack_side = [0], [-1], [0]
    root = 0
    while len(stack_lo) > 0:
        lo, hi, cand = stack_lo.pop(), stack_hi.pop(), stack_cand.pop()
        depth, parent, side = stack_depth.pop(), stack_parent.pop(), stack_side.pop()
        split = -1
        if depth < max_depth and _most_per_sequence(cand, sequence, counts) > leaf_regions:
            # Least value over this box of every row of every region, and the range of every piece.
            row_at = np.empty(cand.size, np.int64)
            total = 0
            for t in range(cand.size):
                row_at[t] = total
                total += offsets[cand[t] + 1] - offsets[cand[t]]
            least = np.empty(total)
            pc, ps = np.empty(cand.size), np.empty(cand.size)
            for t in range(cand.size):
                r = cand[t]
                for i in range(offsets[r + 1] - offsets[r]):
                    row = offsets[r] + i
                    v = -b[row]
                    for j in range(n):
                        a = A[row, j]
                        v += a * (lo[j] if a > 0.0 else hi[j])
                    least[row_at[t] + i] = v
                k = piece[r]
                c, spread = piece_d[k], 0.0
                for j in range(n):
                    c += piece_A[k, j] * 0.5 * (lo[j] + hi[j])
                    spread += abs(piece_A[k, j]) * 0.5 * (hi[j] - lo[j])
                pc[t], ps[t] = c, spread
            best = 6 * cand.size
            for j in range(n):
                left = _half(cand, lo, hi, j, 0, least, row_at, pc, ps, A, offsets, lower, upper, sequence, piece,
                             piece_A, nseq, tol, margin, tops, floors)
                right = _half(cand, lo, hi, j, 1, least, row_at, pc, ps, A, offsets, lower, upper, sequence, piece,
                              piece_A, nseq, tol, margin, tops, floors)
                score = 4 * max(left.size, right.size) + left.size + right.size
                if score < best:
                    best, split, cand_left, cand_right = score, j, left, right
        if split < 0:
            ref = -len(leaf_ptr)
            # By sequence, then by the volume of the bounding box inside this box, largest first.
            key = np.empty(cand.size)
            for t in range(cand.size):
                r = cand[t]
                v = 1.0
                for j in range(n):
                    v *= max(min(upper[r, j], hi[j]) - max(lower[r, j], lo[j]), 0.0) / (hi[j] - lo[j])
                key[t] = sequence[r] * 4.0 - v
            order = np.argsort(key, kind="mergesort")
            for t in range(cand.size):
                items.append(cand[order[t]])
            leaf_ptr.append(len(items) - 1)
        else:
            ref = len(dims) - 1
            mid = 0.5 * (lo[split] + hi[split])
            dims.append(split)
            values.append(mid)
            lefts.append(0)
            rights.append(0)
            hl, lr = hi.copy(), lo.copy()
            hl[split], lr[split] = mid, mid
            stack_lo.append(lr)
            stack_hi.append(hi)
            stack_cand.append(cand_right)
            stack_depth.append(depth + 1)
            stack_parent.append(ref)
            stack_side.append(1)
            stack_lo.append(lo)
            stack_hi.append(hl)
            stack_cand.append(cand_left)
            stack_depth.append(depth + 1)
            stack_parent.append(ref)
            stack_side.append(0)
        if parent < 0:
            root = ref
        elif side == 0:
            lefts[parent + 1] = ref
        else:
            rights[parent + 1] = ref
    return (root, np.array(dims[1:], np.int64), np.array(values[1:]), np.array(lefts[1:], np.int64),
            np.array(rights[1:], np.int64), np.array(leaf_ptr, np.int64), np.array(items[1:], np.int64))


def _preorder(root, dims, split, left, right, leaf_ptr):  # type: ignore[no-untyped-def]
    """The tree as records ``[value, dim, right]`` in depth-first order, each left child right after its parent.

    A leaf's record is ``[first, -1, end]``: its items are ``first:end``.
    """
    count = dims.size + leaf_ptr.size - 1
    out = np.empty((count, 3))
    stack = [root]
    at = 0
    pending = [-1]
    while len(stack) > 0:
        ref = stack.pop()
        parent = pending.pop()
        if parent >= 0:
            out[parent, 2] = at
        if ref >= 0:
            out[at, 0], out[at, 1] = split[ref], dims[ref]
            stack.append(right[ref])
            pending.append(at)
            stack.append(left[ref])
            pending.append(-1)
        else:
            leaf = -ref - 1
            out[at, 0], out[at, 1], out[at, 2] = leaf_ptr[leaf], -1.0, leaf_ptr[leaf + 1]
        at += 1
    return out


def cache_dir() -> Path | None:
    """Where built locators are kept between processes: ``$CLUTCH_ROS_CACHE_DIR``, else ``~/.cache/clutch_ros``.

    ``CLUTCH_ROS_CACHE_DIR=""`` turns the disk cache off, and so does a process without a home directory.
    """
    path = os.environ.get("CLUTCH_ROS_CACHE_DIR")
    if path is None:
        try:
            return Path.home() / ".cache" / "clutch_ros"
        except RuntimeError:
            return None
    return Path(path) if path else None


def locator_arrays(p: Partition, problem: MpcProblem | None, leaf_regions: int,
           max_depth: int) -> tuple[NDArray[np.float64], NDArray[np.int64], dict[str, Any]]:
    """:func:`_build`, kept for the process and in :func:`cache_dir`, keyed by the partition's contents.

    A cached file that cannot be read, or whose arrays do not fit, is built again.
    """
    h = hashlib.sha256()
    for part in (p.A, p.b, p.offsets, p.sequence, p.law, p.cost_linear, p.cost_constant, p.lower, p.upper):
        h.update(np.ascontiguousarray(part).tobytes())
    if problem is not None:
        h.update(problem.identity("")["digest"].encode())  # type: ignore[union-attr]
    key = (h.hexdigest()[:24], problem is not None, leaf_regions, max_depth, layout.VERSION)
    if key in _CACHE:
        return _CACHE[key]
    folder = cache_dir()
    path = folder / ("locator-{}-{}-{}-{}-v{}.npz".format(*key)) if folder is not None else None
    state = None
    if path is not None and path.is_file():
        try:
            with np.load(path) as z:
                floats, ints = z["floats"], z["ints"]
                stats = {"nodes": int(z["nodes"]), "leaves": int(z["leaves"]), "leaf_regions": z["leaf_regions"],
                         "domain_rows": z["domain_rows"], "pieces": int(z["pieces"])}
            if ints.dtype == np.int64 and floats.dtype == np.float64 and ints.size > layout.HEADER \
                    and ints[layout.NSEQ] == p.modes.shape[0] and ints[layout.LAST] + ints[layout.NSEQ] <= ints.size \
                    and ints[layout.F_DOMAIN] <= floats.size:
                state = (floats, ints, stats)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            state = None
    if state is None:
        state = _build(p, problem, leaf_regions, max_depth)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz", delete=False) as tmp:
                    np.savez(tmp, floats=state[0], ints=state[1], **state[2])
                os.replace(tmp.name, path)
            except OSError:
                pass
    _CACHE[key] = state
    return state


def _build(p: Partition, problem: MpcProblem | None, leaf_regions: int,
           max_depth: int) -> tuple[NDArray[np.float64], NDArray[np.int64], dict[str, Any]]:
    """The float and integer arrays of :class:`TreeLocator` for ``p``, and figures of the tree."""
    values = ValueLocator(p, warm_start=False)
    c, h = p.center, p.halfwidth
    n, nu, nseq = c.size, values.law_gain.shape[1], p.modes.shape[0]
    # Each region's halfspaces in the physical parameter (the box rows dropped), from its piece's group.
    rpiece = np.full(p.nregions, -1, np.int64)
    rows: list[NDArray[np.float64]] = [np.zeros((0, n + 1))] * p.nregions
    for g, (regions, A, b, starts, _) in enumerate(values.piece_regions):
        ends = list(starts[1:].tolist()) + [A.shape[0]]
        for r, a, e in zip(regions, starts.tolist(), ends):
            rpiece[r] = g
            rows[r] = np.hstack([A[a:e], b[a:e, None]])
    own = _own_rows(p)
    across = _neighbours(p, own)
    # Halfspaces of each sequence's feasible set, in the physical parameter: a point outside one
    # lies in none of the sequence's regions, and the leaf's regions of that sequence are skipped.
    domain = _domain_rows(problem, p, own, across) if problem is not None else [np.zeros((0, n + 1))] * nseq
    domain = [np.hstack([D[:, :n] / h, D[:, n:] + (D[:, :n] / h) @ c[:, None]]) for D in domain]
    domain_ptr = np.concatenate([[0], np.cumsum([D.shape[0] for D in domain])]).astype(np.int64)
    # Bounding boxes in the physical parameter, widened by the halfspace tolerance.
    lower, upper = c + h * p.lower, c + h * p.upper
    slack = 1e-7 * (1.0 + np.abs(lower) + np.abs(upper))
    lower, upper = lower - slack, upper + slack
    # Pieces in the normalised parameter for the tree: a.theta + b = (a * h).th + (a.c + b).
    P, Pb = values.piece_slopes, values.piece_offsets
    root, dims, split, left, right, leaf_ptr, items = build_region_tree(
        p.A, p.b, p.offsets, p.lower, p.upper, p.sequence.astype(np.int64), rpiece, P * h, P @ c + Pb,
        leaf_regions=leaf_regions, max_depth=max_depth)
    # Split values in the physical parameter: th[j] <= v  <=>  theta[j] <= c[j] + h[j] v.
    # A leaf also holds one count per sequence (see below).
    records = _preorder(root, dims, c[dims] + h[dims] * split, left, right,
                        leaf_ptr + nseq * np.arange(leaf_ptr.size) + layout.HEADER)
    sizes = np.array([2 + 2 * n + rows[r].shape[0] * (n + 3) for r in range(p.nregions)], np.int64)
    block_at = records.size + np.concatenate([[0], np.cumsum(sizes)[:-1]])
    # The regions across each row, listed after the header, the leaves, the pieces and the warm start.
    lists_at = layout.HEADER + items.size + (leaf_ptr.size - 1) * nseq + p.nregions + nseq
    flat = [nb for region in across for nb in region]
    ends = lists_at + np.cumsum([nb.size for nb in flat])
    lists = block_at[np.concatenate(flat)] if flat else np.zeros(0, np.int64)
    blocks, k = [], 0
    for r in range(p.nregions):
        m = rows[r].shape[0]
        first = ends[k - 1] if k else lists_at
        span = np.column_stack([np.r_[first, ends[k:k + m - 1]], ends[k:k + m]]) if m else np.zeros((0, 2))
        blocks.append(np.concatenate([[r, m], lower[r], upper[r], np.hstack([rows[r], span]).ravel()]))
        k += m
    float_parts = [records.ravel(), *blocks, P.ravel(), Pb, values.law_gain.ravel(), values.law_offset.ravel(),
                   np.zeros(nu), np.vstack(domain).ravel()]
    at = np.concatenate([[0], np.cumsum([part.size for part in float_parts])])
    header = np.zeros(layout.HEADER, np.int64)
    header[[layout.N, layout.NU, layout.NSEQ]] = [n, nu, nseq]
    header[layout.I_RPIECE] = layout.HEADER + items.size + (leaf_ptr.size - 1) * nseq
    header[layout.LAST] = header[layout.I_RPIECE] + p.nregions
    header[layout.I_DOMAIN] = lists_at + lists.size
    header[[layout.F_P, layout.F_PB, layout.F_LAW_GAIN, layout.F_LAW_OFFSET, layout.F_U, layout.F_DOMAIN]] = at[-7:-1]
    # Each leaf as, per sequence, the number of its regions and then their blocks.
    leaf_of = np.repeat(np.arange(leaf_ptr.size - 1), np.diff(leaf_ptr))
    seq_of = p.sequence.astype(np.int64)[items]
    counts = np.bincount(leaf_of * nseq + seq_of, minlength=(leaf_ptr.size - 1) * nseq).reshape(-1, nseq)
    tagged = np.empty(items.size + counts.size, np.int64)
    at_leaf = leaf_ptr[:-1] + nseq * np.arange(leaf_ptr.size - 1)
    before = np.cumsum(counts, axis=1) - counts        # regions of lower sequences in the leaf
    tagged[(at_leaf[:, None] + before + np.arange(nseq)).ravel()] = counts.ravel()
    rank = np.arange(items.size) - leaf_ptr[leaf_of]   # place in the leaf, sorted by sequence
    tagged[at_leaf[leaf_of] + rank + seq_of + 1] = block_at[items]
    ints = np.ascontiguousarray(np.concatenate([header, tagged, rpiece, np.full(nseq, -1), lists, domain_ptr]),
                                dtype=np.int64)
    floats = np.ascontiguousarray(np.concatenate(float_parts), dtype=np.float64)
    stats = {"nodes": dims.size, "leaves": leaf_ptr.size - 1, "leaf_regions": np.diff(leaf_ptr),
             "domain_rows": np.diff(domain_ptr), "pieces": values.npieces}
    return floats, ints, stats


def _own_rows(p: Partition) -> list[NDArray[np.float64]]:
    """Each region's rows ``[a | b]`` but the faces of the box, in the normalised parameter."""
    out = []
    for r in range(p.nregions):
        A, b = p.region_rows(r)
        keep = ~box_rows(A, b)
        out.append(np.hstack([A[keep], b[keep, None]]))
    return out


def _neighbours(p: Partition, own: list[NDArray[np.float64]], decimals: int = 6) -> list[list[NDArray[np.int64]]]:
    """For each region and each of its rows ``own`` (:func:`_own_rows`), the regions of its sequence across that row.

    Two regions lie across one row from each other when one has the row's hyperplane with the
    opposite orientation (rows are of unit norm in the normalised parameter; compared after
    rounding to ``decimals``).
    """
    owner = [np.full(rows_r.shape[0], r) for r, rows_r in enumerate(own)]
    owner_all = np.concatenate(owner)
    rows = np.vstack(own)
    seq = p.sequence[owner_all].astype(float)[:, None]
    scale = 10.0 ** decimals
    own = np.hstack([seq, np.round(rows * scale)])
    flip = np.hstack([seq, np.round(-rows * scale)])
    _, ids = np.unique(np.vstack([own, flip]), axis=0, return_inverse=True)
    ids = ids.ravel()
    own_id, flip_id = ids[:len(rows)], ids[len(rows):]
    order = np.argsort(own_id, kind="stable")
    sorted_ids = own_id[order]
    lo, hi = np.searchsorted(sorted_ids, flip_id, "left"), np.searchsorted(sorted_ids, flip_id, "right")
    flat, counts = _touching(owner_all, owner_all[order], lo, hi, p.lower, p.upper, 1e-7, _NEIGHBOURS)
    ends = np.cumsum(counts)
    out: list[list[NDArray[np.int64]]] = []
    k = 0
    for rows_r in owner:
        out.append([flat[ends[i] - counts[i]:ends[i]] for i in range(k, k + rows_r.size)])
        k += rows_r.size
    return out


def _touching(owner, sorted_owner, lo, hi, lower, upper, tol, most):  # type: ignore[no-untyped-def]
    """Per row, the regions ``sorted_owner[lo:hi]`` but its own whose bounding box meets its region's.

    At most ``most`` per row: those whose bounding boxes overlap its region's the most.
    """
    n = lower.shape[1]
    counts = np.zeros(owner.size, np.int64)
    flat = np.empty(owner.size * most, np.int64)
    m = 0
    for k in range(owner.size):
        r = owner[k]
        found = []
        overlap = []
        for q in range(lo[k], hi[k]):
            other = sorted_owner[q]
            if other == r:
                continue
            v = 1.0
            for j in range(n):
                side = min(upper[other, j], upper[r, j]) - max(lower[other, j], lower[r, j])
                if side < -tol:
                    v = -1.0
                    break
                v *= max(side, tol)
            if v >= 0.0:
                found.append(other)
                overlap.append(-v)
        if len(found) > 0:
            order = np.argsort(np.array(overlap), kind="mergesort")
            for t in range(min(most, len(found))):
                flat[m] = found[order[t]]
                m += 1
                counts[k] += 1
    return flat[:m], counts


def _domain_rows(problem: MpcProblem, p: Partition, own: list[NDArray[np.float64]],
                 across: list[list[NDArray[np.int64]]], decimals: int = 6) -> list[NDArray[np.float64]]:
    """Per sequence, halfspaces ``[a | b]`` (normalised parameter) that hold on its whole feasible set.

    The candidates are the region rows ``own`` (:func:`_own_rows`) with no region across them (the
    border of the regions' union). One LP per distinct candidate, over the decision and the
    parameter, proves that the program has no feasible point beyond it; a candidate that fails (a
    row inside the feasible set, whose neighbour the partition lacks) is dropped.
    """
    out = []
    for s, prog in enumerate(problem.sequences):
        rows = []
        for r in np.flatnonzero(p.sequence == s).tolist():
            rows.extend(row for row, nb in zip(own[r], across[r]) if nb.size == 0)
        if not rows:
            out.append(np.zeros((0, p.center.size + 1)))
            continue
        candidates = np.unique(np.round(np.array(rows), decimals), axis=0)
        nz, d = prog.nz, p.center.size
        # G z - S th <= w, T th <= t, -1 <= th <= 1 over [z, th].
        M = np.vstack([np.hstack([prog.G, -prog.S]), np.hstack([np.zeros((prog.T.shape[0], nz)), prog.T]),
                       np.hstack([np.zeros((d, nz)), np.eye(d)]), np.hstack([np.zeros((d, nz)), -np.eye(d)])])
        upper = np.concatenate([prog.w, prog.t, np.ones(2 * d)])
        kept = []
        for row in candidates:
            a, beta = row[:d] / np.linalg.norm(row[:d]), row[d] / np.linalg.norm(row[:d])
            x = solve_lp(np.concatenate([np.zeros(nz), -a]), M, upper)
            if x is not None and a @ x[nz:] <= beta + 1e-7:
                kept.append(np.r_[a, beta + 1e-7])
        out.append(np.array(kept).reshape(-1, d + 1))
    return out


_half = numba.njit(cache=True)(_half)
_most_per_sequence = numba.njit(cache=True)(_most_per_sequence)
_grow = numba.njit(cache=True)(_grow)
_preorder = numba.njit(cache=True)(_preorder)
_touching = numba.njit(cache=True)(_touching)
