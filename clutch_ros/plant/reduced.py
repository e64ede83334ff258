"""Reduced driveline core: exact per-mode discretization with located mode switches.

The reduced model of the paper (section 3.2, docs/plant.md) with the clutch
actuator, the engine torque lag and a constant wheel load from the road grade,
``T_load = m g sin(grade) R_w``. Rolling resistance and air drag, small at
launch speeds (the paper neglects them here), are left to the extended model. Within one
sample the inputs are held, and in each mode (slip with either sign, stick;
engine running, stalled or stopped) the model is linear, so one substep is an
exact matrix-exponential map. A switch (lock, breakaway, engine stop) inside a
substep is located by root finding on the exact solution, written as its
Taylor polynomial in time, and the rest of the substep is integrated in the
new mode.

Guards are checked at the end of each substep (2.5 ms by default) and, for
the substep after a switch, on a fine grid of the exact solution; a guard that
crosses and returns within one substep far from any switch is not seen.

State ``x`` (9 entries, see :data:`STATE_NAMES`) and held inputs ``u``
(4 entries, :data:`INPUT_NAMES`); :func:`reduced_rhs` gives ``x' = f(x, u)`` for
a mode.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm, matrix_balance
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
    TorqueLimit,
    check_command,
    engine_request,
    rate_limit,
)

__all__ = [
    "STATE_NAMES", "INPUT_NAMES", "RUNNING", "STALLED", "STOPPED",
    "reduced_mechanics", "stuck_clutch_torque", "reduced_rhs", "taylor_order", "taylor_terms",
    "ReducedDriveline",
]

Vector = Sequence[float] | NDArray[np.float64]
"""A state or input vector: a sequence of floats or a float array."""

STATE_NAMES = ("w_e", "w_c", "w_v", "T_s", "theta_e", "theta_c", "T_e", "capacity", "demand")
"""Reduced state: speeds (rad/s), shaft torque (Nm), angles (rad), engine
torque (Nm), actuator capacity and set point (Nm at nominal mu)."""
INPUT_NAMES = ("engine_target", "demand_rate", "load_torque", "engine_friction")
"""Held inputs: engine torque target (Nm), set-point rate (Nm/s), load torque
at the wheel (Nm), external torque on a stalled engine (Nm, <= 0)."""

W_E, W_C, W_V, T_S, TH_E, TH_C, T_E, CAP, DEM = range(9)
U_E, RATE, LOAD, FRIC = range(9, 13)
NZ = 13

# Engine states.
RUNNING, STALLED, STOPPED = 0, 1, 2


def reduced_mechanics(w_e: float, w_c: float, w_v: float, T_s: float, *, clutch_torque: float,
                      engine_torque: float, load_torque: float, stuck: bool, engine_stopped: bool,
                      p: DrivelineParams) -> tuple[float, float, float, float]:
    """Accelerations and shaft-torque rate of the reduced model.

    .. math::

        J_e \\dot\\omega_e &= T_e - T_c \\quad \\text{(slip)}, \\\\
        \\frac{J_d}{i} \\dot\\omega_c &= i T_c - T_s - b_s (\\omega_c/i - \\omega_v) \\quad \\text{(slip)}, \\\\
        \\frac{J_{tot}}{i} \\dot\\omega_e &= i T_e - T_s - b_s (\\omega_c/i - \\omega_v),
            \\;\\dot\\omega_c = \\dot\\omega_e \\quad \\text{(stick)}, \\\\
        J_v \\dot\\omega_v &= T_s + b_s (\\omega_c/i - \\omega_v) - T_{load}, \\qquad
        \\dot T_s = k_s (\\omega_c/i - \\omega_v).

    ``clutch_torque`` T_c is used in slip only; ``engine_torque`` is the total
    torque on the crankshaft (Nm). A stopped engine (``engine_stopped``) does
    not turn; stuck to it, the gearbox input does not turn either.

    Returns
    -------
    tuple
        ``(dw_e, dw_c, dw_v, dT_s)`` in rad/s^2 and Nm/s.
    """
    i = p.gear_ratio
    twist_rate = w_c / i - w_v
    drive = T_s + p.shaft_damping * twist_rate
    if engine_stopped:
        dw_e = 0.0
        dw_c = 0.0 if stuck else (i / p.driveline_inertia) * (i * clutch_torque - drive)
    elif stuck:
        dw_e = dw_c = (i / p.locked_inertia) * (i * engine_torque - drive)
    else:
        dw_e = (engine_torque - clutch_torque) / p.engine_inertia
        dw_c = (i / p.driveline_inertia) * (i * clutch_torque - drive)
    dw_v = (drive - load_torque) / p.vehicle_inertia
    return dw_e, dw_c, dw_v, p.shaft_stiffness * twist_rate


def stuck_clutch_torque(w_c: float, w_v: float, T_s: float, *, engine_torque: float, engine_stopped: bool,
                        p: DrivelineParams) -> float:
    """Torque a stuck clutch carries (paper eq 16), in Nm.

    .. math::

        T_c = \\frac{J_d T_e + i J_e (T_s + b_s (\\omega_c/i - \\omega_v))}{i^2 J_e + J_d}

    With the engine stopped the clutch holds the gearbox input at rest and
    carries ``(T_s + b_s (w_c/i - w_v)) / i``.
    """
    i = p.gear_ratio
    drive = T_s + p.shaft_damping * (w_c / i - w_v)
    if engine_stopped:
        return drive / i
    return (p.driveline_inertia * engine_torque + i * p.engine_inertia * drive) / p.locked_inertia


def _slip_sign(clutch: int) -> float:
    return 1.0 if clutch == SLIP_POSITIVE else -1.0


def reduced_rhs(x: Vector, u: Vector, *, clutch: int, engine: int,
                p: DrivelineParams) -> list[float]:
    """Right-hand side ``x' = f(x, u)`` of the reduced plant in one mode.

    ``clutch`` is ``SLIP_POSITIVE``, ``SLIP_NEGATIVE`` or ``STICK``; ``engine``
    is ``RUNNING``, ``STALLED`` (engine torque replaced by the friction input)
    or ``STOPPED``. In slip the transmitted torque is the Coulomb torque with
    the true friction coefficient,

    .. math::

        T_c = F_n \\mu R_a \\,\\mathrm{sign}(\\omega_e - \\omega_c), \\qquad
        F_n = \\frac{c}{\\mu_{nom} R_a},

    and the actuators follow ``T_e' = (T_hat - T_e)/tau``,
    ``c' = (d - c)/tau_a``, ``d' = d_rate``. Within a mode ``f`` is linear in
    ``(x, u)``.
    """
    w_e, w_c, w_v, T_s, _, _, T_e, cap, dem = x
    target, rate, load, friction = u
    stuck = clutch == STICK
    slip_torque = 0.0 if stuck else _slip_sign(clutch) * cap * p.clutch_mu / p.clutch_mu_nominal
    dw_e, dw_c, dw_v, dT_s = reduced_mechanics(
        w_e, w_c, w_v, T_s, clutch_torque=slip_torque, engine_torque=T_e + friction, load_torque=load,
        stuck=stuck, engine_stopped=engine == STOPPED, p=p)
    return [dw_e, dw_c, dw_v, dT_s, w_e, w_c,
            (target - T_e) / p.engine_tau, (dem - cap) / p.clutch_actuator_tau, rate]


def _continuous_matrix(p: DrivelineParams, clutch: int, engine: int) -> NDArray[np.float64]:
    """The mode's matrix ``M`` of ``z' = M z``, ``z = [x; u]``, by probing :func:`reduced_rhs`.

    ``reduced_rhs`` is linear in ``z`` within a mode, so its value at each unit
    vector is one exact column.
    """
    M = np.zeros((NZ, NZ))
    for j in range(NZ):
        z = np.zeros(NZ)
        z[j] = 1.0
        M[:9, j] = reduced_rhs(z[:9], z[9:], clutch=clutch, engine=engine, p=p)
    return M


def taylor_order(M: NDArray[np.float64], h: float) -> int:
    """Terms needed for the Taylor series of ``exp(M t) z``, ``t <= h``, to reach 1e-17."""
    B = matrix_balance(M, permute=False)[0]
    return taylor_terms(float(np.linalg.norm(B, 2)) * h)


def taylor_terms(x: float) -> int:
    """Terms of the exponential series for a (balanced) matrix norm times step of ``x``: see :func:`taylor_order`."""
    term, k = 1.0, 0
    while term > 1e-17 or k < 8:
        k += 1
        term *= x / k
    return k + 4


class _Mode:
    """Precomputed data of one (clutch, engine) mode."""

    __slots__ = ("clutch", "engine", "M", "E", "order", "rows", "events", "friction", "sign", "carried")

    def __init__(self, p: DrivelineParams, clutch: int, engine: int, h: float, load: float) -> None:
        self.clutch, self.engine = clutch, engine
        self.M = _continuous_matrix(p, clutch, engine)
        self.order = taylor_order(self.M, h)
        E = self.E = expm(self.M * h)
        friction = -p.engine_friction if engine != RUNNING else 0.0
        cols = (W_E, W_C, W_V, T_S, T_E, CAP, DEM, U_E, RATE)
        rows: list[float] = []
        for r in (W_E, W_C, W_V, T_S, TH_E, TH_C):
            rows.extend(float(E[r, c]) for c in cols)
            rows.append(float(E[r, LOAD] * load + E[r, FRIC] * friction))
        self.rows = tuple(rows)
        self.events = _event_vectors(p, clutch, engine)
        self.friction = friction
        self.sign = 0.0 if clutch == STICK else _slip_sign(clutch)
        self.carried = _stuck_coefficients(p, engine == STOPPED)


def _stuck_coefficients(p: DrivelineParams, stopped: bool) -> tuple[float, float, float, float]:
    """Carried torque ``T_c = k0 (T_e + T_f) + k1 T_s + k2 w_c + k3 w_v`` (paper eq 16, or the stopped engine)."""
    i, b = p.gear_ratio, p.shaft_damping
    if stopped:
        return 0.0, 1.0 / i, b / i**2, -b / i
    Jt = p.locked_inertia
    return (p.driveline_inertia / Jt, i * p.engine_inertia / Jt, p.engine_inertia * b / Jt,
            -i * p.engine_inertia * b / Jt)


def _event_vectors(p: DrivelineParams, clutch: int, engine: int) -> tuple[NDArray[np.float64], ...]:
    """Linear guard functions ``g(z) = a . z``, positive while the mode holds."""
    i = p.gear_ratio
    stopped = engine == STOPPED
    guards = []
    if clutch == STICK:
        # static capacity mu_0/mu_nom c minus or plus the carried torque
        a_cap = np.zeros(NZ)
        a_cap[CAP] = p.static_mu / p.clutch_mu_nominal
        a_t = np.zeros(NZ)
        if stopped:
            a_t[T_S], a_t[W_C], a_t[W_V] = 1.0 / i, p.shaft_damping / i**2, -p.shaft_damping / i
        else:
            Jt = p.locked_inertia
            a_t[T_E] = a_t[FRIC] = p.driveline_inertia / Jt
            a_t[T_S] = i * p.engine_inertia / Jt
            a_t[W_C] = p.engine_inertia * p.shaft_damping / Jt
            a_t[W_V] = -i * p.engine_inertia * p.shaft_damping / Jt
        guards += [a_cap - a_t, a_cap + a_t]
    else:
        s = _slip_sign(clutch)
        a = np.zeros(NZ)
        a[W_C] = -s
        if not stopped:
            a[W_E] = s
        guards.append(a)
    if engine == STALLED:
        a = np.zeros(NZ)
        a[W_E] = 1.0
        guards.append(a)
    return tuple(guards)


def _horner(c: Sequence[float], t: float) -> float:
    value = 0.0
    for ck in reversed(c):
        value = value * t + ck
    return value


def _first_crossing(coeffs: NDArray[np.float64], duration: float, *, offset: float = 0.0,
                    grid: int = 16) -> float | None:
    """Earliest ``t`` in ``[0, duration]`` where ``offset + sum c_k t^k`` falls to zero.

    The polynomial is non-negative at ``t = 0``. A zero at ``t = 0`` itself is
    divided out, so that a guard that has just become active is judged by the
    direction it moves in. Returns ``None`` when it stays positive.
    """
    c = [float(v) for v in coeffs]
    c[0] += offset
    scale = max(abs(ck) * duration**k for k, ck in enumerate(c)) or 1.0
    if c[0] <= 1e-13 * scale:
        if c[0] < -1e-13 * scale:
            return 0.0
        c = c[1:]  # g(t) = t q(t): the sign of q decides
        if c[0] <= 0.0 and abs(c[0]) * duration > 1e-13 * scale:
            return 0.0
    previous = 0.0
    for n in range(1, grid + 1):
        t = duration * n / grid
        if _horner(c, t) <= 0.0:
            if _horner(c, previous) <= 0.0:
                return previous
            return float(brentq(lambda s: _horner(c, s), previous, t, xtol=1e-15, rtol=4 * np.finfo(float).eps))
        previous = t
    return None


class ReducedDriveline:
    """The reduced plant, stepped one sample at a time (see :class:`clutch_ros.plant.driveline.Driveline`).

    Exact per-mode discretization over ``substeps`` substeps per sample; the
    substeps exist only to detect mode switches, located exactly inside them.
    ECU quantities (torque limits, idle governor, stall check, actuator rate
    limit) are evaluated once per sample.
    """

    MAX_EVENTS_PER_SUBSTEP = 8

    def __init__(self, params: DrivelineParams, *, substeps: int = 4) -> None:
        if substeps < 1:
            raise ValueError(f"substeps must be at least 1, got {substeps!r}")
        self.p = p = params
        self.substeps = substeps
        self.dt = p.sample_time
        self.h = p.sample_time / substeps
        self.dt_ns = round(p.sample_time * 1e9)
        self.load = p.vehicle_mass * p.gravity * math.sin(p.grade) * p.wheel_radius
        self.modes = {(c, e): _Mode(p, c, e, self.h, self.load)
                      for c in (SLIP_POSITIVE, SLIP_NEGATIVE, STICK) for e in (RUNNING, STALLED, STOPPED)}
        # Mode-independent actuator maps over one substep.
        E = expm(self.modes[(STICK, RUNNING)].M * self.h)
        self._act = (float(E[T_E, T_E]), float(E[T_E, U_E]), float(E[CAP, CAP]), float(E[CAP, DEM]),
                     float(E[CAP, RATE]), float(E[DEM, RATE]))
        self._limit = TorqueLimit(p)
        self._gain = p.clutch_mu / p.clutch_mu_nominal
        self._static_gain = p.static_mu / p.clutch_mu_nominal
        # a stuck clutch breaks away when the carried torque exceeds the static
        # capacity by more than rounding (Nm)
        self.tolerance = 1e-10 * (1.0 + p.clutch_torque_max)
        # guard clearances below which the next substep is integrated with event
        # location even if its end state is clear (a guard that just became active
        # may cross and return within one substep): Nm and rad/s
        self.near_torque = 1e-6 * (1.0 + p.clutch_torque_max)
        self.near_speed = 1e-6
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
        w_v = v / p.wheel_radius
        self.x = [w_e, p.gear_ratio * w_v, w_v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.k = 0
        self.target = 0.0
        self.rate = 0.0
        self.events: list[ModeEvent] = []
        self.switches = 0
        self.stalled = w_e < p.stall_speed
        self.engine = RUNNING if not self.stalled else (STALLED if w_e > 0.0 else STOPPED)
        sigma = w_e - self.x[W_C]
        if self.engine == STOPPED:
            sigma = -self.x[W_C]
        if abs(sigma) <= 1e-12 * max(1.0, w_e):
            sigma = 0.0  # rounding of w_c = i v / R_w: the clutch starts stuck
        self.clutch = SLIP_POSITIVE if sigma > 0.0 else SLIP_NEGATIVE if sigma < 0.0 else STICK
        if self.clutch == STICK:
            self.x[W_C] = 0.0 if self.engine == STOPPED else w_e
            if self._margin_violated(self.x):
                tc = self._stuck_torque(self.x)
                self.clutch = SLIP_POSITIVE if tc > 0.0 else SLIP_NEGATIVE
        self._near = self._near_boundary(self.x)
        self._power: tuple[float, ...] | None = None  # power flows at the current state, once known
        self._work = [0.0] * 5  # engine, clutch, damping, road, engine friction
        self._energy0 = self._stored(self.x)
        self._sample = self._make_sample()
        return self._sample

    @property
    def stamp_ns(self) -> int:
        return self.k * self.dt_ns

    def sample(self) -> PlantSample:
        return self._sample

    def _stored(self, x: Vector) -> tuple[float, float]:
        p = self.p
        kinetic = 0.5 * (p.engine_inertia * x[W_E] ** 2 + p.driveline_inertia / p.gear_ratio**2 * x[W_C] ** 2
                         + p.vehicle_inertia * x[W_V] ** 2)
        return kinetic, 0.5 * x[T_S] ** 2 / p.shaft_stiffness

    def energy(self) -> EnergyAccount:
        kinetic, spring = self._stored(self.x)
        e, c, d, r, f = self._work
        return EnergyAccount.close(engine_work=e, clutch_dissipation=c, kinetic=kinetic - self._energy0[0],
                                   spring=spring - self._energy0[1], damping_loss=d, tyre_loss=0.0,
                                   road_loss=r, engine_friction_loss=f)

    # -- helpers ---------------------------------------------------------------------------
    def _friction(self) -> float:
        return -self.p.engine_friction if self.engine != RUNNING else 0.0

    def _near_boundary(self, x: Vector) -> bool:
        """Whether a guard of the current mode is within its near band at ``x``."""
        if self.engine == STALLED and x[W_E] < self.near_speed:
            return True
        if self.clutch == STICK:
            return self._static_gain * x[CAP] + self.tolerance - abs(self._stuck_torque(x)) < self.near_torque
        sigma = (x[W_E] if self.engine != STOPPED else 0.0) - x[W_C]
        return _slip_sign(self.clutch) * sigma < self.near_speed

    def _stuck_torque(self, x: Vector) -> float:
        return stuck_clutch_torque(x[W_C], x[W_V], x[T_S], engine_torque=x[T_E] + self._friction(),
                                   engine_stopped=self.engine == STOPPED, p=self.p)

    def _clutch_torque(self, x: Vector) -> float:
        if self.clutch == STICK:
            return self._stuck_torque(x)
        return _slip_sign(self.clutch) * self._gain * x[CAP]

    def _margin_violated(self, x: Vector) -> bool:
        return abs(self._stuck_torque(x)) > self._static_gain * x[CAP] + self.tolerance

    def _inputs(self) -> list[float]:
        return [self.target, self.rate, self.load, self._friction()]

    def _powers(self, x: Vector) -> tuple[float, float, float, float, float]:
        """Engine, clutch, damping, load and engine-friction power at ``x`` (W)."""
        p = self.p
        w_e = x[W_E]
        twist_rate = x[W_C] / p.gear_ratio - x[W_V]
        return (x[T_E] * w_e, self._clutch_torque(x) * (w_e - x[W_C]), p.shaft_damping * twist_rate**2,
                self.load * x[W_V], -self._friction() * w_e)

    def _make_sample(self) -> PlantSample:
        p = self.p
        w_e, w_c, w_v, T_s, th_e, th_c, T_e, cap, dem = self.x
        mode = self.modes[(self.clutch, self.engine)]
        if self.clutch == STICK:
            k0, k1, k2, k3 = mode.carried
            clutch_torque = k0 * (T_e + mode.friction) + k1 * T_s + k2 * w_c + k3 * w_v
        else:
            clutch_torque = mode.sign * self._gain * cap
        i, R = p.gear_ratio, p.wheel_radius
        wheel_angle = th_c / i - T_s / p.shaft_stiffness
        dw_v = (T_s + p.shaft_damping * (w_c / i - w_v) - self.load) / p.vehicle_inertia
        # positional, in field order: stamp, speeds, angles, torques, capacity, demand, vehicle, flags,
        # damper twist, disc speed, tyre slip, position
        return PlantSample(self.k * self.dt_ns, w_e, w_c, w_v, th_e, th_c, wheel_angle, T_e, clutch_torque, T_s,
                           self._gain * cap, dem, w_v * R, dw_v * R, self.clutch == STICK, self.stalled, 0.0, w_c,
                           0.0, wheel_angle * R)

    # -- stepping --------------------------------------------------------------------------
    def step(self, command: Command) -> PlantSample:
        """Hold ``command`` for one sample and advance ``sample_time``.

        The substeps apply the precomputed exact map of the current mode and
        integrate the power flows with the trapezoidal rule; when a guard trips
        at the end of a substep, the substep is redone with the switch located.
        """
        p = self.p
        clutch_cmd, engine_cmd = check_command(command)
        x = self.x
        demand = x[DEM]
        goal = min(max(clutch_cmd, 0.0), p.clutch_torque_max)
        next_demand = rate_limit(demand, goal, p.clutch_rate_max * self.dt)
        rate = self.rate = (next_demand - demand) / self.dt
        if not self.stalled and x[W_E] < p.stall_speed:
            self._stall()
        u = self.target = 0.0 if self.stalled else engine_request(p, engine_cmd, x[W_E], limit=self._limit)

        ee, eu, cc, cd, cr, dr = self._act
        gain, static_gain, damping, inv_ratio, load = (self._gain, self._static_gain, p.shaft_damping,
                                                       1.0 / p.gear_ratio, self.load)
        half = 0.5 * self.h
        work = self._work
        tolerance = self.tolerance
        w_e, w_c, w_v, T_s, th_e, th_c, T_e, cap, dem = self.x
        power = self._power if self._power is not None else self._powers(self.x)
        near_torque, near_speed = self.near_torque, self.near_speed
        mode = None
        for j in range(self.substeps):
            if self._near:
                # a guard starts at its boundary: it may cross and return within the substep
                current = self.modes[(self.clutch, self.engine)]
                self._near = self._substep_located(self.k * self.dt + j * self.h, current) > 0
                w_e, w_c, w_v, T_s, th_e, th_c, T_e, cap, dem = self.x
                power = self._powers(self.x)
                mode = None
                continue
            if mode is not self.modes[(self.clutch, self.engine)]:
                mode = self.modes[(self.clutch, self.engine)]
                clutch, engine = self.clutch, self.engine
                friction, kt, sign = mode.friction, mode.carried, mode.sign
                (a0, a1, a2, a3, a4, a5, a6, a7, a8, a9,
                 b0, b1, b2, b3, b4, b5, b6, b7, b8, b9,
                 c0, c1, c2, c3, c4, c5, c6, c7, c8, c9,
                 d0, d1, d2, d3, d4, d5, d6, d7, d8, d9,
                 e0, e1, e2, e3, e4, e5, e6, e7, e8, e9,
                 f0, f1, f2, f3, f4, f5, f6, f7, f8, f9) = mode.rows
            n_w_e = a0 * w_e + a1 * w_c + a2 * w_v + a3 * T_s + a4 * T_e + a5 * cap + a6 * dem + a7 * u + a8 * rate + a9
            n_w_c = b0 * w_e + b1 * w_c + b2 * w_v + b3 * T_s + b4 * T_e + b5 * cap + b6 * dem + b7 * u + b8 * rate + b9
            n_w_v = c0 * w_e + c1 * w_c + c2 * w_v + c3 * T_s + c4 * T_e + c5 * cap + c6 * dem + c7 * u + c8 * rate + c9
            n_T_s = d0 * w_e + d1 * w_c + d2 * w_v + d3 * T_s + d4 * T_e + d5 * cap + d6 * dem + d7 * u + d8 * rate + d9
            th_e += e0 * w_e + e1 * w_c + e2 * w_v + e3 * T_s + e4 * T_e + e5 * cap + e6 * dem + e7 * u + e8 * rate + e9
            th_c += f0 * w_e + f1 * w_c + f2 * w_v + f3 * T_s + f4 * T_e + f5 * cap + f6 * dem + f7 * u + f8 * rate + f9
            w_e, w_c, w_v, T_s = n_w_e, n_w_c, n_w_v, n_T_s
            T_e = ee * T_e + eu * u
            cap = cc * cap + cd * dem + cr * rate
            dem += dr * rate
            # guards of the mode at the end of the substep
            if clutch == STICK:
                w_c = w_e  # equal rows up to rounding; keep the stuck speeds identical
                torque = kt[0] * (T_e + friction) + kt[1] * T_s + kt[2] * w_c + kt[3] * w_v
                clearance = static_gain * cap + tolerance - abs(torque)
                tripped = clearance < 0.0
                near = clearance < near_torque
            else:
                torque = sign * gain * cap
                clearance = sign * ((w_e if engine != STOPPED else 0.0) - w_c)
                tripped = clearance <= 0.0
                near = clearance < near_speed
            if engine == STALLED:
                tripped = tripped or w_e <= 0.0
                near = near or w_e < near_speed
            if tripped:
                assert mode is not None  # set above, before the first substep of this mode
                self._near = self._substep_located(self.k * self.dt + j * self.h, mode) > 0
                w_e, w_c, w_v, T_s, th_e, th_c, T_e, cap, dem = self.x
                power = self._powers(self.x)
                mode = None
                continue
            self._near = near
            twist_rate = w_c * inv_ratio - w_v
            end = (T_e * w_e, torque * (w_e - w_c), damping * twist_rate * twist_rate, load * w_v,
                   -friction * w_e)
            work[0] += half * (power[0] + end[0])
            work[1] += half * (power[1] + end[1])
            work[2] += half * (power[2] + end[2])
            work[3] += half * (power[3] + end[3])
            work[4] += half * (power[4] + end[4])
            power = end
            self.x = [w_e, w_c, w_v, T_s, th_e, th_c, T_e, cap, dem]
        self.x[DEM] = next_demand
        self._power = power
        self.k += 1
        self._sample = self._make_sample()
        return self._sample

    def _stall(self) -> None:
        self.stalled = True
        self._near = True
        self._power = None
        self.x[T_E] = 0.0
        self._event(self.k * self.dt, "stall", self._clutch_torque(self.x), self._gain * self.x[CAP])
        self.engine = STALLED if self.x[W_E] > 0.0 else STOPPED
        if self.engine == STOPPED:
            self.x[W_E] = 0.0

    def _substep_located(self, t0: float, mode: _Mode) -> int:
        """Integrate one substep on the Taylor series of the exact solution, switching modes at guards.

        Returns the number of switches located.
        """
        remaining = self.h
        t = t0
        z = np.array(self.x + self._inputs())
        events = 0
        while remaining > 0.0:
            P = np.empty((mode.order + 1, NZ))
            P[0] = z
            for k in range(1, mode.order + 1):
                P[k] = (mode.M @ P[k - 1]) / k
            hit, which = None, -1
            if events < self.MAX_EVENTS_PER_SUBSTEP:
                for n, a in enumerate(mode.events):
                    offset = self.tolerance if self.clutch == STICK and n < 2 else 0.0
                    tau = _first_crossing(P @ a, remaining, offset=offset)
                    if tau is not None and (hit is None or tau < hit):
                        hit, which = tau, n
            span = remaining if hit is None else hit
            z1 = (span ** np.arange(mode.order + 1)) @ P
            self._accumulate(z, z1, span)
            z = z1
            t += span
            remaining -= span
            if hit is None:
                break
            events += 1
            z = self._switch(z, mode, which, t)
            z[FRIC] = self._friction()
            mode = self.modes[(self.clutch, self.engine)]
        self.x = [float(v) for v in z[:9]]
        return events

    def _event(self, t: float, kind: str, torque: float, capacity: float) -> None:
        self.events.append(ModeEvent(float(t), kind, float(torque), float(capacity)))

    def _accumulate(self, z0: NDArray[np.float64], z1: NDArray[np.float64], span: float) -> None:
        if span <= 0.0:
            return
        p0 = self._powers(z0)
        p1 = self._powers(z1)
        for k in range(5):
            self._work[k] += float(0.5 * span * (p0[k] + p1[k]))

    def _switch(self, z: NDArray[np.float64], mode: _Mode, which: int, t: float) -> NDArray[np.float64]:
        """Apply the mode switch of guard ``which`` of ``mode`` at the state ``z``."""
        self.switches += 1
        z = z.copy()
        x = z[:9]
        if self.engine == STALLED and which == len(mode.events) - 1:
            # the stalled engine has run down: it stays stopped
            self.engine = STOPPED
            z[W_E] = 0.0
            if self.clutch == STICK:
                z[W_C] = 0.0
            self._event(t, "engine_stop", self._clutch_torque(x), self._gain * z[CAP])
            if self.clutch == STICK and self._margin_violated(z[:9]):
                self.clutch = SLIP_POSITIVE if self._stuck_torque(z[:9]) > 0 else SLIP_NEGATIVE
            return z
        if self.clutch == STICK:
            # guard 0: T_c reached +mu_0 capacity, guard 1: -mu_0 capacity
            torque = self._stuck_torque(x)
            self.clutch = SLIP_POSITIVE if which == 0 else SLIP_NEGATIVE
            self._event(t, "breakaway", torque, self._static_gain * z[CAP])
            return z
        # slip speed reached zero
        z[W_C] = 0.0 if self.engine == STOPPED else z[W_E]
        old = self.clutch
        self.clutch = STICK
        torque = self._stuck_torque(z[:9])
        if abs(torque) <= self._static_gain * z[CAP] + self.tolerance:
            self._event(t, "lock", torque, self._static_gain * z[CAP])
            return z
        new = SLIP_POSITIVE if torque > 0.0 else SLIP_NEGATIVE
        if new == old:
            self._event(t, "lock", torque, self._static_gain * z[CAP])
            return z
        self.clutch = new
        self._event(t, "reversal", torque, self._static_gain * z[CAP])
        return z
