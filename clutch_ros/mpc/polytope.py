"""Compiled linear programs over one small polytope ``{x : A x <= b}``: Chebyshev balls, bounding box, facets.

Building a critical region (:mod:`~clutch_ros.mpc.mpqp`) asks many LPs of the same
polytope in seven dimensions: its Chebyshev ball, the 14 ends of its bounding
box, whether each of its 80 or so rows is a facet, and a point well inside each
facet. Through a general solver each of them costs a call from Python and a cold
start. Here they are solved in machine code (numba) by a vertex simplex in the
space of ``x``:

* a vertex is ``n`` linearly independent tight rows (the basis) and the inverse
  of their matrix; from it the simplex leaves the row whose multiplier is most
  negative and takes the first row met along the edge (Bland's rule after a few
  steps that do not move, against cycling), with a fresh inverse every
  :data:`_REFACTOR` steps;
* a vertex is reached from any feasible point by walking along the objective
  projected onto the tight rows' null space, picking up one row per step;
* the bounding box and the redundancy tests share one polytope, so each LP
  starts at the vertex where the previous one ended and needs a few steps;
* a row can only be a facet if its largest value over the polytope reaches its
  bound; for those rows the relative Chebyshev ball (the largest ball inside
  the facet) is the Chebyshev LP of the facet's own six-dimensional
  coordinates, from the vertex that reached the bound.

Every routine reports failure (an iteration cap, a singular basis, an
unbounded direction) instead of guessing; the caller then asks the general
solver, so the result never depends on this code converging.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["region_facets", "facet_extreme", "facet_probes", "first_holding", "distinct_rows", "OK"]

OK = 1
"""Status of a routine that converged."""

_RADIUS_CAP = 2.0
_PIVOT = 1e-9
_FEASIBLE = 1e-9
_DUAL = 1e-10
_REFACTOR = 20
_MAXIT = 400
_REACH = 1e-7
BLOCK = 64
"""Entries per block of :func:`first_holding`'s lists."""


def _slacks(A, b, x, s):  # type: ignore[no-untyped-def]
    for i in range(A.shape[0]):
        v = b[i]
        for q in range(A.shape[1]):
            v -= A[i, q] * x[q]
        s[i] = v


def _ratio(A, s, d, tight, ad):  # type: ignore[no-untyped-def]
    """The row to take along ``d`` (``ad = A d`` on the rows not ``tight``); -1 if none blocks.

    Harris's two-pass test: of the rows that block within a small tolerance
    of the first, the steepest, which keeps the basis well conditioned.
    """
    m, n = A.shape
    dn = 0.0
    for q in range(n):
        dn += d[q] * d[q]
    piv = _PIVOT * np.sqrt(dn)
    reach = np.inf
    for i in range(m):
        if tight[i]:
            continue
        v = 0.0
        for q in range(n):
            v += A[i, q] * d[q]
        ad[i] = v
        if v > piv:
            reach = min(reach, (max(s[i], 0.0) + _FEASIBLE) / v)
    enter, slope = -1, 0.0
    for i in range(m):
        if not tight[i] and ad[i] > piv and max(s[i], 0.0) / ad[i] <= reach and ad[i] > slope:
            enter, slope = i, ad[i]
    return enter


def _move(x, s, d, ad, tight, step):  # type: ignore[no-untyped-def]
    for q in range(x.shape[0]):
        x[q] += step * d[q]
    for i in range(s.shape[0]):
        if not tight[i]:
            s[i] -= step * ad[i]


