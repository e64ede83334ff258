"""Piecewise quadratic synthesis: oracles (DARE, lower bound <= achieved cost), the paper comparison, the gains file."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cvxpy")

from scipy.linalg import solve_discrete_are

from clutch_ros.control.pwlq import DEFAULT_GAINS_FILE
from clutch_ros.control.pwlq_synthesis import (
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
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.plant.pwa import pwlq_model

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
    paper = pwlq_model(PLANT).slip
    np.testing.assert_allclose((A @ np.append(x, u[0]) + B @ u)[:4], paper.A @ x + paper.B @ u)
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


MU_RANGE = (0.15, 0.2, 0.3, 0.4, 0.5)
"""Friction coefficients at which the README ('Robustness to mu') says the synthesized ``pwlq`` runs."""
TOLERANCE = 1e-4
"""Largest LMI violation (scaled units) a solution may have."""


def _spectral_radii(params: PwlqSynthesisParams, slip_gain: np.ndarray, stick_gain: np.ndarray,
                    mu: float) -> tuple[float, float]:
    """Discrete spectral radii of the slip and stick loops when the clutch transmits mu/mu_nominal of its torque."""
    from clutch_ros.control import pwlq_synthesis as S
    from clutch_ros.plant.pwa import LinearMode, zoh

    actuator = slip_gain.shape[1] == 6
    slip = design_model(PLANT, actuator=actuator).slip
    A, B = slip.A.copy(), slip.B.copy()
    if actuator:
        A[:4, 4] *= mu / PLANT.clutch_mu_nominal
    else:
        B[:4, 0] *= mu / PLANT.clutch_mu_nominal
    sampled = zoh(LinearMode(A, B), params.sample_time)
    n = A.shape[0]
    A2, B2 = S._stick_discrete(design_model(PLANT, params.sample_time, actuator=actuator))
    return (float(max(abs(np.linalg.eigvals(sampled.A + sampled.B @ slip_gain[:, :n])))),
            float(max(abs(np.linalg.eigvals(A2 + B2 @ stick_gain[:, :n])))))


def _check_gains(params: PwlqSynthesisParams, *, max_violation: float, bound: float, slip_gain: np.ndarray,
                 stick_gain: np.ndarray, mus: tuple[float, ...]) -> tuple[float, float | None]:
    """The properties every PWLQ synthesis result must have; returns the achieved cost and lock-up time."""
    assert max_violation < TOLERANCE
    cost, lock = design_cost(PLANT, params, slip_gain, stick_gain)
    assert 0.0 < bound <= cost * (1 + 1e-6)
    assert lock is not None and lock < 1.5
    for mu in mus:
        slip, stick = _spectral_radii(params, slip_gain, stick_gain, mu)
        assert slip < 1.0 and stick < 1.0, (mu, slip, stick)
    return cost, lock


@pytest.mark.parametrize("four_states", [False, True])
def test_bound_is_below_the_cost_the_gains_achieve(config: PwlqSynthesisParams, four_states: bool) -> None:
    params = config.replace(actuator_model=False) if four_states else config
    solution = synthesize_discrete(PLANT, params)
    assert solution.status in ("optimal", "optimal_inaccurate")
    # without the actuator state the clutch loop is stable only up to about nominal friction (module docstring)
    mus = (0.15, 0.2) if four_states else MU_RANGE
    _check_gains(params, max_violation=solution.max_violation, bound=solution.bound, slip_gain=solution.slip_gain,
                 stick_gain=solution.stick_gain, mus=mus)
    assert {t.name for t in solution.scalings_tried} == {"capped", "typical", "bryson"}
    measured = [t.max_violation for t in solution.scalings_tried if t.max_violation is not None]
    assert solution.max_violation == min(measured)


def test_committed_gains_have_the_properties_and_match_a_fresh_synthesis(config: PwlqSynthesisParams) -> None:
    packaged = json.loads(DEFAULT_GAINS_FILE.read_text())
    synthesis = packaged["synthesis"]
    slip, stick = np.asarray(packaged["gains"]["slip"]), np.asarray(packaged["gains"]["stick"])
    cost, lock = _check_gains(config, max_violation=synthesis["max_lmi_violation_scaled"],
                              bound=synthesis["certified_lower_bound"], slip_gain=slip, stick_gain=stick,
                              mus=MU_RANGE)
    assert cost == pytest.approx(synthesis["design_model_closed_loop_cost"], rel=1e-9)
    assert lock == pytest.approx(synthesis["design_model_lockup_time_s"], abs=0.015)  # within a sample
    fresh = synthesize_discrete(PLANT, config)
    fresh_cost, fresh_lock = design_cost(PLANT, config, fresh.slip_gain, fresh.stick_gain)
    assert fresh.bound == pytest.approx(synthesis["certified_lower_bound"], rel=0.02)
    assert fresh_cost == pytest.approx(cost, rel=0.02)
    assert fresh_lock is not None and fresh_lock <= lock + 0.05


def _forced(monkeypatch: pytest.MonkeyPatch, favoured: str) -> dict[str, object]:
    """Make every scaling but ``favoured`` look inaccurate: its violation raised by 1 (10^4 tolerances), more
    than any scaling's own violation (bryson's is about 2e-3 on the four-state model)."""
    from clutch_ros.control import pwlq_synthesis as S

    solved: dict[str, object] = {}
    real = S._synthesize_discrete_scaled

    def perturbed(plant, params, Sx, Su, scaling):  # type: ignore[no-untyped-def]
        solution = real(plant, params, Sx, Su, scaling)
        solved[scaling] = solution
        if scaling == favoured:
            return solution
        return dataclasses.replace(solution, max_violation=solution.max_violation + 1.0)

    monkeypatch.setattr(S, "_synthesize_discrete_scaled", perturbed)
    return solved


@pytest.mark.parametrize("favoured", ["capped", "typical", "bryson"])
def test_the_most_accurate_scaling_is_kept(config: PwlqSynthesisParams, monkeypatch: pytest.MonkeyPatch,
                                          favoured: str) -> None:
    params = config.replace(actuator_model=False)  # all three scalings solve this one
    solved = _forced(monkeypatch, favoured)
    solution = synthesize_discrete(PLANT, params)
    if favoured not in solved or len(solved) < 2:  # measured here: all three solve
        pytest.skip(f"Clarabel solves only {sorted(solved)} of this problem on this CPU")
    assert solution.scaling == favoured
    np.testing.assert_array_equal(solution.slip_gain, solved[favoured].slip_gain)  # type: ignore[attr-defined]
    tried = {t.name: t for t in solution.scalings_tried}
    assert tried[favoured].max_violation == solution.max_violation
    assert all(t.max_violation > solution.max_violation + TOLERANCE for n, t in tried.items() if n != favoured)


def test_equal_violations_go_to_the_larger_bound_and_failures_are_recorded(
        config: PwlqSynthesisParams, monkeypatch: pytest.MonkeyPatch) -> None:
    from clutch_ros.control import pwlq_synthesis as S

    base = synthesize_discrete(PLANT, config)  # one real solution; the fakes below differ in what is ranked
    bounds = {"capped": 1.0, "typical": 3.0}

    def fake(plant, params, Sx, Su, scaling):  # type: ignore[no-untyped-def]
        if scaling == "bryson":
            raise S.SynthesisError("Clarabel returned status 'infeasible'")
        return dataclasses.replace(base, scaling=scaling, max_violation=0.0, bound=bounds[scaling])

    monkeypatch.setattr(S, "_synthesize_discrete_scaled", fake)
    solution = synthesize_discrete(PLANT, config)
    assert solution.scaling == "typical" and solution.bound == 3.0
    bryson = [t for t in solution.scalings_tried if t.name == "bryson"]
    assert len(bryson) == 1 and "infeasible" in bryson[0].status and bryson[0].max_violation is None

    def nan(plant, params, Sx, Su, scaling):  # type: ignore[no-untyped-def]
        violation = float("nan") if scaling == "capped" else 1e-6
        return dataclasses.replace(base, scaling=scaling, max_violation=violation)

    monkeypatch.setattr(S, "_synthesize_discrete_scaled", nan)
    assert synthesize_discrete(PLANT, config).scaling != "capped"


def test_paper_weights_in_discrete_time(config: PwlqSynthesisParams) -> None:
    """With the paper's weights the sampled design is nearly slip-LQR and closes the slip slowly."""
    params = config.paper().replace(actuator_model=False)
    solution = synthesize_discrete(PLANT, params)
    model = pwlq_model(PLANT, params.sample_time)
    K = _dlqr(model.slip.A, model.slip.B, np.diag(PAPER_WEIGHTS["q_slip"]) * 0.01,
              np.diag(PAPER_WEIGHTS["r_slip"]) * 0.01)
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
    assert document["dt"] == 0.01
    assert document["weights"]["q_slip"] == list(PwlqSynthesisParams.from_yaml(CONFIG).q_slip)
    for key in ("code_version", "date", "git_commit", "command"):
        assert key in document["provenance"]
    # the packaged file is the output of this command on this configuration, to what another CPU's solver meets
    synthesis = document["synthesis"]
    packaged = json.loads(DEFAULT_GAINS_FILE.read_text())
    assert synthesis["max_lmi_violation_scaled"] < TOLERANCE
    assert synthesis["certified_lower_bound"] <= synthesis["design_model_closed_loop_cost"] * (1 + 1e-6)
    for key in ("certified_lower_bound", "design_model_closed_loop_cost"):
        assert synthesis[key] == pytest.approx(packaged["synthesis"][key], rel=0.02), key
    selection = document["provenance"]["scaling_selection"]
    assert selection["kept"] == synthesis["scaling"]
    assert [t["name"] for t in selection["tried"]] == ["capped", "typical", "bryson"]
    measured = [t["max_violation"] for t in selection["tried"] if t["max_violation"] is not None]
    assert synthesis["max_lmi_violation_scaled"] == min(measured)
    assert selection["tried"] == synthesis["scalings_tried"]
    # the integral gains are the augmented model's DARE law, in the fresh and in the packaged file
    params = PwlqSynthesisParams.from_yaml(CONFIG)
    A, B = integral_model(PLANT, params)
    q = tuple(params.q_slip) + (params.q_clutch,) + tuple(params.q_integral)
    K = _dlqr(A, B, np.diag(q) * params.sample_time, np.diag(params.r_slip) * params.sample_time)
    for gains in (document["gains"], packaged["gains"]):
        integral = np.asarray(gains["integral"]["slip"])
        np.testing.assert_allclose(integral[:, :-1], K, rtol=2e-3, atol=1e-5 * np.abs(K).max())


def test_command_reports_a_bad_configuration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--config", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "g.json")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    assert not (tmp_path / "g.json").exists()
