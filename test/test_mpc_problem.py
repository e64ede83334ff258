"""The launch MPC problem: condensed predictions, mode sequences, exact regularisation, feasibility over the box."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.mpc.online import OnlineSolver, pick_cheapest
from clutch_ros.mpc.problem import NTHETA, EmpcConfig, MpcProblem
from clutch_ros.plant.pwa import SLIP, STICK

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def problem() -> MpcProblem:
    return MpcProblem(DrivelineParams(), EmpcConfig())


def test_config_file_equals_the_built_in_design() -> None:
    assert EmpcConfig.from_yaml(ROOT / "config" / "empc.yaml") == EmpcConfig()


@pytest.mark.parametrize(("field", "value"), [("input_max", (-1.0, 120.0)), ("state_weight", (1.0, 2.0)),
                                              ("parameter_min", (60.0, -20.0, -8.0, -1000.0, -5.0, 0.0, 0.0))])
def test_invalid_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=field):
        EmpcConfig(**{field: value})


@pytest.mark.parametrize("horizon", [1, 2, 3, 4])
def test_only_realisable_mode_sequences(horizon: int) -> None:
    p = MpcProblem(DrivelineParams(), EmpcConfig(horizon=horizon))
    modes = [s.modes for s in p.sequences]
    assert len(modes) == horizon + 1
    for m in modes:
        assert all(not (a == STICK and b == SLIP) for a, b in zip(m, m[1:]))


def test_prediction_matches_stepping_the_design_model(problem: MpcProblem) -> None:
    rng = np.random.default_rng(3)
    for modes in [(SLIP, SLIP), (SLIP, STICK), (STICK, STICK)]:
        xs = problem.predict(modes)
        theta = problem.denormalize(rng.uniform(-1, 1, NTHETA))
        z = rng.normal(size=problem.nz) * 20.0
        x = theta[:4].copy()
        for k, mode in enumerate(modes):
            m = problem.model.modes[mode]
            x = m.A @ x + m.B @ z[2 * k:2 * k + 2]
            np.testing.assert_allclose(xs[k + 1].Z @ z + xs[k + 1].P @ theta + xs[k + 1].c, x, rtol=1e-12, atol=1e-9)


def test_regularised_qp_keeps_the_lp_optimum(problem: MpcProblem) -> None:
    """Exact regularisation: the DAQP solution of the regularised QP is optimal for the plain LP (HiGHS)."""
    qp, lp = OnlineSolver(problem, backend="daqp"), OnlineSolver(problem, backend="highs")
    rng = np.random.default_rng(4)
    for th in rng.uniform(-1, 1, (300, NTHETA)):
        a, b = qp.solve_normalised(th), lp.solve_normalised(th)
        assert a.feasible and b.feasible
        assert abs(a.cost - b.cost) <= 1e-6 * (1.0 + abs(b.cost))


def test_soft_constraints_make_every_point_of_the_box_feasible(problem: MpcProblem) -> None:
    solver = OnlineSolver(problem)
    rng = np.random.default_rng(5)
    cfg = problem.config
    corners = rng.choice([-1.0, 1.0], size=(200, NTHETA))
    for th in np.vstack([rng.uniform(-1, 1, (800, NTHETA)), corners]):
        sol = solver.solve_normalised(th)
        assert sol.feasible, th
        u, prev = sol.u, problem.denormalize(th)[4:6]
        assert np.all(u >= np.asarray(cfg.input_min) - 1e-6) and np.all(u <= np.asarray(cfg.input_max) + 1e-6)
        assert np.all(u - prev >= cfg.step_min - 1e-6) and np.all(u - prev <= cfg.step_max + 1e-6)


def test_stuck_parameter_admits_only_the_stick_sequence(problem: MpcProblem) -> None:
    theta = np.array([150.0, 0.1, 0.0, 500.0, 60.0, 60.0, 500.0, 0.0])
    sol = OnlineSolver(problem).solve(theta)
    assert problem.sequences[sol.sequence].modes == (STICK, STICK)
    assert np.isinf(sol.costs[:-1]).all()


def test_ties_go_to_the_lower_sequence() -> None:
    assert pick_cheapest(np.array([2.0, 1.0, 1.0 + 1e-12])) == 1
    assert pick_cheapest(np.array([1.0 + 1e-12, 1.0, 3.0])) == 0
    assert pick_cheapest(np.array([np.inf, np.inf])) == -1


def test_quadratic_cost_online_is_feasible_and_bounded() -> None:
    p = MpcProblem(DrivelineParams(), EmpcConfig(cost="quadratic"))
    solver = OnlineSolver(p)
    for th in np.random.default_rng(6).uniform(-1, 1, (100, NTHETA)):
        sol = solver.solve_normalised(th)
        assert sol.feasible and np.isfinite(sol.cost)
    with pytest.raises(ValueError, match="LP"):
        OnlineSolver(p, backend="highs")


def test_the_model_digest_follows_exactly_the_inputs_of_the_design_model() -> None:
    """The digest is taken over the model's inputs, not over the ZOH matrices (whose last digits differ between
    CPUs): perturbing any driveline parameter changes the digest if and only if it changes the model."""
    import dataclasses

    from clutch_ros.mpc.problem import MODEL_PARAMETERS, model_digest, model_inputs
    from clutch_ros.plant.pwa import mpc_model

    base = DrivelineParams()
    digest = model_digest(base, 0.01)
    assert digest == MpcProblem(base, EmpcConfig()).model_digest()
    assert model_digest(base, 0.02) != digest
    assert set(model_inputs(base, 0.01)["driveline"]) == set(MODEL_PARAMETERS)  # type: ignore[arg-type]
    reference = mpc_model(base)
    changed_model = 0
    for field in dataclasses.fields(base):
        value = getattr(base, field.name)
        if not isinstance(value, float) or value == 0.0:
            continue
        try:
            plant = base.replace(**{field.name: value * 1.01})
        except ParameterError:
            plant = base.replace(**{field.name: value * 0.99})
        model = mpc_model(plant)
        differs = any(not np.array_equal(a.A, b.A) or not np.array_equal(a.B, b.B)
                      for a, b in zip(model.modes, reference.modes))
        assert (model_digest(plant, 0.01) != digest) == differs, field.name
        changed_model += differs
    assert changed_model >= 7  # inertias, wheel radius, vehicle mass, shaft stiffness and damping, gear ratio


def test_paper_config_file_is_the_paper_design() -> None:
    from clutch_ros.mpc.problem import PAPER_DESIGN

    assert EmpcConfig.from_yaml(ROOT / "config" / "empc_paper.yaml") == EmpcConfig(**PAPER_DESIGN)

