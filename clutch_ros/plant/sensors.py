"""What a production transmission controller measures of the driveline.

:class:`SensorModel` maps a true :class:`~clutch_ros.plant.base.PlantSample`
to the :class:`~clutch_ros.core.signals.Measurement` a transmission control
unit (TCU) would have at the same sample time. With ``sensor_model='ideal'`` it
returns the true values unchanged. With ``sensor_model='production'``:

* **speeds** come from tooth wheels: the engine speed from the crank wheel,
  the clutch speed from the gearbox input-shaft sensor, the wheel speed from an
  ABS sensor. The wheel angle is integrated from the true speed (linear within
  a sample); a tooth edge is seen when the angle passes a multiple of the
  pitch :math:`2\\pi/N`, at a time quantised to the capture timer. The speed is
  either the teeth counted in the last sample window times the pitch over the
  window (``count``) or the pitch over the time between edges (``period``):
  :math:`(n - 1)\\, 2\\pi/N / (t_{last} - t_{first})` for the :math:`n \\ge 2`
  edges in the window, else :math:`2\\pi/N / \\max(t_{last} - t_{prev}, t - t_{last})`.
  Below the sensor's minimum speed the value is NaN (dropout). White noise is
  added;
* **engine torque** is the engine controller's estimate sent over CAN: the
  true torque through a first-order lag, with a gain error, a bias and noise;
* **clutch torque** is what the actuator characteristic gives at the nominal
  friction coefficient: the actuator's capacity in torque units at
  ``clutch_mu_nominal`` (the torque it would transmit while slipping if the
  lining had the nominal mu), with noise. It is not the transmitted torque
  (different while the clutch sticks, and off by mu / mu_nominal while it slips);
* **shaft torque** is not measured: ``shaft_torque`` is NaN under ``production``;
* every channel reaches the TCU a whole number of 10 ms samples late (sample
  and bus delays): the value at sample ``k`` was taken at ``k - delay``; NaN
  until the first value arrives.

NaN means "no value this sample" in every channel. The random numbers come from
one ``numpy.random.Generator`` seeded with ``seed``: a run is reproducible, and
:meth:`SensorModel.reset` starts the same sequence again.

A :class:`SensorFault` makes one channel fail from a given time (frozen at its
last value, dropped to NaN, or an offset added), for fault-detection tests.

The numbers and their sources are listed in docs/estimation.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import ClassVar

import numpy as np

from clutch_ros.core.params import DrivelineParams, ParameterError, ParamsBase, spec
from clutch_ros.core.signals import Measurement
from clutch_ros.core.trace import RunTrace
from clutch_ros.plant.base import PlantSample, actuator_response, rate_limit

__all__ = ["SensorParams", "SensorFault", "SensorModel", "ToothWheel", "SPEED_METHODS", "CHANNELS",
           "FAULT_KINDS", "samples_from_trace"]

SPEED_METHODS = ("period", "count")
CHANNELS = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque")
FAULT_KINDS = ("frozen", "dropped", "offset")


@dataclasses.dataclass(frozen=True)
class SensorParams(ParamsBase):
    """The sensors of a production launch controller (sources in docs/estimation.md).

    Delays count samples of ``sample_time`` (10 ms). Noise values are standard
    deviations of white Gaussian noise.
    """

    node_name: ClassVar[str] = "plant"

    sensor_model: str = spec("ideal", "ideal: the true plant values; production: tooth wheels, dropout, noise, "
                             "delays, the ECU's torque estimate, the actuator's torque at nominal mu, no shaft torque",
                             choices=("ideal", "production"))
    seed: int = spec(0, "seed of the sensor noise and of the tooth wheels' initial angles", lo=0, hi=2**31 - 1)
    sample_time: float = spec(0.01, "sample time of the TCU (the speed window)", unit="s", lo=1e-4, hi=0.1)
    edge_timer_resolution: float = spec(1e-6, "resolution of the edge capture timer; assumption (a 1 MHz "
                                        "capture timer)", unit="s", lo=0.0, hi=1e-3)

    engine_teeth: int = spec(60, "teeth of the crank wheel: the 60-2 wheel of Bosch engine management (Bosch "
                             "Automotive Handbook, 2014); the missing-tooth gap is taken as bridged by the ECU",
                             lo=1, hi=1000)
    engine_speed_method: str = spec("period", "engine speed from the edge times (period) or the teeth in the "
                                    "window (count)", choices=SPEED_METHODS)
    engine_speed_min: float = spec(5.0, "engine speed below which the crank signal is lost; assumption", unit="rad/s",
                                   lo=0.0, hi=200.0)
    engine_speed_noise: float = spec(0.3, "noise on the engine speed (tooth pitch errors, torsional crank vibration); "
                                     "assumption", unit="rad/s", lo=0.0, hi=50.0)
    engine_speed_delay: int = spec(1, "samples the engine speed is late: one 10 ms CAN cycle from the engine ECU "
                                   "(Bosch Automotive Handbook, 2014: CAN powertrain messages at 10 ms)", lo=0, hi=20)

    clutch_teeth: int = spec(36, "teeth the gearbox input-shaft sensor reads; assumption", lo=1, hi=1000)
    clutch_speed_method: str = spec("period", "clutch speed from the edge times (period) or the teeth in the "
                                    "window (count)", choices=SPEED_METHODS)
    clutch_speed_min: float = spec(3.0, "input-shaft speed below which the Hall sensor loses the signal; assumption",
                                   unit="rad/s", lo=0.0, hi=200.0)
    clutch_speed_noise: float = spec(0.2, "noise on the clutch speed; assumption", unit="rad/s", lo=0.0, hi=50.0)
    clutch_speed_delay: int = spec(0, "samples the clutch speed is late: read by the TCU itself; assumption",
                                   lo=0, hi=20)

    wheel_teeth: int = spec(48, "teeth of the ABS pulse wheel (Bosch Automotive Handbook, 2014: about 48)",
                            lo=1, hi=1000)
    wheel_speed_method: str = spec("period", "wheel speed from the edge times (period) or the teeth in the window "
                                   "(count)", choices=SPEED_METHODS)
    wheel_speed_min: float = spec(2.0, "wheel speed below which the ABS signal drops out (2 rad/s is 2 km/h at "
                                  "0.28 m radius); assumption, the order of a passive inductive sensor's minimum",
                                  unit="rad/s", lo=0.0, hi=50.0)
    wheel_speed_noise: float = spec(0.05, "noise on the wheel speed; assumption", unit="rad/s", lo=0.0, hi=10.0)
    wheel_speed_delay: int = spec(2, "samples the wheel speed is late: the ABS ECU's processing and one 10 ms CAN "
                                  "cycle; assumption", lo=0, hi=20)

    engine_torque_lag: float = spec(0.02, "time constant of the ECU's torque estimate behind the true torque; "
                                    "assumption", unit="s", lo=0.0, hi=1.0)
    engine_torque_bias: float = spec(4.0, "offset of the ECU's torque estimate (3 % of the 130 Nm peak; the CAN "
                                     "torque signal is accurate to about 5-10 %, Bosch Automotive Handbook, 2014)",
                                     unit="Nm", lo=-100.0, hi=100.0)
    engine_torque_gain_error: float = spec(0.03, "relative gain error of the ECU's torque estimate (within the "
                                           "5-10 % accuracy, Bosch Automotive Handbook, 2014)", lo=-0.5, hi=0.5)
    engine_torque_noise: float = spec(1.0, "noise on the ECU's torque estimate; assumption", unit="Nm",
                                      lo=0.0, hi=100.0)
    engine_torque_delay: int = spec(1, "samples the torque estimate is late: one 10 ms CAN cycle (Bosch Automotive "
                                    "Handbook, 2014)", lo=0, hi=20)

    clutch_torque_noise: float = spec(0.5, "noise on the actuator's torque (position sensor through the "
                                      "characteristic); assumption", unit="Nm", lo=0.0, hi=100.0)
    clutch_torque_delay: int = spec(0, "samples the actuator's torque is late: read by the TCU itself; assumption",
                                    lo=0, hi=20)

    fault_channel: str = spec("", "channel to fail (a SensorFault injected from fault_start on); empty for none",
                              choices=("", *CHANNELS))
    fault_kind: str = spec("dropped", "how fault_channel fails: frozen (repeats its last value), dropped (NaN) or "
                           "offset (fault_offset added)", choices=FAULT_KINDS)
    fault_start: float = spec(0.5, "time of the launch at which fault_channel fails", unit="s", lo=0.0, hi=1e4)
    fault_offset: float = spec(20.0, "what an offset fault adds, in the channel's unit", lo=-1e4, hi=1e4)

    def injected(self) -> tuple[SensorFault, ...]:
        """The fault the ``fault_*`` parameters ask for, if any."""
        if not self.fault_channel:
            return ()
        return (SensorFault(self.fault_channel, self.fault_kind, self.fault_start, self.fault_offset),)

    def delay(self, channel: str) -> int:
        """The delay (samples) of ``channel``, one of :data:`CHANNELS`; 0 under ``ideal``."""
        if channel not in CHANNELS:
            raise ParameterError("channel", f"{channel!r} is not one of {', '.join(CHANNELS)}")
        return 0 if self.sensor_model == "ideal" else int(getattr(self, f"{channel}_delay"))


@dataclasses.dataclass(frozen=True)
class SensorFault:
    """One channel fails from ``start`` (s) on.

    ``kind`` is ``'frozen'`` (the channel repeats its last value before
    ``start``), ``'dropped'`` (NaN) or ``'offset'`` (``offset`` added, in the
    channel's unit: a bias step of the engine torque estimate). Applied to the
    value the TCU receives, after the delays.
    """

    channel: str
    kind: str
    start: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        if self.channel not in CHANNELS:
            raise ParameterError("channel", f"{self.channel!r} is not one of {', '.join(CHANNELS)}")
        if self.kind not in FAULT_KINDS:
            raise ParameterError("kind", f"{self.kind!r} is not one of {', '.join(FAULT_KINDS)}")
        if not math.isfinite(self.start):
            raise ParameterError("start", f"must be finite, got {self.start!r}")
        if not math.isfinite(self.offset):
            raise ParameterError("offset", f"must be finite, got {self.offset!r}")


class ToothWheel:
    """Speed from the edges of a wheel of ``teeth`` teeth, sampled every ``window`` seconds.

    :meth:`step` takes the true speed at the last and at the new sample time
    (rad/s; the magnitude is used, as a passive sensor does not see the
    direction), advances the angle with the speed linear in between, and
    returns the measured speed at the new sample time, NaN below ``min_speed``.
    """

    def __init__(self, *, teeth: int, window: float, method: str, min_speed: float, resolution: float,
                 phase: float = 0.0) -> None:
        if method not in SPEED_METHODS:
            raise ParameterError("method", f"{method!r} is not one of {', '.join(SPEED_METHODS)}")
        self.pitch = 2.0 * math.pi / teeth
        self.window = window
        self.method = method
        self.min_speed = min_speed
        self.resolution = resolution
        self.phase = phase
        self.reset()

    def reset(self) -> None:
        self.angle = self.phase * self.pitch  # angle past the last edge position 0, in [0, pitch)
        self.edges: deque[float] = deque(maxlen=2)  # the last two edge times

    def _quantise(self, t: float) -> float:
        r = self.resolution
        return round(t / r) * r if r > 0.0 else t

    def step(self, t0: float, t1: float, w0: float, w1: float) -> float:
        """Advance from ``t0`` to ``t1`` (s) with the speed going from ``w0`` to ``w1`` (rad/s)."""
        w0, w1 = abs(w0), abs(w1)
        h = t1 - t0
        a = (w1 - w0) / h if h > 0.0 else 0.0
        pitch = self.pitch
        travel = w0 * h + 0.5 * a * h * h
        start = self.angle
        n = int(math.floor((start + travel) / pitch))  # edges crossed in (t0, t1]
        first = last = math.nan
        if n > 0:
            first = self._quantise(t0 + _time_to(pitch - start, w0, a))
            last = first if n == 1 else self._quantise(t0 + _time_to(n * pitch - start, w0, a))
            if n == 1:
                self.edges.append(last)
            else:
                self.edges.append(self._quantise(t0 + _time_to((n - 1) * pitch - start, w0, a)))
                self.edges.append(last)
        self.angle = start + travel - n * pitch
        if self.method == "count":
            speed = n * pitch / self.window
        elif n >= 2 and last > first:
            speed = (n - 1) * pitch / (last - first)
        elif len(self.edges) == 2 and self.edges[1] > self.edges[0]:
            speed = pitch / max(self.edges[1] - self.edges[0], t1 - self.edges[1])
        else:
            speed = 0.0
        return speed if speed >= self.min_speed else math.nan


def _time_to(angle: float, w0: float, a: float) -> float:
    """Time to travel ``angle`` (rad) from speed ``w0`` with constant acceleration ``a``."""
    if abs(a) < 1e-12:
        return angle / w0 if w0 > 0.0 else 0.0
    disc = w0 * w0 + 2.0 * a * angle
    root = math.sqrt(disc) if disc > 0.0 else 0.0
    return 2.0 * angle / (w0 + root) if w0 + root > 0.0 else 0.0


class SensorModel:
    """Measured samples of a true plant, ideal or production (see the module docstring).

    Parameters
    ----------
    params : SensorParams
        The sensors.
    plant : DrivelineParams
        The true plant (its ``clutch_mu`` and ``clutch_mu_nominal`` give the
        actuator's torque at nominal mu from the true capacity).
    faults : sequence of SensorFault, optional
        Channel failures to inject.
    """

    def __init__(self, params: SensorParams, plant: DrivelineParams, *,
                 faults: tuple[SensorFault, ...] | list[SensorFault] = ()) -> None:
        self.params = params
        self.plant = plant
        self.faults = tuple(faults) + params.injected()
        self._nominal = plant.clutch_mu_nominal / plant.clutch_mu
        self.reset()

    def reset(self) -> None:
        """Start again: same seed, same noise and tooth phases; empty delay lines."""
        q = self.params
        self.rng = np.random.default_rng(q.seed)
        phases = self.rng.random(3)
        self.wheels = {name: ToothWheel(teeth=getattr(q, f"{name}_teeth"), window=q.sample_time,
                                        method=getattr(q, f"{name}_speed_method"),
                                        min_speed=getattr(q, f"{name}_speed_min"),
                                        resolution=q.edge_timer_resolution, phase=float(phase))
                       for name, phase in zip(("engine", "clutch", "wheel"), phases)}
        self._previous: PlantSample | None = None
        self._torque_state = math.nan
        self._lines = {c: deque([math.nan] * q.delay(c), maxlen=q.delay(c) + 1) for c in CHANNELS}
        self._held: dict[str, float] = {}

    def measure(self, sample: PlantSample) -> Measurement:
        """The measurement the TCU has at ``sample.stamp_ns``; call once per sample, in time order."""
        if self.params.sensor_model == "ideal":
            return self._faulty(sample.measurement())
        q, rng = self.params, self.rng
        previous = self._previous
        t1 = sample.time
        speeds = {"engine": sample.engine_speed, "clutch": sample.clutch_speed, "wheel": sample.wheel_speed}
        raw: dict[str, float] = {}
        for name, wheel in self.wheels.items():
            if previous is None:
                value = math.nan
            else:
                w0 = {"engine": previous.engine_speed, "clutch": previous.clutch_speed,
                      "wheel": previous.wheel_speed}[name]
                value = wheel.step(previous.time, t1, w0, speeds[name])
            noise = rng.standard_normal() * getattr(q, f"{name}_speed_noise")
            raw[f"{name}_speed"] = value + noise if math.isfinite(value) else math.nan
        # ECU torque estimate: first-order lag (exact for a torque held over the sample), gain error, bias
        if previous is None or not math.isfinite(self._torque_state):
            self._torque_state = sample.engine_torque
        elif q.engine_torque_lag > 0.0:
            decay = math.exp(-(t1 - previous.time) / q.engine_torque_lag)
            self._torque_state = sample.engine_torque + (self._torque_state - sample.engine_torque) * decay
        else:
            self._torque_state = sample.engine_torque
        raw["engine_torque"] = ((1.0 + q.engine_torque_gain_error) * self._torque_state + q.engine_torque_bias
                                + rng.standard_normal() * q.engine_torque_noise)
        raw["clutch_torque"] = sample.clutch_capacity * self._nominal + rng.standard_normal() * q.clutch_torque_noise
        self._previous = sample
        delayed = {}
        for channel in CHANNELS:
            line = self._lines[channel]
            line.append(raw[channel])
            delayed[channel] = line[0]
        return self._faulty(Measurement(stamp_ns=sample.stamp_ns, shaft_torque=math.nan, **delayed))

    def _faulty(self, y: Measurement) -> Measurement:
        if not self.faults:
            return y
        values = {c: getattr(y, c) for c in CHANNELS}
        t = y.time
        for fault in self.faults:
            c = fault.channel
            if t < fault.start:
                self._held[c] = values[c]
            elif fault.kind == "frozen":
                values[c] = self._held.get(c, math.nan)
            elif fault.kind == "dropped":
                values[c] = math.nan
            else:
                values[c] = values[c] + fault.offset
        return dataclasses.replace(y, **values)


def samples_from_trace(trace: RunTrace, plant: DrivelineParams) -> list[PlantSample]:
    """Plant samples rebuilt from a :class:`~clutch_ros.core.trace.RunTrace` of the reduced plant.

    The trace holds the true speeds and torques and the commands; the actuator
    set point and capacity are replayed from the recorded clutch commands with
    the plant's own rate limit and lag (the actuator does not depend on the
    clutch mode), so ``clutch_capacity`` and ``clutch_demand`` are what the
    plant had. Angles are zero (:class:`SensorModel` integrates the speeds).
    """
    p = plant
    gain = p.clutch_mu / p.clutch_mu_nominal
    dt = p.sample_time
    t = np.asarray(trace.time)
    command = np.asarray(trace.clutch_demand)
    cols = {name: np.asarray(getattr(trace, name)) for name in
            ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque",
             "vehicle_speed", "vehicle_accel", "locked", "stalled")}
    capacity = demand = 0.0
    samples = []
    for k in range(t.size):
        samples.append(PlantSample(
            stamp_ns=int(round(t[k] * 1e9)), engine_speed=float(cols["engine_speed"][k]),
            clutch_speed=float(cols["clutch_speed"][k]), wheel_speed=float(cols["wheel_speed"][k]),
            engine_angle=0.0, clutch_angle=0.0, wheel_angle=0.0, engine_torque=float(cols["engine_torque"][k]),
            clutch_torque=float(cols["clutch_torque"][k]), shaft_torque=float(cols["shaft_torque"][k]),
            clutch_capacity=gain * capacity, clutch_demand=demand, vehicle_speed=float(cols["vehicle_speed"][k]),
            vehicle_accel=float(cols["vehicle_accel"][k]), locked=bool(cols["locked"][k]),
            stalled=bool(cols["stalled"][k]), disc_speed=float(cols["clutch_speed"][k])))
        goal = min(max(float(command[k]), 0.0), p.clutch_torque_max) if math.isfinite(command[k]) else demand
        target = rate_limit(demand, goal, p.clutch_rate_max * dt)
        rate = (target - demand) / dt
        _, capacity, _ = actuator_response(p, engine_torque=0.0, engine_target=0.0, capacity=capacity,
                                           demand=demand, demand_rate=rate, elapsed=dt)
        demand = target
    return samples
