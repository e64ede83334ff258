"""Launch metrics against synthetic traces with analytic answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from clutch_ros.analysis.metrics import (
    EXTRA_KEYS,
    METRIC_KEYS,
    MetricsError,
    dissipated_energy,
    format_metrics_table,
    jerk,
    launch_metrics,
    lockup_index,
)
from clutch_ros.core.params import RPM
from clutch_ros.core.trace import RunTrace

DT = 0.01


def make_trace(n: int = 301, **columns: np.ndarray) -> RunTrace:
    """A trace of ``n`` samples at 100 Hz; unspecified signals are benign constants."""
    time = np.arange(n) * DT
    base = {
        "time": time,
        "engine_speed": np.full(n, 1500 * RPM),
        "clutch_speed": np.full(n, 1500 * RPM),
        "wheel_speed": np.zeros(n),
        "engine_torque": np.zeros(n),
        "clutch_torque": np.zeros(n),
        "shaft_torque": np.zeros(n),
        "reference": np.zeros(n),
        "vehicle_speed": np.zeros(n),
        "vehicle_accel": np.zeros(n),
    }
    base.update(columns)
    return RunTrace.from_columns(base)


def ramp_lock_trace(slip0: float = 100.0, t_lock: float = 1.0, torque: float = 100.0, n: int = 301) -> RunTrace:
    time = np.arange(n) * DT
    slip = np.maximum(slip0 * (1.0 - time / t_lock), 0.0)
    engine = np.full(n, 1500 * RPM)
    return make_trace(n, engine_speed=engine, clutch_speed=engine - slip, clutch_torque=np.full(n, torque))


def test_keys_are_the_spec_keys_then_the_extras_and_serialize_to_json() -> None:
    metrics = launch_metrics(ramp_lock_trace())
    assert tuple(metrics) == METRIC_KEYS + EXTRA_KEYS
    assert json.loads(json.dumps(metrics)) == metrics


def test_lockup_time_and_energy_of_a_linear_slip_ramp() -> None:
    # slip = s0 (1 - t/T) at constant T_c: E = T_c s0 T / 2, lock-up at the first sample with |slip| < eta.
    metrics = launch_metrics(ramp_lock_trace(slip0=100.0, t_lock=1.0, torque=100.0), lock_band=0.5)
    assert metrics["lockup_time_s"] == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(metrics["dissipated_energy_kJ"], 100.0 * 100.0 * 1.0 / 2.0 * 1e-3, rtol=1e-12)
    assert metrics["final_slip_rpm"] == 0.0
    assert metrics["lockup_engine_rpm"] == pytest.approx(1500.0)


def test_lockup_is_the_last_entry_into_the_band() -> None:
    time = np.arange(301) * DT
    slip = np.where(time < 0.5, 10.0, 0.0)
    slip[(time > 1.195) & (time < 1.305)] = 2.0  # a re-slip from 1.20 s to 1.30 s
    engine = np.full(time.size, 200.0)
    metrics = launch_metrics(make_trace(engine_speed=engine, clutch_speed=engine - slip), lock_band=0.5)
    assert metrics["lockup_time_s"] == pytest.approx(1.31, abs=1e-9)


def test_never_locking_gives_null_post_lock_metrics_and_whole_trace_energy() -> None:
    time = np.arange(201) * DT
    slip = np.full(time.size, 20.0)
    engine = np.full(time.size, 200.0)
    metrics = launch_metrics(make_trace(201, engine_speed=engine, clutch_speed=engine - slip,
                                        clutch_torque=np.full(time.size, 50.0)))
    assert metrics["lockup_time_s"] is None
    assert metrics["post_lock_min_jerk_mps3"] is None
    assert metrics["post_lock_ts_p2p_Nm"] is None
    assert metrics["lockup_engine_rpm"] is None
    np.testing.assert_allclose(metrics["dissipated_energy_kJ"], 50.0 * 20.0 * 2.0 * 1e-3, rtol=1e-12)
    np.testing.assert_allclose(metrics["final_slip_rpm"], 20.0 / RPM)


def test_lockup_index_edge_cases() -> None:
    assert lockup_index([0.1, 0.2, 0.0], 0.5) == 0
    assert lockup_index([1.0, 0.2, 1.0], 0.5) is None
    assert lockup_index([-3.0, -0.4, 0.3], 0.5) == 1
    assert lockup_index([], 0.5) is None


def test_energy_of_a_quadratic_power_converges_to_the_integral() -> None:
    # T_c = a t, slip = s0 (1 - t/T) on [0, T]: E = a s0 T^2 / 6; the trapezoid rule errs by O(dt^2).
    a, s0, T = 200.0, 80.0, 1.5
    time = np.arange(0.0, T + DT / 2, DT)
    energy = dissipated_energy(time, a * time, s0 * (1.0 - time / T))
    np.testing.assert_allclose(energy, a * s0 * T**2 / 6.0, rtol=1e-4)


def test_jerk_is_exact_for_a_cubic_acceleration() -> None:
    time = np.arange(201) * DT
    accel = 0.5 + 0.2 * time + 1.5 * time**3
    np.testing.assert_allclose(jerk(time, accel), 0.2 + 4.5 * time**2, atol=1e-9)
    metrics = launch_metrics(make_trace(201, vehicle_accel=accel))
    np.testing.assert_allclose(metrics["max_abs_jerk_mps3"], 0.2 + 4.5 * time[-1] ** 2, rtol=1e-9)
    np.testing.assert_allclose(metrics["max_accel_mps2"], accel[-1], rtol=1e-12)


def test_jerk_keeps_a_2_hz_shaft_oscillation() -> None:
    # the locked shaft mode of the reduced driveline is near 2.4 Hz; its jerk must pass nearly unattenuated
    time = np.arange(301) * DT
    omega = 2.0 * math.pi * 2.4
    accel = 1.0 * np.sin(omega * time)
    interior = slice(10, -10)
    np.testing.assert_allclose(jerk(time, accel)[interior], omega * np.cos(omega * time)[interior],
                               atol=0.01 * omega)


def test_jerk_matches_an_independent_local_cubic_fit_and_attenuates_noise() -> None:
    rng = np.random.default_rng(7)
    time = np.arange(400) * DT
    accel = rng.normal(0.0, 0.05, time.size)
    smoothed = jerk(time, accel, window_s=0.09)
    # two methods: numpy.polyfit of a cubic on each centred 9-sample window, differentiated at the centre
    half = 4
    for k in range(half, time.size - half, 37):
        window = slice(k - half, k + half + 1)
        coefficients = np.polyfit(time[window] - time[k], accel[window], 3)
        np.testing.assert_allclose(smoothed[k], coefficients[-2], rtol=1e-8, atol=1e-9)
    # white noise: a first difference amplifies it by sqrt(2)/dt, the 9-sample cubic derivative by 0.36/dt
    difference = np.diff(accel) / DT
    np.testing.assert_allclose(np.std(difference), math.sqrt(2.0) * 0.05 / DT, rtol=0.1)
    assert np.std(smoothed) < 0.3 * np.std(difference)


def test_engine_speed_minimum_stall_flag_and_margin() -> None:
    time = np.arange(301) * DT
    engine = (1500.0 - 1050.0 * np.sin(math.pi * time / 3.0)) * RPM  # 1500 rpm, down to 450 rpm at t = 1.5 s
    metrics = launch_metrics(make_trace(engine_speed=engine, clutch_speed=engine))
    np.testing.assert_allclose(metrics["min_engine_rpm"], 450.0, rtol=1e-9)
    assert metrics["stalled"] is True
    np.testing.assert_allclose(metrics["stall_margin_rpm"], -50.0, atol=1e-6)
    higher = launch_metrics(make_trace(engine_speed=engine + 100 * RPM, clutch_speed=engine + 100 * RPM))
    assert higher["stalled"] is False
    np.testing.assert_allclose(higher["stall_margin_rpm"], 50.0, atol=1e-6)


def test_shaft_torque_tracking_and_post_lock_oscillation() -> None:
    # T_s = r + A sin(2 pi f t) with f = 2.5 Hz: RMS A/sqrt(2) over whole periods, peak-to-peak 2A
    n = 401  # 4.0 s, ten whole periods over samples 0..399
    time = np.arange(n) * DT
    amplitude, r_final = 12.0, 300.0
    reference = np.full(n, r_final)
    shaft = reference + amplitude * np.sin(2.0 * math.pi * 2.5 * time)
    slip = np.where(time < 0.8, 30.0, 0.0)
    engine = np.full(n, 200.0)
    trace = make_trace(n, engine_speed=engine, clutch_speed=engine - slip, shaft_torque=shaft, reference=reference)
    metrics = launch_metrics(trace.slice(0, 400), settle_delay_s=0.2)
    assert metrics["lockup_time_s"] == pytest.approx(0.8)
    np.testing.assert_allclose(metrics["ts_tracking_rms_Nm"], amplitude / math.sqrt(2.0), rtol=1e-9)
    np.testing.assert_allclose(metrics["post_lock_ts_p2p_Nm"], 2.0 * amplitude, rtol=1e-9)
    # from 1.0 s to 3.99 s: 7.5 periods minus the last sample of the window
    settled = slice(100, 400)
    expected = math.sqrt(np.mean((shaft[settled] - reference[settled]) ** 2)) / r_final
    np.testing.assert_allclose(metrics["ts_tracking_rms_rel"], expected, rtol=1e-12)
    np.testing.assert_allclose(metrics["ts_tracking_rms_rel"], amplitude / math.sqrt(2.0) / r_final, rtol=1e-2)


def test_post_lock_minimum_jerk_sees_only_samples_after_lockup() -> None:
    time = np.arange(301) * DT
    accel = np.where(time < 1.0, 3.0 - 2.0 * time, 1.0 + 0.5 * (time - 1.0))  # falls at 2 m/s^3, then rises at 0.5
    slip = np.where(time < 1.5, 10.0, 0.0)
    engine = np.full(time.size, 200.0)
    metrics = launch_metrics(make_trace(engine_speed=engine, clutch_speed=engine - slip, vehicle_accel=accel))
    np.testing.assert_allclose(metrics["post_lock_min_jerk_mps3"], 0.5, rtol=1e-9)
    # the cubic fit across the kink at 1.0 s overshoots the true 2 m/s^3 by less than 10 %
    assert 2.0 - 1e-9 <= metrics["max_abs_jerk_mps3"] <= 2.2


def test_compute_time_percentiles_and_flag_counts() -> None:
    n = 100
    compute = np.arange(1.0, n + 1.0)
    compute[10] = np.nan  # one step without a measurement
    flags = np.zeros(n, dtype=bool)
    flags[[3, 5, 7]] = True
    trace = make_trace(n, compute_time_us=compute, infeasible=flags, fallback=np.roll(flags, 1) | np.roll(flags, 2))
    metrics = launch_metrics(trace)
    finite = compute[np.isfinite(compute)]
    assert metrics["compute_time_median_us"] == pytest.approx(float(np.median(finite)))
    # 99 values 1..100 without 11: the 99th percentile interpolates 0.02 of the way from 99 to 100
    assert metrics["compute_time_p99_us"] == pytest.approx(99.0 + 0.02)
    assert metrics["infeasible_steps"] == 3
    assert metrics["fallback_steps"] == 6


def test_missing_compute_time_and_acceleration_fallback_to_vehicle_speed() -> None:
    n = 201
    time = np.arange(n) * DT
    speed = 0.25 * time**3
    metrics = launch_metrics(make_trace(n, vehicle_speed=speed, vehicle_accel=np.full(n, np.nan),
                                        compute_time_us=np.full(n, np.nan)))
    assert metrics["compute_time_median_us"] is None
    np.testing.assert_allclose(metrics["max_accel_mps2"], 0.75 * time[-1] ** 2, rtol=1e-9)
    np.testing.assert_allclose(metrics["max_abs_jerk_mps3"], 1.5 * time[-1], rtol=1e-6)


def test_short_trace_is_refused() -> None:
    with pytest.raises(MetricsError, match="two samples"):
        launch_metrics(make_trace(1))


def test_metrics_table_has_one_column_per_run_and_a_row_per_key() -> None:
    locked = launch_metrics(ramp_lock_trace())
    slipping = launch_metrics(ramp_lock_trace(slip0=100.0, t_lock=5.0))
    table = format_metrics_table({"fast": locked, "slow": slipping})
    lines = table.splitlines()
    assert lines[0].split() == ["metric", "fast", "slow"]
    assert len(lines) == 2 + len(locked)
    lockup = next(line for line in lines if line.startswith("lockup_time_s"))
    assert lockup.split()[1:] == ["1", "null"]


def test_stall_speed_comes_from_the_trace_metadata_when_recorded() -> None:
    time = np.arange(101) * DT
    engine = np.full(time.size, 550 * RPM)
    columns = dict(engine_speed=engine, clutch_speed=engine)
    trace = make_trace(101, **columns)
    assert launch_metrics(trace)["stalled"] is False  # default stall speed 500 rpm
    recorded = RunTrace.from_columns({name: getattr(trace, name) for name in trace.array_fields()},
                                     metadata={"plant": {"stall_speed": 600 * RPM}})
    metrics = launch_metrics(recorded)
    assert metrics["stalled"] is True
    np.testing.assert_allclose(metrics["stall_margin_rpm"], -50.0)


def test_stall_speed_from_the_plant_parameters_a_bag_recorded() -> None:
    engine = np.full(101, 550 * RPM)
    trace = make_trace(101, engine_speed=engine, clutch_speed=engine)
    recorded = RunTrace.from_columns({name: getattr(trace, name) for name in trace.array_fields()},
                                     metadata={"clutch_ros.run": {"parameters": {"/plant": {"stall_speed": 60.0}}}})
    assert launch_metrics(recorded)["stalled"] is True


def test_jerk_equals_scipy_savitzky_golay_with_polynomial_edges() -> None:
    from scipy.signal import savgol_filter

    rng = np.random.default_rng(11)
    time = np.arange(157) * DT
    accel = np.cumsum(rng.normal(0.0, 0.1, time.size))
    for window_s, samples in ((0.09, 9), (0.05, 5), (0.2, 21)):
        expected = savgol_filter(accel, window_length=samples, polyorder=3, deriv=1, delta=DT, mode="interp")
        np.testing.assert_allclose(jerk(time, accel, window_s=window_s), expected, rtol=1e-9, atol=1e-9)
