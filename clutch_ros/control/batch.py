"""Many launches at once on the controller side: reference, controllers and supervisor with a launch axis.

The batched counterparts of :class:`~clutch_ros.control.reference.ReferenceGenerator`,
:class:`~clutch_ros.control.pwlq.PwlqController`,
:class:`~clutch_ros.control.pwlq.IntegralPwlqController`,
:class:`~clutch_ros.control.pi.PiController` and
:class:`~clutch_ros.control.supervisor.Supervisor`. Every signal is an array of
shape ``(n,)``, one entry per launch, and each launch may have its own design
parameters (:class:`~clutch_ros.core.params.DrivelineParams`) and pedal. The
coefficients are taken from the scalar objects built for each distinct design,
and every expression keeps the operation order of the scalar code, so a batch
launch and a scalar launch given the same inputs give the same floats.

One step, as in the headless simulator:

.. code-block:: python

    ref = reference.sample(stamp_ns)              # ReferenceBatchSample
    clutch, engine, mode = supervisor.step(y, ref)  # y: arrays engine_speed, clutch_speed, ...

Strategy switching while running (the supervisor's blend) is not part of the
batch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clutch_ros.control.base import STRATEGIES, UnknownStrategyError
from clutch_ros.control.pi import PiController
from clutch_ros.control.pwlq import IntegralPwlqController, PwlqController
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams, launch_speed, pedal_target_torque
from clutch_ros.control.supervisor import ControllerParams
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.trace import DEFAULT_LOCK_BAND

__all__ = ["BATCH_STRATEGIES", "BatchMeasurement", "ReferenceBatchSample", "ReferenceBatch", "BatchController",
           "PwlqBatch", "IntegralPwlqBatch", "PiBatch", "SupervisorBatch", "DesignBatch", "make_batch_controller"]

Array = NDArray[np.float64]
Value = float | Array
"""A per-launch quantity: a float when every launch has the same, else an array of shape ``(n,)``."""


class BatchMeasurement(Protocol):
    """Arrays of shape ``(n,)`` of ``/driveline/joint_states``, as in :class:`~clutch_ros.plant.batch.BatchSample`."""

    engine_speed: Array
    clutch_speed: Array
    wheel_speed: Array
    engine_torque: Array
    clutch_torque: Array
    shaft_torque: Array


@dataclasses.dataclass(frozen=True, slots=True)
class ReferenceBatchSample:
    """The reference of every launch at one stamp; floats where all launches share the value."""

    stamp_ns: int
    r: Value
    r_d1: Value
    r_d2: Value
    r_d3: Value
    engine_launch_speed: Value
    pedal: Value


class DesignBatch:
    """Per-launch design parameters, grouped into the distinct sets.

    Parameters
    ----------
    designs : sequence of DrivelineParams
        What the controller, the supervisor and the reference of each launch see.
    """

    def __init__(self, designs: Sequence[DrivelineParams]) -> None:
        designs = list(designs)
        if not designs:
            raise ValueError("designs must not be empty")
        for k, d in enumerate(designs):
            if not isinstance(d, DrivelineParams):
                raise TypeError(f"designs[{k}] must be DrivelineParams, got {type(d).__name__}")
        index: dict[DrivelineParams, int] = {}
        by_object: dict[int, int] = {}  # the same object again is not hashed again
        self.group = np.empty(len(designs), dtype=np.intp)
        for k, d in enumerate(designs):
            g = by_object.get(id(d))
            if g is None:
                g = by_object[id(d)] = index.setdefault(d, len(index))
            self.group[k] = g
        self.unique = list(index)
        self.n = len(designs)
        if len({d.sample_time for d in self.unique}) != 1:
            raise ParameterError("sample_time", "every launch of a batch must have the same sample time")
        self.dt = self.unique[0].sample_time
        self._limit = _TorqueLimit(self)

    def value(self, of: Callable[[Any], float], objects: Sequence[Any] | None = None) -> Value:
        """``of(x)`` for the object ``x`` of each launch's design (the designs themselves by default).

        A float when there is one design, else an array of shape ``(n,)``.
        """
        objects = self.unique if objects is None else objects
        values = [float(of(x)) for x in objects]
        if len(values) == 1:
            return values[0]
        return np.array(values)[self.group]

    def field(self, name: str) -> Value:
        return self.value(lambda d: getattr(d, name))

    def engine_torque_limit(self, engine_speed: Array) -> Array:
        """:meth:`DrivelineParams.engine_torque_limit` of each launch's design at ``engine_speed`` (rad/s)."""
        return self._limit(engine_speed)


