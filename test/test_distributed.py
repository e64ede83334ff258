"""The distributed engine against a real local Dask cluster: a scheduler and two worker processes, ended by pid."""

from __future__ import annotations

import io
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas
import pytest

pytest.importorskip("distributed")

from clutch_ros.analysis import sweep
from clutch_ros.control.empc_build import main as build_main
from clutch_ros.core import distributed
from clutch_ros.core.distributed import (
    DistributedError,
    LocalProcessCluster,
    SchedulerUnreachable,
    VersionMismatch,
    run_map,
)
from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc.build import build_partition
from clutch_ros.mpc.locate import ValueLocator
from clutch_ros.mpc.partition import load_partition
from clutch_ros.mpc.problem import NTHETA, EmpcConfig

pytestmark = pytest.mark.slow

TIMING = ["wall_time_s", "cpu_time_s", "compute_time_median_us", "compute_time_p99_us"]
"""The columns that time the run rather than the launch: they differ between any two runs."""


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalProcessCluster]:
    with LocalProcessCluster(workers=2, log_dir=tmp_path_factory.mktemp("dask")) as running:
        yield running


def _table_without_timing(path: Path) -> str:
    """The CSV as text, but for the timing columns."""
    frame = pandas.read_csv(path, dtype=str, keep_default_na=False)
    buffer = io.StringIO()
    frame.drop(columns=TIMING).to_csv(buffer, index=False)
    return buffer.getvalue()


def test_sweep_on_the_cluster_writes_the_local_table(cluster: LocalProcessCluster, tmp_path: Path) -> None:
    common = ["--set", "mu=0.15:0.35:3", "--set", "engine_rpm=1700,2100", "--controllers", "pi,pwlq",
              "--duration", "0.6", "--quiet", "--no-plots"]
    assert sweep.main(["--out", str(tmp_path / "local.csv"), "--jobs", "2", *common]) == 0
    # without --jobs: chunks sized by the cluster's two worker threads
    assert sweep.main(["--out", str(tmp_path / "cluster.csv"), "--scheduler", cluster.address, *common]) == 0
    assert distributed.cluster_threads(cluster.address) == 2
    local, remote = _table_without_timing(tmp_path / "local.csv"), _table_without_timing(tmp_path / "cluster.csv")
    assert len(local.splitlines()) == 1 + 12
    assert remote == local


def test_tune_on_the_cluster_finds_the_local_study(cluster: LocalProcessCluster) -> None:
    from clutch_ros.analysis.tune import Scenario, TuneStudy, tune
    from clutch_ros.analysis.tune import main as tune_main

    study = TuneStudy(name="cluster", duration=2.0, scenarios=(
        Scenario(mu=0.2), Scenario(mu=0.4, mass=916.0, pedal=0.3), Scenario(mu=0.15, grade=0.04),
        Scenario(mu=0.3, plant="extended")))
    local = tune("pi", study, trials=3, seed=1)
    remote = tune("pi", study, trials=3, seed=1, scheduler=cluster.address)
    # The scenarios ran in two parts on two workers: a batch of two launches rounds some metrics in the
    # last bit otherwise than the batch of three, no more, so the study takes the same trials.
    assert remote["best_params"] == local["best_params"]
    np.testing.assert_allclose(remote["history"], local["history"], rtol=1e-12, atol=0)
    for far, near in zip(remote["default_scenarios"], local["default_scenarios"], strict=True):
        assert far.keys() == near.keys()
        for key, value in near.items():
            assert far[key] == (pytest.approx(value, rel=1e-12) if isinstance(value, float) else value), key
    assert tune_main(["--controller", "pi", "--trials", "1", "--json", "--scheduler", "tcp://127.0.0.1:1"]) == 2


def test_a_worker_killed_mid_run_and_every_point_comes_back_once(tmp_path: Path) -> None:
    points = [{"mu": round(0.15 + 0.01 * k, 2), "controller": "pi"} for k in range(12)]
    chunks = [([point], 0.8) for point in points]
    seen: list[int] = []
    with LocalProcessCluster(workers=2, log_dir=tmp_path) as running:

        def arrived(index: int, _: object) -> None:
            seen.append(index)
            if len(seen) == 2:
                running.kill_worker(0)

        blocks = run_map(sweep._run_chunk, chunks, scheduler=running.address, on_result=arrived)
        assert running.workers[0].poll() is not None  # it was killed, with launches still to run
    assert sorted(seen) == list(range(len(points)))  # each item reported once
    rows = [row for block in blocks for row in block]
    assert [row["mu"] for row in rows] == [point["mu"] for point in points]
    assert all(row["error"] == "" for row in rows)
    local = [sweep.run_launch(point, 0.8) for point in points[:3]]
    for got, want in zip(rows, local):
        assert {k: v for k, v in got.items() if k not in TIMING} == {k: v for k, v in want.items() if k not in TIMING}


