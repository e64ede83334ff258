"""Pieces shared by the reduced and the extended driveline cores.

The plant samples and energy accounts both cores return, the mode codes, and
the two electronic control units both cores apply once per sample: the clutch
actuator servo (torque-to-force map at the nominal friction coefficient, rate
limit, lag) and the engine controller (torque limits, idle governor, stall).
"""

from __future__ import annotations

import bisect
import dataclasses
import math

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, Measurement

__all__ = [
    "SLIP_POSITIVE", "SLIP_NEGATIVE", "STICK", "CLUTCH_STATES",
    "PlantSample", "EnergyAccount", "ModeEvent", "CommandError",
    "check_command", "rate_limit", "TorqueLimit", "engine_request", "actuator_response",
]

# Clutch states: the sign of the slip w_e - w_c while slipping, or stuck.
SLIP_POSITIVE, SLIP_NEGATIVE, STICK = 0, 1, 2
CLUTCH_STATES = ("slip+", "slip-", "stick")


class CommandError(ValueError):
    """A command to the plant is not finite (names the offending field)."""

    def __init__(self, name: str, value: float) -> None:
        super().__init__(f"command field '{name}' must be finite, got {value!r}")
        self.name = name
        self.value = value


@dataclasses.dataclass(frozen=True, slots=True)
class PlantSample:
    """The driveline at one sample time (SI units).

    Speeds in rad/s: ``engine_speed`` w_e, ``clutch_speed`` w_c (gearbox input),
    ``wheel_speed`` (the lumped wheel and vehicle w_v in the reduced model, the
    driven wheel in the extended one). Angles in rad. Torques in Nm:
    ``engine_torque`` the actual engine torque T_e, ``clutch_torque`` the
    transmitted T_c, ``shaft_torque`` T_s, ``clutch_capacity`` the slip torque
    F_n mu R_a with the true mu, ``clutch_demand`` the actuator set point after
    the rate limit (at nominal mu). ``vehicle_speed`` in m/s and
    ``vehicle_accel`` in m/s^2. ``locked`` is true while the friction interface
    sticks, ``stalled`` once the engine has stalled (latched).
    ``damper_twist`` (rad), ``disc_speed`` (rad/s, friction side of the disc)
    and ``tyre_slip`` exist in the extended model and are zero (disc speed
    equal to the clutch speed) in the reduced one.
    """

    stamp_ns: int
    engine_speed: float
    clutch_speed: float
    wheel_speed: float
    engine_angle: float
    clutch_angle: float
    wheel_angle: float
    engine_torque: float
    clutch_torque: float
    shaft_torque: float
    clutch_capacity: float
    clutch_demand: float
    vehicle_speed: float
    vehicle_accel: float
    locked: bool
    stalled: bool
    damper_twist: float = 0.0
    disc_speed: float = 0.0
    tyre_slip: float = 0.0
    vehicle_position: float = 0.0

    @property
    def time(self) -> float:
        """Sample time in seconds."""
        return self.stamp_ns * 1e-9

    @property
    def slip_speed(self) -> float:
        """w_e - w_c in rad/s."""
        return self.engine_speed - self.clutch_speed

    def measurement(self) -> Measurement:
        """The ``/driveline/joint_states`` content of this sample."""
        return Measurement(stamp_ns=self.stamp_ns, engine_speed=self.engine_speed,
                           clutch_speed=self.clutch_speed, wheel_speed=self.wheel_speed,
                           engine_torque=self.engine_torque, clutch_torque=self.clutch_torque,
                           shaft_torque=self.shaft_torque)


@dataclasses.dataclass(frozen=True, slots=True)
class EnergyAccount:
    """Cumulative energy flows since the last reset, in J.

    .. math::

        W_e = E_c + \\Delta E_{kin} + \\Delta E_{spring} + E_{damp} + E_{tyre} + E_{road} + E_{fric} + r

    ``engine_work`` is the integral of T_e w_e, ``clutch_dissipation`` of
    T_c (w_e - w_c), ``kinetic`` and ``spring`` are the changes of the kinetic
    energy and of the elastic energy (shaft, damper) since the reset,
    ``damping_loss`` the viscous losses of shaft and damper, ``tyre_loss`` the
    integral of F_x (w_w R_w - v), ``road_loss`` the work against rolling
    resistance, air drag and grade (negative when rolling down a slope),
    ``engine_friction_loss`` the work of the friction of a stalled engine, and
    ``residual`` what is left over: zero up to the integration error.
    """

    engine_work: float
    clutch_dissipation: float
    kinetic: float
    spring: float
    damping_loss: float
    tyre_loss: float
    road_loss: float
    engine_friction_loss: float
    residual: float

    @classmethod
    def close(cls, *, engine_work: float, clutch_dissipation: float, kinetic: float, spring: float,
              damping_loss: float, tyre_loss: float, road_loss: float,
              engine_friction_loss: float) -> EnergyAccount:
        """Build an account whose ``residual`` closes the balance."""
        residual = (engine_work - clutch_dissipation - kinetic - spring - damping_loss - tyre_loss
                    - road_loss - engine_friction_loss)
        return cls(engine_work, clutch_dissipation, kinetic, spring, damping_loss, tyre_loss, road_loss,
                   engine_friction_loss, residual)


