"""Whole launches through the real nodes (four processes over DDS), read back from the bag they wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from clutch_ros.analysis.analyze import read_trace
from clutch_ros.analysis.sim import StepDisturbance, simulate
from clutch_ros.core.params import DrivelineParams

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def launch(nodes, tmp_path: Path, name: str, *args: str, timeout: float = 240.0):  # type: ignore[no-untyped-def]
    """Run ``clutch_ros launch`` and return its metrics and the trace read back from its bag."""
    bag = tmp_path / name
    return nodes.launch(bag, *args, timeout=timeout), read_trace(bag)


@pytest.fixture(scope="module")
def shared_launch(tmp_path_factory):  # type: ignore[no-untyped-def]
    """``shared_launch(name, *args)``: metrics and trace of a launch that several tests read, run once.

    Only launches whose arguments are the same are shared; each test asserts its own property of them.
    """
    from conftest import NodeProcesses

    registry = NodeProcesses(tmp_path_factory.mktemp("shared"))
    done: dict[tuple[str, ...], tuple[dict, object]] = {}

    def run(name: str, *args: str):  # type: ignore[no-untyped-def]
        if args not in done:
            done[args] = launch(registry, registry.log_dir, name, *args)
        return done[args]

    yield run
    registry.stop_all()


NOMINAL_PWLQ = ("--controller", "pwlq", "--duration", "3.0")
NOMINAL_EMPC = ("--controller", "empc", "--duration", "3.0")


def params_file(tmp_path: Path, node: str, values: dict[str, object]) -> Path:
    path = tmp_path / f"{node}.yaml"
    path.write_text(yaml.safe_dump({node: {"ros__parameters": values}}))
    return path


FIELDS = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque",
          "clutch_demand", "engine_request", "reference")


@pytest.mark.parametrize("controller", ["pi", "pwlq", "pwlq_integral", "empc"])
def test_lockstep_ros_run_equals_the_headless_run(controller, nodes, tmp_path, shared_launch):
    if controller in ("pwlq", "empc"):  # the 3 s launch the acceptance tests below read as well
        _, ros = shared_launch(controller, "--controller", controller, "--duration", "3.0")
        duration = 3.0
    else:
        _, ros = launch(nodes, tmp_path, controller, "--controller", controller, "--duration", "2.0")
        duration = 2.0
    headless = simulate(controller=controller, plant=DrivelineParams(), duration=duration)
    assert len(ros.time) == len(headless.time) == round(duration * 100) + 1
    np.testing.assert_array_equal(ros.time, headless.time)
    for field in FIELDS:
        np.testing.assert_allclose(getattr(ros, field), getattr(headless, field), rtol=0, atol=1e-9, err_msg=field)


def test_pwlq_acceptance_nominal(shared_launch):
    """From 2000 rpm with the default reference on the reduced plant, mu 0.2."""
    m, _ = shared_launch("pwlq", *NOMINAL_PWLQ)
    assert m["lockup_time_s"] is not None and 0.4 <= m["lockup_time_s"] <= 1.5, m
    assert not m["stalled"] and m["min_engine_rpm"] > 700.0, m
    assert m["ts_tracking_rms_rel"] <= 0.05, m
    assert m["infeasible_steps"] == 0 and m["fallback_steps"] == 0


def test_pwlq_locks_earlier_at_mu_04(nodes, tmp_path, shared_launch):
    nominal, _ = shared_launch("pwlq", *NOMINAL_PWLQ)
    high, _ = launch(nodes, tmp_path, "mu04", "--controller", "pwlq", "--duration", "3.0", "--mu", "0.4")
    assert high["lockup_time_s"] is not None and high["lockup_time_s"] < nominal["lockup_time_s"], (high, nominal)
    # The clutch feedforward, computed for the nominal mu, is transmitted twice over; the
    # supervisor's stall guard holds the engine above the 700 rpm margin all the same.
    assert not high["stalled"] and high["min_engine_rpm"] > 700.0, high
    assert high["ts_tracking_rms_rel"] <= 0.05, high


def test_without_the_stall_guard_mu_04_pulls_the_engine_below_the_margin(nodes, tmp_path):
    """What the guard is for: the bare PWLQ law at mu 0.4 drags the engine under 700 rpm."""
    m, _ = launch(nodes, tmp_path, "unguarded", "--controller", "pwlq", "--duration", "3.0", "--mu", "0.4",
                  "--params-file", str(params_file(tmp_path, "controller", {"stall_guard_speed": 0.0})))
    assert not m["stalled"]
    assert 550.0 < m["min_engine_rpm"] < 700.0, m


def test_below_nominal_mu_pwlq_keeps_slipping_and_the_integral_version_locks(nodes, tmp_path):
    plain, _ = launch(nodes, tmp_path, "plain", "--controller", "pwlq", "--duration", "3.0", "--mu", "0.15")
    integral, _ = launch(nodes, tmp_path, "integral", "--controller", "pwlq_integral", "--duration", "3.0",
                         "--mu", "0.15")
    assert plain["lockup_time_s"] is None, plain
    assert plain["final_slip_rpm"] > 10.0, plain
    assert integral["lockup_time_s"] is not None, integral
    assert not integral["stalled"]


def test_pwlq_on_the_extended_plant_locks_without_stalling(nodes, tmp_path):
    m, _ = launch(nodes, tmp_path, "extended", "--controller", "pwlq", "--duration", "3.0", "--plant", "extended")
    assert m["lockup_time_s"] is not None, m
    assert not m["stalled"] and m["min_engine_rpm"] > 700.0, m


def test_explicit_mpc_through_the_nodes_locks_holds_its_constraints_and_matches_online_mpc(nodes, tmp_path,
                                                                                            shared_launch):
    from clutch_ros.mpc.problem import load_config

    config = load_config(Path(__file__).resolve().parents[1] / "config" / "empc.yaml")
    empc, e_trace = shared_launch("empc", *NOMINAL_EMPC)
    _, m_trace = launch(nodes, tmp_path, "mpc", "--controller", "mpc", "--duration", "3.0")
    assert empc["lockup_time_s"] is not None and empc["lockup_time_s"] <= 1.5, empc
    assert empc["infeasible_steps"] == 0 and empc["fallback_steps"] == 0, empc
    dt = config.sample_time
    slipping = ~e_trace.locked
    # The clutch demand is the planned clutch input; the engine request carries the engine-lag
    # compensation on top of the planned engine torque, so it is held to the engine's limits.
    assert np.all(e_trace.engine_speed >= config.engine_speed_min - 1e-6)
    assert np.all(e_trace.clutch_demand >= config.input_min[0] - 1e-9)
    assert np.all(e_trace.clutch_demand <= config.input_max[0] + 1e-9)
    moves = np.diff(e_trace.clutch_demand)[slipping[1:]]
    assert np.all(moves >= config.input_rate_min[0] * dt - 1e-6)
    assert np.all(moves <= config.input_rate_max[0] * dt + 1e-6)
    plant = DrivelineParams()
    limits = np.array([plant.engine_torque_limit(w) for w in e_trace.engine_speed])
    assert np.all(e_trace.engine_request >= plant.engine_torque_min - 1e-9)
    assert np.all(e_trace.engine_request <= limits + 1e-9)
    # The explicit law's first move is the online optimum to about 1e-7 Nm at every point
    # (test_mpc_partition); over a closed-loop launch the difference grows, most after lock-up,
    # where the engine request moves between its bounds from one sample to the next
    # (docs/mpc_design.md): 1.2e-6 Nm measured, hence 5e-6 here.
    for field in ("clutch_demand", "engine_request", "engine_speed", "shaft_torque"):
        np.testing.assert_allclose(getattr(e_trace, field), getattr(m_trace, field), rtol=0, atol=5e-6,
                                   err_msg=field)


@pytest.mark.parametrize("offset", [10.0, -10.0])
def test_explicit_mpc_under_friction_error_and_torque_disturbance(offset, nodes, tmp_path):
    params = tmp_path / "disturbance.yaml"
    params.write_text(f"plant:\n  ros__parameters:\n    disturbance_engine_torque: {offset}\n"
                      "    disturbance_start: 0.2\n")
    m, _ = launch(nodes, tmp_path, f"empc{offset:+.0f}", "--controller", "empc", "--duration", "3.0",
                  "--mu", "0.3", "--params-file", str(params))
    assert m["infeasible_steps"] == 0 and m["fallback_steps"] == 0, m
    headless = simulate(controller="empc", plant=DrivelineParams(clutch_mu=0.3), duration=3.0,
                        disturbance=StepDisturbance(start=0.2, engine_torque=offset))
    assert int(np.sum(headless.infeasible)) == 0 and int(np.sum(headless.fallback)) == 0


def _private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temp directory of the launch's own (its processes' tempfile.gettempdir()), with ROS_LOG_DIR unset
    so that the launcher chooses where the ROS logs go."""
    private = tmp_path / "tmp"
    private.mkdir()
    monkeypatch.setenv("TMPDIR", str(private))
    monkeypatch.delenv("ROS_LOG_DIR", raising=False)
    return private