def _vertex(A, b, x, s, c, basis, Binv, tight, given):  # type: ignore[no-untyped-def]
    """Move the feasible point ``x`` to a vertex without lowering ``c'x``; fill ``s``, ``basis``, ``Binv``, ``tight``.

    The rows ``given`` (tight at ``x``) join the basis first, those that are
    independent of the ones before them, so a point on an edge is one step
    from a vertex.
    """
    m, n = A.shape
    U = np.zeros((n, n))
    p = np.empty(n)
    v = np.empty(n)
    ad = np.zeros(m)
    tight[:] = False
    _slacks(A, b, x, s)
    cn = np.sqrt(c @ c)
    k = 0
    for g in given:
        if k == n:
            break
        if _orthogonal(U, k, A[g], v) >= 1e-9:
            U[k] = v
            basis[k] = g
            tight[g] = True
            k += 1
    while k < n:
        # Along the objective in the null space of the tight rows; if it has none there, any direction of that space.
        free = _orthogonal(U, k, c, p) <= 1e-9 * max(1.0, cn)
        if free:
            best = 0.0
            for e in range(n):
                v[:] = 0.0
                v[e] = 1.0
                vn = _orthogonal(U, k, v, v)
                if vn > best:
                    best = vn
                    p[:] = v
        enter = _ratio(A, s, p, tight, ad)
        if enter < 0 and free:
            p[:] = -p
            enter = _ratio(A, s, p, tight, ad)
        if enter < 0:
            return False
        _move(x, s, p, ad, tight, max(s[enter], 0.0) / ad[enter])
        tight[enter] = True
        basis[k] = enter
        if _orthogonal(U, k, A[enter], v) < 1e-9:
            return False
        U[k] = v
        k += 1
    return _refactor(A, b, x, s, basis, Binv)


def _orthogonal(U, k, a, out):  # type: ignore[no-untyped-def]
    """``out``: ``a`` less its part in the span of the orthonormal rows ``U[:k]``, normalised; its norm before that."""
    n = a.shape[0]
    for r in range(n):
        out[r] = a[r]
    for _ in range(2):
        for q in range(k):
            dot = 0.0
            for r in range(n):
                dot += U[q, r] * out[r]
            for r in range(n):
                out[r] -= dot * U[q, r]
    norm = 0.0
    for r in range(n):
        norm += out[r] * out[r]
    norm = np.sqrt(norm)
    if norm > 0.0:
        for r in range(n):
            out[r] /= norm
    return norm


def _invert(B, out):  # type: ignore[no-untyped-def]
    """``out = B^-1`` by Gauss-Jordan elimination with partial pivoting (``B`` is overwritten); False if singular."""
    n = B.shape[0]
    for q in range(n):
        for r in range(n):
            out[q, r] = 1.0 if q == r else 0.0
    for col in range(n):
        pivot = col
        for q in range(col + 1, n):
            if abs(B[q, col]) > abs(B[pivot, col]):
                pivot = q
        if abs(B[pivot, col]) < 1e-11:
            return False
        if pivot != col:
            for r in range(n):
                B[col, r], B[pivot, r] = B[pivot, r], B[col, r]
                out[col, r], out[pivot, r] = out[pivot, r], out[col, r]
        inv = 1.0 / B[col, col]
        for r in range(n):
            B[col, r] *= inv
            out[col, r] *= inv
        for q in range(n):
            if q != col:
                f = B[q, col]
                if f != 0.0:
                    for r in range(n):
                        B[q, r] -= f * B[col, r]
                        out[q, r] -= f * out[col, r]
    return True


def _refactor(A, b, x, s, basis, Binv):  # type: ignore[no-untyped-def]
    """A fresh inverse of the basis and the vertex it defines; False if the basis is singular."""
    n = A.shape[1]
    B = np.empty((n, n))
    for k in range(n):
        for q in range(n):
            B[k, q] = A[basis[k], q]
    if not _invert(B, Binv):
        return False
    for q in range(n):
        v = 0.0
        for k in range(n):
            v += Binv[q, k] * b[basis[k]]
        x[q] = v
    _slacks(A, b, x, s)
    return True


def _multipliers(Binv, c, y):  # type: ignore[no-untyped-def]
    n = c.shape[0]
    for k in range(n):
        v = 0.0
        for q in range(n):
            v += Binv[q, k] * c[q]
        y[k] = v


