"""Closed loop on the reduced plant behind the supervisor: lock-up, constraints, explicit = online."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_ros.control.base import make_controller
from clutch_ros.control.reference import ReferenceGenerator
from clutch_ros.control.supervisor import ControllerParams, Supervisor
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command
from clutch_ros.plant.driveline import Driveline


def run(strategy: str, *, mu: float, engine_disturbance: float = 0.0, duration: float = 2.0) -> dict[str, np.ndarray]:
    """The loop of :func:`clutch_ros.analysis.sim.simulate`, also recording the controller's own inputs."""
    design = DrivelineParams()
    plant = design.replace(clutch_mu=mu, plant_model="reduced")
    law = make_controller(strategy, design)
    supervisor = Supervisor(law, design, ControllerParams())
    generator = ReferenceGenerator(plant=design)
    generator.reset()
    driveline = Driveline(plant)
    sample = driveline.reset()
    rec: dict[str, list] = {k: [] for k in ("t", "w_e", "slip", "u", "demand", "command", "locked", "fallback",
                                            "infeasible")}
    for _ in range(int(round(duration / design.sample_time)) + 1):
        y = sample.measurement()
        out = supervisor.step(y, generator.sample(sample.stamp_ns))
        rec["t"].append(y.time)
        rec["w_e"].append(y.engine_speed)
        rec["slip"].append(y.engine_speed - y.clutch_speed)
        rec["u"].append(law.u_prev.copy())
        rec["demand"].append(law.clutch_demand)
        rec["command"].append((out.command.clutch_torque, out.command.engine_torque))
        rec["locked"].append(supervisor.locked)
        rec["fallback"].append(out.fallback)
        rec["infeasible"].append(out.infeasible)
        applied = Command(out.command.clutch_torque, out.command.engine_torque + engine_disturbance)
        sample = driveline.step(applied)
    return {k: np.asarray(v) for k, v in rec.items()}


@pytest.fixture(scope="module")
def nominal() -> dict[str, dict[str, np.ndarray]]:
    return {s: run(s, mu=0.2) for s in ("empc", "mpc")}


def test_locks_up_within_one_and_a_half_seconds(nominal: dict[str, dict[str, np.ndarray]]) -> None:
    r = nominal["empc"]
    assert r["locked"].any()
    assert r["t"][np.argmax(r["locked"])] <= 1.5


def test_every_constraint_holds_at_every_step(nominal: dict[str, dict[str, np.ndarray]]) -> None:
    r = nominal["empc"]
    cfg = make_controller("empc", DrivelineParams()).config
    u = r["u"]
    assert np.all(u >= np.asarray(cfg.input_min) - 1e-9) and np.all(u <= np.asarray(cfg.input_max) + 1e-9)
    du = np.diff(u, axis=0)
    assert np.all(du >= cfg.step_min - 1e-9) and np.all(du <= cfg.step_max + 1e-9)
    # The clutch demand applied is the controller's until the supervisor confirms lock-up; the controller
    # asks the actuator for the planned transmitted torque over its friction estimate, within the same bounds.
    before = ~r["locked"]
    np.testing.assert_allclose(r["command"][before, 0], r["demand"][before], atol=1e-12)
    demand = r["demand"][before]
    assert np.all(demand >= cfg.input_min[0] - 1e-9) and np.all(demand <= cfg.input_max[0] + 1e-9)
    assert np.all(np.diff(demand) >= cfg.step_min[0] - 1e-9) and np.all(np.diff(demand) <= cfg.step_max[0] + 1e-9)
    assert r["w_e"].min() >= cfg.engine_speed_min
    assert r["slip"][~r["locked"]].min() >= -cfg.stick_band
    assert not r["fallback"].any() and not r["infeasible"].any()


def test_explicit_trajectory_matches_online(nominal: dict[str, dict[str, np.ndarray]]) -> None:
    e, o = nominal["empc"], nominal["mpc"]
    np.testing.assert_allclose(e["u"], o["u"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(e["w_e"], o["w_e"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(e["command"], o["command"], rtol=0, atol=1e-6)


@pytest.mark.parametrize("disturbance", [10.0, -10.0])
def test_no_infeasible_and_no_fallback_step_with_mu_0_3_and_engine_disturbance(disturbance: float) -> None:
    r = run("empc", mu=0.3, engine_disturbance=disturbance)
    assert not r["infeasible"].any()
    assert not r["fallback"].any()
    assert r["locked"].any()