@dataclasses.dataclass(frozen=True, slots=True)
class ModeEvent:
    """A switch of the friction interface or of the engine, located in time.

    ``time`` in s (between samples when the event falls inside a step);
    ``kind`` is ``'lock'``, ``'breakaway'``, ``'reversal'``, ``'stall'`` or
    ``'engine_stop'``; ``clutch_torque`` the transmitted (or, at breakaway,
    demanded stuck) torque and ``capacity`` the static or slip capacity at that
    instant, in Nm.
    """

    time: float
    kind: str
    clutch_torque: float
    capacity: float


def check_command(command: Command) -> tuple[float, float]:
    """Return the finite ``(clutch_torque, engine_torque)`` of ``command``.

    Raises
    ------
    CommandError
        When either field is NaN or infinite.
    """
    clutch, engine = command.clutch_torque, command.engine_torque
    if not math.isfinite(clutch):
        raise CommandError("clutch_torque", clutch)
    if not math.isfinite(engine):
        raise CommandError("engine_torque", engine)
    return float(clutch), float(engine)


def rate_limit(previous: float, target: float, step: float) -> float:
    """Move ``previous`` towards ``target`` by at most ``step``."""
    if target > previous + step:
        return previous + step
    if target < previous - step:
        return previous - step
    return target


class TorqueLimit:
    """The full-load curve ``p.engine_torque_limit`` with its breakpoints precomputed (Nm of rad/s).

    Piecewise linear between ``engine_curve_speed`` points, flat outside, as
    :meth:`DrivelineParams.engine_torque_limit`; bisection instead of a scan.
    """

    __slots__ = ("speeds", "torques")

    def __init__(self, p: DrivelineParams) -> None:
        self.speeds = list(p.engine_curve_speed)
        self.torques = [p.engine_torque_max * f for f in p.engine_curve_factor]

    def __call__(self, engine_speed: float) -> float:
        xs, ys = self.speeds, self.torques
        k = bisect.bisect_left(xs, engine_speed)
        if k == 0:
            return ys[0]
        if k == len(xs):
            return ys[-1]
        w = (engine_speed - xs[k - 1]) / (xs[k] - xs[k - 1])
        return ys[k - 1] + w * (ys[k] - ys[k - 1])


def engine_request(p: DrivelineParams, request: float, engine_speed: float, *,
                   limit: TorqueLimit | None = None) -> float:
    """Torque request the engine controller passes on to the engine (Nm).

    .. math::

        \\hat T_e = \\mathrm{clip}\\big(T_{req} + k_{idle} \\max(0, \\omega_{idle} - \\omega_e),
                    \\; T_{e,min}, \\; T_{e,max}(\\omega_e)\\big)

    The idle governor adds its proportional term below idle speed, and the sum
    stays within the full-load curve. Evaluated once per sample, as an ECU
    running at the sample rate does. ``limit`` is a precomputed
    :class:`TorqueLimit` of ``p`` (faster, same values).
    """
    if engine_speed < p.idle_speed:
        request += p.idle_gain * (p.idle_speed - engine_speed)
    upper = p.engine_torque_limit(engine_speed) if limit is None else limit(engine_speed)
    if request > upper:
        return upper
    if request < p.engine_torque_min:
        return p.engine_torque_min
    return request


def actuator_response(p: DrivelineParams, *, engine_torque: float, engine_target: float,
                      capacity: float, demand: float, demand_rate: float,
                      elapsed: float) -> tuple[float, float, float]:
    """Engine torque, actuator capacity and set point after ``elapsed`` seconds.

    The engine torque follows its held request through the lag ``tau``; the
    set point ``d`` ramps at ``demand_rate`` (Nm/s) and the actuator capacity
    ``c`` (torque units at nominal mu) follows it through the lag ``tau_a``:

    .. math::

        T_e(t) = \\hat T_e + (T_{e,0} - \\hat T_e) e^{-t/\\tau}, \\qquad
        d(t) = d_0 + \\dot d t, \\qquad
        c(t) = d_0 + \\dot d (t - \\tau_a) + (c_0 - d_0 + \\dot d \\tau_a) e^{-t/\\tau_a}.
    """
    decay_e = math.exp(-elapsed / p.engine_tau)
    tau_a = p.clutch_actuator_tau
    decay_a = math.exp(-elapsed / tau_a)
    torque = engine_target + (engine_torque - engine_target) * decay_e
    set_point = demand + demand_rate * elapsed
    cap = demand + demand_rate * (elapsed - tau_a) + (capacity - demand + demand_rate * tau_a) * decay_a
    return torque, cap, set_point