def _climb(A, b, c, x, s, basis, Binv, tight):  # type: ignore[no-untyped-def]
    """Maximise ``c'x`` by the simplex from the vertex ``basis``; True at a verified optimum."""
    m, n = A.shape
    y = np.empty(n)
    d = np.empty(n)
    w = np.empty(n)
    ad = np.zeros(m)
    bland = False
    still = 0
    scale = max(1.0, np.sqrt(c @ c))
    for it in range(_MAXIT):
        _multipliers(Binv, c, y)
        leave = -1
        worst = -_DUAL * scale
        for k in range(n):
            if y[k] < -_DUAL * scale:
                if bland:
                    if leave < 0 or basis[k] < basis[leave]:
                        leave = k
                elif y[k] < worst:
                    worst, leave = y[k], k
        if leave < 0:
            if it == 0:
                return True
            # Optimal for this basis: check it afresh.
            if not _refactor(A, b, x, s, basis, Binv):
                return False
            _multipliers(Binv, c, y)
            for k in range(n):
                if y[k] < -1e3 * _DUAL * scale:
                    break
            else:
                for i in range(m):  # noqa: SIM110 - numba compiles no generator expression
                    if s[i] < -10.0 * _FEASIBLE:
                        return False
                return True
            continue
        for q in range(n):
            d[q] = -Binv[q, leave]
        enter = _ratio(A, s, d, tight, ad)
        if enter < 0:
            return False
        step = max(s[enter], 0.0) / ad[enter]
        if step <= 1e-12:
            still += 1
            bland = bland or still > 8
        else:
            still = 0
            bland = False
        _move(x, s, d, ad, tight, step)
        for q in range(n):
            v = 0.0
            for k in range(n):
                v += A[enter, k] * Binv[k, q]
            w[q] = v
        w[leave] -= 1.0
        slope = ad[enter]
        for q in range(n):
            for r in range(n):
                Binv[q, r] -= d[q] * w[r] / slope
        tight[basis[leave]] = False
        s[basis[leave]] = step
        tight[enter] = True
        basis[leave] = enter
        if (it + 1) % _REFACTOR == 0 and not _refactor(A, b, x, s, basis, Binv):
            return False
    return False


def _maximise(A, b, c, x, given):  # type: ignore[no-untyped-def]
    """``max c'x`` over ``A x <= b`` from the feasible point ``x``, rows ``given`` tight there.

    ``x`` is overwritten with the optimum.
    """
    m, n = A.shape
    basis = np.zeros(n, dtype=np.int64)
    Binv = np.zeros((n, n))
    tight = np.zeros(m, dtype=np.bool_)
    s = np.zeros(m)
    if not _vertex(A, b, x, s, c, basis, Binv, tight, given):
        return False
    return _climb(A, b, c, x, s, basis, Binv, tight)


def _chebyshev(A, b, start, given):  # type: ignore[no-untyped-def]
    """Centre and radius (capped at 2) of the largest ball in ``A x <= b``, rows of any norm; ok flag.

    ``given``: rows tight at ``start`` (see :func:`_vertex`).
    """
    m, n = A.shape
    M = np.zeros((m + 1, n + 1))
    r = np.zeros(m + 1)
    z = np.zeros(n + 1)
    z[:n] = start
    r0 = _RADIUS_CAP
    for i in range(m):
        norm = 0.0
        room = b[i]
        for q in range(n):
            M[i, q] = A[i, q]
            norm += A[i, q] * A[i, q]
            room -= A[i, q] * start[q]
        M[i, n] = np.sqrt(norm)
        r[i] = b[i]
        if norm > 0.0:
            r0 = min(r0, room / M[i, n])
    M[m, n] = 1.0
    r[m] = _RADIUS_CAP
    z[n] = r0
    c = np.zeros(n + 1)
    c[n] = 1.0
    ok = _maximise(M, r, c, z, given)
    return z[:n].copy(), z[n], ok


def _null_space(a):  # type: ignore[no-untyped-def]
    """Orthonormal basis (columns) of the hyperplane orthogonal to the unit vector ``a``, and the reflection behind it.

    The reflection ``H = I - 2 v v'/(v'v)`` maps ``a`` onto coordinate axis
    ``p`` (up to sign); its other columns are the basis.
    """
    n = a.shape[0]
    p = np.argmax(np.abs(a))
    v = a.copy()
    v[p] += 1.0 if a[p] >= 0.0 else -1.0
    scale = 2.0 / (v @ v)
    N = np.empty((n, n - 1))
    for q in range(n):
        col = 0
        for r in range(n):
            if r != p:
                N[q, col] = (1.0 if q == r else 0.0) - scale * v[q] * v[r]
                col += 1
    return N, v, scale, p


