"""The optimiser of one active set, affine in the parameter, and the rows of its critical region (compiled).

For the program ``min 1/2 z'Hz + g(th)'z  s.t.  G z <= w + S th`` with
``g(th) = grad [th; 1]``, an active set ``act`` fixes ``G_act z = w_act + S_act th``.
With the QR factors of ``G_act'`` (``Q = [Q1 Q2]``, ``R``), the KKT system
is solved on the null space of the active rows:

* ``zp = Q1 R^{-T} [S_act | w_act]`` meets the active rows;
* ``z = zp + Q2 y`` with ``(Q2' H Q2) y = -Q2' (H zp + grad)``;
* ``lam = -R^{-1} Q1' (H z + grad)``.

Every term is affine in ``th``, so each is a matrix with the columns
``[th | 1]``. The region is ``lam(th) >= 0`` together with the inactive
rows at ``z(th)``. This is the null-space method in machine code (numba)
for the 16 or so variables of the explicit MPC: it needs no LAPACK call
and no Python between its steps.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["active_set_rows", "no_region", "OK", "DEGENERATE", "FAILED"]

OK = 1
"""The region's rows were found."""
DEGENERATE = 0
"""The active rows are linearly dependent, or a row holds for no parameter: no full-dimensional region."""
FAILED = -1
"""The reduced Hessian lost its positive definiteness in rounding; the caller solves it another way."""

_RANK = 1e-10
_TRIVIAL = 1e-10
_TRIVIAL_SLACK = 1e-9


def _householder(B):  # type: ignore[no-untyped-def]
    """QR of ``B`` (n x k, k <= n) in place: ``R`` in its upper triangle; the reflectors ``I - tau v v'``.

    False if ``B`` is rank-deficient. The reflectors are LAPACK's (``dlarfg``): ``v`` starts with 1 and ``tau``
    is 0 for a column already reduced, so a column that is a unit vector
    is reflected in exact arithmetic and the null space keeps exact zeros
    where the active rows have them. A slack of weight 1e4 sees any rounding there.
    """
    n, k = B.shape
    V = np.zeros((k, n))
    tau = np.zeros(k)
    for j in range(k):
        if j >= n:
            return V, tau, False
        alpha = B[j, j]
        xnorm = 0.0
        for i in range(j + 1, n):
            xnorm += B[i, j] * B[i, j]
        xnorm = np.sqrt(xnorm)
        V[j, j] = 1.0
        if xnorm > 0.0:
            beta = -np.hypot(alpha, xnorm) if alpha >= 0.0 else np.hypot(alpha, xnorm)
            tau[j] = (beta - alpha) / beta
            scale = 1.0 / (alpha - beta)
            for i in range(j + 1, n):
                V[j, i] = B[i, j] * scale
            for c in range(j, k):
                dot = B[j, c]
                for i in range(j + 1, n):
                    dot += V[j, i] * B[i, c]
                dot *= tau[j]
                B[j, c] -= dot
                for i in range(j + 1, n):
                    B[i, c] -= dot * V[j, i]
        if abs(B[j, j]) < _RANK:
            return V, tau, False
    return V, tau, True


def _orthogonal_factor(V, tau, n):  # type: ignore[no-untyped-def]
    """The full ``Q`` (n x n) of the reflectors: ``Q = H_0 H_1 ... H_{k-1}``."""
    Q = np.eye(n)
    for j in range(V.shape[0] - 1, -1, -1):
        if tau[j] == 0.0:
            continue
        for c in range(n):
            dot = 0.0
            for i in range(j, n):
                dot += V[j, i] * Q[i, c]
            dot *= tau[j]
            for i in range(j, n):
                Q[i, c] -= dot * V[j, i]
    return Q


def _upper_solve(U, X):  # type: ignore[no-untyped-def]
    """``U^{-1} X`` by back substitution; ``U`` is read only in its upper triangle, over ``X``'s rows."""
    p = X.shape[0]
    Y = X.copy()
    for c in range(X.shape[1]):
        for i in range(p - 1, -1, -1):
            v = Y[i, c]
            for q in range(i + 1, p):
                v -= U[i, q] * Y[q, c]
            Y[i, c] = v / U[i, i]
    return Y


def _upper_transposed_solve(U, X):  # type: ignore[no-untyped-def]
    """``U^{-T} X`` by forward substitution; ``U`` is read only in its upper triangle, over ``X``'s rows."""
    p = X.shape[0]
    Y = X.copy()
    for c in range(X.shape[1]):
        for i in range(p):
            v = Y[i, c]
            for q in range(i):
                v -= U[q, i] * Y[q, c]
            Y[i, c] = v / U[i, i]
    return Y


def _cholesky_solve(M, X):  # type: ignore[no-untyped-def]
    """``M^{-1} X`` for a symmetric positive definite ``M = U'U``; False if a pivot is not positive."""
    p = M.shape[0]
    U = np.zeros((p, p))
    for j in range(p):
        v = M[j, j]
        for q in range(j):
            v -= U[q, j] * U[q, j]
        if v <= 0.0:
            return X, False
        U[j, j] = np.sqrt(v)
        for i in range(j + 1, p):
            v = M[i, j]
            for q in range(j):
                v -= U[q, i] * U[q, j]
            U[j, i] = v / U[j, j]
    return _upper_solve(U, _upper_transposed_solve(U, X)), True


