"""The compiled polytope LPs of the explicit-MPC build, judged by HiGHS (scipy), and its search of built regions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from clutch_ros.mpc import mpqp
from clutch_ros.mpc.polytope import BLOCK, OK, distinct_rows, facet_extreme, facet_probes, first_holding, region_facets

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
    _status, _, _, _, _, radii, points = region_facets(A, b, np.zeros(D))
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


def test_facet_probes_are_the_facet_extremes_moved_across() -> None:
    """One compiled call per region gives, facet by facet, what :func:`facet_extreme` gives."""
    rng = np.random.default_rng(5)
    A, b = _polytope(rng, 40)
    status, _, _, _, _, radii, points = region_facets(A, b, np.zeros(D))
    assert status == OK
    rows = np.flatnonzero(radii > 1e-3)
    directions = rng.normal(size=(rows.shape[0], D))
    probes, ok = facet_probes(A, b, rows, points[rows], directions, 0.25, 1e-5)
    assert ok.all()
    for j, k in enumerate(rows):
        d = directions[j] - (directions[j] @ A[k]) * A[k]
        x, _ = facet_extreme(A, b, int(k), points[k], d)
        np.testing.assert_allclose(probes[j], x + 0.25 * (points[k] - x) + 1e-5 * A[k], atol=1e-12)
        assert A[k] @ probes[j] - b[k] == pytest.approx(1e-5, abs=1e-9)  # just across its own row
        others = np.arange(A.shape[0]) != k
        assert np.max(A[others] @ probes[j] - b[others]) < 0.0  # and inside every other


def _random_regions(rng: np.random.Generator, count: int) -> list[mpqp.CriticalRegion]:
    """Small boxes cut by one random halfspace each, scattered over the parameter box, as built regions."""
    regions = []
    for _ in range(count):
        centre = rng.uniform(-0.9, 0.9, D)
        half = rng.uniform(0.02, 0.1, D)
        normal = rng.normal(size=D)
        normal /= np.linalg.norm(normal)
        A = np.vstack([np.eye(D), -np.eye(D), normal[None, :]])
        b = np.concatenate([centre + half, half - centre, [normal @ centre + 0.5 * half.min()]])
        regions.append(mpqp.CriticalRegion(
            sequence=0, active=(len(regions),), A=A, b=b, Z=np.zeros((1, D)), z0=np.zeros(1), Cq=np.zeros((0, 0)),
            c=np.zeros(D), c0=0.0, center=centre, radius=float(half.min()), lower=centre - half, upper=centre + half,
            points=centre[None, :], crossable=np.array([False] * (2 * D) + [True]), neighbours=[-1] * (2 * D + 1),
            faces=[0] * (2 * D) + [1 + len(regions) % 3], backs=[0] * (2 * D + 1)))
    return regions


def _packed(regions: list[mpqp.CriticalRegion]) -> tuple[mpqp._Packed, np.ndarray, np.ndarray]:
    """``regions`` added to a :class:`mpqp._Packed` in order, and their rows stacked for :func:`_holders`."""
    packed = mpqp._Packed(D)
    for region in regions:
        packed.add(region)
    return packed, np.stack([region.A for region in regions]), np.stack([region.b for region in regions])


def _holders(A: np.ndarray, b: np.ndarray, th: np.ndarray, margin: float) -> list[int]:
    """The regions (rows ``A[r]``, ``b[r]``, stacked) that hold ``th`` with every slack above ``margin``."""
    return np.flatnonzero(np.max(A @ th - b, axis=1) < -margin).tolist()


def test_packed_regions_find_what_a_full_search_finds() -> None:
    """Past several doublings of every array, the search by hyperplane gives a region a brute-force search gives."""
    rng = np.random.default_rng(2)
    regions = _random_regions(rng, 1500)
    packed, A, b = _packed(regions)
    assert packed.count == 1500 and packed.boxes.shape[0] > 1500 and packed.b.shape[0] > 16384
    found = 0
    near = np.array([regions[r].center for r in rng.integers(0, 1500, 2000)]) + rng.normal(0.0, 0.02, (2000, D))
    for th in np.vstack([near, rng.uniform(-1.0, 1.0, (1000, D))]):
        holding = _holders(A, b, th, 1e-7)
        for key in (1, 2, 3):
            holders = [r for r in holding if regions[r].faces[-1] == key]
            r = packed.holding(key, -1, th)
            if holders:
                assert r == holders[-1]  # the last built of them
                found += 1
            else:
                assert r == -1
    assert found > 1000
    assert packed.holding(12345, -1, np.zeros(D)) == -1
    # Every full block of 64 was searched, so its box is the box around its entries' boxes.
    _ids, boxes, count, blocks = packed.ids[1]
    assert count > 5 * BLOCK
    for j in range(count // BLOCK):
        within = boxes[j * BLOCK:(j + 1) * BLOCK]
        assert np.array_equal(blocks[j], np.concatenate([within[:, :D].min(0), within[:, D:].max(0)]))


def test_only_the_regions_added_last_are_searched(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(6)
    regions = _random_regions(rng, 30)
    packed, A, b = _packed(regions)
    key = regions[0].faces[-1]  # regions 0, 3, ..., 27 carry it
    th = regions[0].center
    assert packed.holding(key, -1, th) == 0
    monkeypatch.setattr(mpqp, "_SEARCHED", 9)  # regions 3..27: region 0 is not searched
    assert packed.holding(key, -1, th) in (-1, *[r for r in _holders(A, b, th, 1e-7) if r % 3 == 0 and r > 0])
    assert packed.holding(key, 0, th) == 0  # but a hint is always tried


def test_first_holding_tries_the_hint_first_and_keeps_the_margin() -> None:
    rng = np.random.default_rng(4)
    regions = _random_regions(rng, 50)
    packed, A, b = _packed(regions)
    r = 17
    th = regions[r].center
    key = regions[r].faces[-1]
    assert packed.holding(key, r, th) == r
    # A hint that does not hold the point is passed over; the list still answers.
    other = next(k for k in range(50) if k != r and np.max(regions[k].A @ th - regions[k].b) > 0)
    holders = [k for k in _holders(A, b, th, 1e-7) if regions[k].faces[-1] == key]
    assert packed.holding(key, other, th) == holders[-1]
    # A point on a row (slack 0) is not held with a positive margin, and is with a negative one.
    edge = th.copy()
    q = int(np.argmin(regions[r].A[-1]))  # along it the cut row only gains slack
    edge[q] = regions[r].upper[q]
    ids = np.array([r], dtype=np.int64)
    boxes = packed.boxes[r][None, :]
    blocks = np.full((1, 2 * D), np.nan)
    assert first_holding(edge, -1, boxes[0], ids, boxes, blocks, 0, 1, packed.offsets, packed.A, packed.b, 1e-7) == -1
    assert first_holding(edge, -1, boxes[0], ids, boxes, blocks, 0, 1, packed.offsets, packed.A, packed.b, -1e-7) == r


def test_distinct_rows_drop_the_later_copies() -> None:
    """Copies (to within the tolerance) of an earlier row go, the first stays, and so does the order."""
    rng = np.random.default_rng(8)
    A, b = _polytope(rng, 30)
    copies = np.array([3, 3, 17, 40, 2])  # row 3 thrice; 40 is a box row
    noisy_A = A[copies] + rng.uniform(-1e-13, 1e-13, (copies.shape[0], D))
    near_A = A[7] + 1e-6  # not a copy
    stacked_A = np.vstack([A[:25], noisy_A[:3], A[25:], noisy_A[3:], near_A[None, :]])
    stacked_b = np.concatenate([b[:25], b[copies[:3]], b[25:], b[copies[3:]], [b[7]]])
    crossing = 28  # the first 25 rows and the 3 copies among them
    out_A, out_b, out_crossing = distinct_rows(stacked_A, stacked_b, crossing, 1e-9)
    expected = np.concatenate([np.arange(25), np.arange(28, stacked_A.shape[0] - 3), [stacked_A.shape[0] - 1]])
    assert np.array_equal(out_A, stacked_A[expected]) and np.array_equal(out_b, stacked_b[expected])
    assert out_crossing == 25
    # Nothing repeats: the rows come back as they were.
    same_A, same_b, same_crossing = distinct_rows(A, b, 30, 1e-9)
    assert np.array_equal(same_A, A) and np.array_equal(same_b, b) and same_crossing == 30