def _on_facet(A, b, k, point):  # type: ignore[no-untyped-def]
    """The other rows in the coordinates ``y`` of row ``k``'s hyperplane through ``point``: ``x = point + N y``.

    Rows parallel to row ``k`` drop out; ``where[i]`` is the new index of row
    ``i`` (-1 if dropped); ``ok`` is False if a dropped row excludes the hyperplane.
    """
    m, n = A.shape
    N, v, scale, p = _null_space(A[k] / np.sqrt(A[k] @ A[k]))
    R = np.empty((m, n - 1))
    s = np.empty(m)
    where = -np.ones(m, dtype=np.int64)
    count = 0
    for i in range(m):
        if i == k:
            continue
        # Row i of A times N: (A_i - scale (A_i . v) v') without entry p.
        av = 0.0
        slack = b[i]
        for q in range(n):
            av += A[i, q] * v[q]
            slack -= A[i, q] * point[q]
        av *= scale
        norm = 0.0
        col = 0
        for q in range(n):
            if q != p:
                e = A[i, q] - av * v[q]
                R[count, col] = e
                norm += e * e
                col += 1
        if norm < 1e-20:
            if slack < -1e-9:
                return N, R[:0], s[:0], where, False
            continue
        s[count] = slack
        where[i] = count
        count += 1
    return N, R[:count], s[:count], where, True


def _facets_at(A, b, x, s, basis, decided, radii, points):  # type: ignore[no-untyped-def]
    """The facet test of every row not yet ``decided`` that is tight at the vertex ``x`` (basis ``basis``).

    A tight row reaches its bound, so it is a facet if the largest ball inside
    it has a radius; that ball is the Chebyshev LP of the row's hyperplane,
    started on the edge the vertex's other basis rows leave. False if an LP fails.
    """
    m, n = A.shape
    given = np.empty(n, dtype=np.int64)
    for k in range(m):
        if decided[k] or s[k] > _REACH:
            continue
        decided[k] = True
        on = x + s[k] * A[k]
        N, R, room, where, feasible = _on_facet(A, b, k, on)
        if not feasible:
            continue
        count = 0
        for q in range(n):
            if basis[q] != k and where[basis[q]] >= 0:
                given[count] = where[basis[q]]
                count += 1
        y, rk, ok = _chebyshev(R, room, np.zeros(n - 1), given[:count])
        if not ok:
            return False
        radii[k] = rk
        points[k] = on + N @ y
    return True


def region_facets(A, b, start):  # type: ignore[no-untyped-def]
    """Chebyshev ball, bounding box and facets of ``A x <= b`` (unit rows, bounded), from a point ``start``.

    Returns ``(status, centre, radius, lower, upper, radii, points)``: for each row the
    radius of the largest ball inside its facet (-1 where the row cannot reach
    its bound, so it is redundant) and that ball's centre. ``status`` is
    :data:`OK`, or 0 if an LP failed (the caller solves the region another way).

    Rows tight at a vertex that the box LPs pass are tested there; a row
    left over is redundant if the box keeps it below its bound, and otherwise
    the LP that maximises it decides.
    """
    m, n = A.shape
    lower = -np.ones(n)
    upper = np.ones(n)
    radii = -np.ones(m)
    points = np.zeros((m, n))
    centre, radius, ok = _chebyshev(A, b, start, np.empty(0, dtype=np.int64))
    if not ok:
        return 0, centre, radius, lower, upper, radii, points
    if radius <= 0.0:
        return OK, centre, radius, lower, upper, radii, points
    x = centre.copy()
    basis = np.zeros(n, dtype=np.int64)
    Binv = np.zeros((n, n))
    tight = np.zeros(m, dtype=np.bool_)
    decided = np.zeros(m, dtype=np.bool_)
    s = np.zeros(m)
    c = np.zeros(n)
    c[0] = -1.0
    if not _vertex(A, b, x, s, c, basis, Binv, tight, np.empty(0, dtype=np.int64)):
        return 0, centre, radius, lower, upper, radii, points
    for j in range(n):
        for sign in (-1.0, 1.0):
            c[:] = 0.0
            c[j] = sign
            if not _climb(A, b, c, x, s, basis, Binv, tight):
                return 0, centre, radius, lower, upper, radii, points
            if sign < 0.0:
                lower[j] = x[j]
            else:
                upper[j] = x[j]
            if not _facets_at(A, b, x, s, basis, decided, radii, points):
                return 0, centre, radius, lower, upper, radii, points
    mid = 0.5 * (lower + upper)
    half = 0.5 * (upper - lower)
    for k in range(m):
        if decided[k]:
            continue
        reach = b[k]
        for q in range(n):
            reach -= A[k, q] * mid[q] + abs(A[k, q]) * half[q]
        if reach > 1e-9:
            continue
        if not _climb(A, b, A[k].copy(), x, s, basis, Binv, tight):
            return 0, centre, radius, lower, upper, radii, points
        if s[k] > _REACH:
            decided[k] = True
        elif not _facets_at(A, b, x, s, basis, decided, radii, points):
            return 0, centre, radius, lower, upper, radii, points
    return OK, centre, radius, lower, upper, radii, points


