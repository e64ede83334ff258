"""Reference feedforward (paper eqs 31-33) against the PWA model it was derived from."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_ros.control.feedforward import Feedforward
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import ReferenceSample
from clutch_ros.plant.pwa import pwlq_model

PLANTS = [DrivelineParams(), DrivelineParams(vehicle_mass=1600.0, shaft_stiffness=9000.0, engine_tau=0.05)]


def _samples(plant: DrivelineParams) -> list[ReferenceSample]:
    gen = ReferenceGenerator(ReferenceParams(target_torque=1200.0, rise_time=0.7, start_delay=0.05), plant)
    out = []
    for t in np.linspace(0.0, 1.0, 41):
        r, r1, r2, r3 = gen.evaluate(t)
        out.append(ReferenceSample(stamp_ns=int(t * 1e9), r=r, r_d1=r1, r_d2=r2, r_d3=r3))
    return out


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("mode", ["slip", "stick"])
def test_model_reproduces_the_reference(plant: DrivelineParams, mode: str) -> None:
    model = pwlq_model(plant)
    linear = getattr(model, mode)
    ff = Feedforward(plant)
    for ref in _samples(plant):
        s = ff.sample(ref)
        derivative = linear.A @ s.x_ref + linear.B @ s.u_ref
        scale = np.array([1.0, 1.0, max(1.0, abs(ref.r_d1)), max(1.0, abs(s.x_ref_d1[3]))])
        np.testing.assert_allclose(derivative / scale, s.x_ref_d1 / scale, atol=1e-9)
        assert s.x_ref[2] == ref.r and s.x_ref_d1[2] == ref.r_d1
        assert s.x_ref[0] == 0.0 and derivative[0] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("plant", PLANTS)
def test_analytic_derivative_matches_finite_differences(plant: DrivelineParams) -> None:
    gen = ReferenceGenerator(ReferenceParams(target_torque=1200.0, rise_time=0.7), plant)
    ff = Feedforward(plant)
    h = 1e-6

    def x_ref(t: float) -> np.ndarray:
        r = gen.evaluate(t)
        return ff.sample(ReferenceSample(0, *r)).x_ref

    for t in (0.1, 0.25, 0.4, 0.6):
        numeric = (x_ref(t + h) - x_ref(t - h)) / (2 * h)
        analytic = ff.sample(ReferenceSample(0, *gen.evaluate(t))).x_ref_d1
        np.testing.assert_allclose(numeric, analytic, rtol=1e-5, atol=1e-6)


def test_corrected_engine_request_and_the_printed_one() -> None:
    plant = PLANTS[0]
    model = pwlq_model(plant)
    ff = Feedforward(plant)
    ref = _samples(plant)[12]
    s = ff.sample(ref)
    assert s.u_ref[1] == pytest.approx(plant.engine_tau * s.x_ref_d1[3] + s.x_ref[3])
    printed = s.u_ref.copy()
    printed[1] = plant.engine_tau * s.x_ref[3] + s.x_ref[3]  # eq 32 as printed: one derivative order lost
    wrong = model.stick.A @ s.x_ref + model.stick.B @ printed
    assert abs(wrong[3] - s.x_ref_d1[3]) > 1.0


def test_stick_clutch_torque_equals_the_slip_input_at_constant_torque() -> None:
    plant = PLANTS[0]
    ff = Feedforward(plant)
    s = ff.sample(ReferenceSample(0, r=1000.0))
    assert s.stick_clutch_torque == pytest.approx(s.u_ref[0])
    assert s.u_ref[0] == pytest.approx(1000.0 * (plant.driveline_inertia + plant.vehicle_inertia)
                                       / (plant.gear_ratio * plant.vehicle_inertia))


def test_hot_path_call_matches_arrays() -> None:
    plant = PLANTS[1]
    ff = Feedforward(plant)
    for ref in _samples(plant)[::7]:
        s = ff.sample(ref)
        fast = ff(ref.r, ref.r_d1, ref.r_d2, ref.r_d3)
        np.testing.assert_allclose(fast, np.concatenate([s.x_ref, s.u_ref]), rtol=1e-15, atol=1e-12)
