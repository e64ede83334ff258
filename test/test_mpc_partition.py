"""The partition file: round trip, and refusal of corrupt, truncated and mismatched files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from clutch_ros.control.base import make_controller
from clutch_ros.control.empc import ExplicitMpcController, design_config, packaged_partition_path
from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc.build import build_partition
from clutch_ros.mpc.kernel import TreeLocator
from clutch_ros.mpc.locate import ValueLocator
from clutch_ros.mpc.online import OnlineSolver
from clutch_ros.mpc.partition import (
    SOLVER_VERSION,
    PartitionError,
    PartitionFormatError,
    PartitionMismatchError,
    load_partition,
    save_partition,
)
from clutch_ros.mpc.problem import NTHETA, EmpcConfig, MpcProblem


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, EmpcConfig]:
    """An N=1 partition built here (a few seconds)."""
    config = EmpcConfig(horizon=1)
    partition = build_partition(DrivelineParams(), config, progress=False, samples=500)
    path = tmp_path_factory.mktemp("empc") / "n1.npz"
    save_partition(path, partition)
    return path, config


def test_round_trip_and_counts(small: tuple[Path, EmpcConfig]) -> None:
    path, config = small
    problem = MpcProblem(DrivelineParams(), config)
    identity = problem.identity(SOLVER_VERSION)
    p = load_partition(path, expected_digest=str(identity["digest"]))
    assert p.header["regions"] == p.nregions > 0
    assert p.header["mode_sequences"] == 2
    assert 1 <= p.distinct_laws() <= p.nregions
    # Every region's law reproduces the online optimum at its Chebyshev-like interior points.
    locator, solver = ValueLocator(p), OnlineSolver(problem)
    for th in np.random.default_rng(1).uniform(-1, 1, (300, NTHETA)):
        u, _ = locator.first_move(problem.denormalize(th))
        assert u is not None
        np.testing.assert_allclose(u, solver.solve_normalised(th).u, atol=1e-6 * 195.0)


def test_packaged_partition_matches_the_default_controller() -> None:
    ctrl = make_controller("empc", DrivelineParams())
    assert isinstance(ctrl, ExplicitMpcController)
    assert ctrl.partition.header["horizon"] == 2
    # The whole parameter box is covered: the last completion round of every mode sequence found no gap.
    header = ctrl.partition.header
    assert ctrl.partition.nregions == header["regions"] == sum(s["regions"] for s in header["sequences"])
    assert len(header["sequences"]) == 3
    assert all(s["uncovered_share_of_last_round"] == 0.0 for s in header["sequences"])
    assert packaged_partition_path().stat().st_size < 5_000_000


def test_truncated_file_is_refused(tmp_path: Path) -> None:
    raw = packaged_partition_path().read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(PartitionFormatError, match="truncated"):
        load_partition(bad)
    with pytest.raises(PartitionFormatError):
        ExplicitMpcController(DrivelineParams(), partition_file=str(bad))


def test_corrupt_file_is_refused(tmp_path: Path) -> None:
    raw = bytearray(packaged_partition_path().read_bytes())
    for k in range(len(raw) // 3, len(raw) // 3 + 64):
        raw[k] ^= 0x5A
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(PartitionFormatError):
        ExplicitMpcController(DrivelineParams(), partition_file=str(bad))


def test_tampered_arrays_are_refused(tmp_path: Path) -> None:
    """A well-formed archive whose arrays differ from the recorded content hash."""
    with np.load(packaged_partition_path()) as data:
        contents = {k: data[k] for k in data.files}
    contents["law"] = contents["law"] * 1.0001
    bad = tmp_path / "tampered.npz"
    np.savez(bad, **contents)
    with pytest.raises(PartitionFormatError, match="SHA-256"):
        load_partition(bad)


def test_not_a_partition_and_missing_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.npz"
    junk.write_text("not an archive")
    with pytest.raises(PartitionFormatError):
        load_partition(junk)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(PartitionFormatError, match="header"):
        load_partition(other)
    with pytest.raises(PartitionFormatError, match="cannot be read"):
        load_partition(tmp_path / "missing.npz")


def test_mismatched_hash_names_what_differs(small: tuple[Path, EmpcConfig], tmp_path: Path) -> None:
    path, _ = small
    # The N=1 file offered to the default (N=2) controller.
    with pytest.raises(PartitionMismatchError, match="horizon") as info:
        ExplicitMpcController(DrivelineParams(), partition_file=str(path))
    assert isinstance(info.value, PartitionError)
    assert any("horizon" in d for d in info.value.differences)
    # Another plant: the model matrices differ.
    with pytest.raises(PartitionMismatchError, match="design model"):
        ExplicitMpcController(DrivelineParams(shaft_stiffness=5000.0))
    # Another solver version in the header.
    copy = tmp_path / "copy.npz"
    shutil.copy(packaged_partition_path(), copy)
    with np.load(copy) as data:
        contents = {k: data[k] for k in data.files}
    header = json.loads(str(contents["header"]))
    header["solver_version"] = "empc-0"
    header["digest"] = "0" * 64
    contents["header"] = np.array(json.dumps(header))
    np.savez(copy, **contents)
    with pytest.raises(PartitionMismatchError, match="solver version"):
        ExplicitMpcController(DrivelineParams(), partition_file=str(copy))


def test_packaged_partition_covers_the_box() -> None:
    """The completion converged for every sequence, and random points almost never fall in a gap."""
    ctrl = ExplicitMpcController(DrivelineParams())
    for seq in ctrl.partition.header["sequences"]:
        assert seq["uncovered_share_of_last_round"] == 0.0
    cfg = ctrl.config
    points = np.random.default_rng(99).uniform(cfg.parameter_min, cfg.parameter_max, (10000, NTHETA))
    gaps = sum(ctrl.locator.first_move(theta)[0] is None for theta in points)
    assert gaps <= 3         # at most 0.03 % of the box volume (none measured with this seed)


def test_packaged_partition_law_is_the_online_optimum() -> None:
    """The packaged N = 2 partition's first move is the online MPC's (DAQP on the same regularised program) at
    random points of the box, to what the last digits of another CPU's model and solver leave."""
    p = load_partition(packaged_partition_path())
    problem = MpcProblem(DrivelineParams(), design_config(horizon=2))
    locator, solver = ValueLocator(p, warm_start=False), OnlineSolver(problem)
    found = 0
    for th in np.random.default_rng(5).uniform(-1.0, 1.0, (300, NTHETA)):
        u, _ = locator.first_move(problem.denormalize(th))
        if u is None:
            continue
        found += 1
        np.testing.assert_allclose(u, solver.solve_normalised(th).u, atol=1e-6 * 195.0)
    assert found >= 299


