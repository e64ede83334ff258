"""The PWA design models of clutch_ros.plant.pwa against the plant's own right-hand side.

Every entry of A and B (both state choices, slip and stick, continuous time) is
compared with a central finite-difference linearisation of
:func:`clutch_ros.plant.driveline.reduced_rhs`, mapped into the model's coordinates.
The ZOH models are compared with an accurate integration of the same
right-hand side over one sample with the inputs held.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clutch_ros.core.params import DrivelineParams
from clutch_ros.plant.driveline import SLIP_POSITIVE, STICK, reduced_rhs
from clutch_ros.plant.pwa import mpc_model, pwlq_model
from clutch_ros.plant.reduced import RUNNING

PARAMS = [
    DrivelineParams(),
    # a different plant, so that no entry agrees by accident of the defaults
    DrivelineParams(engine_inertia=0.25, driveline_inertia=2.0, vehicle_mass=1600.0, shaft_stiffness=9000.0,
                    shaft_damping=60.0, gear_ratio=11.0, engine_tau=0.15, clutch_mu=0.25, clutch_mu_nominal=0.25),
]
BASE_ENGINE_SPEED = 150.0  # rad/s; the PWLQ state does not contain w_e, the dynamics do not depend on it


def _to_plant(kind: str, x: np.ndarray, u: np.ndarray, p: DrivelineParams) -> tuple[list[float], list[float]]:
    """Plant state and inputs for the model coordinates ``x``, ``u`` (clutch torque via the actuator)."""
    i = p.gear_ratio
    if kind == "mpc":
        w_e, slip, twist_rate, T_s = x
        T_c, T_e = u
        target = 0.0
    else:
        slip, twist_rate, T_s, T_e = x
        T_c, target = u
        w_e = BASE_ENGINE_SPEED
    w_c = w_e - slip
    w_v = w_c / i - twist_rate
    capacity = T_c * p.clutch_mu_nominal / p.clutch_mu  # the transmitted torque is F_n mu R_a
    return [w_e, w_c, w_v, T_s, 0.0, 0.0, T_e, capacity, capacity], [target, 0.0, 0.0, 0.0]


def _model_rhs(kind: str, mode: int, x: np.ndarray, u: np.ndarray, p: DrivelineParams) -> np.ndarray:
    """``dx/dt`` in the model coordinates from the plant right-hand side."""
    z, inputs = _to_plant(kind, x, u, p)
    d = reduced_rhs(z, inputs, clutch=SLIP_POSITIVE if mode == 0 else STICK, engine=RUNNING, p=p)
    dw_e, dw_c, dw_v, dT_s, dT_e = d[0], d[1], d[2], d[3], d[6]
    i = p.gear_ratio
    if kind == "mpc":
        return np.array([dw_e, dw_e - dw_c, dw_c / i - dw_v, dT_s])
    return np.array([dw_e - dw_c, dw_c / i - dw_v, dT_s, dT_e])


def _linearise(kind: str, mode: int, x0: np.ndarray, u0: np.ndarray, p: DrivelineParams):
    A = np.empty((x0.size, x0.size))
    B = np.empty((x0.size, u0.size))
    for j in range(x0.size):
        e = np.zeros(x0.size)
        e[j] = 1e-3 * max(1.0, abs(x0[j]))
        A[:, j] = (_model_rhs(kind, mode, x0 + e, u0, p) - _model_rhs(kind, mode, x0 - e, u0, p)) / (2 * e[j])
    for j in range(u0.size):
        e = np.zeros(u0.size)
        e[j] = 1e-3 * max(1.0, abs(u0[j]))
        B[:, j] = (_model_rhs(kind, mode, x0, u0 + e, p) - _model_rhs(kind, mode, x0, u0 - e, p)) / (2 * e[j])
    return A, B


def _operating_point(kind: str, mode: int) -> tuple[np.ndarray, np.ndarray]:
    slip = 40.0 if mode == 0 else 0.0
    if kind == "mpc":
        return np.array([180.0, slip, 0.3, 400.0]), np.array([70.0, 55.0])
    return np.array([slip, 0.3, 400.0, 50.0]), np.array([70.0, 60.0])


MODELS = {"mpc": mpc_model, "pwlq": pwlq_model}


@pytest.mark.parametrize("p", PARAMS, ids=["table1", "other"])
@pytest.mark.parametrize("kind", ["mpc", "pwlq"])
@pytest.mark.parametrize("mode", [0, 1], ids=["slip", "stick"])
def test_continuous_matrices_match_plant_linearisation(p, kind, mode):
    model = MODELS[kind](p)
    x0, u0 = _operating_point(kind, mode)
    A, B = _linearise(kind, mode, x0, u0, p)
    A_pwa, B_pwa = model.modes[mode].A, model.modes[mode].B
    scale_a, scale_b = np.abs(A_pwa).max(), np.abs(B_pwa).max()
    np.testing.assert_allclose(A, A_pwa, rtol=1e-7, atol=1e-9 * scale_a)
    np.testing.assert_allclose(B, B_pwa, rtol=1e-7, atol=1e-9 * scale_b)
    # and the model is affine without offset: f(x0, u0) = A x0 + B u0
    np.testing.assert_allclose(_model_rhs(kind, mode, x0, u0, p), A_pwa @ x0 + B_pwa @ u0,
                               rtol=1e-9, atol=1e-9 * max(scale_a, scale_b))


@pytest.mark.parametrize("kind", ["mpc", "pwlq"])
@pytest.mark.parametrize("mode", [0, 1], ids=["slip", "stick"])
def test_zoh_matches_integrated_continuous_model(kind, mode):
    p = PARAMS[0]
    dt = p.sample_time
    discrete = MODELS[kind](p, dt=dt)
    assert discrete.dt == dt
    rng = np.random.default_rng(7 + mode)
    x_base, u_base = _operating_point(kind, mode)
    for _ in range(3):
        x0 = x_base * (1.0 + 0.3 * rng.standard_normal(x_base.size))
        if mode == 1:
            x0[1 if kind == "mpc" else 0] = 0.0
        u0 = u_base * (1.0 + 0.3 * rng.standard_normal(u_base.size))
        sol = solve_ivp(lambda t, x, u0=u0: _model_rhs(kind, mode, x, u0, p), (0.0, dt), x0,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        expected = sol.y[:, -1]
        predicted = discrete.modes[mode].A @ x0 + discrete.modes[mode].B @ u0
        np.testing.assert_allclose(predicted, expected, rtol=1e-8, atol=1e-8 * np.abs(expected).max())