def test_a_launch_leaves_nothing_in_the_temp_directory(nodes, tmp_path, monkeypatch):
    private = _private_tmp(tmp_path, monkeypatch)
    _, trace = launch(nodes, tmp_path, "tidy", "--controller", "pi", "--duration", "1.0")
    assert trace.time.size > 50
    assert sorted(p.name for p in private.glob("clutch_ros_*")) == []
    logs = tmp_path / "tidy" / "logs"
    assert {"recorder.log", "reference.log", "controller.log", "plant.log"} <= {p.name for p in logs.iterdir()}
    assert any((logs / "ros").iterdir())  # the nodes' own ROS log files


def test_ctrl_c_on_a_launch_leaves_nothing_in_the_temp_directory(nodes, tmp_path, monkeypatch):
    import os
    import signal

    from conftest import wait_until

    private = _private_tmp(tmp_path, monkeypatch)
    bag = tmp_path / "interrupted"
    proc = nodes.start("launch", "--bag", str(bag), "--json", "--no-plot", "--controller", "pi", "--duration", "60.0",
                       "--mode", "realtime", name="launch-interrupted")
    # the plant has started: the launch is running, its logs still in the launcher's own temp directory
    assert wait_until(lambda: any(private.glob("clutch_ros_launch_*/plant.log")) or not proc.alive(), timeout=120.0)
    assert proc.alive(), proc.output()
    os.kill(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130, proc.output()
    assert "interrupted" in proc.output()
    assert sorted(p.name for p in private.glob("clutch_ros_*")) == []
    assert (bag / "logs" / "recorder.log").exists()
