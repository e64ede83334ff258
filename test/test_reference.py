"""Drive-shaft torque references: analytic derivatives, limits, the pedal map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_ros.control.reference import (
    ProfileError,
    ReferenceGenerator,
    ReferenceParams,
    launch_speed,
    max_shaft_torque,
    pedal_target_torque,
    smoothstep7,
)
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError

PLANT = DrivelineParams()


def _central(f, x: float, h: float) -> float:
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.parametrize("sigma", [0.05, 0.2, 0.37, 0.5, 0.81, 0.95])
def test_smoothstep_derivatives_match_finite_differences(sigma: float) -> None:
    h = 1e-6
    for order in range(3):
        numeric = _central(lambda s, order=order: smoothstep7(s)[order], sigma, h)
        assert numeric == pytest.approx(smoothstep7(sigma)[order + 1], rel=1e-6, abs=1e-6)


def test_smoothstep_is_flat_to_third_order_at_both_ends() -> None:
    for sigma in (1e-4, 1 - 1e-4):
        _, d1, d2, d3 = smoothstep7(sigma)
        assert abs(d1) < 1e-9 and abs(d2) < 1e-5 and abs(d3) < 0.1
    assert smoothstep7(-1.0) == (0.0, 0.0, 0.0, 0.0)
    assert smoothstep7(2.0) == (1.0, 0.0, 0.0, 0.0)
    assert smoothstep7(0.5)[0] == pytest.approx(0.5)


def test_s_curve_reaches_target_with_analytic_peak_rate() -> None:
    params = ReferenceParams(target_torque=1000.0, rise_time=0.8, start_delay=0.1)
    gen = ReferenceGenerator(params, PLANT)
    assert gen.duration == pytest.approx(0.8)
    assert gen.evaluate(0.05) == (0.0, 0.0, 0.0, 0.0)
    assert gen.evaluate(0.1 + 0.8)[0] == pytest.approx(1000.0)
    t = np.linspace(0.0, 1.2, 24001)
    values = np.array([gen.evaluate(tk) for tk in t])
    assert values[:, 1].max() == pytest.approx(2.1875 * 1000.0 / 0.8, rel=1e-6)
    assert np.abs(values[:, 2]).max() == pytest.approx(7.5132 * 1000.0 / 0.64, rel=1e-4)
    # each derivative integrates to the one below it (trapezoid on a fine grid)
    for order in range(3):
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (values[1:, order + 1] + values[:-1,
                                                                                          order + 1]) * np.diff(t))])
        scale = max(1.0, np.abs(values[:, order]).max())
        np.testing.assert_allclose(integral, values[:, order] - values[0, order], atol=1e-3 * scale)


def test_s_curve_stretches_to_respect_the_limits() -> None:
    params = ReferenceParams(target_torque=1500.0, rise_time=0.2, torque_rate_max=2000.0, torque_accel_max=1e6)
    gen = ReferenceGenerator(params, PLANT)
    assert gen.duration == pytest.approx(2.1875 * 1500.0 / 2000.0)
    peak = max(gen.evaluate(t)[1] for t in np.linspace(0, gen.duration, 2001))
    assert peak <= 2000.0 * (1 + 1e-9)
    params = ReferenceParams(target_torque=1500.0, rise_time=0.2, torque_rate_max=1e6, torque_accel_max=5000.0)
    gen = ReferenceGenerator(params, PLANT)
    peak2 = max(abs(gen.evaluate(t)[2]) for t in np.linspace(0, gen.duration, 20001))
    assert peak2 <= 5000.0 * (1 + 1e-6)


def test_step_profile_is_a_short_smooth_transition() -> None:
    params = ReferenceParams(profile="step", target_torque=300.0, step_smoothing=0.04, start_delay=0.5)
    gen = ReferenceGenerator(params, PLANT)
    assert gen.duration == pytest.approx(0.04)
    assert gen.evaluate(0.5)[0] == 0.0
    assert gen.evaluate(0.54)[0] == pytest.approx(300.0)
    assert gen.evaluate(0.52)[1] == pytest.approx(2.1875 * 300.0 / 0.04)
    sample = gen.sample(520_000_000)
    assert (sample.r, sample.r_d1, sample.r_d2, sample.r_d3) == gen.evaluate(0.52)


def test_pedal_map_matches_the_locked_driveline_balance() -> None:
    params = ReferenceParams()
    share = PLANT.vehicle_inertia / (PLANT.locked_inertia + PLANT.vehicle_inertia)
    expected = 0.9 * PLANT.engine_torque_limit(2000 * RPM) * PLANT.gear_ratio * share
    assert max_shaft_torque(params, PLANT) == pytest.approx(expected)
    assert expected == pytest.approx(1161.15, abs=0.05)
    assert pedal_target_torque(params, PLANT, 0.5) == pytest.approx(0.5 * max_shaft_torque(params, PLANT, 0.5))
    low = ReferenceParams(accel_max=1.0)
    assert max_shaft_torque(low, PLANT) == pytest.approx(1.0 * PLANT.vehicle_inertia / PLANT.wheel_radius)
    assert launch_speed(params, 0.0) == pytest.approx(1500 * RPM)
    assert launch_speed(params, 1.0) == pytest.approx(2000 * RPM)


def test_default_reference_is_within_what_the_engine_sustains() -> None:
    params = ReferenceParams()
    gen = ReferenceGenerator(params, PLANT)
    final = gen.evaluate(10.0)[0]
    inertia = PLANT.locked_inertia + PLANT.vehicle_inertia
    locked_engine_torque = final * inertia / (PLANT.gear_ratio * PLANT.vehicle_inertia)
    assert 1000.0 <= final <= 1500.0
    assert locked_engine_torque < 0.9 * PLANT.engine_torque_max
    assert 0.5 <= gen.duration <= 1.0


def _pedal_run(gen: ReferenceGenerator, stamps_ns: list[int], pedals: list[float | None]) -> np.ndarray:
    return np.array([[s.r, s.r_d1, s.r_d2, s.r_d3] for s in
                     (gen.sample(t, pedal=p) for t, p in zip(stamps_ns, pedals))])


def test_pedal_profile_follows_the_target_within_its_limits() -> None:
    params = ReferenceParams(profile="pedal", pedal=0.8)
    gen = ReferenceGenerator(params, PLANT)
    stamps = [k * 1_000_000 for k in range(3001)]
    values = _pedal_run(gen, stamps, [None] * len(stamps))
    target = gen.target(0.8)
    assert values[-1, 0] == pytest.approx(target, rel=1e-6)
    assert values[:, 1].max() <= params.torque_rate_max * 1.02
    assert np.abs(values[:, 2]).max() <= params.torque_accel_max * 1.02
    assert values[:, 0].max() <= target * 1.01  # no overshoot worth the name
    # the states are the derivatives of each other (integrate with the trapezoid rule)
    t = np.array(stamps) * 1e-9
    for order in range(3):
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (values[1:, order + 1] + values[:-1,
                                                                                          order + 1]) * np.diff(t))])
        scale = np.abs(values[:, order]).max()
        np.testing.assert_allclose(integral, values[:, order], atol=2e-3 * scale)


def test_pedal_changes_apply_from_the_sample_they_arrive_with() -> None:
    params = ReferenceParams(profile="pedal", pedal=0.2)
    gen = ReferenceGenerator(params, PLANT)
    stamps = [k * 10_000_000 for k in range(401)]
    pedals: list[float | None] = [None] * 401
    pedals[150] = 1.0
    values = _pedal_run(gen, stamps, pedals)
    assert values[149, 0] == pytest.approx(gen.target(0.2), rel=1e-3)
    assert values[-1, 0] == pytest.approx(gen.target(1.0), rel=1e-4)
    sample = gen.sample(4_000_000_000 + 10_000_000)
    assert sample.pedal == 1.0 and sample.engine_launch_speed == pytest.approx(2000 * RPM)


def test_pedal_profile_is_independent_of_sampling_rate() -> None:
    params = ReferenceParams(profile="pedal", pedal=0.6)
    fast, slow = ReferenceGenerator(params, PLANT), ReferenceGenerator(params, PLANT)
    coarse = _pedal_run(slow, [k * 10_000_000 for k in range(101)], [None] * 101)
    fine = _pedal_run(fast, [k * 1_000_000 for k in range(1001)], [None] * 1001)[::10]
    for column in range(4):
        np.testing.assert_allclose(coarse[:, column], fine[:, column], rtol=1e-6,
                                   atol=1e-6 * np.abs(fine[:, column]).max())


def test_reset_restarts_and_time_must_increase() -> None:
    gen = ReferenceGenerator(ReferenceParams(profile="pedal"), PLANT)
    first = [gen.sample(k * 10_000_000).r for k in range(30)]
    with pytest.raises(ValueError, match="before the previous sample"):
        gen.sample(0)
    gen.reset()
    assert [gen.sample(k * 10_000_000).r for k in range(30)] == first


def test_errors_name_the_offending_value() -> None:
    gen = ReferenceGenerator(ReferenceParams(profile="pedal"), PLANT)
    with pytest.raises(ProfileError):
        gen.evaluate(0.1)
    with pytest.raises(ParameterError, match="pedal"):
        gen.sample(0, pedal=1.5)
    with pytest.raises(ParameterError, match="launch_speed_max"):
        ReferenceParams(launch_speed_min=220.0, launch_speed_max=150.0)
    with pytest.raises(ParameterError, match="profile"):
        ReferenceParams(profile="ramp")


def test_s_curve_sample_carries_the_launch_speed_of_the_pedal() -> None:
    params = ReferenceParams(pedal=0.5)
    gen = ReferenceGenerator(params, PLANT)
    assert gen.sample(0).engine_launch_speed == pytest.approx(1750 * RPM)
    assert gen.sample(10_000_000, pedal=1.0).engine_launch_speed == pytest.approx(2000 * RPM)
    assert math.isclose(gen.sample(20_000_000).r, gen.evaluate(0.02)[0])
