"""A slip/stick Kalman filter of the reduced driveline on production measurements.

State, with :math:`\\theta = \\mu / \\mu_{nom}` the ratio of the true to the
nominal friction coefficient:

.. math::

    z = [\\omega_e, \\omega_c, \\omega_v, T_s, T_e, T_m, \\theta],

where :math:`T_m` is the engine controller's torque estimate, the engine
torque through the estimate's lag :math:`\\tau_m` (``engine_torque_lag`` of
the sensors). In slip (sign :math:`s` of the slip speed), with :math:`c` the
actuator's capacity at nominal mu,

.. math::

    J_e \\dot\\omega_e = T_e - s \\theta c, \\quad
    \\frac{J_d}{i} \\dot\\omega_c = i s \\theta c - T_s - b_s (\\omega_c/i - \\omega_v), \\quad
    J_v \\dot\\omega_v = T_s + b_s (\\omega_c/i - \\omega_v) - T_{load}, \\quad
    \\dot T_s = k_s (\\omega_c/i - \\omega_v),

    \\dot T_e = (\\hat T_e - T_e)/\\tau, \\quad \\dot T_m = (T_e - T_m)/\\tau_m, \\quad \\dot\\theta = 0;

stuck, :math:`\\omega_e = \\omega_c` move together,
:math:`(J_{tot}/i)\\dot\\omega = i T_e - T_s - b_s(\\omega_c/i - \\omega_v)`, and
:math:`\\theta` neither acts nor changes. Each mode is discretised by zero-order
hold at the sample time; :math:`\\theta c` enters as the held input
:math:`c` times the state :math:`\\theta`, so the slip map stays linear in
:math:`z` (the column of :math:`\\theta` is the clutch-torque input column
times :math:`s \\bar c`). The inputs are the commands: the engine target
:math:`\\hat T_e` follows from the engine request through the engine
controller (:func:`~clutch_ros.plant.base.engine_request` at the estimated
engine speed), and :math:`\\bar c`, the mean capacity over the sample, from
the clutch demand through the actuator's rate limit and lag
(:func:`~clutch_ros.plant.base.actuator_response`), as the actuator is
specified at nominal mu. :math:`\\theta` is observable only while slipping; it
keeps its value (and variance) while stuck.

Measurements: the three speeds, the engine torque estimate (as :math:`T_m`,
its gain error and bias left to the noise), and, stuck, the pseudo-measurement
:math:`\\omega_e - \\omega_c = 0`. A speed from a tooth wheel is a mean over
its averaging span, so it is modelled as the speed :math:`L` earlier,
:math:`y = \\omega - L \\dot\\omega`, with :math:`L` half the span (the window,
or the time between edges when that is longer). A tooth wheel does not see
the direction of turning, so the reading is :math:`|y|`. It is taken as negative
when the predicted :math:`y` is negative and the speed estimated at the last
sample was below the sensor's minimum speed plus ``dropped_margin`` or
negative: a shaft that swings backwards through zero at the start of a launch
is otherwise read as turning forwards, while a speed does not reverse within
one sample from above that band (a prediction that says so is the model's
error, as at a stick-to-slip switch with the shaft wound up). Channels arrive late by their
known delays; the filter runs ``D`` samples behind (``D`` the largest delay),
where every channel of that sample has arrived, and the estimate it returns is
predicted forward over the last ``D`` commands to the current sample.

The mode is decided from the estimate: slip becomes stick when the estimated
slip speed is within ``stick_band`` or changes sign, and the torque the stuck clutch would carry
is within its static capacity; stick becomes slip when that torque exceeds the
static capacity, or the measured slip speed exceeds ``slip_band`` for two
samples in a row.

Health: the NIS of every update and its mean over ``nis_window`` samples; the
filter is flagged ``diverged`` when the windowed NIS exceeds its chi-square
bound (probability ``1 - nis_confidence`` for a consistent filter) or the state
or covariance is not finite. Sensor faults, each latched and then left out of
the update:

* a speed channel is **frozen** when it repeats its value bit for bit for
  ``frozen_samples`` samples while the estimated speed moved by more than
  ``frozen_motion``;
* a speed channel is **dropped** when it is NaN for ``dropped_samples`` samples
  while the estimated speed is above the sensor's minimum speed by
  ``dropped_margin`` and so is either the channel's last reading (the initial
  estimate before its first one) or the estimate less three of its standard
  deviations. A signal that fades below the minimum speed is the sensor's
  normal dropout while the estimate may be wrong; a dropped one vanishes from a
  speed the sensor resolves, or stays absent where the filter is sure it would;
* the engine torque estimate is **biased** when a two-sided CUSUM of its
  normalised innovation less the innovation's slow mean (time constant
  ``bias_baseline_time``: the estimate's constant bias, and the slow model
  error of a plant the filter does not describe, are no fault; a step is),
  with drift ``bias_drift`` and threshold ``bias_threshold``, crosses. For
  ``bias_hold_time`` after a mode switch of the filter, the CUSUM is held at
  zero and the slow mean follows the innovation with a quarter of that time as
  its time constant: the innovation steps at a switch (or a wrong switch)
  because the model does, not the sensor.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from clutch_ros.core.params import DrivelineParams, ParamsBase, spec
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.estimation.kalman import predict, update
from clutch_ros.plant.base import TorqueLimit, actuator_response, engine_request, rate_limit
from clutch_ros.plant.sensors import SensorParams

__all__ = ["EstimatorParams", "EstimatorHealth", "Estimate", "DrivelineEstimator", "STATE_NAMES", "SLIP", "STICK"]

STATE_NAMES = ("w_e", "w_c", "w_v", "T_s", "T_e", "T_m", "theta")
"""The filter state: speeds (rad/s), shaft, engine and ECU-estimate torques (Nm), mu / mu_nominal."""
WE, WC, WV, TS, TE, TM, TH = range(7)
NX = 7
SLIP, STICK = 0, 1
SPEEDS = ("engine_speed", "clutch_speed", "wheel_speed")
_SENSOR = {"engine_speed": "engine", "clutch_speed": "clutch", "wheel_speed": "wheel"}
_ROWS = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque")  # measurement rows, then the pseudo row


@dataclasses.dataclass(frozen=True)
class EstimatorParams(ParamsBase):
    """Noise model, mode logic, health and fault-detection settings of :class:`DrivelineEstimator`.

    Measurement noise is a standard deviation per sample; process noise a
    standard deviation of the state change per sample.
    """

    node_name: ClassVar[str] = "estimator"

    engine_speed_sigma: float = spec(0.5, "engine-speed measurement noise", unit="rad/s", lo=1e-4, hi=100.0)
    clutch_speed_sigma: float = spec(0.3, "clutch-speed measurement noise", unit="rad/s", lo=1e-4, hi=100.0)
    wheel_speed_sigma: float = spec(0.1, "wheel-speed measurement noise", unit="rad/s", lo=1e-4, hi=100.0)
    engine_torque_sigma: float = spec(6.5, "engine-torque estimate noise: the 5 % accuracy of the CAN torque signal "
                                      "at the 130 Nm peak, bias and gain error included", unit="Nm",
                                      lo=1e-3, hi=500.0)
    stick_sigma: float = spec(0.05, "noise of the stuck pseudo-measurement w_e - w_c = 0", unit="rad/s",
                              lo=1e-6, hi=10.0)
    speed_process: float = spec(0.02, "process noise of the engine and clutch speeds", unit="rad/s", lo=0.0, hi=100.0)
    wheel_speed_process: float = spec(0.002, "process noise of the wheel speed", unit="rad/s", lo=0.0, hi=100.0)
    shaft_torque_process: float = spec(2.0, "process noise of the shaft torque", unit="Nm", lo=0.0, hi=1000.0)
    engine_torque_process: float = spec(1.0, "process noise of the engine torque (map and lag errors)", unit="Nm",
                                        lo=0.0, hi=1000.0)
    mu_ratio_process: float = spec(0.002, "process noise of mu / mu_nominal while slipping", lo=0.0, hi=1.0)
    mu_ratio_sigma0: float = spec(0.5, "initial standard deviation of mu / mu_nominal", lo=1e-3, hi=10.0)
    stick_band: float = spec(0.5, "estimated slip speed below which (or when it changes sign) the filter may "
                             "switch to stick", unit="rad/s",
                             lo=0.0, hi=50.0)
    slip_band: float = spec(3.0, "measured slip speed above which the filter switches back to slip",
                            unit="rad/s", lo=0.0, hi=100.0)
    nis_window: int = spec(50, "samples of the windowed NIS", lo=1, hi=10000)
    nis_confidence: float = spec(0.9999, "chi-square confidence of the divergence bound on the windowed NIS",
                                 lo=0.5, hi=1.0 - 1e-12)
    frozen_samples: int = spec(5, "bit-identical samples of a speed channel that make it frozen", lo=2, hi=1000)
    frozen_motion: float = spec(1.0, "estimated speed change over those samples that makes a repeat a fault",
                                unit="rad/s", lo=0.0, hi=100.0)
    dropped_samples: int = spec(5, "NaN samples of a speed channel above its minimum speed that make it dropped",
                                lo=1, hi=1000)
    dropped_margin: float = spec(3.0, "how far above the sensor's minimum speed the estimate and the channel's last "
                                 "reading must be for a NaN to count", unit="rad/s", lo=0.0, hi=100.0)
    bias_drift: float = spec(1.0, "CUSUM drift on the normalised engine-torque innovation", lo=0.0, hi=100.0)
    bias_threshold: float = spec(5.0, "CUSUM threshold of the engine-torque bias alarm", lo=0.1, hi=1e4)
    bias_hold_time: float = spec(0.1, "time after a mode switch of the filter during which the engine-torque CUSUM "
                                 "is held at zero and its slow mean follows the innovation with a quarter of this "
                                 "time as time constant (the model's step at a switch is no sensor fault)", unit="s",
                                 lo=0.0, hi=10.0)
    bias_baseline_time: float = spec(0.1, "time constant of the slow mean of the normalised engine-torque innovation "
                                     "(the estimate's constant bias) the CUSUM is taken from", unit="s",
                                     lo=0.01, hi=1000.0)


@dataclasses.dataclass(frozen=True)
class EstimatorHealth:
    """How the filter is doing at one sample.

    ``nis`` is the NIS of the last update over ``nis_rows`` rows,
    ``nis_mean`` the windowed NIS per row; ``diverged`` is set while the
    windowed NIS exceeds its bound or the state is not finite. ``faults`` maps
    a channel to ``'frozen'``, ``'dropped'`` or ``'bias'``, and
    ``fault_times`` to the time (s, of the filter's sample) it was detected.
    """

    nis: float
    nis_rows: int
    nis_mean: float
    diverged: bool
    faults: dict[str, str]
    fault_times: dict[str, float]


@dataclasses.dataclass(frozen=True)
class Estimate:
    """The estimate at one sample (SI units); ``covariance`` of :data:`STATE_NAMES` (mu's row in ratio units)."""

    stamp_ns: int
    engine_speed: float
    clutch_speed: float
    wheel_speed: float
    shaft_torque: float
    engine_torque: float
    clutch_mu: float
    clutch_mu_std: float
    mode: int
    state: NDArray[np.float64]
    covariance: NDArray[np.float64]
    health: EstimatorHealth

    def std(self, name: str) -> float:
        """Standard deviation of state ``name`` (one of :data:`STATE_NAMES`)."""
        j = STATE_NAMES.index(name)
        return float(math.sqrt(max(self.covariance[j, j], 0.0)))


def _continuous(p: DrivelineParams, tau_m: float, mode: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``A`` (6 x 6, the state without theta) and ``B`` (6 x 3: clutch torque, engine target, load torque)."""
    Je, Jd, Jv, Jt = p.engine_inertia, p.driveline_inertia, p.vehicle_inertia, p.locked_inertia
    k, b, i, tau = p.shaft_stiffness, p.shaft_damping, p.gear_ratio, p.engine_tau
    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    if mode == SLIP:
        A[WE, TE] = 1.0 / Je
        A[WC, [WC, WV, TS]] = [-b / Jd, b * i / Jd, -i / Jd]
        B[WE, 0] = -1.0 / Je
        B[WC, 0] = i * i / Jd
    else:
        row = [0.0, -b / Jt, b * i / Jt, -i / Jt, i * i / Jt, 0.0]
        A[WE] = row
        A[WC] = row
    A[WV, [WC, WV, TS]] = [b / (i * Jv), -b / Jv, 1.0 / Jv]
    B[WV, 2] = -1.0 / Jv
    A[TS, [WC, WV]] = [k / i, -k]
    A[TE, TE] = -1.0 / tau
    B[TE, 1] = 1.0 / tau
    if tau_m > 0.0:
        A[TM, TE] = 1.0 / tau_m
        A[TM, TM] = -1.0 / tau_m
    return A, B


def _zoh(A: NDArray[np.float64], B: NDArray[np.float64], dt: float,
         tau_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    Ad, Bd = E[:n, :n], E[:n, n:]
    if tau_m <= 0.0:  # the estimate is the torque itself
        Ad[TM] = Ad[TE]
        Bd[TM] = Bd[TE]
    return Ad, Bd


class DrivelineEstimator:
    """The hybrid Kalman filter (see the module docstring).

    Parameters
    ----------
    params : EstimatorParams
        Noise, mode and fault settings.
    design : DrivelineParams
        The driveline the controller knows (nominal mu; the true one is estimated).
    sensors : SensorParams
        The sensors: their delays, lags, teeth and minimum speeds.
    """

    def __init__(self, params: EstimatorParams | None = None, design: DrivelineParams | None = None,
                 sensors: SensorParams | None = None) -> None:
        self.params = q = params or EstimatorParams()
        self.design = p = design or DrivelineParams()
        self.sensors = s = sensors or SensorParams(sensor_model="production")
        self.dt = dt = p.sample_time
        self.tau_m = tau_m = s.engine_torque_lag if s.sensor_model == "production" else 0.0
        self.delays = {c: s.delay(c) for c in _ROWS}
        self.lag = max(self.delays.values())
        self.load = p.vehicle_mass * p.gravity * math.sin(p.grade) * p.wheel_radius
        self.limit = TorqueLimit(p)
        self.static_ratio = p.static_friction_ratio
        self.baseline_gain = 1.0 - math.exp(-dt / q.bias_baseline_time)
        self.hold_gain = 1.0 - math.exp(-4.0 * dt / q.bias_hold_time) if q.bias_hold_time > 0.0 else 1.0
        self.maps = []
        self.rates = []
        for mode in (SLIP, STICK):
            A, B = _continuous(p, tau_m, mode)
            Ad, Bd = _zoh(A, B, dt, tau_m)
            F = np.eye(NX)
            F[:6, :6] = Ad
            self.maps.append((F, Bd[:, 0].copy(), Bd[:, 1].copy(), Bd[:, 2].copy()))
            Ac = np.zeros((NX, NX))
            Ac[:6, :6] = A
            self.rates.append((Ac, B[:, 0].copy(), B[:, 1].copy(), B[:, 2].copy()))
        sigmas = [q.speed_process, q.speed_process, q.wheel_speed_process, q.shaft_torque_process,
                  q.engine_torque_process, 0.1 * q.engine_torque_process]
        self.Q = [np.diag(np.square(sigmas + [q.mu_ratio_process])), np.diag(np.square(sigmas + [0.0]))]
        self.R = np.diag(np.square([q.engine_speed_sigma, q.clutch_speed_sigma, q.wheel_speed_sigma,
                                    q.engine_torque_sigma, q.stick_sigma]))
        production = s.sensor_model == "production"
        self.pitch = {c: 2.0 * math.pi / getattr(s, f"{_SENSOR[c]}_teeth") for c in SPEEDS}
        self.window = s.sample_time if production else 0.0
        self.min_speed = {c: getattr(s, f"{_SENSOR[c]}_speed_min") if production else 0.0 for c in SPEEDS}
        # divergence bound on the windowed NIS sum, by the rows it covers (scipy.stats is imported only here:
        # the nodes that merely declare these parameters do not load it)
        from scipy.stats import chi2

        self.nis_bound = chi2.ppf(q.nis_confidence, np.arange(1, 5 * q.nis_window + 1))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: the next :meth:`step` starts a launch."""
        self.k = -1
        self.z: NDArray[np.float64] | None = None
        self.P: NDArray[np.float64] | None = None
        self.mode = SLIP
        self.capacity = 0.0  # actuator capacity and set point at the filter's sample (Nm at nominal mu)
        self.demand = 0.0
        self.pending: dict[int, dict[str, float]] = {}
        self.commands: deque[Command] = deque(maxlen=self.lag + 1)
        self.slip_count = 0
        self.last_slip = 0.0
        self.nis_history: deque[tuple[float, int]] = deque(maxlen=self.params.nis_window)
        self.nis_sum = 0.0
        self.nis_rows_sum = 0
        self.last = (0.0, 0)
        self.diverged = False
        self.faults: dict[str, str] = {}
        self.fault_times: dict[str, float] = {}
        self.previous = {c: math.nan for c in SPEEDS}
        self.repeats = {c: 0 for c in SPEEDS}
        self.frozen_from = {c: math.nan for c in SPEEDS}
        self.missing = {c: 0 for c in SPEEDS}
        self.cusum = [0.0, 0.0]
        self.baseline = 0.0
        self.last_reading = {c: math.nan for c in SPEEDS}
        self.switched = -(10**9)

    def _initial(self, y: dict[str, float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        p, q = self.design, self.params
        w_e = y.get("engine_speed", math.nan)
        w_c = y.get("clutch_speed", math.nan)
        w_v = y.get("wheel_speed", math.nan)
        T_m = y.get("engine_torque", math.nan)
        w_e = w_e if math.isfinite(w_e) else p.initial_engine_speed
        w_v = w_v if math.isfinite(w_v) else (w_c / p.gear_ratio if math.isfinite(w_c) else 0.0)
        w_c = w_c if math.isfinite(w_c) else p.gear_ratio * w_v
        T_m = T_m if math.isfinite(T_m) else 0.0
        z = np.array([w_e, w_c, w_v, 0.0, T_m, T_m, 1.0])
        P = np.diag(np.square([5.0, 3.0, 1.0, 50.0, 10.0, 10.0, q.mu_ratio_sigma0]))
        return z, P

    # ------------------------------------------------------------------ model pieces
    def _actuator(self, capacity: float, demand: float, command: Command) -> tuple[float, float, float]:
        """Mean capacity over the sample, and the capacity and set point at its end (Nm at nominal mu)."""
        p, dt = self.design, self.dt
        goal = min(max(command.clutch_torque, 0.0), p.clutch_torque_max)
        target = rate_limit(demand, goal, p.clutch_rate_max * dt)
        rate = (target - demand) / dt
        tau_a = p.clutch_actuator_tau
        decay = math.exp(-dt / tau_a)
        mean = demand + rate * (0.5 * dt - tau_a) + (capacity - demand + rate * tau_a) * tau_a / dt * (1.0 - decay)
        _, end, _ = actuator_response(p, engine_torque=0.0, engine_target=0.0, capacity=capacity, demand=demand,
                                      demand_rate=rate, elapsed=dt)
        return mean, end, target

    def _transition(self, z: NDArray[np.float64], mode: int, command: Command,
                    mean_capacity: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        F, b_c, b_e, b_l = self.maps[mode]
        target = engine_request(self.design, command.engine_torque, float(z[WE]), limit=self.limit)
        w = np.zeros(NX)
        w[:6] = b_e * target + b_l * self.load
        if mode == SLIP:
            F = F.copy()
            F[:6, TH] = self._slip_sign(z) * b_c * mean_capacity
        return F, w

    def _slip_sign(self, z: NDArray[np.float64]) -> float:
        return 1.0 if z[WE] >= z[WC] else -1.0

    def _stuck_torque(self, z: NDArray[np.float64]) -> float:
        """Clutch torque the stuck clutch carries at ``z`` (Nm)."""
        p = self.design
        i = p.gear_ratio
        accel = (i * z[TE] - z[TS] - p.shaft_damping * (z[WC] / i - z[WV])) * i / p.locked_inertia
        return float(z[TE] - p.engine_inertia * accel)

    def _measurement_rows(self, z: NDArray[np.float64], mode: int, capacity: float
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        r"""``H`` (5 x 7), the known term ``h0`` of ``y = H z + h0`` and ``R`` for the estimate ``z``.

        A tooth-wheel speed is the mean over its span ``T`` (the window, or the
        time between edges when longer), taken as the speed ``T / 2`` earlier.
        Where an edge falls inside the window is not known, which adds the
        variance :math:`(\dot\omega T)^2 / 12` to the row.
        """
        Ac, b_c, _, b_l = self.rates[mode]
        H = np.zeros((5, NX))
        h0 = np.zeros(5)
        R = self.R.copy()
        sign = self._slip_sign(z)
        for row, (c, j) in enumerate(zip(SPEEDS, (WE, WC, WV))):
            H[row, j] = 1.0
            if self.window > 0.0:
                speed = abs(float(z[j]))
                span = max(self.window, self.pitch[c] / speed) if speed > 1e-6 else self.window
                rate = Ac[j]
                theta = sign * b_c[j] * capacity if mode == SLIP else 0.0
                accel = float(rate @ z) + theta * float(z[TH]) + b_l[j] * self.load
                L = 0.5 * span
                H[row] -= L * rate
                H[row, TH] -= L * theta
                h0[row] = -L * b_l[j] * self.load  # the engine target's rows are zero for the speeds
                R[row, row] += (accel * span) ** 2 / 12.0
        H[3, TM] = 1.0
        if mode == STICK:
            H[4, WE], H[4, WC] = 1.0, -1.0
        return H, h0, R

    def measurement(self, estimate: Estimate, sensed: Measurement) -> Measurement:
        """The state a controller reads from ``estimate``, as a :class:`~clutch_ros.core.signals.Measurement`.

        The speeds and the engine and shaft torques are the estimate's. The
        transmitted clutch torque is modelled: slipping, the sign of the
        estimated slip times mu / mu_nominal times the actuator's torque at
        nominal mu read in ``sensed`` (the filter's own replay of the actuator
        where that reading is NaN); stuck, the torque the stuck clutch carries
        at the estimate, within the clutch's capacity.
        """
        z = estimate.state
        capacity = sensed.clutch_torque if math.isfinite(sensed.clutch_torque) else self.capacity
        capacity = max(float(capacity), 0.0) * max(float(z[TH]), 0.0)
        if estimate.mode == SLIP:
            clutch = self._slip_sign(z) * capacity
        else:
            limit = self.static_ratio * capacity
            clutch = min(max(self._stuck_torque(z), -limit), limit)
        return Measurement(stamp_ns=estimate.stamp_ns, engine_speed=estimate.engine_speed,
                           clutch_speed=estimate.clutch_speed, wheel_speed=estimate.wheel_speed,
                           engine_torque=estimate.engine_torque, clutch_torque=float(clutch),
                           shaft_torque=estimate.shaft_torque)

    # ------------------------------------------------------------------ the step
    def step(self, y: Measurement, command: Command | None = None) -> Estimate:
        """Take the measurement of the current sample and the command applied since the last one.

        ``command`` is the one sent at the previous sample (held since); ``None``
        on the first call of a launch (nothing applied yet) and taken as zero.
        """
        self.k += 1
        k = self.k
        self.commands.append(command if command is not None else Command(0.0, 0.0))
        for c in _ROWS:
            origin = k - self.delays[c]
            if origin >= 0:
                self.pending.setdefault(origin, {})[c] = float(getattr(y, c))
        m = k - self.lag
        if m >= 0:
            self._filter(m, self.pending.pop(m, {}), y.stamp_ns - self.lag * round(self.dt * 1e9))
        assert self.z is not None or m < 0
        return self._estimate(y.stamp_ns)

    def _filter(self, m: int, values: dict[str, float], stamp_ns: int) -> None:
        self._diagnose(values, stamp_ns * 1e-9)
        before = self.z
        if m == 0 or self.z is None or self.P is None:
            self.z, self.P = self._initial(values)
            for c, j in zip(SPEEDS, (WE, WC, WV)):  # a channel not read yet: its last known value is the prior
                if not math.isfinite(self.last_reading[c]):
                    self.last_reading[c] = float(self.z[j])
        else:
            command = self.commands[0]  # applied over [m - 1, m]
            mean, self.capacity, self.demand = self._actuator(self.capacity, self.demand, command)
            F, w = self._transition(self.z, self.mode, command, mean)
            self.z, self.P = predict(self.z, self.P, F, self.Q[self.mode], w)
        z_meas = np.array([values.get(c, math.nan) for c in _ROWS] + [0.0 if self.mode == STICK else math.nan])
        for c in self.faults:
            z_meas[_ROWS.index(c)] = math.nan
        H, h0, R = self._measurement_rows(self.z, self.mode, self.capacity)
        q = self.params
        for row, (c, j) in enumerate(zip(SPEEDS, (WE, WC, WV))):  # a tooth wheel reads the speed without its sign
            low = before is None or float(before[j]) < self.min_speed[c] + q.dropped_margin
            if low and float(H[row] @ self.z) + h0[row] < 0.0:
                z_meas[row] = -z_meas[row]
        P_prior = self.P
        self.z, self.P, innovation, _, nis, rows = update(self.z, self.P, z_meas - h0, H, R)
        self._torque_cusum(innovation, H, P_prior, stamp_ns * 1e-9)
        self._health(nis, rows)
        mode = self.mode
        self._switch(values)
        if self.mode != mode:
            self.switched = m

    def _torque_cusum(self, innovation: NDArray[np.float64], H: NDArray[np.float64],
                      P: NDArray[np.float64], t: float) -> None:
        nu = innovation[3]
        if not math.isfinite(nu) or "engine_torque" in self.faults:
            return
        q = self.params
        h = H[3]
        s = math.sqrt(float(h @ P @ h) + self.R[3, 3])
        # the estimate's own bias is constant: the CUSUM looks at steps away from the slow mean
        holding = (self.k - self.lag - self.switched) * self.dt < q.bias_hold_time - 1e-9
        g = self.hold_gain if holding else self.baseline_gain
        r = nu / s - self.baseline
        self.baseline += g * r
        if holding:
            self.cusum = [0.0, 0.0]
            return
        self.cusum[0] = max(0.0, self.cusum[0] + r - q.bias_drift)
        self.cusum[1] = max(0.0, self.cusum[1] - r - q.bias_drift)
        if max(self.cusum) > q.bias_threshold:
            self._fault("engine_torque", "bias", t)

    def _fault(self, channel: str, kind: str, t: float) -> None:
        if channel not in self.faults:
            self.faults[channel] = kind
            self.fault_times[channel] = t

    def _diagnose(self, values: dict[str, float], t: float) -> None:
        """Frozen and dropped speed channels, from the values of the filter's sample (before the update)."""
        q = self.params
        if self.z is None:
            for c in SPEEDS:
                self.previous[c] = self.last_reading[c] = values.get(c, math.nan)
            return
        for c, j in zip(SPEEDS, (WE, WC, WV)):
            value = values.get(c, math.nan)
            estimate = float(self.z[j])
            if math.isfinite(value) and value == self.previous[c]:
                if self.repeats[c] == 0:
                    self.frozen_from[c] = estimate
                self.repeats[c] += 1
                if (self.repeats[c] + 1 >= q.frozen_samples
                        and abs(estimate - self.frozen_from[c]) > q.frozen_motion):
                    self._fault(c, "frozen", t)
            else:
                self.repeats[c] = 0
            bound = self.min_speed[c] + q.dropped_margin
            if math.isfinite(value):
                self.last_reading[c] = value
            # absent, not faded below the minimum speed (see the module docstring)
            sure = self.P is not None and abs(estimate) - 3.0 * math.sqrt(max(float(self.P[j, j]), 0.0)) > bound
            if not math.isfinite(value) and abs(estimate) > bound and (self.last_reading[c] > bound or sure):
                self.missing[c] += 1
                if self.missing[c] >= q.dropped_samples:
                    self._fault(c, "dropped", t)
            else:
                self.missing[c] = 0
            self.previous[c] = value

    def _health(self, nis: float, rows: int) -> None:
        z, P = self.z, self.P
        assert z is not None and P is not None
        self.last = (nis, rows)
        if len(self.nis_history) == self.nis_history.maxlen:
            old_nis, old_rows = self.nis_history[0]
            self.nis_sum -= old_nis
            self.nis_rows_sum -= old_rows
        self.nis_history.append((nis, rows))
        self.nis_sum += nis
        self.nis_rows_sum += rows
        finite = math.isfinite(float(z.sum()) + float(P.sum())) and float(P.diagonal().min()) >= 0.0
        full = len(self.nis_history) == self.nis_history.maxlen
        n = self.nis_rows_sum
        bound = self.nis_bound[min(n, self.nis_bound.size) - 1] if n > 0 else math.inf
        self.diverged = not finite or (full and self.nis_sum > bound)

    def _switch(self, values: dict[str, float]) -> None:
        z = self.z
        assert z is not None
        q = self.params
        capacity = self.static_ratio * max(float(z[TH]), 0.0) * self.capacity
        slip = float(z[WE] - z[WC])
        crossed = slip * self.last_slip < 0.0
        self.last_slip = slip
        if self.mode == SLIP:
            if (abs(slip) < q.stick_band or crossed) and abs(self._stuck_torque(z)) <= capacity:
                self.mode = STICK
                self.slip_count = 0
            return
        w_e, w_c = values.get("engine_speed", math.nan), values.get("clutch_speed", math.nan)
        if "engine_speed" in self.faults or "clutch_speed" in self.faults:
            w_e = w_c = math.nan
        measured = abs(w_e - w_c) > q.slip_band if math.isfinite(w_e) and math.isfinite(w_c) else False
        self.slip_count = self.slip_count + 1 if measured else 0
        if abs(self._stuck_torque(z)) > capacity or self.slip_count >= 2:
            self.mode = SLIP

    def _estimate(self, stamp_ns: int) -> Estimate:
        if self.z is None or self.P is None:
            z, P = self._initial({})
            mode = SLIP
        else:
            z, P, mode = self.z, self.P, self.mode
            capacity, demand = self.capacity, self.demand
            commands = list(self.commands)[1:]
            for command in commands:  # the commands applied after the filter's sample
                mean, capacity, demand = self._actuator(capacity, demand, command)
                F, w = self._transition(z, mode, command, mean)
                before = z[WE] - z[WC]
                z, P = predict(z, P, F, self.Q[mode], w)
                if mode == SLIP and before * (z[WE] - z[WC]) < 0.0:
                    # the slip speed crossed zero within the sample: the clutch locks there
                    mode = STICK
                    z = z.copy()
                    z[WE] = z[WC] = 0.5 * (z[WE] + z[WC])
        health = EstimatorHealth(nis=self.last[0], nis_rows=self.last[1],
                                 nis_mean=self.nis_sum / self.nis_rows_sum if self.nis_rows_sum else 0.0,
                                 diverged=self.diverged, faults=dict(self.faults), fault_times=dict(self.fault_times))
        mu_nom = self.design.clutch_mu_nominal
        return Estimate(stamp_ns=stamp_ns, engine_speed=float(z[WE]), clutch_speed=float(z[WC]),
                        wheel_speed=float(z[WV]), shaft_torque=float(z[TS]), engine_torque=float(z[TE]),
                        clutch_mu=float(z[TH]) * mu_nom, clutch_mu_std=math.sqrt(max(P[TH, TH], 0.0)) * mu_nom,
                        mode=mode, state=z.copy(), covariance=P.copy(), health=health)
