"""Many reduced-model launches at once: the plant core with a leading launch axis.

:class:`DrivelineBatch` steps ``n`` launches of the reduced plant together in
NumPy, for sweeps of thousands of launches. Each launch may have its own
parameters; launches with equal parameters share their precomputed mode maps.
The model, the ECU logic and the switching rules are those of
:class:`clutch_ros.plant.reduced.ReducedDriveline`: an exact
matrix-exponential map per substep and mode, and, where a guard trips (or
starts at its boundary), the switch located on the Taylor polynomial of the
exact solution, here by vectorised bisection. A batch launch and a scalar
launch with the same parameters and commands agree to rounding.

.. code-block:: python

    batch = DrivelineBatch([DrivelineParams(clutch_mu=mu) for mu in mus])
    s = batch.reset()
    for k in range(300):
        s = batch.step(clutch_demand, engine_request)   # arrays of shape (n,)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm, matrix_balance

from clutch_ros.core.params import DrivelineParams
from clutch_ros.plant.base import SLIP_NEGATIVE, SLIP_POSITIVE, STICK
from clutch_ros.plant.reduced import (
    CAP,
    DEM,
    FRIC,
    LOAD,
    NZ,
    RATE,
    RUNNING,
    STALLED,
    STOPPED,
    T_E,
    T_S,
    U_E,
    W_C,
    W_E,
    W_V,
    ReducedDriveline,
    reduced_rhs,
    taylor_order,
    taylor_terms,
)

__all__ = ["DrivelineBatch", "BatchSample", "BatchEvent"]

MODES = [(c, e) for e in (RUNNING, STALLED, STOPPED) for c in (SLIP_POSITIVE, SLIP_NEGATIVE, STICK)]
"""Mode index m = clutch + 3 engine."""
_INITIAL = ("initial_engine_speed", "initial_vehicle_speed")
GUARDS = 3  # slots: stick margins (+, -) or slip speed; stalled engine speed
BISECTIONS = 60
GRID = 16


@dataclasses.dataclass(frozen=True, slots=True)
class BatchSample:
    """The launches at one sample time; every field but ``stamp_ns`` has shape ``(n,)`` (SI units)."""

    stamp_ns: int
    engine_speed: NDArray[np.float64]
    clutch_speed: NDArray[np.float64]
    wheel_speed: NDArray[np.float64]
    engine_torque: NDArray[np.float64]
    clutch_torque: NDArray[np.float64]
    shaft_torque: NDArray[np.float64]
    clutch_capacity: NDArray[np.float64]
    clutch_demand: NDArray[np.float64]
    vehicle_speed: NDArray[np.float64]
    vehicle_accel: NDArray[np.float64]
    locked: NDArray[np.bool_]
    stalled: NDArray[np.bool_]

    @property
    def time(self) -> float:
        return self.stamp_ns * 1e-9


@dataclasses.dataclass(frozen=True, slots=True)
class BatchEvent:
    """A located mode switch of launch ``launch`` (see :class:`clutch_ros.plant.driveline.ModeEvent`)."""

    launch: int
    time: float
    kind: str


class DrivelineBatch:
    """``n`` reduced-model launches stepped together.

    Parameters
    ----------
    params : DrivelineParams or sequence of DrivelineParams
        One parameter set for all launches (then give ``n``), or one per launch.
        All must use ``plant_model='reduced'`` and the same ``sample_time``.
    n : int, optional
        Number of launches when ``params`` is a single set.
    substeps : int
        Substeps per sample (as :class:`ReducedDriveline`).
    energy : bool
        Keep the energy account (:meth:`energy`); without it a step costs about
        a quarter less and :meth:`energy` raises.
    """

    MAX_EVENTS_PER_SUBSTEP = ReducedDriveline.MAX_EVENTS_PER_SUBSTEP

    def __init__(self, params: DrivelineParams | Sequence[DrivelineParams], n: int | None = None, *,
                 substeps: int = 4, energy: bool = True) -> None:
        self.keeps_energy = energy
        if isinstance(params, DrivelineParams):
            if n is None or n < 1:
                raise ValueError(f"n must be a positive number of launches, got {n!r}")
            plist = [params] * n
        else:
            plist = list(params)
            if not plist:
                raise ValueError("params must not be empty")
            if n is not None and n != len(plist):
                raise ValueError(f"n = {n!r} does not match the {len(plist)} parameter sets")
        for k, p in enumerate(plist):
            if not isinstance(p, DrivelineParams):
                raise TypeError(f"params[{k}] must be DrivelineParams, got {type(p).__name__}")
            if p.plant_model != "reduced":
                raise ValueError(f"params[{k}].plant_model must be 'reduced' for a batch, got {p.plant_model!r}")
            if p.sample_time != plist[0].sample_time:
                raise ValueError(f"params[{k}].sample_time {p.sample_time!r} differs from {plist[0].sample_time!r}")
        self.params = plist
        self.n = len(plist)
        # launches that differ only in how they start share their mode maps
        groups: dict[tuple[object, ...], int] = {}
        first: list[DrivelineParams] = []
        self.group = np.empty(len(plist), dtype=np.intp)
        for k, p in enumerate(plist):
            key = tuple(v for name, v in p.__dict__.items() if name not in _INITIAL)
            g = groups.setdefault(key, len(groups))
            if g == len(first):
                first.append(p)
            self.group[k] = g
        self.first = first
        """The parameters of each group of launches that share their mode maps."""
        self.substeps = substeps
        self.dt = plist[0].sample_time
        self.h = self.dt / substeps
        self.dt_ns = round(self.dt * 1e9)
        self._build_tables()
        self.reset()

    # -- tables ----------------------------------------------------------------------------
    def _build_tables(self) -> None:
        """The mode maps of every group at once, in the arithmetic of :class:`ReducedDriveline`.

        The continuous matrices come from :func:`reduced_rhs` evaluated with
        arrays of the groups' parameters; each distinct matrix is exponentiated
        once, when a launch first enters its mode (running and stalled engines
        share theirs, and groups that differ in the friction coefficient alone
        share their stick modes).
        """
        first = self.first
        G = len(first)
        per_group = lambda of: np.array([of(q) for q in first], dtype=float)  # noqa: E731
        field = lambda name: per_group(lambda q: getattr(q, name))  # noqa: E731
        names = ("gear_ratio", "shaft_damping", "driveline_inertia", "locked_inertia", "engine_inertia",
                 "vehicle_inertia", "shaft_stiffness", "clutch_mu", "clutch_mu_nominal", "engine_tau",
                 "clutch_actuator_tau")
        p = SimpleNamespace(**{name: field(name) for name in names})
        unit = np.eye(NZ)
        distinct: dict[bytes, int] = {}
        matrices: list[NDArray[np.float64]] = []
        first_mode: list[int] = []
        self.table = np.empty((G, len(MODES)), dtype=np.intp)
        """Index into :attr:`M` and :attr:`E` of each group's matrix in each mode."""
        for m, (clutch, engine) in enumerate(MODES):
            M = np.zeros((G, NZ, NZ))
            for j in range(NZ):
                column = reduced_rhs(unit[j, :9], unit[j, 9:], clutch=clutch, engine=engine, p=p)  # type: ignore[arg-type]
                M[:, :9, j] = np.stack([np.broadcast_to(v, (G,)) for v in column], axis=1)
            for g, matrix in enumerate(M):
                k = distinct.setdefault(matrix.tobytes(), len(matrices))
                if k == len(matrices):
                    matrices.append(matrix)
                    first_mode.append(m)
                self.table[g, m] = k
        stacked = np.array(matrices)
        self.order = _series_order(stacked, np.array(first_mode), self.h)
        self.M = stacked
        self.E = np.zeros_like(stacked)  # a map is exponentiated when a launch first enters its mode
        self._mapped = np.zeros(len(stacked), dtype=bool)

        i, b = p.gear_ratio, p.shaft_damping
        Jt = p.locked_inertia
        clutch_torque_max = field("clutch_torque_max")
        tolerance = 1e-10 * (1.0 + clutch_torque_max)
        near_torque = 1e-6 * (1.0 + clutch_torque_max)
        near_speed = 1e-6
        static = per_group(lambda q: q.static_mu) / p.clutch_mu_nominal
        carried_by = {}
        for stopped in (False, True):
            a_t = np.zeros((G, NZ))
            if stopped:
                a_t[:, T_S], a_t[:, W_C], a_t[:, W_V] = 1.0 / i, b / i**2, -b / i
            else:
                a_t[:, T_E] = a_t[:, FRIC] = p.driveline_inertia / Jt
                a_t[:, T_S] = i * p.engine_inertia / Jt
                a_t[:, W_C] = p.engine_inertia * b / Jt
                a_t[:, W_V] = -i * p.engine_inertia * b / Jt
            carried_by[stopped] = a_t
        self.guard = np.zeros((G, len(MODES), GUARDS, NZ))
        self.offset = np.ones((G, len(MODES), GUARDS))       # inactive slots stay at +1
        self.near = np.full((G, len(MODES), GUARDS), -np.inf)
        self.carried = np.zeros((G, 2, NZ))                  # stuck torque coefficients, engine free / stopped
        for m, (clutch, engine) in enumerate(MODES):
            stopped = engine == STOPPED
            if clutch == STICK:
                a_cap = np.zeros((G, NZ))
                a_cap[:, CAP] = static
                a_t = carried_by[stopped]
                self.guard[:, m, 0], self.guard[:, m, 1] = a_cap - a_t, a_cap + a_t
                self.offset[:, m, :2] = tolerance[:, None]
                self.near[:, m, :2] = near_torque[:, None]
                if engine != STALLED:
                    self.carried[:, int(stopped)] = self.guard[:, m, 1] - self.guard[:, m, 0]
            else:
                sign = 1.0 if clutch == SLIP_POSITIVE else -1.0
                self.guard[:, m, 0, W_C] = -sign
                if not stopped:
                    self.guard[:, m, 0, W_E] = sign
                self.offset[:, m, 0] = 0.0
                self.near[:, m, 0] = near_speed
            if engine == STALLED:
                self.guard[:, m, 2, W_E] = 1.0
                self.offset[:, m, 2] = 0.0
                self.near[:, m, 2] = near_speed
        self.carried *= 0.5

        launch = lambda values: values[self.group]  # noqa: E731
        self.gain = launch(p.clutch_mu / p.clutch_mu_nominal)
        self.static_gain = launch(static)
        self.tolerance = launch(tolerance)
        self.load = launch(per_group(lambda q: q.vehicle_mass * q.gravity * math.sin(q.grade) * q.wheel_radius))
        mine = lambda name: launch(field(name))  # noqa: E731
        self.engine_friction = mine("engine_friction")
        self.clutch_torque_max, self.clutch_rate_max = launch(clutch_torque_max), mine("clutch_rate_max")
        self.stall_speed, self.idle_speed, self.idle_gain = mine("stall_speed"), mine("idle_speed"), mine("idle_gain")
        self.engine_torque_min = mine("engine_torque_min")
        self.gear_ratio, self.wheel_radius = launch(i), mine("wheel_radius")
        self.shaft_damping, self.shaft_stiffness = launch(b), launch(p.shaft_stiffness)
        self.vehicle_inertia = launch(p.vehicle_inertia)
        self.initial_engine_speed = np.array([q.initial_engine_speed for q in self.params], dtype=float)
        self.initial_vehicle_speed = np.array([q.initial_vehicle_speed for q in self.params], dtype=float)
        self.inertia = np.stack([launch(p.engine_inertia), launch(p.driveline_inertia) / self.gear_ratio**2,
                                 self.vehicle_inertia], axis=1)
        curves: dict[tuple[tuple[float, ...], tuple[float, ...], float], int] = {}  # one interp per distinct curve
        self._curve = launch(np.array([curves.setdefault((q.engine_curve_speed, q.engine_curve_factor,
                                                          q.engine_torque_max), len(curves)) for q in first]))
        self._curves = list(curves)

    def _torque_limit(self, engine_speed: NDArray[np.float64]) -> NDArray[np.float64]:
        if len(self._curves) == 1:
            speeds, factors, peak = self._curves[0]
            return peak * np.interp(engine_speed, speeds, factors)
        out = np.empty(self.n)
        for c, (speeds, factors, peak) in enumerate(self._curves):
            mask = self._curve == c
            out[mask] = peak * np.interp(engine_speed[mask], speeds, factors)
        return out

    # -- state -----------------------------------------------------------------------------
    def reset(self, engine_speed: ArrayLike | None = None, vehicle_speed: ArrayLike | None = None) -> BatchSample:
        """Restart every launch (speeds in rad/s and m/s, scalars or arrays; default from the params)."""
        w_e = self.initial_engine_speed.copy() if engine_speed is None else np.broadcast_to(
            np.asarray(engine_speed, dtype=float), (self.n,)).copy()
        v = self.initial_vehicle_speed.copy() if vehicle_speed is None else np.broadcast_to(
            np.asarray(vehicle_speed, dtype=float), (self.n,)).copy()
        if not np.all(np.isfinite(w_e) & (w_e >= 0.0)):
            raise ValueError("engine_speed must be finite and >= 0")
        if not np.all(np.isfinite(v)):
            raise ValueError("vehicle_speed must be finite")
        z = np.zeros((self.n, NZ))
        z[:, W_E] = w_e
        z[:, W_V] = v / self.wheel_radius
        z[:, W_C] = self.gear_ratio * z[:, W_V]
        z[:, LOAD] = self.load
        self.k = 0
        self.events: list[BatchEvent] = []
        self.switches = np.zeros(self.n, dtype=np.int64)
        self.stalled = w_e < self.stall_speed
        self.engine = np.where(self.stalled, np.where(w_e > 0.0, STALLED, STOPPED), RUNNING)
        z[:, FRIC] = np.where(self.engine != RUNNING, -self.engine_friction, 0.0)
        sigma = np.where(self.engine == STOPPED, 0.0, w_e) - z[:, W_C]
        sigma[np.abs(sigma) <= 1e-12 * np.maximum(1.0, w_e)] = 0.0
        self.clutch = np.where(sigma > 0.0, SLIP_POSITIVE, np.where(sigma < 0.0, SLIP_NEGATIVE, STICK))
        stuck = self.clutch == STICK
        z[stuck, W_C] = np.where(self.engine[stuck] == STOPPED, 0.0, w_e[stuck])
        torque = self._carried(z)
        breaks = stuck & (np.abs(torque) > self.static_gain * z[:, CAP] + self.tolerance)
        self.clutch[breaks] = np.where(torque[breaks] > 0.0, SLIP_POSITIVE, SLIP_NEGATIVE)
        self.z = z
        self._all = np.arange(self.n)
        self.work = np.zeros((self.n, 5))
        self._energy0 = self._stored(z)
        self._near = self._near_boundary(z, np.arange(self.n))
        self._mode_now = np.full(self.n, -1)
        self._E_now = np.zeros((self.n, 9, NZ))  # the rows of the states
        self._guard_now = np.zeros((self.n, GUARDS, NZ))
        self._offset_now = np.zeros((self.n, GUARDS))
        self._near_now = np.zeros((self.n, GUARDS))
        self._carried_now = np.zeros((self.n, NZ))
        self._slip_gain_now = np.zeros(self.n)
        self._stuck_now = np.zeros(self.n, dtype=bool)
        self._at_zero_now = np.zeros((self.n, GUARDS), dtype=bool)
        self._sample = self._make_sample()
        return self._sample

    @property
    def stamp_ns(self) -> int:
        return self.k * self.dt_ns

    def sample(self) -> BatchSample:
        return self._sample

    def energy(self) -> dict[str, NDArray[np.float64]]:
        """Energy account per launch (J), keys as the fields of :class:`clutch_ros.plant.driveline.EnergyAccount`."""
        if not self.keeps_energy:
            raise RuntimeError("this batch was built with energy=False and keeps no energy account")
        kinetic, spring = self._stored(self.z)
        e, c, d, r, f = self.work.T
        dk, ds = kinetic - self._energy0[0], spring - self._energy0[1]
        return {"engine_work": e, "clutch_dissipation": c, "kinetic": dk, "spring": ds, "damping_loss": d,
                "tyre_loss": np.zeros(self.n), "road_loss": r, "engine_friction_loss": f,
                "residual": e - c - dk - ds - d - r - f}

    def _stored(self, z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        kinetic = 0.5 * np.einsum("nj,nj->n", self.inertia, z[:, [W_E, W_C, W_V]] ** 2)
        return kinetic, 0.5 * z[:, T_S] ** 2 / self.shaft_stiffness

    def _carried(self, z: NDArray[np.float64], idx: NDArray[np.intp] | None = None) -> NDArray[np.float64]:
        idx = np.arange(self.n) if idx is None else idx
        coeff = self.carried[self.group[idx], (self.engine[idx] == STOPPED).astype(int)]
        return np.einsum("nj,nj->n", coeff, z)

    def _clutch_torque(self, z: NDArray[np.float64], idx: NDArray[np.intp]) -> NDArray[np.float64]:
        clutch = self.clutch[idx]
        slip = np.where(clutch == SLIP_POSITIVE, 1.0, -1.0) * self.gain[idx] * z[:, CAP]
        return np.where(clutch == STICK, self._carried(z, idx), slip)

    def _powers(self, z: NDArray[np.float64], idx: NDArray[np.intp]) -> NDArray[np.float64]:
        w_e = z[:, W_E]
        twist_rate = z[:, W_C] / self.gear_ratio[idx] - z[:, W_V]
        return np.stack([z[:, T_E] * w_e, self._clutch_torque(z, idx) * (w_e - z[:, W_C]),
                         self.shaft_damping[idx] * twist_rate**2, self.load[idx] * z[:, W_V],
                         -z[:, FRIC] * w_e], axis=1)

    def _guards(self, z: NDArray[np.float64], idx: NDArray[np.intp]) -> NDArray[np.float64]:
        m = self.clutch[idx] + 3 * self.engine[idx]
        g = self.group[idx]
        return _apply(self.guard, g, m, z) + self.offset[g, m]

    def _near_boundary(self, z: NDArray[np.float64], idx: NDArray[np.intp]) -> NDArray[np.bool_]:
        m = self.clutch[idx] + 3 * self.engine[idx]
        return np.any(self._guards(z, idx) < self.near[self.group[idx], m], axis=1)

    def _make_sample(self) -> BatchSample:
        z = self.z
        self._refresh()
        clutch_torque = np.where(self._stuck_now, (self._carried_now * z).sum(axis=1),
                                 self._slip_gain_now * z[:, CAP])
        twist_rate = z[:, W_C] / self.gear_ratio - z[:, W_V]
        dw_v = (z[:, T_S] + self.shaft_damping * twist_rate - self.load) / self.vehicle_inertia
        return BatchSample(
            stamp_ns=self.k * self.dt_ns, engine_speed=z[:, W_E].copy(), clutch_speed=z[:, W_C].copy(),
            wheel_speed=z[:, W_V].copy(), engine_torque=z[:, T_E].copy(),
            clutch_torque=clutch_torque, shaft_torque=z[:, T_S].copy(),
            clutch_capacity=self.gain * z[:, CAP], clutch_demand=z[:, DEM].copy(),
            vehicle_speed=z[:, W_V] * self.wheel_radius, vehicle_accel=dw_v * self.wheel_radius,
            locked=self.clutch == STICK, stalled=self.stalled.copy())

    # -- stepping --------------------------------------------------------------------------
    def step(self, clutch_demand: ArrayLike, engine_request: ArrayLike) -> BatchSample:
        """Hold the commands (Nm, scalars or shape ``(n,)``) for one sample and advance ``sample_time``."""
        clutch = np.broadcast_to(np.asarray(clutch_demand, dtype=float), (self.n,))
        engine = np.broadcast_to(np.asarray(engine_request, dtype=float), (self.n,))
        for name, value in (("clutch_demand", clutch), ("engine_request", engine)):
            bad = np.flatnonzero(~np.isfinite(value))
            if bad.size:
                raise ValueError(f"{name} must be finite; launch {int(bad[0])} has {value[bad[0]]!r}")
        z = self.z
        goal = np.clip(clutch, 0.0, self.clutch_torque_max)
        step = self.clutch_rate_max * self.dt
        next_demand = z[:, DEM] + np.clip(goal - z[:, DEM], -step, step)
        z[:, RATE] = (next_demand - z[:, DEM]) / self.dt
        stall = ~self.stalled & (z[:, W_E] < self.stall_speed)
        if np.any(stall):
            self._stall(np.flatnonzero(stall))
        w_e = z[:, W_E]
        request = engine + np.where(w_e < self.idle_speed, self.idle_gain * (self.idle_speed - w_e), 0.0)
        request = np.minimum(request, self._torque_limit(w_e))
        request = np.maximum(request, self.engine_torque_min)
        z[:, U_E] = np.where(self.stalled, 0.0, request)
        for j in range(self.substeps):
            self._substep(self.k * self.dt + j * self.h)
        self.z[:, DEM] = next_demand
        self.k += 1
        self._sample = self._make_sample()
        return self._sample

    def _stall(self, idx: NDArray[np.intp]) -> None:
        z = self.z
        self.stalled[idx] = True
        z[idx, T_E] = 0.0
        stopped = z[idx, W_E] <= 0.0
        self.engine[idx] = np.where(stopped, STOPPED, STALLED)
        z[idx[stopped], W_E] = 0.0
        z[idx, FRIC] = -self.engine_friction[idx]
        self._near[idx] = True
        self.events += [BatchEvent(int(n), self.k * self.dt, "stall") for n in idx]

    def _refresh(self) -> None:
        """Bring the per-launch tables of the current modes up to date (rows whose mode changed)."""
        m = self.clutch + 3 * self.engine
        changed = np.flatnonzero(m != self._mode_now)
        if changed.size:
            g, mc = self.group[changed], m[changed]
            maps = self.table[g, mc]
            self._exponentiate(maps)
            self._E_now[changed] = self.E[maps, :9]
            self._guard_now[changed] = self.guard[g, mc]
            self._offset_now[changed] = self.offset[g, mc]
            self._near_now[changed] = self.near[g, mc]
            self._carried_now[changed] = self.carried[g, (self.engine[changed] == STOPPED).astype(int)]
            clutch = self.clutch[changed]
            self._slip_gain_now[changed] = np.where(clutch == SLIP_POSITIVE, 1.0, -1.0) * self.gain[changed]
            self._stuck_now[changed] = clutch == STICK
            self._at_zero_now[changed] = ~((clutch == STICK)[:, None] & (np.arange(GUARDS) < 2)[None, :])
            self._mode_now[changed] = mc

    def _exponentiate(self, maps: NDArray[np.intp]) -> None:
        """The exact substep maps ``expm(M h)`` of the matrices ``maps`` that have none yet."""
        missing = np.unique(maps[~self._mapped[maps]])
        if missing.size:
            E = expm(self.M[missing] * self.h)
            E[:, 9:, 9:] = np.eye(4)
            self.E[missing] = E
            self._mapped[missing] = True

    def _powers_now(self, z: NDArray[np.float64], stuck: NDArray[np.bool_]) -> NDArray[np.float64]:
        """:meth:`_powers` of every launch in its current mode, from the per-launch tables."""
        w_e = z[:, W_E]
        twist_rate = z[:, W_C] / self.gear_ratio - z[:, W_V]
        clutch_torque = np.where(stuck, (self._carried_now * z).sum(axis=1), self._slip_gain_now * z[:, CAP])
        return np.stack([z[:, T_E] * w_e, clutch_torque * (w_e - z[:, W_C]), self.shaft_damping * twist_rate**2,
                         self.load * z[:, W_V], -z[:, FRIC] * w_e], axis=1)

    def _substep(self, t0: float) -> None:
        # Every launch takes its mode's exact map; the launches near a guard, or whose end state trips
        # one, are redone by _located from the state they started in.
        z = self.z
        self._refresh()
        located = self._near
        z1 = np.empty_like(z)
        np.matmul(self._E_now, z[:, :, None], out=z1[:, :9, None])
        z1[:, 9:] = z[:, 9:]  # the inputs hold over the substep
        stuck = self._stuck_now
        np.copyto(z1[:, W_C], z1[:, W_E], where=stuck)
        guards = np.matmul(self._guard_now, z1[:, :, None])[:, :, 0]
        guards += self._offset_now
        # a stick margin trips below zero, the other guards at zero
        tripped = np.any((guards < 0.0) | ((guards == 0.0) & self._at_zero_now), axis=1)
        near = np.any(guards < self._near_now, axis=1)
        if self.keeps_energy:
            work = 0.5 * self.h * (self._powers_now(z, stuck) + self._powers_now(z1, stuck))
        redo = located | tripped
        if not redo.any():
            if self.keeps_energy:
                self.work += work
            self.z = z1
            self._near = near
            return
        accept = ~redo
        if self.keeps_energy:
            np.add(self.work, work, out=self.work, where=accept[:, None])
        np.copyto(z, z1, where=accept[:, None])
        self._near = np.where(accept, near, located)
        idx = np.flatnonzero(redo)
        self._near[idx] = self._located(idx, t0) > 0

    def _located(self, idx: NDArray[np.intp], t0: float) -> NDArray[np.int64]:
        """Advance launches ``idx`` one substep on the Taylor series, switching at located guards."""
        z = self.z[idx].copy()
        remaining = np.full(idx.size, self.h)
        events = np.zeros(idx.size, dtype=np.int64)
        active = np.arange(idx.size)
        K = self.order
        powers = np.arange(K + 1)
        while active.size:
            launches = idx[active]
            m = self.clutch[launches] + 3 * self.engine[launches]
            g = self.group[launches]
            M = self.M[self.table[g, m]]
            P = np.empty((active.size, K + 1, NZ))
            P[:, 0] = z[active]
            for k in range(1, K + 1):
                P[:, k] = np.einsum("nij,nj->ni", M, P[:, k - 1]) / k
            coeffs = np.einsum("nsj,nkj->nsk", self.guard[g, m], P)
            coeffs[:, :, 0] += self.offset[g, m]
            span = remaining[active]
            tau = _first_crossings(coeffs.reshape(-1, K + 1), np.repeat(span, GUARDS)).reshape(-1, GUARDS)
            tau[events[active] >= self.MAX_EVENTS_PER_SUBSTEP] = np.inf
            which = np.argmin(tau, axis=1)
            first = tau[np.arange(active.size), which]
            hit = first <= span
            step = np.where(hit, first, span)
            z_end = np.einsum("nk,nkj->nj", step[:, None] ** powers[None, :], P)
            if self.keeps_energy:
                self.work[launches] += 0.5 * step[:, None] * (self._powers(z[active], launches)
                                                              + self._powers(z_end, launches))
            z[active] = z_end
            remaining[active] -= step
            done = ~hit | (remaining[active] <= 0.0)
            switching = active[hit]
            if switching.size:
                t_event = t0 + self.h - remaining[switching]
                z[switching] = self._switch(idx[switching], z[switching], which[hit], t_event)
                events[switching] += 1
            active = active[~done]
        self.z[idx] = z
        self.switches[idx] += events
        return events

    def _switch(self, launches: NDArray[np.intp], z: NDArray[np.float64], slot: NDArray[np.intp],
                times: NDArray[np.float64]) -> NDArray[np.float64]:
        """Vectorised mode switches, with the rules of :meth:`ReducedDriveline._switch`."""
        z = z.copy()
        clutch = self.clutch[launches]
        kinds = np.empty(launches.size, dtype=object)
        stop = slot == 2
        if np.any(stop):
            n = launches[stop]
            self.engine[n] = STOPPED
            zs = z[stop]
            zs[:, W_E] = 0.0
            zs[clutch[stop] == STICK, W_C] = 0.0
            z[stop] = zs
            kinds[stop] = "engine_stop"
            torque = self._carried(zs, n)
            breaks = (clutch[stop] == STICK) & (np.abs(torque) > self.static_gain[n] * zs[:, CAP] + self.tolerance[n])
            self.clutch[n[breaks]] = np.where(torque[breaks] > 0.0, SLIP_POSITIVE, SLIP_NEGATIVE)
        breakaway = ~stop & (clutch == STICK)
        if np.any(breakaway):
            self.clutch[launches[breakaway]] = np.where(slot[breakaway] == 0, SLIP_POSITIVE, SLIP_NEGATIVE)
            kinds[breakaway] = "breakaway"
        lock = ~stop & (clutch != STICK)
        if np.any(lock):
            n = launches[lock]
            zl = z[lock]
            zl[:, W_C] = np.where(self.engine[n] == STOPPED, 0.0, zl[:, W_E])
            z[lock] = zl
            self.clutch[n] = STICK
            torque = self._carried(zl, n)
            holds = np.abs(torque) <= self.static_gain[n] * zl[:, CAP] + self.tolerance[n]
            new = np.where(torque > 0.0, SLIP_POSITIVE, SLIP_NEGATIVE)
            reverse = ~holds & (new != clutch[lock])
            self.clutch[n[reverse]] = new[reverse]
            kinds[lock] = np.where(reverse, "reversal", "lock")
        for n, t, kind in zip(launches, times, kinds):
            self.events.append(BatchEvent(int(n), float(t), str(kind)))
        return z


def _series_order(matrices: NDArray[np.float64], mode: NDArray[np.intp], h: float) -> int:
    """The largest Taylor order (:func:`clutch_ros.plant.reduced.taylor_order`) the distinct ``matrices`` need.

    Each matrix's own order when there are few of them, as the scalar plant has
    it. With many, each mode's matrices are balanced by the scaling of its first
    one: the order of that one is then exactly its own, and the others' is the
    truncation bound of the series in that same scaling.
    """
    if len(matrices) <= 256:
        return max(taylor_order(a, h) for a in matrices)
    x = 0.0
    for m in np.unique(mode):
        rows = np.flatnonzero(mode == m)
        scale = matrix_balance(matrices[rows[0]], permute=False, separate=True)[1][0]
        scaled = matrices[rows] * scale[None, None, :] / scale[None, :, None]
        x = max(x, float(np.max(np.linalg.norm(scaled, 2, axis=(1, 2)))) * h)
    return taylor_terms(x)


def _apply(table: NDArray[np.float64], group: NDArray[np.intp], mode: NDArray[np.intp],
           z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise ``table[group, mode] @ z``, one matrix product per (group, mode) pair in use."""
    key = group * len(MODES) + mode
    pairs = np.unique(key)
    if pairs.size * 16 > key.size:
        return np.einsum("nij,nj->ni", table[group, mode], z)
    out = np.empty((z.shape[0], table.shape[2]))
    for pair in pairs:
        rows = key == pair
        out[rows] = z[rows] @ table[pair // len(MODES), pair % len(MODES)].T
    return out


def _first_crossings(c: NDArray[np.float64], duration: NDArray[np.float64]) -> NDArray[np.float64]:
    """Vectorised :func:`clutch_ros.plant.reduced._first_crossing`: earliest zero of each row's
    polynomial in ``[0, duration]``, ``inf`` where it stays positive."""
    N, K1 = c.shape
    c = c.copy()
    scale = np.max(np.abs(c) * duration[:, None] ** np.arange(K1)[None, :], axis=1)
    scale[scale == 0.0] = 1.0
    out = np.full(N, np.inf)
    tiny = 1e-13 * scale
    negative = c[:, 0] < -tiny
    out[negative] = 0.0
    zero = (np.abs(c[:, 0]) <= tiny) & ~negative
    if np.any(zero):  # g = t q(t): judge by q
        c[zero, :-1] = c[zero, 1:]
        c[zero, -1] = 0.0
        immediate = zero & (c[:, 0] <= 0.0) & (np.abs(c[:, 0]) * duration > tiny)
        out[immediate] = 0.0
    search = np.flatnonzero(~np.isfinite(out))
    if search.size == 0:
        return out
    cs, ds = c[search], duration[search]
    ts = ds[:, None] * (np.arange(1, GRID + 1) / GRID)[None, :]
    values = _polyval(cs, ts)
    below = values <= 0.0
    crossed = np.any(below, axis=1)
    rows = np.flatnonzero(crossed)
    if rows.size == 0:
        return out
    j = np.argmax(below[rows], axis=1)
    hi = ts[rows, j]
    lo = np.where(j > 0, ts[rows, np.maximum(j - 1, 0)], 0.0)
    cr = cs[rows]
    for k in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        if k % 4 == 0 and np.all((mid == lo) | (mid == hi)):
            break  # every bracket is two adjacent floats: the remaining halvings change nothing
        positive = _polyval(cr, mid[:, None])[:, 0] > 0.0
        lo = np.where(positive, mid, lo)
        hi = np.where(positive, hi, mid)
    out[search[rows]] = 0.5 * (lo + hi)
    return out


def _polyval(c: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise polynomial values: ``c`` (N, K+1) ascending, ``t`` (N, T)."""
    value = np.zeros_like(t)
    for k in range(c.shape[1] - 1, -1, -1):
        value = value * t + c[:, k:k + 1]
    return value