class _TorqueLimit:
    """The full-load curve of :meth:`DrivelineParams.engine_torque_limit`, vectorised in its own arithmetic."""

    def __init__(self, designs: DesignBatch) -> None:
        keys: dict[tuple[Any, ...], int] = {}
        per_design = [keys.setdefault((d.engine_curve_speed, d.engine_curve_factor, d.engine_torque_max), len(keys))
                      for d in designs.unique]
        self.curves = [(np.array(xs), np.array(fs), tmax) for xs, fs, tmax in keys]
        self.curve = np.array(per_design, dtype=np.intp)[designs.group]
        self.single = len(self.curves) == 1

    def __call__(self, w: Array) -> Array:
        if self.single:
            return _curve(w, *self.curves[0])
        out = np.empty(np.shape(w))
        for c, (xs, fs, tmax) in enumerate(self.curves):
            rows = self.curve == c
            out[rows] = _curve(w[rows], xs, fs, tmax)
        return out


def _curve(w: Array, xs: Array, fs: Array, tmax: float) -> Array:
    k = np.clip(np.searchsorted(xs, w, side="left"), 1, xs.size - 1)
    x0, f0 = xs[k - 1], fs[k - 1]
    inside = tmax * (f0 + (w - x0) / (xs[k] - x0) * (fs[k] - f0))
    return np.where(w <= xs[0], tmax * fs[0], np.where(w >= xs[-1], tmax * fs[-1], inside))


def _pedals(pedal: float | ArrayLike | None, params: ReferenceParams, n: int) -> Array:
    if pedal is None:
        return np.full(n, float(params.pedal))
    values = np.broadcast_to(np.asarray(pedal, dtype=float), (n,)).copy()
    bad = np.flatnonzero(~((values >= 0.0) & (values <= 1.0)))
    if bad.size:
        raise ParameterError("pedal", f"{values[bad[0]]!r} of launch {int(bad[0])} is outside [0, 1]")
    return values


class ReferenceBatch:
    """:class:`ReferenceGenerator` for ``n`` launches, each with its own design and pedal held for the launch.

    The reference depends on the launch only through its target (the pedal
    profile) and its pedal, so the profile is generated once per distinct
    target by the scalar arithmetic, vectorised over the targets, and spread.
    """

    def __init__(self, params: ReferenceParams | None, designs: DesignBatch,
                 pedal: float | ArrayLike | None = None) -> None:
        self.params = params or ReferenceParams()
        self.designs = designs
        self.pedal = _pedals(pedal, self.params, designs.n)
        pedals, which = np.unique(self.pedal, return_inverse=True)
        speeds = np.array([launch_speed(self.params, float(p)) for p in pedals])
        self.engine_launch_speed: Value = float(speeds[0]) if pedals.size == 1 else speeds[which]
        self.pedal_value: Value = float(pedals[0]) if pedals.size == 1 else self.pedal
        self._scalar = ReferenceGenerator(self.params, designs.unique[0])
        self._pedal_profile = self.params.profile == "pedal"
        if self._pedal_profile:
            cache: dict[tuple[int, float], float] = {}
            goals = np.array([cache.setdefault((int(g), float(p)), pedal_target_torque(
                self.params, designs.unique[g], float(p))) for g, p in zip(designs.group, self.pedal)])
            self._goals, self._which = np.unique(goals, return_inverse=True)
            p = self.params.filter_bandwidth
            self._k4, self._k3, self._k2, self._k1 = 4.0 * p, 1.5 * p, 2.0 * p / 3.0, 0.25 * p
        self.reset()

    def reset(self) -> None:
        self._time: float | None = None
        if self._pedal_profile:
            zero = np.zeros(self._goals.size)
            self._state = (zero, zero, zero, zero)

    def sample(self, stamp_ns: int) -> ReferenceBatchSample:
        """The reference of every launch at ``stamp_ns`` ns after the start (stamps in increasing order)."""
        t = stamp_ns * 1e-9
        if self._pedal_profile:
            r, r1, r2, r3 = (x[self._which] if self._goals.size > 1 else float(x[0]) for x in self._advance(t))
        else:
            r, r1, r2, r3 = self._scalar.evaluate(t)
        return ReferenceBatchSample(stamp_ns=int(stamp_ns), r=r, r_d1=r1, r_d2=r2, r_d3=r3,
                                    engine_launch_speed=self.engine_launch_speed, pedal=self.pedal_value)

    def _advance(self, t: float) -> tuple[Array, Array, Array, Array]:
        if self._time is None:
            self._time = t
        elif t < self._time:
            raise ValueError(f"sample time {t!r} s is before the previous sample {self._time!r} s; call reset()")
        span = t - self._time
        substep = ReferenceGenerator.substep
        steps = max(1, math.ceil(span / substep - 1e-9)) if span > 0.0 else 0
        h = span / steps if steps else 0.0
        state = self._state
        zero = np.zeros(self._goals.size)
        for k in range(steps):
            started = self._time + k * h >= self.params.start_delay
            state = self._rk4(state, self._goals if started else zero, h)
        self._state, self._time = state, t
        return state

    def _derivative(self, state: tuple[Array, ...], goal: Array) -> tuple[Array, Array, Array, Array]:
        r, r1, r2, r3 = state
        vmax, amax = self.params.torque_rate_max, self.params.torque_accel_max
        v_cmd = np.minimum(np.maximum(self._k1 * (goal - r), -vmax), vmax)
        a_cmd = np.minimum(np.maximum(self._k2 * (v_cmd - r1), -amax), amax)
        return r1, r2, r3, self._k4 * (self._k3 * (a_cmd - r2) - r3)

    def _rk4(self, state: tuple[Array, ...], goal: Array, h: float) -> tuple[Array, Array, Array, Array]:
        f = self._derivative
        k1 = f(state, goal)
        k2 = f(tuple(s + 0.5 * h * d for s, d in zip(state, k1)), goal)
        k3 = f(tuple(s + 0.5 * h * d for s, d in zip(state, k2)), goal)
        k4 = f(tuple(s + h * d for s, d in zip(state, k3)), goal)
        return tuple(s + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)  # type: ignore[return-value]
                     for s, a, b, c, d in zip(state, k1, k2, k3, k4))


