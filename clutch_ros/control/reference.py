"""Drive-shaft torque references r(t) with analytic derivatives up to r'''.

The PWLQ feedforward (paper eqs 31-33, :mod:`clutch_ros.control.feedforward`) needs r,
r', r'' and r''', so every profile here is smooth to the third derivative:

``s_curve``
    A rise from 0 to ``target_torque`` along the septic smoothstep

    .. math::

        r(t) = A\\,s(\\sigma), \\qquad \\sigma = \\frac{t - t_0}{T}, \\qquad
        s(\\sigma) = 35\\sigma^4 - 84\\sigma^5 + 70\\sigma^6 - 20\\sigma^7,

    whose first three derivatives vanish at both ends, so r''' is continuous
    and the snap r'''' is bounded (by :math:`840 A/T^4`). The duration ``T`` is
    ``rise_time``, stretched if needed so that the rate and the second
    derivative stay inside their limits:
    :math:`\\max r' = 2.1875 A/T`, :math:`\\max |r''| = 7.5132 A/T^2`.
``step``
    The same curve over the short ``step_smoothing`` time: a step that still has
    a third derivative, for step-response tests.
``pedal``
    A target that follows the accelerator pedal through a fourth-order filter
    with nested saturations,

    .. math::

        v^* &= \\mathrm{sat}_{\\dot r_{max}}\\big(k_1 (r_{target} - r)\\big), \\qquad
        a^* = \\mathrm{sat}_{\\ddot r_{max}}\\big(k_2 (v^* - \\dot r)\\big), \\\\
        r'''' &= k_4 \\big(k_3 (a^* - \\ddot r) - r'''\\big),

    with gains that place all four poles of the unsaturated filter at
    ``-filter_bandwidth``. The filter states are r, r', r'', r''' themselves, so
    the derivatives are exact for the filter and r''' is continuous.

Pedal map. The pedal (0..1) asks for a vehicle acceleration
:math:`a = \\text{pedal}\\, a_{max}` and the reference is the drive-shaft
torque that gives it with the clutch stuck, :math:`r_{target} = a J_v / R_w`.
The maximum is the smaller of ``accel_max`` and what the engine can sustain
through the ratio once locked: with the clutch stuck the shaft carries the
share :math:`J_v / (J_{tot} + J_v)` of the engine torque at the wheel, so

.. math::

    a_{max} = \\min\\Big(a_{max,param},\\;
        \\frac{R_w}{J_v}\\, \\rho\\, T_{e,max}(\\omega_{launch})\\, i_{tot}
        \\frac{J_v}{J_{tot} + J_v}\\Big),

with ``torque_reserve`` :math:`\\rho` keeping a margin for the feedback. With
Table 1, 130 Nm and :math:`\\rho = 0.9` the engine bound is 1161 Nm of shaft
torque (3.56 m/s^2). The launch engine speed is linear in the pedal,
:math:`\\omega_{launch} = \\omega_{min} + \\text{pedal}\\,(\\omega_{max} - \\omega_{min})`,
1500 to 2000 rpm by default.

The default is an S-curve to 1000 Nm in 0.8 s: about 100 Nm of engine torque
once locked (78 % of the peak), in the range the paper's launch figures show.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from clutch_ros.core.params import RPM, DrivelineParams, ParameterError, ParamsBase, spec
from clutch_ros.core.signals import ReferenceSample

__all__ = ["ReferenceParams", "ReferenceGenerator", "ProfileError", "smoothstep7",
           "pedal_target_torque", "launch_speed", "max_shaft_torque"]

# Extremes of the septic smoothstep derivatives over [0, 1].
S_D1_MAX = 2.1875
S_D2_MAX = 420.0 * 0.04 * math.sqrt(0.2)  # 420 s^2 (1-s)^2 (1-2s) at s = (5 - sqrt 5)/10
S_D3_MAX = 52.5


class ProfileError(ValueError):
    """The requested operation does not exist for this reference profile."""


@dataclasses.dataclass(frozen=True)
class ReferenceParams(ParamsBase):
    """Parameters of the drive-shaft torque reference (node ``reference``)."""

    node_name: ClassVar[str] = "reference"

    profile: str = spec("s_curve", "reference profile", choices=("s_curve", "pedal", "step"))
    target_torque: float = spec(1000.0, "final drive-shaft torque of the s_curve and step profiles", unit="Nm", lo=0.0,
                                hi=5000.0)
    rise_time: float = spec(0.8, "duration of the s_curve rise (stretched to respect the limits)", unit="s", lo=0.01,
                            hi=20.0)
    step_smoothing: float = spec(0.05, "duration of the smoothed step", unit="s", lo=0.001, hi=5.0)
    start_delay: float = spec(0.0, "time from the launch start to the start of the rise", unit="s", lo=0.0, hi=60.0)
    pedal: float = spec(0.85, "accelerator pedal position used when none is received", unit="", lo=0.0, hi=1.0)
    torque_rate_max: float = spec(3000.0, "limit on r' (about 9 m/s^3 of vehicle jerk)", unit="Nm/s", lo=1.0, hi=1e6)
    torque_accel_max: float = spec(12000.0, "limit on r''", unit="Nm/s^2", lo=1.0, hi=1e8)
    filter_bandwidth: float = spec(15.0, "pole of the pedal-following filter (four-fold)", unit="rad/s", lo=0.1,
                                   hi=500.0)
    accel_max: float = spec(4.0, "vehicle acceleration asked for at full pedal, before the engine bound", unit="m/s^2",
                            lo=0.0, hi=15.0)
    torque_reserve: float = spec(0.9, "share of the full-load engine torque the pedal map may claim", unit="", lo=0.1,
                                 hi=1.0)
    launch_speed_min: float = spec(1500 * RPM, "engine launch speed at zero pedal", unit="rad/s", lo=50.0, hi=700.0)
    launch_speed_max: float = spec(2000 * RPM, "engine launch speed at full pedal", unit="rad/s", lo=50.0, hi=700.0)

    def check(self) -> None:
        if self.launch_speed_max < self.launch_speed_min:
            raise ParameterError("launch_speed_max",
                                 f"{self.launch_speed_max!r} is below launch_speed_min {self.launch_speed_min!r}")


def smoothstep7(sigma: float) -> tuple[float, float, float, float]:
    """Septic smoothstep s(sigma) and its first three derivatives with respect to sigma.

    Clamped outside [0, 1]: 0 before, 1 after, derivatives 0.
    """
    if sigma <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if sigma >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    s, c = sigma, 1.0 - sigma
    s2 = s * s
    value = s2 * s2 * (35.0 - 84.0 * s + 70.0 * s2 - 20.0 * s2 * s)
    d1 = 140.0 * s2 * s * c * c * c
    d2 = 420.0 * s2 * c * c * (1.0 - 2.0 * s)
    d3 = 840.0 * s * c * (1.0 - 5.0 * s + 5.0 * s2)
    return value, d1, d2, d3


def launch_speed(params: ReferenceParams, pedal: float) -> float:
    """Engine launch speed w_launch (rad/s), linear in the pedal position."""
    pedal = min(max(pedal, 0.0), 1.0)
    return params.launch_speed_min + pedal * (params.launch_speed_max - params.launch_speed_min)


def max_shaft_torque(params: ReferenceParams, plant: DrivelineParams, pedal: float = 1.0) -> float:
    """Largest drive-shaft torque (Nm) the pedal map asks for at full pedal.

    The smaller of ``accel_max J_v / R_w`` and the locked-driveline share of the
    engine's reserve torque at the launch speed (module docstring).
    """
    engine = params.torque_reserve * plant.engine_torque_limit(launch_speed(params, pedal))
    locked_share = plant.vehicle_inertia / (plant.locked_inertia + plant.vehicle_inertia)
    by_engine = engine * plant.gear_ratio * locked_share
    by_accel = params.accel_max * plant.vehicle_inertia / plant.wheel_radius
    return min(by_engine, by_accel)


def pedal_target_torque(params: ReferenceParams, plant: DrivelineParams, pedal: float) -> float:
    """Drive-shaft torque target r_target (Nm) for a pedal position in [0, 1]."""
    pedal = min(max(pedal, 0.0), 1.0)
    return pedal * max_shaft_torque(params, plant, pedal)


class ReferenceGenerator:
    """Stateful source of :class:`~clutch_ros.core.signals.ReferenceSample`, one per sample.

    ``sample(stamp_ns, pedal)`` is called in increasing time order, with the
    time since the launch start. For the ``pedal`` profile the filter advances
    from the previous call to this one with the pedal given now (or the last
    one given, or ``params.pedal``). The generator never looks at the plant
    state, so it may run one sample ahead of the plant.
    """

    substep = 1e-3
    """Longest integration step of the pedal filter (s)."""

    def __init__(self, params: ReferenceParams | None = None, plant: DrivelineParams | None = None) -> None:
        self.params = params or ReferenceParams()
        self.plant = plant or DrivelineParams()
        p = self.params.filter_bandwidth
        # (s + p)^4 = s^4 + 4p s^3 + 6p^2 s^2 + 4p^3 s + p^4 as the nested loop gains.
        self._k4, self._k3, self._k2, self._k1 = 4.0 * p, 1.5 * p, 2.0 * p / 3.0, 0.25 * p
        amplitude = self.params.target_torque
        if self.params.profile == "step":
            duration = self.params.step_smoothing
        else:
            duration = max(self.params.rise_time,
                           S_D1_MAX * amplitude / self.params.torque_rate_max,
                           math.sqrt(S_D2_MAX * amplitude / self.params.torque_accel_max))
        self.duration = duration
        """Duration T of the s_curve or step transition (s)."""
        self.reset()

    def reset(self) -> None:
        """Restart at r = 0 with all derivatives zero, before the first sample."""
        self._state = (0.0, 0.0, 0.0, 0.0)
        self._time: float | None = None
        self._pedal = self.params.pedal

    def evaluate(self, t: float) -> tuple[float, float, float, float]:
        """r, r', r'', r''' at ``t`` seconds after the launch start (s_curve and step only)."""
        if self.params.profile == "pedal":
            raise ProfileError("the 'pedal' profile depends on the pedal history; use sample()")
        T = self.duration
        value, d1, d2, d3 = smoothstep7((t - self.params.start_delay) / T)
        A = self.params.target_torque
        return A * value, A * d1 / T, A * d2 / (T * T), A * d3 / (T * T * T)

    def target(self, pedal: float) -> float:
        """Drive-shaft torque target (Nm) for ``pedal``."""
        return pedal_target_torque(self.params, self.plant, pedal)

    def sample(self, stamp_ns: int, pedal: float | None = None) -> ReferenceSample:
        """The reference at ``stamp_ns`` nanoseconds after the launch start."""
        if pedal is not None:
            if not (0.0 <= pedal <= 1.0):
                raise ParameterError("pedal", f"{pedal!r} is outside [0, 1]")
            self._pedal = float(pedal)
        t = stamp_ns * 1e-9
        if self.params.profile == "pedal":
            r, r1, r2, r3 = self._advance(t)
        else:
            r, r1, r2, r3 = self.evaluate(t)
        return ReferenceSample(stamp_ns=int(stamp_ns), r=r, r_d1=r1, r_d2=r2, r_d3=r3,
                               engine_launch_speed=launch_speed(self.params, self._pedal), pedal=self._pedal)

    def _advance(self, t: float) -> tuple[float, float, float, float]:
        if self._time is None:
            self._time = t
        elif t < self._time:
            raise ValueError(f"sample time {t!r} s is before the previous sample {self._time!r} s; call reset()")
        span = t - self._time
        steps = max(1, math.ceil(span / self.substep - 1e-9)) if span > 0.0 else 0
        h = span / steps if steps else 0.0
        state = self._state
        for k in range(steps):
            started = self._time + k * h >= self.params.start_delay
            goal = self.target(self._pedal) if started else 0.0
            state = self._rk4(state, goal, h)
        self._state, self._time = state, t
        return state

    def _derivative(self, state: tuple[float, float, float, float], goal: float) -> tuple[float, float, float, float]:
        r, r1, r2, r3 = state
        vmax, amax = self.params.torque_rate_max, self.params.torque_accel_max
        v_cmd = min(max(self._k1 * (goal - r), -vmax), vmax)
        a_cmd = min(max(self._k2 * (v_cmd - r1), -amax), amax)
        return r1, r2, r3, self._k4 * (self._k3 * (a_cmd - r2) - r3)

    def _rk4(self, state: tuple[float, float, float, float], goal: float, h: float) -> tuple[float, float, float,
                                                                                             float]:
        f = self._derivative
        k1 = f(state, goal)
        k2 = f(tuple(s + 0.5 * h * d for s, d in zip(state, k1)), goal)  # type: ignore[arg-type]
        k3 = f(tuple(s + 0.5 * h * d for s, d in zip(state, k2)), goal)  # type: ignore[arg-type]
        k4 = f(tuple(s + h * d for s, d in zip(state, k3)), goal)  # type: ignore[arg-type]
        return tuple(s + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)  # type: ignore[return-value]
                     for s, a, b, c, d in zip(state, k1, k2, k3, k4))
