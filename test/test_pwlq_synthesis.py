"""Piecewise quadratic synthesis: oracles (DARE, lower bound <= achieved cost), the paper comparison, the gains file."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cvxpy")

from scipy.linalg import solve_discrete_are  # noqa: E402

from clutch_ros.control.pwlq import DEFAULT_GAINS_FILE  # noqa: E402
from clutch_ros.control.pwlq_synthesis import (  # noqa: E402
    PAPER_GAINS,
    PAPER_WEIGHTS,
    PwlqSynthesisParams,
    compare_to_paper,
    design_cost,
    design_model,
    integral_model,
    main,
    synthesize_continuous,
    synthesize_discrete,
    synthesize_integral,
)
from clutch_ros.core.params import DrivelineParams, ParameterError  # noqa: E402
from clutch_ros.plant.pwa import pwlq_model  # noqa: E402

PLANT = DrivelineParams()
CONFIG = Path(__file__).resolve().parent.parent / "config" / "pwlq.yaml"


@pytest.fixture(scope="module")
def config() -> PwlqSynthesisParams:
    return PwlqSynthesisParams.from_yaml(CONFIG)


@pytest.fixture(autouse=True)
def _quiet() -> None:
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def _dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    P = solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def test_design_model_without_the_actuator_is_the_paper_model() -> None:
    a, b = design_model(PLANT, 0.01), pwlq_model(PLANT, 0.01)
    for m1, m2 in zip(a.modes, b.modes):
        np.testing.assert_array_equal(m1.A, m2.A)
    full = design_model(PLANT, actuator=True)
    # with the actuator settled (T_c = u1) the slip dynamics are the paper's
    A, B = full.slip.A, full.slip.B
    x = np.array([30.0, 0.1, 500.0, 60.0])
    u = np.array([45.0, 70.0])
    np.testing.assert_allclose((A @ np.append(x, u[0]) + B @ u)[:4], pwlq_model(PLANT).slip.A @ x + pwlq_model(PLANT).slip.B @ u)
    assert (A @ np.append(x, u[0]) + B @ u)[4] == pytest.approx(0.0)


def test_single_cell_lmi_is_the_riccati_solution(config: PwlqSynthesisParams) -> None:
    solution = synthesize_integral(PLANT, config)
    A, B = integral_model(PLANT, config)
    dt = config.sample_time
    q = tuple(config.q_slip) + (config.q_clutch,) + tuple(config.q_integral)
    K = _dlqr(A, B, np.diag(q) * dt, np.diag(config.r_slip) * dt)
    np.testing.assert_allclose(solution.slip_gain[:, :-1], K, rtol=2e-3, atol=1e-5 * np.abs(K).max())
    assert np.all(solution.slip_gain[:, -1] == 0.0)
    assert max(abs(np.linalg.eigvals(A + B @ K))) < 1.0


@pytest.mark.parametrize("four_states", [False, True])
def test_bound_is_below_the_cost_the_gains_achieve(config: PwlqSynthesisParams, four_states: bool) -> None:
    params = config.replace(actuator_model=False) if four_states else config
    solution = synthesize_discrete(PLANT, params)
    assert solution.status in ("optimal", "optimal_inaccurate")
    assert solution.max_violation < 1e-4
    cost, lock = design_cost(PLANT, params, solution.slip_gain, solution.stick_gain)
    assert solution.bound > 0.0
    assert solution.bound <= cost * (1 + 1e-6)
    assert lock is not None and lock < 1.5


def test_paper_weights_in_discrete_time(config: PwlqSynthesisParams) -> None:
    """With the paper's weights the sampled design is nearly slip-LQR and closes the slip slowly."""
    params = config.paper().replace(actuator_model=False)
    solution = synthesize_discrete(PLANT, params)
    model = pwlq_model(PLANT, params.sample_time)
    K = _dlqr(model.slip.A, model.slip.B, np.diag(PAPER_WEIGHTS["q_slip"]) * 0.01, np.diag(PAPER_WEIGHTS["r_slip"]) * 0.01)
    # the T_e_hat row, which closes the slip, is the slip LQR one to a few per cent
    np.testing.assert_allclose(solution.slip_gain[1, :4], K[1], rtol=0.05, atol=0.01)
    cost, lock = design_cost(PLANT, params, solution.slip_gain, solution.stick_gain)
    assert solution.bound <= cost
    assert 5.0 < lock < 6.5  # measured 5.6 s: the reason for the retuned slip weight