class BatchController(Protocol):
    """A controller for ``n`` launches: ``clutch, engine, mode = law.step(y, ref)``, arrays of shape ``(n,)``."""

    name: str

    def reset(self) -> None:
        """Forget the internal state of every launch."""

    def step(self, y: BatchMeasurement, ref: ReferenceBatchSample) -> tuple[Array, Array, NDArray[np.int64]]:
        """Clutch torque demand and engine torque request (Nm) and the design-model mode (0 slip, 1 stick)."""


class PwlqBatch:
    """:class:`~clutch_ros.control.pwlq.PwlqController` (strategy ``pwlq``) for ``n`` launches.

    Parameters
    ----------
    designs : DesignBatch
        Each launch's nominal design (feedforward).
    options : mapping, optional
        Constructor options of the scalar controller (``gains_file``, ``lock_band``).
    """

    name = "pwlq"
    scalar_class: type[PwlqController] = PwlqController

    def __init__(self, designs: DesignBatch, options: Mapping[str, Any] | None = None) -> None:
        self.designs = designs
        self.laws = [self.scalar_class(d, **dict(options or {})) for d in designs.unique]
        law = self.laws[0]
        self.gains = law.gains
        self.lock_band = law.lock_band
        self.actuator = law.gains.actuator_tau is not None
        self.lead = law.gains.actuator_tau or 0.0
        ff = [x.feedforward for x in self.laws]
        coefficient = lambda name: designs.value(lambda f: getattr(f, name), ff)  # noqa: E731
        self.s2, self.s1, self.s0 = coefficient("s2"), coefficient("s1"), coefficient("s0")
        self.c2, self.c1, self.c0 = coefficient("c2"), coefficient("c1"), coefficient("c0")
        self.tau, self.inv_k = coefficient("tau"), coefficient("inv_k")
        self.inv_ratio = designs.value(lambda d: 1.0 / d.gear_ratio)
        self.reset()

    def reset(self) -> None:
        """The plain PWLQ law is static: nothing to forget."""

    def error(self, y: BatchMeasurement, ref: ReferenceBatchSample) -> tuple[Array, ...]:
        """``(e1, e2, e3, e4, e5, u1_ref, u2_ref)`` per launch, as :meth:`PwlqController.error`."""
        r, r1, r2, r3 = ref.r, ref.r_d1, ref.r_d2, ref.r_d3
        x2r = r1 * self.inv_k
        x4r = self.s2 * r2 + self.s1 * r1 + self.s0 * r
        x4_d1 = self.s2 * r3 + self.s1 * r2 + self.s0 * r1
        u1r = self.c2 * r2 + self.c1 * r1 + self.c0 * r
        u2r = self.tau * x4_d1 + x4r
        e1 = y.engine_speed - y.clutch_speed
        if self.actuator:
            e5 = y.clutch_torque - u1r
            u1r = u1r + self.lead * (self.c2 * r3 + self.c1 * r2 + self.c0 * r1)
        else:
            e5 = np.zeros_like(e1)
        e2 = y.clutch_speed * self.inv_ratio - y.wheel_speed - x2r
        return e1, e2, y.shaft_torque - r, y.engine_torque - x4r, e5, u1r, u2r

    def step(self, y: BatchMeasurement, ref: ReferenceBatchSample) -> tuple[Array, Array, NDArray[np.int64]]:
        e1, e2, e3, e4, e5, u1, u2 = self.error(y, ref)
        stick = ~((e1 > self.lock_band) | (e1 < -self.lock_band))
        (a0, b0), (a1, b1) = self.gains.slip, self.gains.stick
        if self.actuator:
            e5 = np.where(stick, 0.0, e5)
            c1 = [np.where(stick, s, g) for s, g in zip(a1, a0)]
            c2 = [np.where(stick, s, g) for s, g in zip(b1, b0)]
            u1 = u1 + (c1[0] * e1 + c1[1] * e2 + c1[2] * e3 + c1[3] * e4 + c1[4] * e5 + c1[5])
            u2 = u2 + (c2[0] * e1 + c2[1] * e2 + c2[2] * e3 + c2[3] * e4 + c2[4] * e5 + c2[5])
        else:
            c1 = [np.where(stick, s, g) for s, g in zip(a1, a0)]
            c2 = [np.where(stick, s, g) for s, g in zip(b1, b0)]
            u1 = u1 + (c1[0] * e1 + c1[1] * e2 + c1[2] * e3 + c1[3] * e4 + c1[4])
            u2 = u2 + (c2[0] * e1 + c2[1] * e2 + c2[2] * e3 + c2[3] * e4 + c2[4])
        return np.where(u1 > 0.0, u1, 0.0), u2, stick.astype(np.int64)