def test_compiled_tree_lookup_agrees_with_the_full_value_search() -> None:
    """The compiled tree finds the same region, cost and first move as the numpy search over every
    piece, at points over the whole box and along a slow path through it, cold and warm-started
    (the walk between neighbours), with and without the feasible-set halfspaces."""
    p = load_partition(packaged_partition_path())
    problem = MpcProblem(DrivelineParams(), design_config(horizon=2))
    full = ValueLocator(p, warm_start=False)
    lo, hi = p.center - p.halfwidth, p.center + p.halfwidth
    rng = np.random.default_rng(3)
    box = rng.uniform(lo, hi, (3000, lo.size))
    # A slow random walk, cold and then warm-started: consecutive points mostly share their regions.
    walk = np.clip(np.cumsum(rng.normal(0.0, 0.002, (3000, lo.size)), axis=0) * (hi - lo) + p.center, lo, hi)
    for tree in (TreeLocator(p, warm_start=False), TreeLocator(p, warm_start=False, problem=problem)):
        assert tree.nodes > 1000 and np.median(tree.leaf_regions) < 0.01 * p.nregions
        found = other_region = 0
        for points, warm in ((box, False), (walk, False), (walk, True)):
            tree.warm_start = full.warm_start = warm
            tree.reset()
            full.reset()
            for theta in points:
                (u1, l1), (u2, l2) = tree.first_move(theta), full.first_move(theta)
                assert (l1.region >= 0) == (l2.region >= 0), theta
                if l1.region >= 0:
                    found += 1
                    assert l1.cost == pytest.approx(l2.cost, rel=1e-12, abs=1e-9)
                    # On a face between two regions either may be returned; their laws agree there.
                    other_region += l1.region != l2.region
                    np.testing.assert_allclose(u1, u2, rtol=1e-9, atol=1e-7)
                else:
                    assert u1 is None and u2 is None
        assert found > 8000 and other_region <= 10


