"""The compiled polytope LPs of the explicit-MPC build, judged by HiGHS (scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from clutch_ros.mpc import mpqp
from clutch_ros.mpc.polytope import OK, facet_extreme, region_facets

D = 7
FREE = [(None, None)] * D


def _box() -> tuple[np.ndarray, np.ndarray]:
    return np.vstack([np.eye(D), -np.eye(D)]), np.ones(2 * D)


def _polytope(rng: np.random.Generator, cuts: int) -> tuple[np.ndarray, np.ndarray]:
    """The box cut by ``cuts`` random unit halfspaces that keep the origin inside."""
    A, b = _box()
    normals = rng.normal(size=(cuts, D))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    offsets = rng.uniform(0.05, 1.5, cuts)
    return np.vstack([normals, A]), np.concatenate([offsets, b])


def _degenerate(rng: np.random.Generator, cuts: int) -> tuple[np.ndarray, np.ndarray]:
    """The box with a corner cut off by ``cuts`` hyperplanes that all pass through one point."""
    A, b = _box()
    apex = np.full(D, 0.6)
    normals = np.abs(rng.normal(size=(cuts, D))) + 0.2
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    return np.vstack([normals, A]), np.concatenate([normals @ apex, b])


def _chebyshev_highs(A: np.ndarray, b: np.ndarray, row: int | None = None) -> float:
    """Radius of the largest ball in the polytope (in the hyperplane of ``row`` if given); -1 if empty."""
    if row is None:
        rows, rhs, eq = A, b, None
        norms = np.linalg.norm(A, axis=1)
    else:
        a = A[row]
        keep = np.arange(len(A)) != row
        rows, rhs = A[keep], b[keep]
        norms = np.linalg.norm(rows - np.outer(rows @ a, a), axis=1)
        eq = (np.concatenate([a, [0.0]])[None, :], [b[row]])
    result = linprog(np.concatenate([np.zeros(D), [-1.0]]), A_ub=np.column_stack([rows, norms]), b_ub=rhs,
                     A_eq=None if eq is None else eq[0], b_eq=None if eq is None else eq[1],
                     bounds=FREE + [(None, 2.0)], method="highs")
    return -result.fun if result.status == 0 else -1.0


def _bounds_highs(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lower = np.array([linprog(np.eye(D)[j], A_ub=A, b_ub=b, bounds=FREE, method="highs").fun for j in range(D)])
    upper = np.array([-linprog(-np.eye(D)[j], A_ub=A, b_ub=b, bounds=FREE, method="highs").fun for j in range(D)])
    return lower, upper


def _check(A: np.ndarray, b: np.ndarray, start: np.ndarray) -> int:
    status, centre, radius, lower, upper, radii, points = region_facets(A, b, start)
    assert status == OK
    assert radius == pytest.approx(_chebyshev_highs(A, b), abs=1e-7)
    assert np.max(A @ centre - b) <= -radius + 1e-9
    low, high = _bounds_highs(A, b)
    np.testing.assert_allclose(lower, low, atol=1e-6)
    np.testing.assert_allclose(upper, high, atol=1e-6)
    facets = 0
    for k in range(len(A)):
        reference = _chebyshev_highs(A, b, k)
        if reference > 1e-6:
            # A facet: its radius, and a centre on the row, inside every other row by that radius.
            assert radii[k] == pytest.approx(reference, rel=1e-6, abs=1e-8)
            assert A[k] @ points[k] == pytest.approx(b[k], abs=1e-9)
            assert np.max(np.delete(A @ points[k] - b, k)) <= 1e-9
            facets += 1
        elif reference < 1e-9:
            assert radii[k] <= 1e-7, (k, radii[k], reference)
    return facets


@pytest.mark.parametrize("seed", range(6))
def test_random_polytopes_match_highs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A, b = _polytope(rng, 40 + 10 * seed)
    assert _check(A, b, np.zeros(D)) >= D


@pytest.mark.parametrize("seed", range(3))
def test_degenerate_vertex(seed: int) -> None:
    """Twenty rows through one vertex: the simplex steps that do not move must not cycle."""
    rng = np.random.default_rng(100 + seed)
    A, b = _degenerate(rng, 20)
    _check(A, b, np.zeros(D))


def test_start_outside_and_empty_set() -> None:
    rng = np.random.default_rng(7)
    A, b = _polytope(rng, 30)
    # Any start will do: the ball LP is feasible from every point.
    _check(A, b, np.full(D, 5.0))
    # x_0 >= 0.5 and x_0 <= 0.2: no ball fits.
    A = np.vstack([A, -np.eye(D)[0], np.eye(D)[0]])
    b = np.concatenate([b, [-0.5, 0.2]])
    status, _, radius, *_ = region_facets(A, b, np.zeros(D))
    assert status == OK and radius < 0.0


def test_facet_extreme_matches_highs() -> None:
    rng = np.random.default_rng(3)
    A, b = _polytope(rng, 40)
    status, _, _, _, _, radii, points = region_facets(A, b, np.zeros(D))
    for k in np.flatnonzero(radii > 1e-3)[:8]:
        direction = rng.normal(size=D)
        direction -= (direction @ A[k]) * A[k]
        x, ok = facet_extreme(A, b, int(k), points[k], direction)
        assert ok
        ref = linprog(-direction, A_ub=A, b_ub=b, A_eq=A[k][None, :], b_eq=[b[k]], bounds=FREE, method="highs")
        assert direction @ x == pytest.approx(-ref.fun, abs=1e-7)
        assert np.max(A @ x - b) <= 1e-9


def test_failed_lp_falls_back_to_daqp(monkeypatch: pytest.MonkeyPatch) -> None:
    """If a compiled LP gives up, the region is solved again with DAQP, with the same facets."""
    rng = np.random.default_rng(11)
    A, b = _polytope(rng, 30)
    compiled = mpqp._facets(A, b, None)

    def failing(A, b, start):  # type: ignore[no-untyped-def]
        return (0, *region_facets(A, b, start)[1:])

    monkeypatch.setattr(mpqp, "region_facets", failing)
    fallback = mpqp._facets(A, b, None)
    assert compiled is not None and fallback is not None
    assert compiled[4] == fallback[4]
    assert compiled[1] == pytest.approx(fallback[1], abs=1e-7)
    np.testing.assert_allclose(compiled[2], fallback[2], atol=1e-6)
    np.testing.assert_allclose(compiled[3], fallback[3], atol=1e-6)