class IntegralPwlqBatch(PwlqBatch):
    """:class:`~clutch_ros.control.pwlq.IntegralPwlqController` (strategy ``pwlq_integral``) for ``n`` launches."""

    name = "pwlq_integral"
    scalar_class = IntegralPwlqController

    def __init__(self, designs: DesignBatch, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(designs, options)
        laws: list[IntegralPwlqController] = self.laws  # type: ignore[assignment]
        pad = (lambda row: row) if self.actuator else (lambda row: row[:4] + (0.0,) + row[4:])
        a, b = self.gains.integral  # type: ignore[misc]
        self.integral_gains = (pad(a), pad(b))
        sa, sb = self.gains.stick
        self.stick_gains = (pad(sa), pad(sb))
        self.dt = designs.dt
        self.clutch_torque_max = designs.field("clutch_torque_max")
        self.engine_torque_min = designs.field("engine_torque_min")
        self.engine_floor = designs.value(lambda d: d.engine_torque_max * min(d.engine_curve_factor))
        assert all(law.dt == self.dt for law in laws)
        self.reset()

    def reset(self) -> None:
        self.z1 = np.zeros(self.designs.n)
        self.z2 = np.zeros(self.designs.n)

    def step(self, y: BatchMeasurement, ref: ReferenceBatchSample) -> tuple[Array, Array, NDArray[np.int64]]:
        e1, e2, e3, e4, e5, u1r, u2r = self.error(y, ref)
        stick = (-self.lock_band <= e1) & (e1 <= self.lock_band)
        a, b = self.stick_gains
        s1 = u1r + (a[0] * e1 + a[1] * e2 + a[2] * e3 + a[3] * e4 + a[5])
        s2 = u2r + (b[0] * e1 + b[1] * e2 + b[2] * e3 + b[3] * e4 + b[5])
        a, b = self.integral_gains
        z1, z2 = self.z1, self.z2
        g1 = u1r + (a[0] * e1 + a[1] * e2 + a[2] * e3 + a[3] * e4 + a[4] * e5 + a[5] * z1 + a[6] * z2 + a[7])
        g2 = u2r + (b[0] * e1 + b[1] * e2 + b[2] * e3 + b[3] * e4 + b[4] * e5 + b[5] * z1 + b[6] * z2 + b[7])
        dz1, dz2 = self.dt * e1, self.dt * e3
        du1 = a[5] * dz1 + a[6] * dz2
        du2 = b[5] * dz1 + b[6] * dz2
        saturated = (((g1 >= self.clutch_torque_max) & (du1 > 0.0)) | ((g1 <= 0.0) & (du1 < 0.0))
                     | ((g2 <= self.engine_torque_min) & (du2 < 0.0)))
        check = ~saturated & (du2 > 0.0) & (g2 >= self.engine_floor)
        if np.any(check):
            saturated = saturated | (check & (g2 >= self.designs.engine_torque_limit(y.engine_speed)))
        integrate = ~stick & ~saturated
        self.z1 = np.where(stick, 0.0, np.where(integrate, z1 + dz1, z1))
        self.z2 = np.where(stick, 0.0, np.where(integrate, z2 + dz2, z2))
        u1 = np.where(stick, s1, g1)
        u2 = np.where(stick, s2, g2)
        return np.where(u1 > 0.0, u1, 0.0), u2, stick.astype(np.int64)


class PiBatch:
    """:class:`~clutch_ros.control.pi.PiController` (strategy ``pi``) for ``n`` launches.

    Parameters
    ----------
    designs : DesignBatch
        Each launch's design (ratio, idle speed, clutch limits, engine map).
    options : mapping, optional
        Fields of :class:`~clutch_ros.control.pi.PiParams`.
    """

    name = "pi"

    def __init__(self, designs: DesignBatch, options: Mapping[str, Any] | None = None) -> None:
        self.designs = designs
        self.laws = [PiController(d, **dict(options or {})) for d in designs.unique]
        self.params = self.laws[0].params
        self.dt = designs.dt
        self.idle_speed = designs.field("idle_speed")
        self.clutch_torque_max = designs.field("clutch_torque_max")
        self.engine_torque_min = designs.field("engine_torque_min")
        self.gear_ratio = designs.field("gear_ratio")
        self.step_limit = designs.value(lambda d: d.clutch_rate_max * d.sample_time)
        self.reset()

    def reset(self) -> None:
        n = self.designs.n
        self.integral = np.zeros(n)
        self.launch_speed: Array | None = None
        self.previous_demand = np.zeros(n)

    def step(self, y: BatchMeasurement, ref: ReferenceBatchSample) -> tuple[Array, Array, NDArray[np.int64]]:
        p, dt = self.params, self.dt
        slew = p.pi_launch_speed_slew
        if slew == 0.0:
            self.launch_speed = np.broadcast_to(np.asarray(ref.engine_launch_speed, dtype=float),
                                                (self.designs.n,)).copy()
        elif self.launch_speed is None:
            self.launch_speed = np.array(y.engine_speed, dtype=float)
        else:
            step = slew * dt
            self.launch_speed = self.launch_speed + np.minimum(
                np.maximum(ref.engine_launch_speed - self.launch_speed, -step), step)
        reference_speed = np.maximum(np.maximum(self.launch_speed, self.idle_speed), y.clutch_speed)
        error = y.engine_speed - reference_speed

        feedforward = p.pi_torque_feedforward * y.engine_torque
        integral = self.integral + p.pi_speed_ki * error * dt
        unlimited = feedforward + p.pi_speed_kp * error + integral
        lower = np.maximum(0.0, self.previous_demand - self.step_limit)
        upper = np.minimum(self.clutch_torque_max, self.previous_demand + self.step_limit)
        demand = np.minimum(np.maximum(unlimited, lower), upper)
        pushing = ((unlimited > demand) & (error > 0.0)) | ((unlimited < demand) & (error < 0.0))
        self.integral = np.where(pushing, self.integral, integral)
        self.previous_demand = demand

        engine_request = ref.r / self.gear_ratio
        engine_request = np.minimum(np.maximum(engine_request, self.engine_torque_min),
                                    self.designs.engine_torque_limit(y.engine_speed))
        mode = (np.abs(y.engine_speed - y.clutch_speed) < DEFAULT_LOCK_BAND).astype(np.int64)
        return demand, np.broadcast_to(engine_request, demand.shape), mode


BATCH_STRATEGIES: dict[str, type] = {"pwlq": PwlqBatch, "pwlq_integral": IntegralPwlqBatch, "pi": PiBatch}
"""Strategies with a batched controller, by name."""


def make_batch_controller(name: str, designs: DesignBatch,
                          options: Mapping[str, Any] | None = None) -> PwlqBatch | PiBatch:
    """The batched controller of strategy ``name`` for ``designs``."""
    try:
        cls = BATCH_STRATEGIES[name]
    except KeyError:
        if name not in STRATEGIES:
            raise UnknownStrategyError(name) from None
        raise ParameterError("controller", f"strategy {name!r} has no batched controller; batched are "
                                           f"{', '.join(BATCH_STRATEGIES)}") from None
    return cls(designs, options)  # type: ignore[no-any-return]


class SupervisorBatch:
    """:class:`~clutch_ros.control.supervisor.Supervisor` for ``n`` launches, without strategy switching.

    Per sample: the controller's command, the stall guard while the clutch
    slips, the ramp to full clamp after a confirmed lock-up, and the actuator
    limits, each with the scalar supervisor's rule and arithmetic.
    """

    def __init__(self, controller: PwlqBatch | PiBatch, designs: DesignBatch,
                 params: ControllerParams | None = None) -> None:
        self.controller = controller
        self.designs = designs
        self.params = params or ControllerParams()
        self.dt = designs.dt
        self.clutch_torque_max = designs.field("clutch_torque_max")
        self.engine_torque_min = designs.field("engine_torque_min")
        self.engine_torque_max = designs.field("engine_torque_max")
        self.engine_inertia = designs.field("engine_inertia")
        self.reset()

    def reset(self) -> None:
        n = self.designs.n
        self.controller.reset()
        self.locked = np.zeros(n, dtype=bool)
        self.band_count = np.zeros(n, dtype=np.int64)
        self.clamp = np.zeros(n)
        self.guarding = np.zeros(n, dtype=bool)
        self.guard_samples = np.zeros(n, dtype=np.int64)
        self.last_clutch: Array | None = None

    def step(self, y: BatchMeasurement, ref: ReferenceBatchSample) -> tuple[Array, Array, NDArray[np.int64]]:
        """Supervised clutch demand and engine request (Nm) and the controller's mode, per launch."""
        clutch, engine, mode = self.controller.step(y, ref)
        p = self.params
        inside = np.abs(y.engine_speed - y.clutch_speed) < p.lock_band
        self.band_count = np.where(inside, self.band_count + 1, 0)
        self.locked &= inside
        clutch, engine = self._stall_guard(y, clutch, engine)
        confirmed = ~self.locked & (self.band_count >= p.lock_confirm_samples)
        if np.any(confirmed):
            start = clutch if self.last_clutch is None else self.last_clutch
            self.clamp = np.where(confirmed, start, self.clamp)
            self.locked = self.locked | confirmed
        if np.any(self.locked):
            raised = np.minimum(self.clutch_torque_max, self.clamp + p.clamp_rate * self.dt)
            self.clamp = np.where(self.locked, raised, self.clamp)
            clutch = np.where(self.locked, np.maximum(clutch, self.clamp), clutch)
        clutch = np.minimum(np.maximum(clutch, 0.0), self.clutch_torque_max)
        engine = np.minimum(np.maximum(engine, self.engine_torque_min),
                            self.designs.engine_torque_limit(y.engine_speed))
        self.last_clutch = clutch
        return clutch, engine, mode

    def _stall_guard(self, y: BatchMeasurement, clutch: Array, engine: Array) -> tuple[Array, Array]:
        p = self.params
        if p.stall_guard_speed <= 0.0:
            self.guarding = np.zeros(self.designs.n, dtype=bool)
            return clutch, engine
        limit = y.engine_torque + self.engine_inertia * (y.engine_speed - p.stall_guard_speed) / p.stall_guard_horizon
        excess = y.clutch_torque - limit
        self.guarding = ~self.locked & (self.band_count == 0) & (excess > 0.0)
        self.guard_samples += self.guarding
        if not self.guarding.any():
            return clutch, engine
        return (np.where(self.guarding, clutch - p.stall_guard_gain * excess, clutch),
                np.where(self.guarding, self.engine_torque_max, engine))
