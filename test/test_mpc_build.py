"""Offline build: the quadratic-cost option with its search tree, worker processes, and the build-empc command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clutch_ros.control.empc import ExplicitMpcController, OnlineMpcController
from clutch_ros.control.empc_build import main
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Measurement, ReferenceSample
from clutch_ros.mpc.build import build_partition
from clutch_ros.mpc.locate import PointLocator
from clutch_ros.mpc.online import OnlineSolver
from clutch_ros.mpc.partition import load_partition
from clutch_ros.mpc.problem import NTHETA, EmpcConfig, MpcProblem


def test_quadratic_cost_partition_matches_online() -> None:
    config = EmpcConfig(horizon=1, cost="quadratic")
    partition = build_partition(DrivelineParams(), config, progress=False, samples=3000)
    assert partition.cost_quadratic is not None and partition.tree is not None
    locator = PointLocator(partition)
    online = OnlineSolver(MpcProblem(DrivelineParams(), config))
    for th in np.random.default_rng(8).uniform(-1, 1, (400, NTHETA)):
        u, _ = locator.first_move(th)
        assert u is not None
        np.testing.assert_allclose(u, online.solve_normalised(th).u, atol=1e-6 * 195.0)


def test_build_command_writes_a_partition_the_controller_accepts(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "n1.npz"
    assert main(["--horizon", "1", "--out", str(out), "--samples", "500", "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["horizon"] == 1 and summary["regions"] > 0 and summary["mode_sequences"] == 2
    # It also built the controller's point-location arrays into the cache directory.
    assert summary["locator_seconds"] is not None
    assert list(Path(summary["locator_cache"]).glob("locator-*.npz"))
    assert load_partition(out).nregions == summary["regions"]
    ctrl = ExplicitMpcController(DrivelineParams(), partition_file=str(out), horizon=1)
    y = Measurement(stamp_ns=0, engine_speed=200.0, clutch_speed=20.0, wheel_speed=1.4, engine_torque=40.0,
                    clutch_torque=20.0, shaft_torque=250.0)
    ref = ReferenceSample(stamp_ns=0, r=300.0)
    explicit = ctrl.step(y, ref)
    online = OnlineMpcController(DrivelineParams(), horizon=1).step(y, ref)
    assert not explicit.fallback and explicit.region >= 0
    assert explicit.command.clutch_torque == pytest.approx(online.command.clutch_torque, abs=1e-6)
    assert explicit.command.engine_torque == pytest.approx(online.command.engine_torque, abs=1e-5)


def test_worker_processes_build_the_same_partition() -> None:
    """The sequences are explored side by side in two processes; the partition is the serial one."""
    config = EmpcConfig(horizon=1)
    serial = build_partition(DrivelineParams(), config, progress=False, samples=500, jobs=1)
    parallel = build_partition(DrivelineParams(), config, progress=False, samples=500, jobs=2)
    assert serial.header["build_jobs"] == 1 and parallel.header["build_jobs"] == 2
    assert serial.nregions == parallel.nregions > 0
    for name in ("offsets", "A", "b", "law", "cost_linear", "cost_constant", "sequence", "lower", "upper"):
        np.testing.assert_array_equal(getattr(serial, name), getattr(parallel, name), err_msg=name)
    assert [s["regions"] for s in serial.header["sequences"]] == [s["regions"] for s in parallel.header["sequences"]]


def test_build_command_refuses_a_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    horizon: 0\n")
    assert main(["--config", str(bad), "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2
    assert "horizon" in capsys.readouterr().err


def test_outside_the_box_the_fallback_acts_and_is_counted() -> None:
    ctrl = ExplicitMpcController(DrivelineParams())
    y = Measurement(stamp_ns=0, engine_speed=900.0, clutch_speed=0.0, wheel_speed=0.0, engine_torque=50.0,
                    clutch_torque=10.0, shaft_torque=0.0)
    out = ctrl.step(y, ReferenceSample(stamp_ns=0, r=100.0))
    assert out.fallback and out.region == -1 and ctrl.fallback_steps == 1
    cfg = ctrl.config
    assert 10.0 + cfg.step_min[0] - 1e-9 <= out.command.clutch_torque <= 10.0 + cfg.step_max[0] + 1e-9


def test_ctrl_c_stops_the_build_and_its_workers(tmp_path: Path) -> None:
    """SIGINT mid-build ends the command and every worker process it started, and writes nothing."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import time

    from conftest import wait_until

    def children() -> list[int]:
        try:
            return [int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()]
        except OSError:
            return []

    def workers() -> list[int]:
        """The pool's processes (spawned), not multiprocessing's resource tracker."""
        out = []
        for pid in children():
            try:
                if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    out.append(pid)
            except OSError:
                continue
        return out

    def regions_found() -> int:
        """The region bar's last count on stderr: workers add to it only while they explore."""
        counts = re.findall(r"critical regions: *(\d+)", log.read_text(errors="replace"))
        return int(counts[-1]) if counts else 0

    out, log = tmp_path / "n3.npz", tmp_path / "build.log"
    with open(log, "w") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "clutch_ros", "build-empc", "--horizon", "3", "--jobs", "2",
                                 "--out", str(out)], stdout=subprocess.DEVNULL, stderr=stderr, text=True,
                                start_new_session=True)
    try:
        exploring = wait_until(lambda: proc.poll() is None and len(workers()) >= 2 and regions_found() > 0,
                               timeout=120.0)
        assert exploring, (proc.poll(), workers(), log.read_text()[-2000:])
        started = children()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = log.read_text()
    assert proc.returncode == 130 and "interrupted" in err and not out.exists()
    deadline = time.monotonic() + 10.0
    while any(Path(f"/proc/{pid}").exists() for pid in started) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in started:
        if Path(f"/proc/{pid}").exists():
            os.kill(pid, signal.SIGKILL)
            raise AssertionError(f"worker {pid} outlived the build")
