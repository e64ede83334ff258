"""The compiled optimiser of an active set (:mod:`clutch_ros.mpc.affine`), judged by DAQP and by LAPACK."""

from __future__ import annotations

import daqp
import numpy as np
import pytest

from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc import affine
from clutch_ros.mpc.mpqp import _SequenceExplorer
from clutch_ros.mpc.problem import EmpcConfig, MpcProblem


@pytest.fixture(scope="module")
def explorers() -> list[_SequenceExplorer]:
    problem = MpcProblem(DrivelineParams(), EmpcConfig().replace(horizon=3))
    return [_SequenceExplorer(prog, i) for i, prog in enumerate(problem.sequences)]


def _rows(ex: _SequenceExplorer, active: tuple[int, ...]) -> tuple:
    p = ex.prog
    return affine.active_set_rows(p.H, p.G, ex.rhs, ex.grad, np.array(active, dtype=np.int64), ex.fixed_A, ex.fixed_b)


def _optimal_sets(ex: _SequenceExplorer, count: int, seed: int) -> list[tuple[np.ndarray, tuple[int, ...]]]:
    rng = np.random.default_rng(seed)
    found = []
    for th in rng.uniform(-1.0, 1.0, (count, ex.fixed_A.shape[1])):
        if ex.admits(th):
            active = ex.active_set(th)
            if active is not None:
                found.append((th, active))
    return found


def test_the_affine_optimiser_is_the_qp_optimiser_at_its_point(explorers: list[_SequenceExplorer]) -> None:
    """At a point, the law of the optimal active set there gives DAQP's minimiser, and the point lies in its rows."""
    checked = 0
    for ex in explorers:
        p = ex.prog
        for th, active in _optimal_sets(ex, 250, ex.index):
            status, A, b, crossing, Z, z0 = _rows(ex, active)
            if status != affine.OK:
                continue
            x, _, flag, _ = daqp.solve(p.H, p.f + p.F @ th, p.G, p.w + p.S @ th, np.full(p.w.shape[0], -1e30))
            assert flag >= 1
            z = Z @ th + z0
            assert np.max(np.abs(z - x)) <= 1e-6 * (1.0 + np.max(np.abs(x)))
            assert np.max(A @ th - b) <= 1e-6
            assert crossing == A.shape[0] - ex.fixed_A.shape[0]
            assert np.allclose(np.linalg.norm(A, axis=1), 1.0)
            checked += 1
    assert checked > 200


def test_compiled_rows_are_lapacks(explorers: list[_SequenceExplorer]) -> None:
    """Same status, rows and law as the numpy (LAPACK) solution of the same KKT system."""
    checked = 0
    for ex in explorers:
        for _, active in _optimal_sets(ex, 400, 100 + ex.index):
            mine, theirs = _rows(ex, active), ex.rows(active)
            assert mine[0] == theirs[0]
            if mine[0] != affine.OK:
                continue
            assert mine[3] == theirs[3]
            scale = 1.0 + np.max(np.abs(theirs[5]))
            assert np.max(np.abs(mine[4] - theirs[4])) <= 1e-7 * scale
            assert np.max(np.abs(mine[5] - theirs[5])) <= 1e-7 * scale
            assert np.max(np.abs(mine[1] - theirs[1])) <= 1e-6
            checked += 1
    assert checked > 300


def test_unit_active_rows_leave_exact_zeros_in_the_null_space() -> None:
    """Reflecting unit columns is exact, so the free directions have no component along them.

    A slack of weight 1e4 multiplies any rounding there into the law.
    """
    rng = np.random.default_rng(3)
    n = 12
    B = np.zeros((n, 4))
    B[9, 0], B[3, 1] = -1.0, 1.0
    B[:, 2], B[:, 3] = rng.normal(size=n), rng.normal(size=n)
    B[9, 2:] = B[3, 2:] = 0.0
    V, tau, full = affine._householder(B.copy())
    assert full
    Q = affine._orthogonal_factor(V, tau, n)
    assert np.allclose(Q.T @ Q, np.eye(n), atol=1e-14)
    null = Q[:, 4:]
    assert np.all(null[[9, 3]] == 0.0)
    assert np.max(np.abs(B.T @ null)) <= 1e-14


def test_dependent_active_rows_are_degenerate(explorers: list[_SequenceExplorer]) -> None:
    ex = explorers[0]
    _, active = next(item for item in _optimal_sets(ex, 50, 7) if len(item[1]) >= 2)
    twice = active + (active[0],)
    assert _rows(ex, twice)[0] == affine.DEGENERATE
    assert ex.rows(twice)[0] == affine.DEGENERATE


def test_a_row_that_never_holds_is_degenerate() -> None:
    """``z_0 <= w_0`` active fixes ``z_0 = w_0``; then ``-z_0 <= w_1`` holds for no parameter if ``w_1 < -w_0``."""
    d = 7
    H, G = np.eye(2), np.array([[1.0, 0.0], [-1.0, 0.0]])
    S = np.zeros((2, d))
    grad = np.zeros((2, d + 1))
    grad[0, d] = -2.0  # the multiplier of row 0 is then 1
    box_A, box_b = np.vstack([np.eye(d), -np.eye(d)]), np.ones(2 * d)
    active = np.array([0], dtype=np.int64)
    status, A, _b, crossing, Z, z0 = affine.active_set_rows(H, G, np.column_stack([S, [1.0, 1.0]]), grad, active,
                                                           box_A, box_b)
    assert status == affine.OK
    assert crossing == 0 and A.shape[0] == 2 * d  # the multiplier and the other bound do not depend on th
    assert np.allclose(z0, [1.0, 0.0]) and np.all(Z == 0.0)
    status = affine.active_set_rows(H, G, np.column_stack([S, [1.0, -2.0]]), grad, active, box_A, box_b)[0]
    assert status == affine.DEGENERATE


def test_a_failed_compiled_solve_falls_back_to_lapack(explorers: list[_SequenceExplorer],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    ex = explorers[1]
    th, active = _optimal_sets(ex, 50, 11)[0]
    expected, _ = ex.region(active, th)
    assert expected is not None

    def failed(H, G, rhs, grad, act, fixed_A, fixed_b):  # type: ignore[no-untyped-def]
        return affine.no_region(affine.FAILED, H.shape[0], rhs.shape[1] - 1)

    monkeypatch.setattr(affine, "active_set_rows", failed)
    region, steps = ex.region(active, th)
    assert region is not None and steps
    assert region.A.shape == expected.A.shape
    assert np.allclose(region.A, expected.A, atol=1e-6)
    assert np.allclose(region.Z, expected.Z, atol=1e-6)


def test_the_reused_workspace_solves_each_qp_from_cold(explorers: list[_SequenceExplorer]) -> None:
    """The explorer's one DAQP workspace gives, point after point, the active sets of a fresh solve."""
    ex = explorers[0]
    p = ex.prog
    rng = np.random.default_rng(5)
    compared = failed = 0
    for th in rng.uniform(-1.0, 1.0, (300, ex.fixed_A.shape[1])):
        x, _, flag, info = daqp.solve(p.H, p.f + p.F @ th, p.G, p.w + p.S @ th, np.full(p.w.shape[0], -1e30))
        active = ex.active_set(th)
        if flag < 1:
            assert active is None
            failed += 1
            continue
        assert active == tuple(np.flatnonzero(info["lam"] > 1e-9).tolist())
        assert np.allclose(ex.solve(th)[0], x, rtol=1e-9, atol=1e-9)
        compared += 1
    assert compared > 100 and failed > 10