def no_region(status, n, d):  # type: ignore[no-untyped-def]
    """What :func:`active_set_rows` returns with ``status`` and no region (``n`` variables, ``d`` parameters)."""
    return status, np.empty((0, d)), np.empty(0), 0, np.empty((n, d)), np.empty(n)


def active_set_rows(H, G, rhs, grad, active, fixed_A, fixed_b):  # type: ignore[no-untyped-def]
    """The optimiser of ``active`` and its critical region's rows, unit length, then ``fixed_A x <= fixed_b``.

    The program is the module's, with ``rhs = [S | w]`` and ``grad`` in the
    columns ``[th | 1]``. Returns ``(status, A, b, crossing, Z, z0)``: the region ``A th <= b``, of
    which the first ``crossing`` rows come from the program (the multipliers,
    then the inactive rows) and the rest are the fixed rows; the optimiser
    ``z = Z th + z0``. Rows that do not depend on ``th`` are dropped, unless
    one of them can never hold (then the status is :data:`DEGENERATE`).
    """
    m, n = G.shape
    d = rhs.shape[1] - 1
    k = active.shape[0]
    free = np.ones(m, dtype=np.bool_)
    for j in range(k):
        free[active[j]] = False
    B = np.empty((n, k))
    fixing = np.empty((k, d + 1))  # G_act z = w_act + S_act th
    for j in range(k):
        r = active[j]
        for i in range(n):
            B[i, j] = G[r, i]
        fixing[j] = rhs[r]
    V, tau, full_rank = _householder(B)
    if not full_rank:
        return no_region(DEGENERATE, n, d)
    Q = _orthogonal_factor(V, tau, n)
    # R is the upper triangle of B[:k, :k]; zp = Q1 R^{-T} [S_act | w_act].
    z = np.ascontiguousarray(Q[:, :k]) @ _upper_transposed_solve(B, fixing) if k else np.zeros((n, d + 1))
    if n > k:
        Q2 = np.ascontiguousarray(Q[:, k:])
        y, ok = _cholesky_solve(Q2.T @ (H @ Q2), -(Q2.T @ (H @ z + grad)))
        if not ok:
            return no_region(FAILED, n, d)
        z = z + Q2 @ y
    # lam = -R^{-1} Q1' (H z + grad)
    lam = _upper_solve(B, -(np.ascontiguousarray(Q[:, :k]).T @ (H @ z + grad))) if k else np.zeros((0, d + 1))
    fixed = fixed_A.shape[0]
    A = np.empty((m + fixed, d))
    b = np.empty(m + fixed)
    rows = 0
    row = np.empty(d)
    for t in range(k):
        # -lam th <= lam0
        for q in range(d):
            row[q] = -lam[t, q]
        rows = _append(A, b, rows, row, lam[t, d])
        if rows < 0:
            return no_region(DEGENERATE, n, d)
    for i in range(m):
        if not free[i]:
            continue
        # (G_i Z - S_i) th <= w_i - G_i z0
        for q in range(d):
            v = -rhs[i, q]
            for p in range(n):
                v += G[i, p] * z[p, q]
            row[q] = v
        v = rhs[i, d]
        for p in range(n):
            v -= G[i, p] * z[p, d]
        rows = _append(A, b, rows, row, v)
        if rows < 0:
            return no_region(DEGENERATE, n, d)
    crossing = rows
    for i in range(fixed):
        A[rows] = fixed_A[i]
        b[rows] = fixed_b[i]
        rows += 1
    return OK, A[:rows].copy(), b[:rows].copy(), crossing, np.ascontiguousarray(z[:, :d]), z[:, d].copy()


def _append(A, b, rows, row, rhs):  # type: ignore[no-untyped-def]
    """Put ``row th <= rhs`` at ``rows`` scaled to unit length.

    Returns the new count: the same if the row is trivial, -1 if it never holds.
    """
    norm = 0.0
    for q in range(row.shape[0]):
        norm += row[q] * row[q]
    norm = np.sqrt(norm)
    if norm < _TRIVIAL:
        return -1 if rhs < -_TRIVIAL_SLACK else rows
    for q in range(row.shape[0]):
        A[rows, q] = row[q] / norm
    b[rows] = rhs / norm
    return rows + 1


_householder = numba.njit(cache=True)(_householder)
_orthogonal_factor = numba.njit(cache=True)(_orthogonal_factor)
_upper_solve = numba.njit(cache=True)(_upper_solve)
_upper_transposed_solve = numba.njit(cache=True)(_upper_transposed_solve)
_cholesky_solve = numba.njit(cache=True)(_cholesky_solve)
no_region = numba.njit(cache=True)(no_region)
_append = numba.njit(cache=True)(_append)
active_set_rows = numba.njit(cache=True)(active_set_rows)