def facet_extreme(A, b, k, inside, direction):  # type: ignore[no-untyped-def]
    """The point of row ``k``'s facet (through its interior point ``inside``) furthest along ``direction``; ok flag."""
    N, R, s, _, feasible = _on_facet(A, b, k, inside)
    y = np.zeros(A.shape[1] - 1)
    if not feasible:
        return inside.copy(), False
    ok = _maximise(R, s, N.T @ direction, y, np.empty(0, dtype=np.int64))
    return inside + N @ y, ok


def distinct_rows(A, b, crossing, tol):  # type: ignore[no-untyped-def]
    """``A x <= b`` without the rows that repeat an earlier one to within ``tol`` (unit rows), and the new ``crossing``.

    The rows of a critical region can repeat (two constraints of the
    program meet the same hyperplane); every copy costs the LPs a ratio test
    and, as a facet, a step across it. Rows are sorted by their values
    rounded to ``tol``, so only neighbours in that order are compared; of
    the copies the first is kept, and so is the order of what is kept.
    ``crossing`` counts the leading rows that came from the program.
    """
    m, n = A.shape
    scale = 1.0 / tol
    key = np.empty(m, dtype=np.int64)
    for i in range(m):
        if abs(b[i]) * scale > 1e15:
            key[i] = i  # too large to round: left alone
            continue
        h = np.int64(0)
        for q in range(n):
            h = h * np.int64(1000003) + np.int64(np.rint(A[i, q] * scale))
        key[i] = h * np.int64(1000003) + np.int64(np.rint(b[i] * scale))
    order = np.argsort(key, kind="mergesort")
    keep = np.ones(m, dtype=np.bool_)
    start = 0
    for j in range(1, m + 1):
        if j < m and key[order[j]] == key[order[start]]:
            continue
        # order[start:j] share a key: drop each that repeats an earlier kept one.
        for u in range(start, j):
            i = order[u]
            for v in range(start, j):
                k = order[v]
                if k < i and keep[k] and abs(b[k] - b[i]) <= tol and _close(A[k], A[i], tol):
                    keep[i] = False
                    break
        start = j
    count = 0
    cross = 0
    for i in range(m):
        if keep[i]:
            count += 1
            if i < crossing:
                cross += 1
    out_A = np.empty((count, n))
    out_b = np.empty(count)
    t = 0
    for i in range(m):
        if keep[i]:
            out_A[t] = A[i]
            out_b[t] = b[i]
            t += 1
    return out_A, out_b, cross


def _close(x, y, tol):  # type: ignore[no-untyped-def]
    for q in range(x.shape[0]):  # noqa: SIM110 - numba compiles no generator expression
        if abs(x[q] - y[q]) > tol:
            return False
    return True


def facet_probes(A, b, rows, inside, directions, share, step):  # type: ignore[no-untyped-def]
    """One point just across each facet ``rows[j]``, ``share`` of the way from an extreme point to ``inside[j]``.

    The extreme point is the one furthest along ``directions[j]`` projected onto
    the facet (:func:`facet_extreme`); the point is then moved ``step`` across
    the row. ``ok[j]`` is False where that LP failed, and the caller solves it
    another way.
    """
    out = np.empty((rows.shape[0], A.shape[1]))
    ok = np.zeros(rows.shape[0], dtype=np.bool_)
    for j in range(rows.shape[0]):
        k = rows[j]
        a = A[k]
        d = directions[j] - (directions[j] @ a) * a
        x, ok[j] = facet_extreme(A, b, k, inside[j], d)
        out[j] = x + share * (inside[j] - x) + step * a
    return out, ok


