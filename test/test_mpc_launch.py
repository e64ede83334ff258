"""The launch MPC locks on both plants over mu 0.15-0.4: headless, through the ROS launcher, and at N = 50.

Acceptance of docs/mpc_design.md: lock-up within 2.0 s at the default reference,
no stall, the engine at least at w_e,min - 50 rpm, no infeasible or fallback
step.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.mpc.problem import EmpcConfig

MUS = (0.15, 0.2, 0.3, 0.4)
FLOOR_RPM = EmpcConfig().engine_speed_min / RPM
CONSTRAINT_KEYS = ("engine_floor_violation_s", "engine_floor_violation_max_rpm", "slack_active_steps")


def check_acceptance(m: dict[str, object]) -> None:
    lock = m["lockup_time_s"]
    assert lock is not None and lock <= 2.0, m
    assert not m["stalled"], m
    assert m["min_engine_rpm"] >= FLOOR_RPM - 50.0, m
    assert m["engine_floor_violation_max_rpm"] <= 50.0, m
    assert m["infeasible_steps"] == 0 and m["fallback_steps"] == 0, m
    for key in CONSTRAINT_KEYS:
        assert m[key] is not None, (key, m)


@pytest.mark.parametrize("mu", MUS)
@pytest.mark.parametrize("plant", ["reduced", "extended"])
@pytest.mark.parametrize("controller", ["empc", "mpc"])
def test_headless_launch_locks_within_two_seconds_above_the_floor(controller: str, plant: str, mu: float) -> None:
    trace = simulate(controller=controller, plant=DrivelineParams(clutch_mu=mu, plant_model=plant), duration=3.0)
    m = launch_metrics(trace)
    check_acceptance(m)
    # The floor accounting agrees with the trace it was computed from.
    under = trace.engine_speed < EmpcConfig().engine_speed_min
    assert m["engine_floor_violation_s"] == pytest.approx(under.sum() * 0.01)


@pytest.mark.parametrize("plant", ["reduced", "extended"])
def test_explicit_and_online_mpc_give_the_same_launch(plant: str) -> None:
    design = DrivelineParams(clutch_mu=0.3, plant_model=plant)
    e = simulate(controller="empc", plant=design, duration=3.0)
    o = simulate(controller="mpc", plant=design, duration=3.0)
    # First moves agree to solver precision (test_mpc_parity); over 300 closed-loop steps, through the engine-lag
    # inversion (x10), the differences stay below 0.1 Nm and 1 rpm.
    assert launch_metrics(e)["lockup_time_s"] == pytest.approx(launch_metrics(o)["lockup_time_s"], abs=1e-9)
    assert abs(e.engine_speed - o.engine_speed).max() <= 1.0 * RPM
    for field in ("clutch_demand", "engine_request", "shaft_torque"):
        assert abs(getattr(e, field) - getattr(o, field)).max() <= 0.1, field


def test_hard_constraints_make_the_problem_infeasible_where_the_soft_one_uses_its_slack() -> None:
    """The paper's remark that hard state constraints are 'very often infeasible', at mu 0.3 and +10 Nm."""
    from clutch_ros.analysis.sim import StepDisturbance

    plant = DrivelineParams(clutch_mu=0.3)
    disturbance = StepDisturbance(start=0.2, engine_torque=-10.0)
    soft = launch_metrics(simulate(controller="mpc", plant=plant, duration=3.0, disturbance=disturbance))
    hard = launch_metrics(simulate(controller="mpc", plant=plant, duration=3.0, disturbance=disturbance,
                                   options={"soft_constraints": False}))
    assert soft["infeasible_steps"] == 0
    assert hard["infeasible_steps"] > 0 and hard["infeasible_steps"] == hard["fallback_steps"]
    assert hard["slack_active_steps"] == 0


@pytest.fixture(scope="module")
def horizon_50(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """``clutch_ros sim --controller mpc --params-file F --json`` with ``mpc_horizon: 50`` under ``controller:``."""
    params = tmp_path_factory.mktemp("n50") / "n50.yaml"
    params.write_text(yaml.safe_dump({"controller": {"ros__parameters": {"mpc_horizon": 50}}}))
    out = subprocess.run([sys.executable, "-m", "clutch_ros", "sim", "--controller", "mpc", "--params-file",
                          str(params), "--json"], capture_output=True, text=True, timeout=900, check=True)
    return json.loads(out.stdout)


def test_sim_json_at_the_paper_horizon_of_50_locks_and_reports_the_constraint_keys(horizon_50) -> None:
    check_acceptance(horizon_50)
    assert horizon_50["compute_time_p99_us"] is not None


@pytest.mark.xfail(strict=True, reason="the exact N = 50 step (blocked inputs, bound search) solves 12-28 LPs "
                   "around lock-up, CPU p99 56 ms at load 10 (docs/mpc_design.md); the 5 ms target is not met")
def test_sim_json_at_the_paper_horizon_of_50_fits_the_100_hz_loop(horizon_50) -> None:
    assert horizon_50["compute_time_p99_us"] <= 5000.0, horizon_50


# -- through the ROS launcher ---------------------------------------------------------------


def ros_launch(nodes, tmp_path: Path, name: str, *args: str):  # type: ignore[no-untyped-def]
    """Run ``clutch_ros launch`` and return the metrics it prints."""
    return nodes.launch(tmp_path / name, *args)


@pytest.mark.ros
@pytest.mark.slow
def test_launch_explicit_mpc_on_the_extended_plant_at_mu_0_3(nodes, tmp_path):
    m = ros_launch(nodes, tmp_path, "empc-extended", "--controller", "empc", "--plant", "extended", "--mu", "0.3",
                   "--duration", "3.0")
    check_acceptance(m)
    assert m["min_engine_rpm"] > 700.0
    headless = launch_metrics(simulate(controller="empc", plant=DrivelineParams(clutch_mu=0.3, plant_model="extended"),
                                       duration=3.0))
    assert m["lockup_time_s"] == pytest.approx(headless["lockup_time_s"], abs=1e-9)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize(("controller", "plant", "mu"), [
    # The explicit MPC at every corner; the online MPC at two (the headless test above takes all
    # eight, and a lock-step launch equals the headless one to 1e-9: test_end_to_end).
    ("empc", "reduced", 0.15), ("empc", "reduced", 0.4), ("empc", "extended", 0.15), ("empc", "extended", 0.4),
    ("mpc", "reduced", 0.4), ("mpc", "extended", 0.15)])
def test_launch_locks_at_the_ends_of_the_mu_range(controller, plant, mu, nodes, tmp_path):
    m = ros_launch(nodes, tmp_path, f"{controller}-{plant}-{mu}", "--controller", controller, "--plant", plant,
                   "--mu", str(mu), "--duration", "3.0")
    check_acceptance(m)
