"""Online MPC with input blocking (the long-horizon default) and its sequence searches, against the exhaustive solve.

The blocked problem is the stated problem with each block's input held: its
optimum over all mode sequences is what ``search="all"`` computes; the dual-bound
search (``bound``, the long-horizon default) must find the same value.
"""

from __future__ import annotations

import numpy as np
import pytest

from clutch_ros.analysis.sim import simulate
from clutch_ros.control.empc import OnlineMpcController, default_blocks
from clutch_ros.core.params import DrivelineParams
from clutch_ros.mpc.online import OnlineSolver, block_matrix
from clutch_ros.mpc.problem import NTHETA, EmpcConfig, MpcProblem, parameter_vector


def relative_excess(a: float, b: float) -> float:
    return (b - a) / (1.0 + abs(a))


@pytest.mark.parametrize("horizon", [9, 20, 50, 64])
def test_default_blocks_cover_the_horizon_and_start_with_single_samples(horizon: int) -> None:
    blocks = default_blocks(horizon)
    assert sum(blocks) == horizon and blocks[:2] == (1, 1) and min(blocks) >= 1
    M = block_matrix(horizon, blocks)
    assert M.shape == (2 * horizon, 2 * len(blocks)) and np.all(M.sum(axis=1) == 1.0)


def test_blocks_must_sum_to_the_horizon() -> None:
    with pytest.raises(ValueError, match="summing to the horizon 8"):
        block_matrix(8, (1, 2, 4))
    with pytest.raises(ValueError, match="highs"):
        OnlineSolver(MpcProblem(DrivelineParams(), EmpcConfig(horizon=4)), backend="daqp", blocks=(1, 1, 2))


def test_single_sample_blocks_are_the_unblocked_problem() -> None:
    problem = MpcProblem(DrivelineParams(), EmpcConfig(horizon=6))
    plain = OnlineSolver(problem, backend="highs")
    ones = OnlineSolver(problem, backend="highs", blocks=(1,) * 6)
    coarse = OnlineSolver(problem, backend="highs", blocks=(1, 1, 4))
    for th in np.random.default_rng(11).uniform(-1, 1, (60, NTHETA)):
        a, b, c = plain.solve_normalised(th), ones.solve_normalised(th), coarse.solve_normalised(th)
        assert a.feasible and b.feasible and c.feasible
        assert abs(relative_excess(a.cost, b.cost)) <= 1e-7
        # Holding inputs restricts the choice: never cheaper than the full problem.
        assert relative_excess(a.cost, c.cost) >= -1e-7
        # The blocked minimiser holds its inputs over each block.
        u = c.z[:12].reshape(6, 2)
        np.testing.assert_allclose(u[2:], np.repeat(u[2:3], 4, axis=0), atol=1e-9)


def test_bound_search_finds_the_exhaustive_optimum_at_box_points() -> None:
    problem = MpcProblem(DrivelineParams(), EmpcConfig(horizon=20))
    blocks = default_blocks(20)
    exhaustive = OnlineSolver(problem, backend="highs", search="all", blocks=blocks)
    bound = OnlineSolver(problem, backend="highs", search="bound", blocks=blocks)
    rng = np.random.default_rng(12)
    base = rng.uniform(-1, 1, NTHETA)
    solved = 0
    for step in range(40):
        # Runs of nearby points (as along a launch) and jumps across the box.
        th = rng.uniform(-1, 1, NTHETA) if step % 10 == 0 else np.clip(base + rng.normal(0, 0.02, NTHETA), -1, 1)
        base = th
        a = exhaustive.solve_normalised(th)
        before = bound.solved_programs
        b = bound.solve_normalised(th)
        solved += bound.solved_programs - before
        assert a.feasible == b.feasible
        if a.feasible:
            assert abs(relative_excess(a.cost, b.cost)) <= 1e-7, (step, a.cost, b.cost)
    assert solved < 40 * 21


def test_long_horizon_default_is_blocked_and_finds_the_exhaustive_optimum_along_a_launch() -> None:
    """N = 50: along the states of a launch, in time order, the default search finds the exhaustive
    optimum of the blocked problem."""
    design = DrivelineParams(clutch_mu=0.2)
    controller = OnlineMpcController(design, horizon=50)
    assert controller.input_blocks == default_blocks(50)
    assert controller.solver.backend == "highs" and controller.solver.search == "bound"
    trace = simulate(controller="empc", plant=design, duration=1.6)
    problem = controller.problem
    search = OnlineSolver(problem, backend="highs", search="bound", blocks=controller.input_blocks)
    exhaustive = OnlineSolver(problem, backend="highs", search="all", blocks=controller.input_blocks)
    i = design.gear_ratio
    checked = 0
    for k in range(1, len(trace.time), 6):
        u_prev = np.array([trace.clutch_demand[k - 1], trace.engine_request[k - 1]])
        theta = parameter_vector(trace.engine_speed[k], trace.clutch_speed[k], trace.wheel_speed[k],
                                 trace.shaft_torque[k], np.clip(u_prev, (0.0, 0.0), (195.0, 120.0)),
                                 trace.reference[k], trace.reference_d1[k], i)
        theta = np.clip(theta, problem.config.parameter_min, problem.config.parameter_max)
        b = search.solve(theta)
        if k % 18 != 1:
            continue
        a = exhaustive.solve(theta)
        assert a.feasible and b.feasible
        assert abs(relative_excess(a.cost, b.cost)) <= 1e-7, (k, a.sequence, b.sequence, a.cost, b.cost)
        checked += 1
    assert checked >= 8