def test_stick_law_from_the_continuous_value_is_unstable(config: PwlqSynthesisParams) -> None:
    """Why the stick law comes from the stick cell's own inequality (module docstring)."""
    import cvxpy as cp

    from clutch_ros.control import pwlq_synthesis as S

    params = config.paper().replace(actuator_model=False)
    solution = synthesize_discrete(PLANT, params)
    model = pwlq_model(PLANT, params.sample_time)
    A2, B2 = S._stick_discrete(model)
    own = max(abs(np.linalg.eigvals(A2 + B2 @ solution.stick_gain[:, :4])))
    P = solution.stick_value
    joint_gain = S._discrete_gain(P, A2, B2, np.diag(params.r_stick) * params.sample_time)
    joint = max(abs(np.linalg.eigvals(A2 + B2 @ joint_gain[:, :4])))
    assert own < 1.0
    assert joint > 2.5  # measured 2.96
    del cp


def test_continuous_synthesis_against_the_published_gains(config: PwlqSynthesisParams) -> None:
    solution = synthesize_continuous(PLANT, config.paper())
    assert solution.status == "optimal" and solution.max_violation < 1e-6
    comparison = compare_to_paper(solution)
    slip_engine = comparison["slip"][1]
    # the slip-closing gain and the engine-lag gain match the paper to 0.2 % and 1 %
    assert slip_engine["synthesized"][0] == pytest.approx(PAPER_GAINS["slip"][1][0], rel=2e-3)
    assert slip_engine["synthesized"][3] == pytest.approx(PAPER_GAINS["slip"][1][3], rel=1e-2)
    assert comparison["stick"][1]["synthesized"][3] == pytest.approx(PAPER_GAINS["stick"][1][3], rel=1e-2)
    # the clutch row does not: measured relative difference about 25 (paper T_s gain -17.7, ours about -41)
    assert comparison["slip"][0]["relative_difference"] > 10.0
    assert comparison["stick"][0]["relative_difference"] == 0.0
    closed = pwlq_model(PLANT).slip.A + pwlq_model(PLANT).slip.B @ solution.slip_gain[:, :4]
    assert np.all(np.linalg.eigvals(closed).real < 0)


def test_retuned_weights_need_a_reason(config: PwlqSynthesisParams) -> None:
    assert not config.is_paper() and config.retune_reason
    with pytest.raises(ParameterError, match="retune_reason"):
        config.replace(retune_reason="")
    assert config.paper().is_paper()
    with pytest.raises(ParameterError, match="q_slip"):
        PwlqSynthesisParams(q_slip=(1.0, 1.0, 1.0))


def test_command_writes_a_file_with_provenance(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "gains.json"
    assert main(["--config", str(CONFIG), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "certified lower bound" in printed and "relative difference" in printed
    document = json.loads(out.read_text())
    assert document["provenance"]["driveline"] == PLANT.to_dict()
    assert document["synthesis"]["solver"] == "CLARABEL" and document["synthesis"]["solver_version"]
    assert document["synthesis"]["status"] in ("optimal", "optimal_inaccurate")
    assert document["dt"] == 0.01 and document["weights"]["q_slip"] == list(PwlqSynthesisParams.from_yaml(CONFIG).q_slip)
    for key in ("code_version", "date", "git_commit", "command"):
        assert key in document["provenance"]
    # the packaged file is the output of this command on this configuration
    packaged = json.loads(DEFAULT_GAINS_FILE.read_text())
    for cell in ("slip", "stick"):
        np.testing.assert_allclose(document["gains"][cell], packaged["gains"][cell], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(document["gains"]["integral"]["slip"], packaged["gains"]["integral"]["slip"],
                               rtol=1e-4, atol=1e-6)
    assert packaged["synthesis"]["certified_lower_bound"] == pytest.approx(document["synthesis"]["certified_lower_bound"], rel=1e-4)


def test_command_reports_a_bad_configuration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--config", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "g.json")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    assert not (tmp_path / "g.json").exists()
