"""Piecewise-affine design models of the reduced driveline (paper eqs 18-22, 28-30).

Two state choices are in use:

* the explicit-MPC model, ``x = [w_e, w_e - w_c, w_c/i - w_v, T_s]`` with
  ``u = [T_c, T_e]`` (:func:`mpc_model`);
* the PWLQ model, ``x = [w_e - w_c, w_c/i - w_v, T_s, T_e]`` with
  ``u = [T_c, T_e_hat]``, where the engine torque follows its request through
  the first-order lag ``T_e' = (T_e_hat - T_e) / tau`` (:func:`pwlq_model`).

Each mode (slip, stick) is linear, ``x' = A x + B u``. The continuous matrices
follow from the equations of motion

.. math::

    J_e \\dot w_e = T_e - T_c, \\qquad
    \\frac{J_d}{i} \\dot w_c = i T_c - T_s - b_s (w_c/i - w_v), \\qquad
    J_v \\dot w_v = T_s + b_s (w_c/i - w_v), \\qquad
    \\dot T_s = k_s (w_c/i - w_v),

and, with the clutch stuck (``w_e = w_c``),
``(J_{tot}/i) \\dot w_e = i T_e - T_s - b_s (w_c/i - w_v)``,
``J_{tot} = i^2 J_e + J_d``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from clutch_ros.core.params import DrivelineParams

__all__ = ["LinearMode", "PwaModel", "mpc_model", "pwlq_model", "zoh"]

SLIP, STICK = 0, 1
MODE_NAMES = ("slip", "stick")


@dataclasses.dataclass(frozen=True)
class LinearMode:
    """One linear mode ``x' = A x + B u`` (continuous) or ``x+ = A x + B u`` (discrete)."""

    A: NDArray[np.float64]
    B: NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class PwaModel:
    """A two-mode PWA model: ``modes[0]`` is slip, ``modes[1]`` is stick.

    ``dt`` is ``None`` for a continuous-time model and the sample time in
    seconds for a ZOH-discretized one.
    """

    modes: tuple[LinearMode, LinearMode]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    dt: float | None = None

    @property
    def slip(self) -> LinearMode:
        return self.modes[SLIP]

    @property
    def stick(self) -> LinearMode:
        return self.modes[STICK]

    @property
    def nstates(self) -> int:
        return self.modes[0].A.shape[0]

    @property
    def ninputs(self) -> int:
        return self.modes[0].B.shape[1]

    def discretize(self, dt: float) -> PwaModel:
        """Zero-order-hold discretization of both modes with sample time ``dt`` (s)."""
        if self.dt is not None:
            raise ValueError("model is already discrete")
        return dataclasses.replace(self, modes=tuple(zoh(m, dt) for m in self.modes), dt=dt)  # type: ignore[arg-type]


def zoh(mode: LinearMode, dt: float) -> LinearMode:
    """Exact discretization of ``x' = A x + B u`` with ``u`` held over ``dt``."""
    n, m = mode.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = mode.A
    M[:n, n:] = mode.B
    E = expm(M * dt)
    return LinearMode(A=E[:n, :n], B=E[:n, n:])


def _coefficients(p: DrivelineParams) -> tuple[float, ...]:
    return (p.engine_inertia, p.driveline_inertia, p.vehicle_inertia, p.locked_inertia,
            p.shaft_stiffness, p.shaft_damping, p.gear_ratio, p.engine_tau)


def mpc_model(p: DrivelineParams, dt: float | None = None) -> PwaModel:
    """PWA model of paper eqs 18-22, ``x = [w_e, w_e - w_c, w_c/i - w_v, T_s]``, ``u = [T_c, T_e]``.

    Returns the continuous model, or its ZOH discretization when ``dt`` is given.
    """
    Je, Jd, Jv, Jt, k, b, i, _ = _coefficients(p)
    A1 = np.array([
        [0, 0, 0, 0],
        [0, 0, b * i / Jd, i / Jd],
        [0, 0, -b / Jd - b / Jv, -1 / Jd - 1 / Jv],
        [0, 0, k, 0],
    ], dtype=float)
    B1 = np.array([
        [-1 / Je, 1 / Je],
        [-1 / Je - i**2 / Jd, 1 / Je],
        [i / Jd, 0],
        [0, 0],
    ], dtype=float)
    A2 = np.array([
        [0, 0, -b * i / Jt, -i / Jt],
        [0, 0, 0, 0],
        [0, 0, -b / Jt - b / Jv, -1 / Jt - 1 / Jv],
        [0, 0, k, 0],
    ], dtype=float)
    B2 = np.array([
        [0, i**2 / Jt],
        [0, 0],
        [0, i / Jt],
        [0, 0],
    ], dtype=float)
    model = PwaModel(
        modes=(LinearMode(A1, B1), LinearMode(A2, B2)),
        state_names=("w_e", "slip_speed", "shaft_twist_rate", "T_s"),
        input_names=("T_c", "T_e"),
    )
    return model if dt is None else model.discretize(dt)


def pwlq_model(p: DrivelineParams, dt: float | None = None) -> PwaModel:
    """PWA model of paper eqs 28-30, ``x = [w_e - w_c, w_c/i - w_v, T_s, T_e]``, ``u = [T_c, T_e_hat]``.

    Returns the continuous model, or its ZOH discretization when ``dt`` is given.
    """
    Je, Jd, Jv, Jt, k, b, i, tau = _coefficients(p)
    A1 = np.array([
        [0, b * i / Jd, i / Jd, 1 / Je],
        [0, -b / Jd - b / Jv, -1 / Jd - 1 / Jv, 0],
        [0, k, 0, 0],
        [0, 0, 0, -1 / tau],
    ], dtype=float)
    B1 = np.array([
        [-1 / Je - i**2 / Jd, 0],
        [i / Jd, 0],
        [0, 0],
        [0, 1 / tau],
    ], dtype=float)
    A2 = np.array([
        [0, 0, 0, 0],
        [0, -b / Jt - b / Jv, -1 / Jt - 1 / Jv, i / Jt],
        [0, k, 0, 0],
        [0, 0, 0, -1 / tau],
    ], dtype=float)
    B2 = np.array([
        [0, 0],
        [0, 0],
        [0, 0],
        [0, 1 / tau],
    ], dtype=float)
    model = PwaModel(
        modes=(LinearMode(A1, B1), LinearMode(A2, B2)),
        state_names=("slip_speed", "shaft_twist_rate", "T_s", "T_e"),
        input_names=("T_c", "T_e_hat"),
    )
    return model if dt is None else model.discretize(dt)
