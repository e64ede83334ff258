"""The estimator: the Kalman step against filterpy, closed-loop accuracy on production sensors, health, faults."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from clutch_ros.analysis.sim import simulate
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.estimation import DrivelineEstimator, EstimatorParams, KalmanError, estimate_trace, predict, update
from clutch_ros.estimation.hybrid import SLIP, STICK
from clutch_ros.plant.sensors import SensorFault, SensorParams

PRODUCTION = SensorParams(sensor_model="production")


# ---------------------------------------------------------------------------- the linear step
def _random_system(rng: np.random.Generator, n: int, m: int) -> tuple[np.ndarray, ...]:
    F = rng.normal(size=(n, n)) / math.sqrt(n)
    Q = rng.normal(size=(n, n))
    Q = Q @ Q.T * 0.1 + 1e-3 * np.eye(n)
    H = rng.normal(size=(m, n))
    R = rng.normal(size=(m, m))
    R = R @ R.T * 0.5 + 0.1 * np.eye(m)
    B = rng.normal(size=(n, 2))
    return F, Q, H, R, B


@pytest.mark.parametrize("seed", range(8))
def test_kalman_step_matches_filterpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 8)), int(rng.integers(1, 5))
    F, Q, H, R, B = _random_system(rng, n, m)
    x = rng.normal(size=n)
    A = rng.normal(size=(n, n))
    P = A @ A.T + 0.1 * np.eye(n)
    reference = KalmanFilter(dim_x=n, dim_z=m, dim_u=2)
    reference.x, reference.P, reference.F, reference.Q, reference.B = x.copy(), P.copy(), F, Q, B
    for _ in range(20):
        u = rng.normal(size=2)
        x, P = predict(x, P, F, Q, B @ u)
        reference.predict(u=u)
        np.testing.assert_allclose(x, reference.x, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(P, reference.P, rtol=1e-10, atol=1e-10)
        z = H @ rng.normal(size=n) + rng.normal(size=m)
        missing = rng.random(m) < 0.3
        z_nan = np.where(missing, np.nan, z)
        x, P, innovation, S, nis, rows = update(x, P, z_nan, H, R)
        used = ~missing
        assert rows == int(used.sum())
        if rows:  # filterpy on the rows that arrived
            reference.dim_z = rows
            reference.update(z[used], R=R[np.ix_(used, used)], H=H[used])
            np.testing.assert_allclose(innovation[used], reference.y, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(S, reference.S, rtol=1e-9, atol=1e-9)
            assert nis == pytest.approx(float(reference.mahalanobis) ** 2, rel=1e-8)
        assert np.all(np.isnan(innovation[missing]))
        np.testing.assert_allclose(x, reference.x, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(P, reference.P, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(P, P.T, atol=1e-12)


def test_update_with_nothing_measured_changes_nothing() -> None:
    x, P = np.ones(3), np.eye(3)
    x2, P2, innovation, S, nis, rows = update(x, P, np.full(2, np.nan), np.ones((2, 3)), np.eye(2))
    assert x2 is x and P2 is P and rows == 0 and nis == 0.0 and S.shape == (0, 0)
    assert np.all(np.isnan(innovation))
    with pytest.raises(KalmanError, match="'z'"):
        update(x, P, np.zeros(2), np.ones((3, 3)), np.eye(2))
    with pytest.raises(KalmanError, match="'S'"):
        update(x, np.zeros((3, 3)), np.zeros(2), np.ones((2, 3)), -np.eye(2))


# ---------------------------------------------------------------------------- closed-loop launches
@pytest.fixture(scope="module", params=[0.2, 0.3], ids=["mu0.2", "mu0.3"])
def launch(request) -> tuple[float, DrivelineParams, object]:
    plant = DrivelineParams(clutch_mu=request.param)
    return request.param, plant, simulate(controller="pwlq", plant=plant, duration=3.0)


def _series(estimates, name: str) -> np.ndarray:
    return np.array([getattr(e, name) for e in estimates])


SPEED_BOUNDS = {"engine_speed": 2.0, "clutch_speed": 3.0, "wheel_speed": 0.3}
"""Largest speed errors (rad/s) after the first 0.2 s; measured at most 0.95, 2.0 and 0.15 over seeds 0-5."""
MU_BOUND = 0.03
"""Relative error of mu at the last slipping sample; measured +0.9 % to +1.5 % (the ECU torque bias)."""


@pytest.mark.parametrize("seed", [0, 1])
def test_closed_loop_estimation_errors(launch, seed: int) -> None:
    mu, plant, trace = launch
    _, estimates = estimate_trace(trace, plant, sensors=PRODUCTION.replace(seed=seed))
    lock = int(np.argmax(trace.locked))
    assert lock > 0 and trace.locked[lock:].all()
    r_final = float(trace.reference[-1])
    assert r_final == pytest.approx(1000.0)
    error = _series(estimates, "shaft_torque") - trace.shaft_torque
    rms_after_lock = math.sqrt(float(np.mean(error[lock:] ** 2)))
    assert rms_after_lock <= 0.05 * r_final  # measured 7.6-13.2 Nm
    start = int(round(0.2 / plant.sample_time))
    for name, bound in SPEED_BOUNDS.items():
        assert np.max(np.abs(_series(estimates, name) - getattr(trace, name))[start:]) <= bound, name
    engine_rms = math.sqrt(float(np.mean((_series(estimates, "engine_torque") - trace.engine_torque) ** 2)))
    assert engine_rms <= 3.0  # measured 0.9-1.05 Nm
    end_of_slip = estimates[lock - 1]
    assert abs(end_of_slip.clutch_mu / mu - 1.0) <= MU_BOUND
    assert 0.0 < end_of_slip.clutch_mu_std < 0.01
    # mu keeps its value while stuck
    assert estimates[-1].clutch_mu == pytest.approx(end_of_slip.clutch_mu, rel=0.01)
    modes = _series(estimates, "mode")
    assert modes[lock + 2] == STICK and modes[-1] == STICK and modes[lock // 2] == SLIP
    assert not any(e.health.diverged for e in estimates)
    assert not estimates[-1].health.faults
    assert 0.1 < estimates[-1].health.nis_mean < 2.0


def test_estimator_on_ideal_sensors(launch) -> None:
    mu, plant, trace = launch
    ideal = SensorParams()
    _, estimates = estimate_trace(trace, plant, sensors=ideal)
    lock = int(np.argmax(trace.locked))
    for name, bound in SPEED_BOUNDS.items():
        assert np.max(np.abs(_series(estimates, name) - getattr(trace, name))[20:]) <= bound / 2, name
    assert abs(estimates[lock - 1].clutch_mu / mu - 1.0) <= MU_BOUND
    assert not any(e.health.diverged for e in estimates)


def test_reproducible_and_reset(launch) -> None:
    _, plant, trace = launch
    measurements, first = estimate_trace(trace, plant)
    _, second = estimate_trace(trace, plant)
    assert [e.shaft_torque for e in first] == [e.shaft_torque for e in second]
    estimator = DrivelineEstimator(sensors=PRODUCTION)
    for again in range(2):
        command = None
        for k, y in enumerate(measurements[:100]):
            e = estimator.step(y, command)
            command = Command(float(trace.clutch_demand[k]), float(trace.engine_request[k]))
            assert e.shaft_torque == first[k].shaft_torque, (again, k)
        estimator.reset()


def test_missing_measurements_are_skipped() -> None:
    estimator = DrivelineEstimator(sensors=PRODUCTION)
    nothing = Measurement(0, *([math.nan] * 6))
    for k in range(30):
        e = estimator.step(dataclasses.replace(nothing, stamp_ns=k * 10_000_000), Command(0.0, 0.0))
        assert e.health.nis_rows == 0 and np.all(np.isfinite(e.state)) and not e.health.diverged
    # with nothing measured, the state follows the model: the engine speed's variance grows (the open
    # clutch carries no torque, so the shaft torque's settles towards zero, a certainty the model gives)
    assert e.std("w_e") > 5.0  # its initial standard deviation
    assert e.std("T_s") < 50.0
    # the engine speed is expected above the crank sensor's minimum: its silence is a dropped channel
    assert e.health.faults == {"engine_speed": "dropped"}


def test_divergence_is_flagged(launch) -> None:
    """An engine-speed offset that no fault check looks for makes the windowed NIS exceed its bound."""
    _, plant, trace = launch
    _, estimates = estimate_trace(trace, plant, faults=[SensorFault("engine_speed", "offset", 1.5, offset=20.0)])
    flagged = [k for k, e in enumerate(estimates) if e.health.diverged]
    assert flagged and trace.time[flagged[0]] >= 1.5
    assert trace.time[flagged[0]] - 1.5 <= 0.2


# ---------------------------------------------------------------------------- sensor faults
FAULTS = [
    # (fault, detection bound in s): frozen speeds 0.15 s, dropped speeds 0.1 s, torque bias steps of 20 Nm 0.1 s
    (SensorFault("engine_speed", "frozen", 0.5), 0.15),
    (SensorFault("clutch_speed", "frozen", 0.5), 0.15),
    (SensorFault("wheel_speed", "frozen", 1.0), 0.15),
    (SensorFault("engine_speed", "frozen", 2.0), 0.15),
    (SensorFault("engine_speed", "dropped", 0.5), 0.1),
    (SensorFault("clutch_speed", "dropped", 1.0), 0.1),
    (SensorFault("wheel_speed", "dropped", 1.0), 0.1),
    (SensorFault("clutch_speed", "dropped", 2.0), 0.1),
    (SensorFault("engine_torque", "offset", 0.5, offset=20.0), 0.1),
    (SensorFault("engine_torque", "offset", 1.0, offset=-20.0), 0.1),
    (SensorFault("engine_torque", "offset", 2.0, offset=20.0), 0.1),
    (SensorFault("engine_torque", "offset", 2.0, offset=-20.0), 0.1),
]
KIND = {"frozen": "frozen", "dropped": "dropped", "offset": "bias"}


FAULT_IDS = [f"{f.channel}-{f.kind}-{f.start}-{f.offset:g}" for f, _ in FAULTS]


@pytest.mark.parametrize("fault, bound", FAULTS, ids=FAULT_IDS)
def test_sensor_faults_are_detected_in_time(launch, fault: SensorFault, bound: float) -> None:
    _, plant, trace = launch
    _, estimates = estimate_trace(trace, plant, faults=[fault])
    seen = [k for k, e in enumerate(estimates) if e.health.faults]
    assert seen, "not detected"
    first = estimates[seen[0]].health
    assert first.faults == {fault.channel: KIND[fault.kind]}  # the right channel and kind, and nothing else
    delay = trace.time[seen[0]] - fault.start
    assert 0.0 <= delay <= bound
    assert first.fault_times[fault.channel] <= trace.time[seen[0]]
    # latched to the end, and the filter goes on without the channel
    assert estimates[-1].health.faults == first.faults
    assert np.all(np.isfinite(_series(estimates, "shaft_torque")))


def test_no_fault_is_reported_on_healthy_sensors(launch) -> None:
    _, plant, trace = launch
    for seed in range(4):
        _, estimates = estimate_trace(trace, plant, sensors=PRODUCTION.replace(seed=seed))
        assert not estimates[-1].health.faults, seed


def test_bad_estimator_parameters_are_named() -> None:
    with pytest.raises(ParameterError, match="stick_band"):
        EstimatorParams(stick_band=-1.0)
    with pytest.raises(ParameterError, match="nis_window"):
        EstimatorParams(nis_window=0)


def test_estimates_do_not_share_the_filter_arrays() -> None:
    estimator = DrivelineEstimator(sensors=SensorParams())  # ideal sensors: no delay, no forward prediction
    y = Measurement(0, 200.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    e = estimator.step(y)
    e.state[:] = np.nan
    e.covariance[:] = np.nan
    again = estimator.step(dataclasses.replace(y, stamp_ns=10_000_000), Command(0.0, 0.0))
    assert np.all(np.isfinite(again.state)) and np.all(np.isfinite(again.covariance))
