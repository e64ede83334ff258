"""Explicit against online MPC at 2000 parameter points of the launch envelope."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_ros.analysis.sim import mpc_launch as launch
from clutch_ros.control.empc import ExplicitMpcController
from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc.online import OnlineSolver


@pytest.fixture(scope="module")
def points() -> np.ndarray:
    """1000 points uniform over the parameter box and 1000 from online-MPC launches (mu 0.1-0.3, +/-10 Nm)."""
    ctrl = ExplicitMpcController(DrivelineParams())
    cfg = ctrl.config
    rng = np.random.default_rng(2026)
    box = rng.uniform(cfg.parameter_min, cfg.parameter_max, (1000, len(cfg.parameter_min)))
    rows = []
    for mu, d in ((0.1, 0.0), (0.2, 0.0), (0.3, 10.0), (0.3, -10.0), (0.15, 10.0)):
        tr = launch("mpc", clutch_mu=mu, engine_disturbance=d, duration=2.0)
        i = DrivelineParams().gear_ratio
        theta = np.column_stack([tr.engine_speed, tr.engine_speed - tr.clutch_speed,
                                 tr.clutch_speed / i - tr.wheel_speed, tr.shaft_torque,
                                 np.r_[0.0, tr.clutch_demand[:-1]], np.r_[0.0, np.clip(tr.engine_request[:-1], 0, 120)],
                                 tr.reference, tr.reference_d1])
        rows.append(theta[1:])
    launch_points = np.vstack(rows)
    launch_points = launch_points[rng.choice(len(launch_points), 1000, replace=False)]
    launch_points = np.clip(launch_points, cfg.parameter_min, cfg.parameter_max)
    return np.vstack([box, launch_points])


def test_explicit_equals_online(points: np.ndarray) -> None:
    ctrl = ExplicitMpcController(DrivelineParams())
    problem, locator = ctrl.problem, ctrl.locator
    qp, lp = OnlineSolver(problem, backend="daqp"), OnlineSolver(problem, backend="highs")
    scale = np.asarray(problem.config.input_max) - np.asarray(problem.config.input_min)
    assert len(points) == 2000
    worst_u = worst_cost = 0.0
    for theta in points:
        u, loc = locator.first_move(theta)
        assert u is not None, f"no region at {theta}"
        online = qp.solve(theta)
        plain = lp.solve(theta)
        assert online.feasible and plain.feasible
        # The regularised QP has a unique optimum: first moves agree.
        worst_u = max(worst_u, float(np.max(np.abs(u - online.u) / scale)))
        # The plain LP may have several optima: the optimal values agree.
        worst_cost = max(worst_cost, abs(loc.cost - plain.cost) / (1.0 + abs(plain.cost)))
    assert worst_u <= 1e-6
    assert worst_cost <= 1e-6