def test_the_tree_lists_every_region_that_contains_a_point_of_its_leaf() -> None:
    """The boxes drop a region only where it provably contains no point: every region that holds a
    point (brute force over all regions) is in the point's leaf, and no point outside a sequence's
    feasible-set halfspaces lies in one of its regions."""
    from clutch_ros.mpc.region_tree import _domain_rows, _neighbours, _own_rows, build_region_tree

    p = load_partition(packaged_partition_path())
    values = ValueLocator(p, warm_start=False)
    piece = np.full(p.nregions, -1, np.int64)
    for g, group in enumerate(values.piece_regions):
        piece[group[0]] = g
    h, c = p.halfwidth, p.center
    root, dims, split, left, right, leaf_ptr, items = build_region_tree(
        p.A, p.b, p.offsets, p.lower, p.upper, p.sequence.astype(np.int64), piece, values.piece_slopes * h,
        values.piece_slopes @ c + values.piece_offsets, leaf_regions=1, max_depth=12)
    assert dims.size > 500 and leaf_ptr.size - 1 == dims.size + 1
    own = _own_rows(p)
    domain = _domain_rows(MpcProblem(DrivelineParams(), design_config(horizon=2)), p, own, _neighbours(p, own))
    assert all(D.shape[0] > 0 for D in domain)
    rng = np.random.default_rng(8)
    contained = 0
    for th in rng.uniform(-1.0, 1.0, (400, p.center.size)):
        inside = np.flatnonzero(np.maximum.reduceat(p.A @ th - p.b, p.offsets[:-1]) <= 1e-9)
        node = root
        while node >= 0:
            node = left[node] if th[dims[node]] <= split[node] else right[node]
        leaf = set(items[leaf_ptr[-node - 1]:leaf_ptr[-node]].tolist())
        assert set(inside.tolist()) <= leaf
        contained += inside.size
        for s, D in enumerate(domain):
            if (D[:, :-1] @ th - D[:, -1]).max() > 1e-9:
                assert not np.any(p.sequence[inside] == s)
    assert contained > 400


def test_a_built_locator_is_kept_on_disk_and_a_damaged_copy_is_built_again(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """A second process that locates in the same partition loads the arrays the first one built;
    a truncated file is replaced by a fresh build with the same answers."""
    from clutch_ros.mpc import region_tree

    monkeypatch.setenv("CLUTCH_ROS_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(region_tree, "_CACHE", {})
    p = load_partition(packaged_partition_path())
    theta = p.center + 0.3 * p.halfwidth
    expected = TreeLocator(p, warm_start=False, max_depth=10).locate(theta)
    (cached,) = tmp_path.glob("locator-*.npz")
    real_build, builds = region_tree._build, []

    def counting(*args):  # type: ignore[no-untyped-def]
        builds.append(args)
        return real_build(*args)

    monkeypatch.setattr(region_tree, "_build", counting)
    for damage, rebuilt in ((None, 0), (1000, 1), (None, 1)):
        if damage is not None:
            cached.write_bytes(cached.read_bytes()[:damage])
        monkeypatch.setattr(region_tree, "_CACHE", {})          # as in a new process
        assert TreeLocator(p, warm_start=False, max_depth=10).locate(theta) == expected
        assert len(builds) == rebuilt


def test_the_locator_cache_follows_its_variable_and_needs_no_home(monkeypatch: pytest.MonkeyPatch) -> None:
    """``CLUTCH_ROS_CACHE_DIR`` moves the disk cache or (empty) turns it off; no home directory turns it off."""
    from clutch_ros.mpc.region_tree import cache_dir

    monkeypatch.setenv("CLUTCH_ROS_CACHE_DIR", "/some/where")
    assert cache_dir() == Path("/some/where")
    monkeypatch.setenv("CLUTCH_ROS_CACHE_DIR", "")
    assert cache_dir() is None
    monkeypatch.delenv("CLUTCH_ROS_CACHE_DIR")
    assert cache_dir() == Path.home() / ".cache" / "clutch_ros"

    def no_home(cls: type) -> Path:
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", classmethod(no_home))
    assert cache_dir() is None                      # then the arrays are kept for the process only


def test_a_pickled_tree_locator_answers_as_the_original() -> None:
    """A controller built in a child process comes back pickled: the move the lookup writes into the float
    array must be the one returned (a copied view would return the move of the pickling time forever)."""
    import pickle

    p = load_partition(packaged_partition_path())
    tree = TreeLocator(p, warm_start=True)  # the arrays of the test above, kept for the process
    copy = pickle.loads(pickle.dumps(tree))
    rng = np.random.default_rng(5)
    points = rng.uniform(p.center - p.halfwidth, p.center + p.halfwidth, (200, p.center.size))
    moves = 0
    for theta in points:
        (u1, l1), (u2, l2) = tree.first_move(theta), copy.first_move(theta)
        assert l1 == l2
        if u1 is None:
            assert u2 is None
        else:
            moves += 1
            np.testing.assert_allclose(u2, u1, rtol=0, atol=1e-12)
    assert moves > 100