def first_holding(th, first, first_box, ids, boxes, blocks, start, count, offsets, A, b, margin):  # type: ignore[no-untyped-def]
    """A region that holds ``th`` with every row slack above ``margin``: ``first``, else the last such of ``ids``.

    Only ``ids[start:count]`` are searched; -1 if none holds ``th``.

    Region ``r`` is rows ``offsets[r]:offsets[r + 1]`` of ``A x <= b``. Its
    bounding box (lower ends, then upper ends: ``first_box`` for ``first``,
    ``boxes[t]`` for ``ids[t]``) is tested first. ``first`` (-1 for none) is the
    likeliest; the list runs from its last id back, since the regions built
    last lie nearest to the point being explored. ``blocks[j]`` is the box
    around the boxes ``j * BLOCK`` to ``(j + 1) * BLOCK - 1``, NaN until the
    block is full and first searched: a block whose box misses ``th`` is
    passed over whole.
    """
    if first >= 0 and _in_box(th, first_box) and _holding(th, first, offsets, A, b, margin):
        return first
    t = count - 1
    while t >= start:
        j = t // BLOCK
        low = j * BLOCK
        if low + BLOCK <= count:
            if np.isnan(blocks[j, 0]):
                _union(boxes, low, low + BLOCK, blocks[j])
            if not _in_box(th, blocks[j]):
                t = low - 1
                continue
        for u in range(t, max(low, start) - 1, -1):
            r = ids[u]
            if r != first and _in_box(th, boxes[u]) and _holding(th, r, offsets, A, b, margin):
                return r
        t = low - 1
    return -1


def _union(boxes, low, high, out):  # type: ignore[no-untyped-def]
    d = boxes.shape[1] // 2
    for q in range(d):
        lo, hi = boxes[low, q], boxes[low, d + q]
        for t in range(low + 1, high):
            lo = min(lo, boxes[t, q])
            hi = max(hi, boxes[t, d + q])
        out[q], out[d + q] = lo, hi


def _in_box(th, box):  # type: ignore[no-untyped-def]
    d = th.shape[0]
    for q in range(d):  # noqa: SIM110 - numba compiles no generator expression
        if th[q] < box[q] - _FEASIBLE or th[q] > box[d + q] + _FEASIBLE:
            return False
    return True


def _holding(th, r, offsets, A, b, margin):  # type: ignore[no-untyped-def]
    for i in range(offsets[r], offsets[r + 1]):
        v = -b[i]
        for q in range(th.shape[0]):
            v += A[i, q] * th[q]
        if v >= -margin:
            return False
    return True


_slacks = numba.njit(cache=True)(_slacks)
_invert = numba.njit(cache=True)(_invert)
_orthogonal = numba.njit(cache=True)(_orthogonal)
_ratio = numba.njit(cache=True)(_ratio)
_move = numba.njit(cache=True)(_move)
_multipliers = numba.njit(cache=True)(_multipliers)
_refactor = numba.njit(cache=True)(_refactor)
_vertex = numba.njit(cache=True)(_vertex)
_climb = numba.njit(cache=True)(_climb)
_maximise = numba.njit(cache=True)(_maximise)
_chebyshev = numba.njit(cache=True)(_chebyshev)
_null_space = numba.njit(cache=True)(_null_space)
_on_facet = numba.njit(cache=True)(_on_facet)
_facets_at = numba.njit(cache=True)(_facets_at)
region_facets = numba.njit(cache=True)(region_facets)
facet_extreme = numba.njit(cache=True)(facet_extreme)
facet_probes = numba.njit(cache=True)(facet_probes)
_close = numba.njit(cache=True)(_close)
distinct_rows = numba.njit(cache=True)(distinct_rows)
_in_box = numba.njit(cache=True)(_in_box)
_holding = numba.njit(cache=True)(_holding)
_union = numba.njit(cache=True)(_union)
first_holding = numba.njit(cache=True)(first_holding)
