"""Headless launches on production sensors: the controller reads the estimator's estimate, not the true state."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sensing import estimation_errors
from clutch_ros.analysis.sim import main, simulate
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.trace import ESTIMATE_NAMES, STATE_NAMES
from clutch_ros.plant.sensors import SensorParams

PRODUCTION = SensorParams(sensor_model="production")
PLANT = DrivelineParams(clutch_mu=0.3)


def estimated(controller: str, **kwargs):
    return simulate(controller=controller, plant=PLANT, sensors=PRODUCTION, state_source="estimated", reuse=True,
                    **kwargs)


@pytest.fixture(scope="module")
def pwlq():
    return estimated("pwlq")


def test_pwlq_on_production_sensors_locks_in_time_above_700_rpm(pwlq) -> None:
    metrics = launch_metrics(pwlq)
    assert metrics["lockup_time_s"] is not None and metrics["lockup_time_s"] < 1.6
    assert metrics["min_engine_rpm"] > 700.0
    assert not metrics["stalled"]


@pytest.mark.parametrize("controller", ["pi", "empc", "pwlq_integral"])
def test_every_strategy_launches_on_the_estimate(controller: str) -> None:
    metrics = launch_metrics(estimated(controller))
    assert metrics["lockup_time_s"] is not None and metrics["lockup_time_s"] < 2.0, metrics["lockup_time_s"]
    assert metrics["min_engine_rpm"] > 650.0
    assert not metrics["stalled"]


def test_the_paper_pwlq_on_the_estimate_stays_safe() -> None:
    # Its clutch demand switches between 0 and full clamp; at the stick-to-slip switch of 1.87 s the filter's
    # wound-up shaft torque sends its clutch speed through zero, the filter diverges and, at 2.12 s, the
    # engine-torque CUSUM raises a bias alarm (docs/estimation.md). The supervisor opens the clutch: the
    # launch is lost but the engine lives.
    trace = estimated("pwlq_paper")
    metrics = launch_metrics(trace)
    assert not metrics["stalled"] and metrics["min_engine_rpm"] > 700.0
    if metrics["lockup_time_s"] is None:
        assert trace.sensor_fault.any() and trace.clutch_demand[-1] == 0.0


def test_the_trace_holds_true_states_and_the_estimate(pwlq) -> None:
    ideal = simulate(controller="pwlq", plant=PLANT, reuse=True)
    # the true states come from the same plant model as an ideal run: the start is the plant's initial state
    assert pwlq.engine_speed[0] == ideal.engine_speed[0]
    assert np.isfinite(pwlq.estimated_engine_speed).all() and np.isfinite(pwlq.estimated_shaft_torque).all()
    error = pwlq.estimated_engine_speed - pwlq.engine_speed
    assert np.abs(error).max() > 0.0  # the controller read an estimate, not the truth
    assert np.abs(error[20:]).max() < 3.0
    after = pwlq.locked
    rms = float(np.sqrt(np.mean((pwlq.estimated_shaft_torque[after] - pwlq.shaft_torque[after]) ** 2)))
    assert rms < 0.05 * float(pwlq.reference[-1])
    # the commands differ from the ideal launch's: the controller read something else
    assert not np.array_equal(pwlq.clutch_demand, ideal.clutch_demand)
    assert not pwlq.sensor_fault.any()
    assert pwlq.metadata["state_source"] == "estimated" and pwlq.metadata["fault_times"] == {}


def test_the_same_seed_gives_the_same_launch(pwlq) -> None:
    again = estimated("pwlq")
    np.testing.assert_array_equal(again.clutch_demand, pwlq.clutch_demand)
    other = simulate(controller="pwlq", plant=PLANT, sensors=PRODUCTION.replace(seed=3), state_source="estimated",
                     reuse=True)
    assert not np.array_equal(other.clutch_demand, pwlq.clutch_demand)


def test_ideal_sensors_and_measured_state_are_the_default_launch() -> None:
    default = simulate(controller="pi", plant=PLANT, duration=1.0)
    explicit = simulate(controller="pi", plant=PLANT, duration=1.0, sensors=SensorParams(sensor_model="ideal"),
                        state_source="measured")
    for name in ("engine_speed", "shaft_torque", "clutch_demand", "engine_request"):
        np.testing.assert_array_equal(getattr(explicit, name), getattr(default, name))
    assert np.isnan(default.estimated_engine_speed).all()


def test_the_ideal_sensors_through_the_estimator_track_the_truth() -> None:
    trace = simulate(controller="pwlq", plant=PLANT, state_source="estimated", reuse=True)
    metrics = launch_metrics(trace)
    assert metrics["lockup_time_s"] < 1.6 and metrics["min_engine_rpm"] > 700.0
    assert np.abs(trace.estimated_engine_speed[5:] - trace.engine_speed[5:]).max() < 1.0


def test_production_sensors_need_the_estimate() -> None:
    with pytest.raises(ValueError, match="state_source 'estimated'"):
        simulate(controller="pwlq", plant=PLANT, sensors=PRODUCTION, state_source="measured")
    with pytest.raises(ValueError, match="'guessed'"):
        simulate(controller="pwlq", plant=PLANT, state_source="guessed")


def test_command_line(capsys) -> None:
    assert main(["--controller", "pwlq", "--sensors", "production", "--state-source", "estimated", "--mu", "0.3",
                 "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["lockup_time_s"] < 1.6 and metrics["min_engine_rpm"] > 700.0
    assert main(["--sensors", "production", "--duration", "0.5"]) == 2
    assert "state_source 'estimated'" in capsys.readouterr().err
    assert main(["--engine-rpm", "2000", "--state-source", "estimated", "--duration", "0.5"]) == 0
    assert "state estimated" in capsys.readouterr().out


def test_estimation_errors_per_state_and_phase(pwlq) -> None:
    metrics = launch_metrics(pwlq)
    errors = estimation_errors(pwlq, metrics["lockup_time_s"])
    locked = pwlq.time >= metrics["lockup_time_s"]
    for state, estimated in zip(STATE_NAMES, ESTIMATE_NAMES):
        error = getattr(pwlq, estimated) - getattr(pwlq, state)
        assert errors[f"estimation_rms_{state}_launch"] == pytest.approx(np.sqrt(np.mean(error ** 2)), rel=1e-12)
        assert errors[f"estimation_rms_{state}_slip"] == pytest.approx(np.sqrt(np.mean(error[~locked] ** 2)),
                                                                       rel=1e-12)
        assert errors[f"estimation_rms_{state}_locked"] == pytest.approx(np.sqrt(np.mean(error[locked] ** 2)),
                                                                         rel=1e-12)
    assert errors["estimation_ts_rms_locked_rel"] == pytest.approx(
        errors["estimation_rms_shaft_torque_locked"] / pwlq.reference[-1])
    assert errors["estimation_ts_rms_locked_rel"] < 0.05  # the bound: 5 % of r in the nominal launch
    # no lock-up: all in slip, nothing after it; no estimate: no errors
    never = estimation_errors(pwlq, None)
    assert never["estimation_rms_shaft_torque_locked"] is None
    assert never["estimation_rms_shaft_torque_slip"] == never["estimation_rms_shaft_torque_launch"]
    assert estimation_errors(simulate(controller="pi", plant=PLANT, duration=0.5), 0.2) == {}
