"""Reference states and inputs of the PWLQ model from the shaft-torque reference (paper eqs 31-33).

The PWLQ model (:func:`clutch_ros.plant.pwa.pwlq_model`) has
``x = [w_e - w_c, w_c/i - w_v, T_s, T_e]`` and ``u = [T_c, T_e_hat]``. Given the
drive-shaft torque reference r(t) and its derivatives, every controller uses

.. math::

    x_{1,ref} &= 0, \\qquad x_{2,ref} = \\dot r / k_s, \\qquad x_{3,ref} = r, \\\\
    x_{4,ref} &= \\frac{J_{tot}}{k_s i}\\Big[\\ddot r + b_s\\big(\\tfrac{1}{J_{tot}} + \\tfrac{1}{J_v}\\big)\\dot r
               + k_s\\big(\\tfrac{1}{J_{tot}} + \\tfrac{1}{J_v}\\big) r\\Big]
               \\quad \\text{(stick, eq 32)}, \\\\
    u_{2,ref} &= \\tau \\dot x_{4,ref} + x_{4,ref}, \\\\
    u_{1,ref} &= \\frac{J_d}{k_s i}\\Big[\\ddot r + b_s\\big(\\tfrac{1}{J_d} + \\tfrac{1}{J_v}\\big)\\dot r
               + k_s\\big(\\tfrac{1}{J_d} + \\tfrac{1}{J_v}\\big) r\\Big]
               \\quad \\text{(slip, eq 33)},

with :math:`\\dot x_{4,ref}` the same bracket with r', r'', r''' in place of
r, r', r''. The printed eq 32 drops one derivative order in u_2,ref; the line
above is the one that follows from :math:`\\dot T_e = (\\hat T_e - T_e)/\\tau`.

As in the paper, x_4,ref and u_2,ref are the stick-phase values in both modes,
so they do not jump at lock-up. With them and u_1,ref the slip model holds
x_1 constant along the reference: the engine and the clutch accelerate
equally, and the slip speed is closed by feedback alone. In the stick mode the
clutch torque is no input; ``u1_ref`` keeps the slip value there too, so the
clutch demand does not jump at the mode switch, and :attr:`FeedforwardSample.stick_clutch_torque`
gives the torque the stuck clutch carries along the reference (eq 16).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import ReferenceSample

__all__ = ["Feedforward", "FeedforwardSample"]


@dataclasses.dataclass(frozen=True)
class FeedforwardSample:
    """Reference state ``x_ref`` (with its time derivative ``x_ref_d1``) and input ``u_ref``.

    Units follow the PWLQ model: rad/s, rad/s, Nm, Nm for x; Nm for u.
    """

    x_ref: NDArray[np.float64]
    x_ref_d1: NDArray[np.float64]
    u_ref: NDArray[np.float64]
    stick_clutch_torque: float


class Feedforward:
    """Precomputed coefficients of eqs 31-33 for one set of driveline parameters.

    :meth:`__call__` is the hot-path form (plain floats); :meth:`sample` returns arrays.
    """

    def __init__(self, plant: DrivelineParams) -> None:
        Jd, Jv, Jt = plant.driveline_inertia, plant.vehicle_inertia, plant.locked_inertia
        k, b, i = plant.shaft_stiffness, plant.shaft_damping, plant.gear_ratio
        self.plant = plant
        self.tau = plant.engine_tau
        self.inv_k = 1.0 / k
        # x4_ref = s2 r'' + s1 r' + s0 r  (stick, eq 32)
        self.s2 = Jt / (k * i)
        self.s1 = self.s2 * b * (1.0 / Jt + 1.0 / Jv)
        self.s0 = self.s2 * k * (1.0 / Jt + 1.0 / Jv)
        # u1_ref = c2 r'' + c1 r' + c0 r  (slip, eq 33)
        self.c2 = Jd / (k * i)
        self.c1 = self.c2 * b * (1.0 / Jd + 1.0 / Jv)
        self.c0 = self.c2 * k * (1.0 / Jd + 1.0 / Jv)
        self._stick = (Jd / Jt, i * plant.engine_inertia / Jt, b)

    def __call__(self, r: float, r1: float, r2: float, r3: float) -> tuple[float, float, float, float, float, float]:
        """``(x1_ref, x2_ref, x3_ref, x4_ref, u1_ref, u2_ref)`` from r, r', r'', r'''."""
        x4 = self.s2 * r2 + self.s1 * r1 + self.s0 * r
        x4_d1 = self.s2 * r3 + self.s1 * r2 + self.s0 * r1
        u1 = self.c2 * r2 + self.c1 * r1 + self.c0 * r
        return 0.0, r1 * self.inv_k, r, x4, u1, self.tau * x4_d1 + x4

    def clutch_torque_rate(self, r1: float, r2: float, r3: float) -> float:
        """Time derivative of ``u1_ref`` (Nm/s) from the first three derivatives of r."""
        return self.c2 * r3 + self.c1 * r2 + self.c0 * r1

    def sample(self, ref: ReferenceSample) -> FeedforwardSample:
        """Arrays of the reference state, its derivative and the reference input for ``ref``."""
        r, r1, r2, r3 = ref.r, ref.r_d1, ref.r_d2, ref.r_d3
        x1, x2, x3, x4, u1, u2 = self(r, r1, r2, r3)
        x4_d1 = self.s2 * r3 + self.s1 * r2 + self.s0 * r1
        a, c, b = self._stick
        stick_clutch = a * x4 + c * (x3 + b * x2)
        return FeedforwardSample(
            x_ref=np.array([x1, x2, x3, x4]),
            x_ref_d1=np.array([0.0, r2 * self.inv_k, r1, x4_d1]),
            u_ref=np.array([u1, u2]),
            stick_clutch_torque=stick_clutch,
        )
