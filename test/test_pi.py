"""PI baseline: the control law in isolation, then the paper's claims in closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clutch_ros.control.base import make_controller
from clutch_ros.control.pi import PiController, PiParams
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError, load_ros_params_file
from clutch_ros.core.signals import Command, Measurement, ReferenceSample

PLANT = DrivelineParams()
CONFIG = Path(__file__).resolve().parents[1] / "config" / "pi.yaml"


def measurement(engine_rpm: float, clutch_rpm: float, engine_torque: float = 0.0, stamp_ns: int = 0) -> Measurement:
    return Measurement(stamp_ns=stamp_ns, engine_speed=engine_rpm * RPM, clutch_speed=clutch_rpm * RPM,
                       wheel_speed=clutch_rpm * RPM / PLANT.gear_ratio, engine_torque=engine_torque,
                       clutch_torque=0.0, shaft_torque=0.0)


def reference(r: float = 500.0, launch_rpm: float = 1800.0) -> ReferenceSample:
    return ReferenceSample(stamp_ns=0, r=r, engine_launch_speed=launch_rpm * RPM, pedal=0.5)


def test_registered_as_strategy_pi_and_refuses_unknown_options() -> None:
    controller = make_controller("pi", PLANT)
    assert isinstance(controller, PiController) and controller.name == "pi"
    with pytest.raises(ParameterError, match="pi_gain"):
        PiController(PLANT, pi_gain=1.0)
    with pytest.raises(ParameterError, match="pi_speed_kp"):
        PiController(PLANT, pi_speed_kp=-1.0)


def test_config_file_holds_the_default_tuning() -> None:
    values = load_ros_params_file(CONFIG, "controller")
    assert values["strategy"] == "pi"
    tuning = {k: v for k, v in values.items() if k.startswith("pi_")}
    assert PiParams.from_mapping(tuning) == PiParams()


def test_engine_request_is_the_shaft_reference_through_the_ratio_within_the_engine_map() -> None:
    controller = PiController(PLANT)
    out = controller.step(measurement(1800, 0), reference(r=700.0))
    assert out.command.engine_torque == pytest.approx(700.0 / PLANT.gear_ratio)
    out = controller.step(measurement(1800, 0), reference(r=5000.0))
    assert out.command.engine_torque == pytest.approx(PLANT.engine_torque_limit(1800 * RPM))


def test_proportional_and_feedforward_terms_of_the_first_step() -> None:
    # first step: demand = T_e + Kp e + Ki e dt, inside the rate limit
    kp, ki = 0.5, 2.0
    controller = PiController(PLANT, pi_speed_kp=kp, pi_speed_ki=ki, pi_launch_speed_slew=0.0)
    error = 10.0 * RPM
    out = controller.step(measurement(1810, 0, engine_torque=3.0), reference(launch_rpm=1800))
    expected = 3.0 + kp * error + ki * error * PLANT.sample_time
    assert expected < PLANT.clutch_rate_max * PLANT.sample_time
    assert out.command.clutch_torque == pytest.approx(expected)


def test_speed_reference_is_the_largest_of_launch_idle_and_clutch_speed() -> None:
    params = dict(pi_speed_kp=1.0, pi_speed_ki=0.0, pi_torque_feedforward=0.0, pi_launch_speed_slew=0.0)
    cases = [((2000, 500, 1800), 200), ((900, 500, 600), 100), ((2500, 2300, 1800), 200)]
    for (engine, clutch, launch), error_rpm in cases:
        controller = PiController(PLANT, **params)
        out = controller.step(measurement(engine, clutch), reference(launch_rpm=launch))
        assert out.command.clutch_torque == pytest.approx(min(error_rpm * RPM,
                                                              PLANT.clutch_rate_max * PLANT.sample_time))
    # with the engine below its reference the clutch opens
    controller = PiController(PLANT, **params)
    assert controller.step(measurement(1500, 0), reference(launch_rpm=1800)).command.clutch_torque == 0.0


def test_launch_speed_target_slews_from_the_initial_engine_speed() -> None:
    slew = 50.0
    controller = PiController(PLANT, pi_speed_kp=1.0, pi_speed_ki=0.0, pi_torque_feedforward=0.0,
                              pi_launch_speed_slew=slew)
    demands = [controller.step(measurement(2000, 0), reference(launch_rpm=1800)).command.clutch_torque
               for _ in range(50)]
    # the target starts at 2000 rpm and falls by slew * dt per sample until it reaches 1800 rpm
    k = np.arange(50)
    target = np.maximum(2000 * RPM - slew * PLANT.sample_time * k, 1800 * RPM)
    np.testing.assert_allclose(demands, 2000 * RPM - target, rtol=1e-12, atol=1e-12)
    assert controller.launch_speed == pytest.approx(1800 * RPM)


def test_demand_ramps_at_the_actuator_rate_saturates_and_does_not_wind_up() -> None:
    controller = PiController(PLANT, pi_launch_speed_slew=0.0)
    step = PLANT.clutch_rate_max * PLANT.sample_time
    demands = [controller.step(measurement(2500, 0), reference(launch_rpm=1500)).command.clutch_torque
               for _ in range(60)]
    ramp = np.minimum(step * np.arange(1, 61), PLANT.clutch_torque_max)
    np.testing.assert_allclose(demands, ramp, rtol=1e-12)
    # 35 samples at the upper limit with 1000 rpm of error: an unprotected integrator would hold the clutch
    # shut for seconds after the error reverses; here the demand falls at the rate limit from the next sample
    falling = [controller.step(measurement(1400, 0), reference(launch_rpm=1500)).command.clutch_torque
               for _ in range(3)]
    np.testing.assert_allclose(falling, PLANT.clutch_torque_max - step * np.arange(1, 4), rtol=1e-12)


def test_demand_never_leaves_zero_to_the_maximum() -> None:
    rng = np.random.default_rng(3)
    controller = PiController(PLANT)
    for k in range(500):
        out = controller.step(measurement(rng.uniform(600, 3000), rng.uniform(0, 3000), rng.uniform(-15, 130), k),
                              reference(r=rng.uniform(0, 1200), launch_rpm=rng.uniform(1500, 2000)))
        assert 0.0 <= out.command.clutch_torque <= PLANT.clutch_torque_max


@pytest.mark.parametrize("slew", [0.0, 50.0])
def test_takeover_continues_the_previous_demand(slew: float) -> None:
    controller = PiController(PLANT, pi_launch_speed_slew=slew)
    previous = Command(clutch_torque=55.0, engine_torque=60.0)
    y, ref = measurement(1850, 900, engine_torque=60.0), reference(launch_rpm=1800)
    controller.initialize(y, ref, previous)
    out = controller.step(y, ref)
    # the integrator absorbs the P and feedforward terms at the take-over error e0; the first demand moves from
    # the previous one only by the change of the P term and one integration step at the new error e1
    e0 = 50 * RPM if slew == 0.0 else 0.0  # with a slew the target starts at the engine speed
    e1 = 50 * RPM if slew == 0.0 else slew * PLANT.sample_time
    p = controller.params
    expected = 55.0 + p.pi_speed_kp * (e1 - e0) + p.pi_speed_ki * e1 * PLANT.sample_time
    assert out.command.clutch_torque == pytest.approx(expected)
    assert abs(out.command.clutch_torque - 55.0) < 1.0


# ---------------------------------------------------------------------------- closed loop (paper section 4)
def pi_launch(mu: float = 0.2, duration: float = 3.0):
    from clutch_ros.analysis.sim import simulate

    return simulate(controller="pi", plant=DrivelineParams(clutch_mu=mu), duration=duration)


@pytest.fixture(scope="module")
def nominal():
    return pi_launch()


def test_clutch_locks_when_its_speed_reaches_the_launch_speed(nominal) -> None:
    from clutch_ros.analysis.metrics import launch_metrics

    lockup = launch_metrics(nominal)["lockup_time_s"]
    assert lockup is not None
    k = int(np.searchsorted(nominal.time, lockup))
    np.testing.assert_allclose(nominal.clutch_speed[k], nominal.engine_launch_speed[k], atol=20 * RPM)


def test_engine_is_held_at_the_launch_speed_not_pulled_down(nominal) -> None:
    launch = nominal.engine_launch_speed[0]
    slipping = ~nominal.locked
    # the engine starts at 2000 rpm and settles on the 1925 rpm launch speed without dipping below it
    assert np.min(nominal.engine_speed) > launch - 20 * RPM
    after_slew = slipping & (nominal.time > 0.3)
    np.testing.assert_allclose(nominal.engine_speed[after_slew], launch, atol=25 * RPM)


def test_shaft_torque_drops_to_the_locked_share_once_the_clutch_speed_passes_the_launch_speed(nominal) -> None:
    # slipping with the engine held, T_s follows r = i T_e; stuck, the engine accelerates with the car and the
    # shaft carries J_v / (J_tot + J_v) of i T_e. Averaged over two periods of the locked shaft mode.
    p = DrivelineParams()
    k_lock = int(np.argmax(nominal.locked))
    t_lock = nominal.time[k_lock]
    omega = np.sqrt(p.shaft_stiffness * (1.0 / p.locked_inertia + 1.0 / p.vehicle_inertia))
    after = (nominal.time >= t_lock) & (nominal.time < t_lock + 2 * 2 * np.pi / omega)
    before = (nominal.time >= t_lock - 0.3) & (nominal.time < t_lock)
    r = nominal.reference[k_lock]
    share = p.vehicle_inertia / (p.locked_inertia + p.vehicle_inertia)
    np.testing.assert_allclose(np.mean(nominal.shaft_torque[before]), r, rtol=0.03)
    np.testing.assert_allclose(np.mean(nominal.shaft_torque[after]), share * r, rtol=0.05)
    assert share < 0.75


@pytest.mark.parametrize("mu", [0.1, 0.3, 0.5])
def test_integral_action_locks_the_clutch_away_from_the_nominal_friction(mu: float) -> None:
    from clutch_ros.analysis.metrics import launch_metrics

    metrics = launch_metrics(pi_launch(mu))
    assert metrics["lockup_time_s"] is not None and metrics["lockup_time_s"] < 2.5
    assert not metrics["stalled"]


def test_against_pwlq_engine_held_up_no_torque_drop_and_the_lock_up_order() -> None:
    """Paper section 4 against the packaged PWLQ, at the nominal mu.

    Holds as the paper says: PWLQ pulls the engine down first, the PI does not;
    the PI's drive-shaft torque drops at lock-up, PWLQ's does not. Does not hold:
    the paper finds the PI engaging faster; here it locks later, because it locks
    only when the clutch speed has risen to the launch speed, which the torque
    reference sets, while PWLQ lets the engine speed fall to meet the clutch.
    """
    from clutch_ros.analysis.metrics import launch_metrics
    from clutch_ros.analysis.sim import simulate

    pwlq_trace = simulate(controller="pwlq", plant=DrivelineParams(), duration=3.0)
    pi, pwlq = launch_metrics(pi_launch()), launch_metrics(pwlq_trace)
    assert pi["min_engine_rpm"] > 1900.0
    assert pwlq["min_engine_rpm"] < pi["min_engine_rpm"] - 500.0
    assert pi["post_lock_ts_p2p_Nm"] > 10.0 * pwlq["post_lock_ts_p2p_Nm"]
    assert pwlq["lockup_time_s"] < pi["lockup_time_s"]
