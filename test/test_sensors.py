"""The sensor model: ideal passes the plant through; production quantises, drops out, delays and biases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from clutch_ros.analysis.sim import simulate
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Command
from clutch_ros.plant.driveline import Driveline
from clutch_ros.plant.sensors import CHANNELS, SensorFault, SensorModel, SensorParams, ToothWheel, samples_from_trace

QUIET = dict(engine_speed_noise=0.0, clutch_speed_noise=0.0, wheel_speed_noise=0.0, engine_torque_noise=0.0,
             clutch_torque_noise=0.0)


@pytest.fixture(scope="module")
def launch() -> tuple[DrivelineParams, list]:
    plant = DrivelineParams(clutch_mu=0.3)
    trace = simulate(controller="pwlq", plant=plant, duration=2.0)
    return plant, samples_from_trace(trace, plant)


def _measure(model: SensorModel, samples: list) -> list:
    return [model.measure(s) for s in samples]


def test_samples_from_trace_replay_the_plant_actuator() -> None:
    plant = DrivelineParams(clutch_mu=0.25)
    trace = simulate(controller="pwlq", plant=plant, duration=1.5)
    rebuilt = samples_from_trace(trace, plant)
    driveline = Driveline(plant)
    s = driveline.reset()
    for k, r in enumerate(rebuilt):
        assert r.stamp_ns == s.stamp_ns
        assert r.clutch_capacity == pytest.approx(s.clutch_capacity, abs=1e-9)
        assert r.clutch_demand == pytest.approx(s.clutch_demand, abs=1e-9)
        assert r.engine_speed == s.engine_speed
        if k + 1 < len(rebuilt):
            s = driveline.step(Command(trace.clutch_demand[k], trace.engine_request[k]))


def test_ideal_is_the_plant_measurement(launch) -> None:
    plant, samples = launch
    model = SensorModel(SensorParams(), plant)
    for s in samples:
        assert model.measure(s) == s.measurement()


def test_production_conventions(launch) -> None:
    plant, samples = launch
    q = SensorParams(sensor_model="production")
    ys = _measure(SensorModel(q, plant), samples)
    assert all(math.isnan(y.shaft_torque) for y in ys)
    for c in CHANNELS:  # nothing has arrived before the channel's delay
        assert all(math.isnan(getattr(y, c)) for y in ys[:q.delay(c)])
    d = q.wheel_speed_delay
    wheel = np.array([y.wheel_speed for y in ys[d:]])
    true_wheel = np.array([s.wheel_speed for s in samples[:len(samples) - d]])
    slow = true_wheel < 0.8 * q.wheel_speed_min
    assert slow.sum() > 20 and np.all(np.isnan(wheel[slow]))  # dropout below the minimum speed
    # above three times the minimum every sample has a value (just above it, the last two edges are still
    # those of the slower past and may give a speed below the minimum)
    fast = true_wheel > 3.0 * q.wheel_speed_min
    assert np.all(np.isfinite(wheel[fast]))
    assert np.all(np.abs(wheel[fast] - true_wheel[fast]) < 0.5)


def test_seeded_and_reproducible(launch) -> None:
    plant, samples = launch
    q = SensorParams(sensor_model="production", seed=7)
    model = SensorModel(q, plant)
    first = _measure(model, samples)
    model.reset()
    again = _measure(model, samples)
    other = _measure(SensorModel(q.replace(seed=8), plant), samples)
    same = [np.array(dataclasses.astuple(y), dtype=float) for y in first]
    assert all(np.array_equal(a, np.array(dataclasses.astuple(b), dtype=float), equal_nan=True)
               for a, b in zip(same, again))
    assert any(not np.array_equal(a, np.array(dataclasses.astuple(b), dtype=float), equal_nan=True)
               for a, b in zip(same, other))


def test_delays_shift_whole_samples(launch) -> None:
    plant, samples = launch
    late = SensorParams(sensor_model="production", seed=3)
    prompt = late.replace(engine_speed_delay=0, clutch_speed_delay=0, wheel_speed_delay=0, engine_torque_delay=0,
                          clutch_torque_delay=0)
    a = _measure(SensorModel(late, plant), samples)
    b = _measure(SensorModel(prompt, plant), samples)
    for c in CHANNELS:
        d = late.delay(c)
        for k in range(d, len(samples)):
            assert np.array_equal(getattr(a[k], c), getattr(b[k - d], c), equal_nan=True), (c, k)


def test_torques_from_the_ecu_and_the_actuator(launch) -> None:
    plant, samples = launch
    q = SensorParams(sensor_model="production", engine_torque_lag=0.0, engine_torque_delay=0, clutch_torque_delay=0,
                     **QUIET)
    ys = _measure(SensorModel(q, plant), samples)
    for s, y in zip(samples, ys):
        assert y.clutch_torque == pytest.approx(s.clutch_capacity * plant.clutch_mu_nominal / plant.clutch_mu)
        assert y.engine_torque == pytest.approx((1 + q.engine_torque_gain_error) * s.engine_torque
                                                + q.engine_torque_bias)
    # with the lag, a step of the torque is followed with the time constant
    lagged = SensorParams(sensor_model="production", engine_torque_delay=0, engine_torque_bias=0.0,
                          engine_torque_gain_error=0.0, **QUIET)
    model = SensorModel(lagged, plant)
    step = [dataclasses.replace(samples[0], stamp_ns=k * 10_000_000, engine_torque=0.0 if k == 0 else 100.0)
            for k in range(4)]
    values = [model.measure(s).engine_torque for s in step]
    expected = [0.0] + [100.0 * (1.0 - math.exp(-0.01 * k / lagged.engine_torque_lag)) for k in range(1, 4)]
    np.testing.assert_allclose(values, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("teeth, speed", [(60, 209.44), (48, 3.0), (48, 30.0), (36, 10.0)])
def test_tooth_wheel_at_constant_speed(teeth: int, speed: float) -> None:
    pitch = 2 * math.pi / teeth
    period = ToothWheel(teeth=teeth, window=0.01, method="period", min_speed=0.5, resolution=1e-6, phase=0.3)
    count = ToothWheel(teeth=teeth, window=0.01, method="count", min_speed=0.0, resolution=1e-6, phase=0.3)
    got_p, got_c = [], []
    for k in range(100):
        got_p.append(period.step(0.01 * k, 0.01 * (k + 1), speed, speed))
        got_c.append(count.step(0.01 * k, 0.01 * (k + 1), speed, speed))
    got_p = np.array(got_p[10:])
    # edge timing: exact up to the capture timer (two edges, 1 us each, over at least one pitch time)
    span = max(0.01 - pitch / speed, pitch / speed)
    assert np.all(np.abs(got_p - speed) <= speed * 2e-6 / span + 1e-9)
    # counting: whole teeth per window, the mean over many windows is the speed
    got_c = np.array(got_c)
    np.testing.assert_allclose(got_c / (pitch / 0.01), np.round(got_c / (pitch / 0.01)), atol=1e-9)
    assert abs(np.mean(got_c) - speed) <= pitch / 0.01 / 100 + 1e-9


def test_tooth_wheel_drops_out_below_its_minimum() -> None:
    wheel = ToothWheel(teeth=48, window=0.01, method="period", min_speed=2.0, resolution=1e-6)
    values = [wheel.step(0.01 * k, 0.01 * (k + 1), 1.5, 1.5) for k in range(200)]
    assert all(math.isnan(v) for v in values)


@pytest.mark.parametrize("kind", ["frozen", "dropped", "offset"])
def test_faults_act_from_their_start(launch, kind: str) -> None:
    plant, samples = launch
    q = SensorParams(sensor_model="production")
    clean = _measure(SensorModel(q, plant), samples)
    fault = SensorFault("engine_speed", kind, start=0.5, offset=10.0)
    faulty = _measure(SensorModel(q, plant, faults=[fault]), samples)
    k0 = 50
    assert [y.engine_speed for y in faulty[:k0]] == [y.engine_speed for y in clean[:k0]]
    after = np.array([y.engine_speed for y in faulty[k0:]])
    if kind == "frozen":
        assert np.all(after == clean[k0 - 1].engine_speed)
    elif kind == "dropped":
        assert np.all(np.isnan(after))
    else:
        np.testing.assert_allclose(after, [y.engine_speed + 10.0 for y in clean[k0:]])


def test_bad_values_are_named() -> None:
    with pytest.raises(ParameterError, match="sensor_model"):
        SensorParams(sensor_model="perfect")
    with pytest.raises(ParameterError, match="wheel_teeth"):
        SensorParams(wheel_teeth=0)
    with pytest.raises(ParameterError, match="channel"):
        SensorFault("shaft_torque", "frozen", 0.0)
    with pytest.raises(ParameterError, match="kind"):
        SensorFault("engine_speed", "stuck", 0.0)