def test_an_unreachable_scheduler_is_named() -> None:
    address = f"tcp://127.0.0.1:{distributed._free_port()}"
    with pytest.raises(SchedulerUnreachable, match=address.replace(".", r"\.")):
        run_map(abs, [1, -2], scheduler=address, timeout=1.0)
    with pytest.raises(SchedulerUnreachable, match="'nonsense://x': not an address"):
        run_map(abs, [1], scheduler="nonsense://x")


def test_without_dask_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(DistributedError, match=r"clutch_ros\[cluster\]"):
        run_map(abs, [1], scheduler="tcp://127.0.0.1:8786")
    code = sweep.main(["--out", str(tmp_path / "t.csv"), "--set", "mu=0.2", "--controllers", "pi", "--duration",
                       "0.2", "--quiet", "--no-plots", "--scheduler", "tcp://127.0.0.1:8786"])
    assert code == 2
    assert "extra 'cluster'" in capsys.readouterr().err
    assert run_map(abs, [1, -2]) == [1, 2]  # without a scheduler Dask is not needed


class _Workers:
    """A client whose worker answers :func:`worker_identity` with the given changes; its scheduler as this process,
    or with ``ModuleNotFoundError`` (``scheduler_imports=False``)."""

    def __init__(self, *, scheduler_imports: bool = True, **changes: str) -> None:
        self.changes = changes
        self.scheduler_imports = scheduler_imports

    def run_on_scheduler(self, function: object) -> dict[str, str]:
        if not self.scheduler_imports:
            raise ModuleNotFoundError("No module named 'clutch_ros'")
        return distributed.worker_identity()

    def run(self, function: object) -> dict[str, dict[str, str]]:
        return {"tcp://127.0.0.1:1": {**distributed.worker_identity(), **self.changes}}


def test_a_scheduler_or_worker_with_other_sources_is_refused() -> None:
    assert sorted(distributed.check_workers(_Workers(), "tcp://s:1")) == ["tcp://127.0.0.1:1", "the scheduler"]
    with pytest.raises(VersionMismatch, match="the scheduler at 'tcp://s:1' cannot run clutch_ros"):
        distributed.check_workers(_Workers(scheduler_imports=False), "tcp://s:1")
    with pytest.raises(VersionMismatch, match=r"worker tcp://127\.0\.0\.1:1 .* runs clutch_ros 0\.0\.9"):
        distributed.check_workers(_Workers(clutch_ros="0.0.9"), "tcp://s:1")
    with pytest.raises(VersionMismatch, match="sources 0123456789abcdef"):
        distributed.check_workers(_Workers(source="0123456789abcdef"), "tcp://s:1")
    with pytest.warns(RuntimeWarning, match="numpy 1.0"):
        distributed.check_workers(_Workers(numpy="1.0"), "tcp://s:1")


def test_build_empc_on_the_cluster_gives_the_local_partition(cluster: LocalProcessCluster, tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CLUTCH_ROS_CACHE_DIR", "")  # no point-location arrays to build after the partition
    out = tmp_path / "n1.npz"
    # The local build first: on a fresh clone it compiles the numba kernels once, into numba's cache,
    # and the workers load them from there instead of compiling them each.
    local = build_partition(DrivelineParams(), EmpcConfig(horizon=1), progress=False, samples=500, jobs=1)
    assert build_main(["--horizon", "1", "--samples", "500", "--out", str(out), "--quiet",
                       "--scheduler", cluster.address]) == 0
    remote = load_partition(out)
    assert remote.header["build_scheduler"] == cluster.address
    assert remote.nregions == local.nregions > 0
    assert remote.header["distinct_laws"] == local.header["distinct_laws"]
    for name in ("offsets", "A", "b", "law", "sequence", "lower", "upper"):
        np.testing.assert_array_equal(getattr(remote, name), getattr(local, name), err_msg=name)
    found_remote, found_local = ValueLocator(remote, warm_start=False), ValueLocator(local, warm_start=False)
    located = 0
    for th in np.random.default_rng(3).uniform(-1.0, 1.0, (300, NTHETA)):
        theta = local.center + local.halfwidth * th
        u_remote, where_remote = found_remote.first_move(theta)
        u_local, where_local = found_local.first_move(theta)
        assert where_remote == where_local
        located += where_local.region >= 0
        assert (u_remote is None) == (u_local is None)
        if u_local is not None:
            np.testing.assert_array_equal(u_remote, u_local)
    assert located > 0
