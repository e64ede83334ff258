"""Extended driveline core: torsion damper, tyre slip, separate wheel and vehicle, road loads.

The plant of paper section 2, the one a controller designed on the reduced model
must survive:

* a dry clutch whose disc friction side (inertia ``disc_inertia``, rotating at
  w_f) reaches the gearbox input (w_c, inertia J_d referred to the wheel)
  through a two-stage torsion damper: stiffness ``damper_stiffness_1`` over
  ``+/- damper_angle_1``, ``damper_stiffness_2`` beyond, viscous
  ``damper_damping``. The friction side adds to J_d; the reduced model has
  neither it nor the damper;
* the drive shaft (k_s, b_s) to the driven wheels (``wheel_inertia``), a Magic
  Formula longitudinal tyre force with a relaxation-length slip state, and the
  vehicle mass with air drag, rolling resistance (front axle on the wheel,
  rear axle on the body, split by ``drive_axle_load_fraction``) and grade.

.. math::

    J_e \\dot\\omega_e &= T_e - T_c, \\qquad
    J_f \\dot\\omega_f = T_c - T_d, \\qquad
    \\frac{J_d}{i} \\dot\\omega_c = i T_d - T_s - b_s (\\omega_c/i - \\omega_w), \\\\
    T_d &= K(\\varphi) + c_d (\\omega_f - \\omega_c), \\quad \\dot\\varphi = \\omega_f - \\omega_c, \\qquad
    \\dot T_s = k_s (\\omega_c/i - \\omega_w), \\\\
    J_w \\dot\\omega_w &= T_s + b_s (\\omega_c/i - \\omega_w) - R_w F_x - R_w F_{roll,f}, \\qquad
    m \\dot v = F_x - F_{air} - F_{roll,r} - m g \\sin\\gamma, \\\\
    \\sigma_x \\dot\\kappa &= (\\omega_w R_w - v) - |v| \\kappa, \\qquad
    F_x = F_{z,f} D \\sin(C \\arctan(B\\kappa - E(B\\kappa - \\arctan B\\kappa))).

The relaxation form stays well-posed at standstill (at ``v = 0`` the slip state
integrates the contact-patch deflection). Rolling resistance is regularised as
``f_r F_z tanh(v / v_eps)`` with ``v_eps`` = :data:`ROLLING_SPEED_SCALE`, so a
vehicle at rest is not pushed backwards. Stuck (w_e = w_f) the clutch carries
``T_c = (J_f T_e + J_e T_d) / (J_e + J_f)`` and breaks away when that exceeds
the static capacity, as in the reduced model. Integration is classical RK4 on
fixed substeps; a lock, breakaway or engine stop inside a substep is located
by root finding on the RK4 step length; the substep after a switch is checked
in four pieces. The actuator states (engine torque,
clutch capacity and set point) follow their exact solution within a sample.
ECU quantities (torque limits, idle governor, stall check, actuator rate
limit) are evaluated once per sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy.optimize import brentq

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command
from clutch_ros.plant.base import (
    SLIP_NEGATIVE,
    SLIP_POSITIVE,
    STICK,
    EnergyAccount,
    ModeEvent,
    PlantSample,
    actuator_response,
    check_command,
    engine_request,
    rate_limit,
)
from clutch_ros.plant.reduced import RUNNING, STALLED, STOPPED

__all__ = ["EXTENDED_STATE_NAMES", "ROLLING_SPEED_SCALE", "ExtendedRhs", "extended_rhs", "ExtendedDriveline"]

EXTENDED_STATE_NAMES = ("w_e", "w_f", "w_c", "w_w", "v", "T_s", "phi", "kappa", "theta_e", "theta_c", "x")
"""Integrated state: engine, disc friction side, gearbox input and wheel speeds
(rad/s), vehicle speed (m/s), shaft torque (Nm), damper twist (rad), tyre slip
state, engine and gearbox-input angles (rad), vehicle position (m)."""
POWER_NAMES = ("engine", "clutch", "damping", "tyre", "road", "engine_friction")
"""Power flows integrated alongside the state (W)."""
ROLLING_SPEED_SCALE = 0.05
"""Speed scale v_eps of the regularised rolling resistance (m/s)."""

NX = len(EXTENDED_STATE_NAMES)
W_E, W_F, W_C, W_W, V, T_S, PHI, KAPPA, TH_E, TH_C, POS = range(NX)


class ExtendedRhs:
    """Right-hand side of the extended model with its constants bound.

    ``rhs(y, engine_torque, capacity, clutch, engine)`` returns the 11 state
    derivatives followed by the 6 power flows of :data:`POWER_NAMES`.
    ``engine_torque`` is the actual T_e (Nm), ``capacity`` the actuator state in
    torque units at nominal mu (Nm).
    """

    def __init__(self, p: DrivelineParams) -> None:
        self.p = p
        self.i = p.gear_ratio
        self.gain = p.clutch_mu / p.clutch_mu_nominal
        self.friction = -p.engine_friction
        normal = p.vehicle_mass * p.gravity * math.cos(p.grade)
        self.front_load = p.drive_axle_load_fraction * normal
        self.rear_load = normal - self.front_load
        self.grade_force = p.vehicle_mass * p.gravity * math.sin(p.grade)
        self.drag = 0.5 * p.air_density * p.drag_area
        self.inv_gearbox = p.gear_ratio / p.driveline_inertia  # i / J_d
        self.stuck_inertia = p.engine_inertia + p.disc_inertia

    def damper(self, phi: float) -> float:
        """Spring torque of the two-stage damper, K(phi) (Nm)."""
        p = self.p
        a = p.damper_angle_1
        if phi > a:
            return p.damper_stiffness_1 * a + p.damper_stiffness_2 * (phi - a)
        if phi < -a:
            return -p.damper_stiffness_1 * a + p.damper_stiffness_2 * (phi + a)
        return p.damper_stiffness_1 * phi

    def damper_energy(self, phi: float) -> float:
        """Elastic energy of the damper at twist ``phi`` (J)."""
        p = self.p
        a, x = p.damper_angle_1, abs(phi)
        if x <= a:
            return 0.5 * p.damper_stiffness_1 * x * x
        return 0.5 * p.damper_stiffness_1 * a * a + p.damper_stiffness_1 * a * (x - a) + \
            0.5 * p.damper_stiffness_2 * (x - a) ** 2

    def tyre_force(self, kappa: float) -> float:
        """Magic Formula longitudinal force of the driven axle at slip ``kappa`` (N)."""
        p = self.p
        bk = p.tyre_b * kappa
        return self.front_load * p.tyre_d * math.sin(p.tyre_c * math.atan(bk - p.tyre_e * (bk - math.atan(bk))))

    def engine_torque_total(self, engine_torque: float, engine: int) -> float:
        return engine_torque + (self.friction if engine != RUNNING else 0.0)

    def clutch_torque(self, y: Sequence[float], engine_torque: float, capacity: float, clutch: int,
                      engine: int) -> float:
        """Transmitted clutch torque: Coulomb torque slipping, the carried torque stuck (Nm)."""
        if clutch == SLIP_POSITIVE:
            return self.gain * capacity
        if clutch == SLIP_NEGATIVE:
            return -self.gain * capacity
        p = self.p
        T_d = self.damper(y[PHI]) + p.damper_damping * (y[W_F] - y[W_C])
        if engine == STOPPED:
            return T_d
        T_E = self.engine_torque_total(engine_torque, engine)
        return (p.disc_inertia * T_E + p.engine_inertia * T_d) / self.stuck_inertia

    def __call__(self, y: Sequence[float], engine_torque: float, capacity: float, clutch: int,
                 engine: int) -> list[float]:
        p = self.p
        i = self.i
        w_e, w_f, w_c, w_w, v, T_s, phi, kappa = y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7]
        T_E = engine_torque + (self.friction if engine != RUNNING else 0.0)
        damper_rate = w_f - w_c
        T_d = self.damper(phi) + p.damper_damping * damper_rate
        twist_rate = w_c / i - w_w
        drive = T_s + p.shaft_damping * twist_rate
        if clutch == STICK:
            if engine == STOPPED:
                dw_e = dw_f = 0.0
                T_c = T_d
            else:
                dw_e = dw_f = (T_E - T_d) / self.stuck_inertia
                T_c = (p.disc_inertia * T_E + p.engine_inertia * T_d) / self.stuck_inertia
        else:
            T_c = self.gain * capacity if clutch == SLIP_POSITIVE else -self.gain * capacity
            dw_e = 0.0 if engine == STOPPED else (T_E - T_c) / p.engine_inertia
            dw_f = (T_c - T_d) / p.disc_inertia
        dw_c = self.inv_gearbox * (i * T_d - drive)
        R = p.wheel_radius
        slip_velocity = w_w * R - v
        F_x = self.tyre_force(kappa)
        roll_front = p.rolling_resistance * self.front_load * math.tanh(w_w * R / ROLLING_SPEED_SCALE)
        roll_rear = p.rolling_resistance * self.rear_load * math.tanh(v / ROLLING_SPEED_SCALE)
        air = self.drag * v * abs(v)
        dw_w = (drive - R * F_x - R * roll_front) / p.wheel_inertia
        dv = (F_x - air - roll_rear - self.grade_force) / p.vehicle_mass
        dkappa = (slip_velocity - abs(v) * kappa) / p.tyre_relaxation_length
        w_engine = 0.0 if engine == STOPPED else w_e
        return [dw_e, dw_f, dw_c, dw_w, dv, p.shaft_stiffness * twist_rate, damper_rate, dkappa,
                w_engine, w_c, v,
                engine_torque * w_engine, T_c * (w_engine - w_f),
                p.shaft_damping * twist_rate * twist_rate + p.damper_damping * damper_rate * damper_rate,
                F_x * slip_velocity, R * roll_front * w_w + (roll_rear + air + self.grade_force) * v,
                -(T_E - engine_torque) * w_engine]


def extended_rhs(y: Sequence[float], *, engine_torque: float, capacity: float, clutch: int, engine: int,
                 p: DrivelineParams) -> list[float]:
    """State derivatives and power flows of the extended model (see :class:`ExtendedRhs`)."""
    return ExtendedRhs(p)(y, engine_torque, capacity, clutch, engine)


class ExtendedDriveline:
    """The extended plant, stepped one sample at a time (see :class:`clutch_ros.plant.driveline.Driveline`)."""

    MAX_EVENTS_PER_SUBSTEP = 8
    NEAR_PIECES = 4

    def __init__(self, params: DrivelineParams, *, substeps: int = 10) -> None:
        if substeps < 1:
            raise ValueError(f"substeps must be at least 1, got {substeps!r}")
        self.p = p = params
        self.rhs = ExtendedRhs(p)
        self.substeps = substeps
        self.dt = p.sample_time
        self.h = p.sample_time / substeps
        self.dt_ns = round(p.sample_time * 1e9)
        self._gain = p.clutch_mu / p.clutch_mu_nominal
        self._static_gain = p.static_mu / p.clutch_mu_nominal
        self.tolerance = 1e-10 * (1.0 + p.clutch_torque_max)
        # RK4 stage times of a regular substep grid (sample-relative) and the actuator decays there
        self._stage_times = [0.5 * m * self.h for m in range(2 * substeps + 1)]
        self._decay_engine = [math.exp(-t / p.engine_tau) for t in self._stage_times]
        self._decay_actuator = [math.exp(-t / p.clutch_actuator_tau) for t in self._stage_times]
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self, engine_speed: float | None = None, vehicle_speed: float | None = None) -> PlantSample:
        p = self.p
        w_e = p.initial_engine_speed if engine_speed is None else float(engine_speed)
        v = p.initial_vehicle_speed if vehicle_speed is None else float(vehicle_speed)
        if not (math.isfinite(w_e) and w_e >= 0.0):
            raise ValueError(f"engine_speed must be finite and >= 0, got {engine_speed!r}")
        if not math.isfinite(v):
            raise ValueError(f"vehicle_speed must be finite, got {vehicle_speed!r}")
        w_w = v / p.wheel_radius
        w_c = p.gear_ratio * w_w
        self.y = [w_e, w_c, w_c, w_w, v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.T_e = self.cap = self.demand = 0.0
        self.k = 0
        self.target = self.rate = 0.0
        self.events: list[ModeEvent] = []
        self.switches = 0
        self.stalled = w_e < p.stall_speed
        self.engine = RUNNING if not self.stalled else (STALLED if w_e > 0.0 else STOPPED)
        sigma = (w_e if self.engine != STOPPED else 0.0) - w_c
        if abs(sigma) <= 1e-12 * max(1.0, w_e):
            sigma = 0.0
        self.clutch = SLIP_POSITIVE if sigma > 0.0 else SLIP_NEGATIVE if sigma < 0.0 else STICK
        if self.clutch == STICK:
            self.y[W_F] = self.y[W_E] = w_c if self.engine != STOPPED else 0.0
            torque = self._stuck_torque(self.y, self.T_e)
            if abs(torque) > self._static_gain * self.cap + self.tolerance:
                self.clutch = SLIP_POSITIVE if torque > 0.0 else SLIP_NEGATIVE
        self._near = True
        self._work = [0.0] * 6
        self._energy0 = self._stored(self.y)
        self._sample = self._make_sample()
        return self._sample

    @property
    def stamp_ns(self) -> int:
        return self.k * self.dt_ns

    def sample(self) -> PlantSample:
        return self._sample

    def _stored(self, y: Sequence[float]) -> tuple[float, float]:
        p = self.p
        kinetic = 0.5 * (p.engine_inertia * y[W_E] ** 2 + p.disc_inertia * y[W_F] ** 2
                         + p.driveline_inertia / p.gear_ratio**2 * y[W_C] ** 2 + p.wheel_inertia * y[W_W] ** 2
                         + p.vehicle_mass * y[V] ** 2)
        return kinetic, 0.5 * y[T_S] ** 2 / p.shaft_stiffness + self.rhs.damper_energy(y[PHI])

    def energy(self) -> EnergyAccount:
        kinetic, spring = self._stored(self.y)
        e, c, d, t, r, f = self._work
        return EnergyAccount.close(engine_work=e, clutch_dissipation=c, kinetic=kinetic - self._energy0[0],
                                   spring=spring - self._energy0[1], damping_loss=d, tyre_loss=t,
                                   road_loss=r, engine_friction_loss=f)

    def _stuck_torque(self, y: Sequence[float], engine_torque: float) -> float:
        return self.rhs.clutch_torque(y, engine_torque, 0.0, STICK, self.engine)

    def _make_sample(self) -> PlantSample:
        p, y = self.p, self.y
        d = self.rhs(y, self.T_e, self.cap, self.clutch, self.engine)
        wheel_angle = y[TH_C] / p.gear_ratio - y[T_S] / p.shaft_stiffness
        return PlantSample(
            stamp_ns=self.k * self.dt_ns, engine_speed=y[W_E], clutch_speed=y[W_C], wheel_speed=y[W_W],
            engine_angle=y[TH_E], clutch_angle=y[TH_C], wheel_angle=wheel_angle, engine_torque=self.T_e,
            clutch_torque=self.rhs.clutch_torque(y, self.T_e, self.cap, self.clutch, self.engine),
            shaft_torque=y[T_S], clutch_capacity=self._gain * self.cap, clutch_demand=self.demand,
            vehicle_speed=y[V], vehicle_accel=d[V], locked=self.clutch == STICK, stalled=self.stalled,
            damper_twist=y[PHI], disc_speed=y[W_F], tyre_slip=y[KAPPA], vehicle_position=y[POS])

    # -- stepping --------------------------------------------------------------------------
    def step(self, command: Command) -> PlantSample:
        """Hold ``command`` for one sample and advance ``sample_time`` in RK4 substeps."""
        p = self.p
        clutch_cmd, engine_cmd = check_command(command)
        goal = min(max(clutch_cmd, 0.0), p.clutch_torque_max)
        next_demand = rate_limit(self.demand, goal, p.clutch_rate_max * self.dt)
        self.rate = (next_demand - self.demand) / self.dt
        if not self.stalled and self.y[W_E] < p.stall_speed:
            self._stall()
        self.target = 0.0 if self.stalled else engine_request(p, engine_cmd, self.y[W_E])
        start = (self.T_e, self.cap, self.demand)
        self._stage_actuators(start)
        h = self.h
        for j in range(self.substeps):
            self._substep(j * h, h, start, j)
        self.T_e, self.cap, _ = self._actuators(start, self.dt)
        self.demand = next_demand
        self.k += 1
        self._sample = self._make_sample()
        return self._sample

    def _stall(self) -> None:
        self.stalled = True
        self._near = True
        self.T_e = 0.0
        self.events.append(ModeEvent(self.k * self.dt, "stall",
                                     self.rhs.clutch_torque(self.y, 0.0, self.cap, self.clutch, self.engine),
                                     self._gain * self.cap))
        self.engine = STALLED if self.y[W_E] > 0.0 else STOPPED
        if self.engine == STOPPED:
            self.y[W_E] = 0.0

    def _actuators(self, start: tuple[float, float, float], elapsed: float) -> tuple[float, float, float]:
        T_e, cap, demand = start
        return actuator_response(self.p, engine_torque=T_e, engine_target=self.target, capacity=cap,
                                 demand=demand, demand_rate=self.rate, elapsed=elapsed)

    def _stage_actuators(self, start: tuple[float, float, float]) -> None:
        """Engine torque and capacity at the stage times of the regular substeps of this sample."""
        T_e, cap, demand = start
        u, rate, tau_a = self.target, self.rate, self.p.clutch_actuator_tau
        self._stage_torque = [u + (T_e - u) * q for q in self._decay_engine]
        offset = cap - demand + rate * tau_a
        self._stage_capacity = [demand + rate * (t - tau_a) + offset * q
                                for t, q in zip(self._stage_times, self._decay_actuator)]

    def _rk4(self, y: list[float], t: float, span: float, start: tuple[float, float, float],
             stage: int | None = None) -> tuple[list[float], list[float]]:
        """One RK4 step of length ``span`` from sample-relative time ``t``; returns (state, work increments).

        ``stage`` is the index of a regular substep, whose actuator values are precomputed.
        """
        rhs, clutch, engine = self.rhs, self.clutch, self.engine
        if stage is None:
            Te0, c0, _ = self._actuators(start, t)
            Te1, c1, _ = self._actuators(start, t + 0.5 * span)
            Te2, c2, _ = self._actuators(start, t + span)
        else:
            m = 2 * stage
            Te0, Te1, Te2 = self._stage_torque[m:m + 3]
            c0, c1, c2 = self._stage_capacity[m:m + 3]
        half = 0.5 * span
        k1 = rhs(y, Te0, c0, clutch, engine)
        k2 = rhs([a + half * b for a, b in zip(y, k1)], Te1, c1, clutch, engine)
        k3 = rhs([a + half * b for a, b in zip(y, k2)], Te1, c1, clutch, engine)
        k4 = rhs([a + span * b for a, b in zip(y, k3)], Te2, c2, clutch, engine)
        w = span / 6.0
        incr = [w * (a + 2.0 * (b + c) + d) for a, b, c, d in zip(k1, k2, k3, k4)]
        return [a + b for a, b in zip(y, incr[:NX])], incr[NX:]

    def _guards(self, y: Sequence[float], t: float, start: tuple[float, float, float]) -> list[float]:
        """Guard values of the current mode at ``y`` (positive while the mode holds)."""
        if self.clutch == STICK:
            T_e, cap, _ = self._actuators(start, t)
            torque = self._stuck_torque(y, T_e)
            margin = self._static_gain * cap + self.tolerance
            guards = [margin - torque, margin + torque]
        else:
            s = 1.0 if self.clutch == SLIP_POSITIVE else -1.0
            guards = [s * ((y[W_E] if self.engine != STOPPED else 0.0) - y[W_F])]
        if self.engine == STALLED:
            guards.append(y[W_E])
        return guards

    def _substep(self, t: float, span: float, start: tuple[float, float, float], stage: int) -> None:
        """One substep; after a switch, in :attr:`NEAR_PIECES` checked pieces (a guard that has just
        become active may cross and return within a substep)."""
        if self._near:
            piece = span / self.NEAR_PIECES
            events = sum(self._advance(t + q * piece, piece, start, None) for q in range(self.NEAR_PIECES))
        else:
            events = self._advance(t, span, start, stage)
        self._near = events > 0

    def _advance(self, t: float, span: float, start: tuple[float, float, float], stage: int | None) -> int:
        """RK4 over ``span`` with located switches; returns the number of switches."""
        y = self.y
        events = 0
        regular: int | None = stage
        while span > 0.0:
            y1, work = self._rk4(y, t, span, start, regular)
            regular = None
            guards = self._guards(y1, t + span, start)
            tripped = [n for n, g in enumerate(guards) if (g <= 0.0 if self.clutch != STICK or n >= 2 else g < 0.0)]
            if not tripped or events >= self.MAX_EVENTS_PER_SUBSTEP:
                self._add_work(work)
                self.y = y1
                return events
            tau, which = self._locate(y, t, span, start, tripped)
            if tau > 0.0:
                y, work = self._rk4(y, t, tau, start)
                self._add_work(work)
            events += 1
            y = self._switch(y, which, t + tau, start)
            t += tau
            span -= tau
        self.y = y
        return events

    def _add_work(self, work: Sequence[float]) -> None:
        acc = self._work
        for k in range(6):
            acc[k] += work[k]

    def _locate(self, y: list[float], t: float, span: float, start: tuple[float, float, float],
                tripped: list[int]) -> tuple[float, int]:
        """Earliest guard crossing within ``span``: root of the guard over the RK4 step length."""
        best, which = span, tripped[0]
        for n in tripped:
            def g(tau: float, n: int = n) -> float:
                return self._guards(self._rk4(y, t, tau, start)[0], t + tau, start)[n] if tau > 0.0 else \
                    self._guards(y, t, start)[n]
            lo = 0.0
            if g(0.0) <= 0.0:
                # a guard that has just become active: judge it by where it goes
                lo = span / 64
                if g(lo) <= 0.0:
                    return 0.0, n
            grid = 4
            for m in range(1, grid + 1):
                hi = span * m / grid
                if hi <= lo:
                    continue
                g_hi = g(hi)
                if g_hi <= 0.0:
                    tau = brentq(g, lo, hi, xtol=1e-13, rtol=1e-12)
                    if tau < best:
                        best, which = tau, n
                    break
                lo = hi
        return best, which

    def _switch(self, y: list[float], which: int, t: float, start: tuple[float, float, float]) -> list[float]:
        self.switches += 1
        y = list(y)
        T_e, cap, _ = self._actuators(start, t)
        time = self.k * self.dt + t
        if self.engine == STALLED and which == (2 if self.clutch == STICK else 1):
            self.engine = STOPPED
            y[W_E] = 0.0
            if self.clutch == STICK:
                y[W_F] = 0.0
            torque = self.rhs.clutch_torque(y, T_e, cap, self.clutch, self.engine)
            self.events.append(ModeEvent(time, "engine_stop", torque, self._gain * cap))
            if self.clutch == STICK and abs(self._stuck_torque(y, T_e)) > self._static_gain * cap + self.tolerance:
                self.clutch = SLIP_POSITIVE if self._stuck_torque(y, T_e) > 0.0 else SLIP_NEGATIVE
            return y
        if self.clutch == STICK:
            torque = self._stuck_torque(y, T_e)
            self.clutch = SLIP_POSITIVE if which == 0 else SLIP_NEGATIVE
            self.events.append(ModeEvent(time, "breakaway", torque, self._static_gain * cap))
            return y
        y[W_F] = 0.0 if self.engine == STOPPED else y[W_E]
        old = self.clutch
        self.clutch = STICK
        torque = self._stuck_torque(y, T_e)
        if abs(torque) <= self._static_gain * cap + self.tolerance:
            self.events.append(ModeEvent(time, "lock", torque, self._static_gain * cap))
            return y
        new = SLIP_POSITIVE if torque > 0.0 else SLIP_NEGATIVE
        if new == old:
            self.events.append(ModeEvent(time, "lock", torque, self._static_gain * cap))
            return y
        self.clutch = new
        self.events.append(ModeEvent(time, "reversal", torque, self._static_gain * cap))
        return y
