"""Launch MPC controllers: the explicit solution (``empc``) and the same problem solved online (``mpc``).

Both solve the problem of :mod:`clutch_ros.mpc.problem` (paper eq 17 over the
PWA model of eqs 18-22) at the parameter

.. math::

    \\theta = [w_e,\\; w_e - w_c,\\; w_c/i - w_v,\\; T_s,\\; T_c(-1),\\; T_e(-1),\\; r]

built from the measured speeds and shaft torque, the previous command the
controller issued itself, and the drive-shaft torque reference. The clutch input
``T_c`` of the design model is the clutch torque capacity demand.

* :class:`ExplicitMpcController` looks ``theta`` up in the partition built by
  ``clutch_ros build-empc`` (for the infinity norm, compiled: a walk between
  neighbouring regions from the previous answer, else a tree of boxes whose
  leaves list the regions that can hold their points,
  :class:`~clutch_ros.mpc.kernel.TreeLocator`, with the value-function search
  :class:`~clutch_ros.mpc.locate.ValueLocator` as the numpy reference; a search
  tree for the quadratic cost) and applies the first move of the cheapest region
  that contains it.
* :class:`OnlineMpcController` solves one convex program per admissible mode
  sequence at every step (DAQP, or HiGHS for the plain LP) and applies the
  first move of the cheapest.

The design model takes the engine torque ``T_e`` as an input that acts at once;
the engine follows its request through the lag ``T_e' = (\\hat T_e - T_e)/\\tau``.
With ``engine_lag_compensation`` (default on) the controller requests

.. math::

    \\hat T_e = \\frac{T_{e,0} - a\\, T_{e,meas}}{1 - a}, \\qquad a = e^{-t_s/\\tau},

which brings the lagging torque from its measured value to the planned
``T_{e,0}`` by the next sample. The input bounds and move limits of the problem
hold for the planned torque; the request itself is limited by the supervisor.
Without it, the N = 2 controller drives the engine under ``w_e,min``: on the
reduced plant at mu = 0.2 it locks up at 1.48 s with a minimum of 1036 rpm,
against 1.32 s and 1109 rpm with it.

The design model's clutch input is the transmitted torque, which the plant
makes ``mu / mu_nom`` times the actuator's capacity. With
``clutch_gain_adaptation`` (default on) the controller estimates that ratio
``g`` from the measured transmitted torque against its own model of the
actuator (the set point rate-limited to ``clutch_rate_max``, then the lag
``clutch_actuator_tau``), while the clutch slips, and asks for ``T_{c,0} / g``,
kept within the input bounds and move limits. Without it, at mu 0.4 the engine
falls to 677 rpm on the reduced plant and stalls on the extended one, and at
mu 0.15 the clutch does not lock within 3 s (docs/mpc_design.md).

Each step reports ``slack_active`` when the first predicted state under the
applied move violates the hard form of a softened state constraint
(:meth:`_LaunchMpc.uses_slack`).

Infeasibility never reaches the actuator: the state constraints are soft, so
every parameter in the box has a solution; outside the box (or, for the
explicit controller, in a gap of the partition) the explicit fallback law of
:func:`fallback_move` acts and the step is flagged ``fallback``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample
from clutch_ros.mpc.kernel import TreeLocator
from clutch_ros.mpc.locate import PointLocator
from clutch_ros.mpc.online import SEARCHES, OnlineSolver
from clutch_ros.mpc.partition import SOLVER_VERSION, Partition, load_partition
from clutch_ros.mpc.problem import EmpcConfig, MpcProblem

__all__ = ["ExplicitMpcController", "OnlineMpcController", "fallback_move", "packaged_partition_path",
           "design_config", "default_blocks", "LONG_HORIZON", "SLACK_TOLERANCE"]

PACKAGED_PARTITION = "empc_n2.npz"

LONG_HORIZON = 8
"""Horizon (samples) above which the online controller's ``auto`` choices switch to HiGHS and the local search."""

def default_blocks(horizon: int) -> tuple[int, ...]:
    """Input blocks of the online MPC's ``auto`` choice above :data:`LONG_HORIZON`: lengths 1, 1, 2, 2, then
    doubling (4, 8, 16, ...), the last one cut to end at ``horizon`` (N = 20: 1, 1, 2, 2, 4, 8, 2; N = 50:
    1, 1, 2, 2, 4, 8, 16, 16). Each block's input is held; cost and constraints stay at every predicted step."""
    blocks: list[int] = []
    length = 1
    while sum(blocks) < horizon:
        blocks.append(min(length, horizon - sum(blocks)))
        if len(blocks) >= 2 and len(blocks) != 3:
            length *= 2
    return tuple(blocks)


SLACK_TOLERANCE = 1e-3
"""Violation (rad/s) of a hard state bound by the first predicted state above which a step counts as using the slack."""

_GAIN_FILTER = 0.2
"""Weight of one sample's friction-ratio measurement in the filtered clutch gain."""
_GAIN_MIN_CAPACITY = 5.0
"""Actuator capacity (Nm) under which the friction ratio is not measured."""
_GAIN_RANGE = (0.25, 4.0)
"""Bounds of the estimated friction ratio mu / mu_nom."""


def packaged_partition_path() -> Path:
    """Path of the partition shipped with the package (N = 2, the default configuration)."""
    return Path(str(resources.files("clutch_ros") / "data" / PACKAGED_PARTITION))


def design_config(config_file: str = "", **overrides: Any) -> EmpcConfig:
    """The MPC design: defaults (equal to ``config/empc.yaml``), a config file, then ``overrides``."""
    base = EmpcConfig.from_yaml(config_file) if config_file else EmpcConfig()
    return base.replace(**overrides) if overrides else base


def fallback_move(config: EmpcConfig, theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """The explicit fallback law, for parameters outside the box or the partition.

    While the engine is above ``w_e,min`` and the clutch slips, the clutch
    capacity rises at its rate limit and the engine torque follows it (the
    engine holds its speed); below ``w_e,min`` the clutch opens at its rate
    limit and the engine torque rises at its limit. Once stuck, the clutch
    demand is held. Every move respects the input and input-move bounds.

    Returns ``[T_c, T_e]`` (Nm).
    """
    w_e, slip = float(theta[0]), float(theta[1])
    prev = np.asarray(theta[4:6], dtype=float)
    umin, umax = np.asarray(config.input_min), np.asarray(config.input_max)
    if w_e < config.engine_speed_min:
        target = np.array([umin[0], umax[1]])
    elif slip > config.stick_band:
        target = np.array([umax[0], prev[0]])
    else:
        target = np.array([prev[0], prev[1]])
    move = np.clip(target - prev, config.step_min, config.step_max)
    return np.clip(prev + move, umin, umax)


class _LaunchMpc:
    """What the explicit and the online controller share: parameter vector, previous input, fallback."""

    name = ""

    def __init__(self, plant: DrivelineParams, config: EmpcConfig, engine_lag_compensation: bool,
                 clutch_gain_adaptation: bool = True) -> None:
        self.plant = plant
        self.config = config
        self.engine_lag_compensation = bool(engine_lag_compensation)
        self.clutch_gain_adaptation = bool(clutch_gain_adaptation)
        self._lag = float(np.exp(-plant.sample_time / plant.engine_tau))
        self._clutch_lag = float(np.exp(-plant.sample_time / plant.clutch_actuator_tau))
        self.problem = MpcProblem(plant, config)
        self._lo = np.asarray(config.parameter_min)
        self._hi = np.asarray(config.parameter_max)
        self._umin, self._umax = np.asarray(config.input_min), np.asarray(config.input_max)
        self._modes = [p.modes[0] for p in self.problem.sequences]
        self.reset()

    def reset(self) -> None:
        self.u_prev: NDArray[np.float64] | None = None
        self._y: Measurement | None = None
        self.fallback_steps = 0
        self.infeasible_steps = 0
        self.slack_active_steps = 0
        self.clutch_gain = 1.0
        self.clutch_demand: float | None = None
        self._set_point: float | None = None
        self._capacity = 0.0

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        """Take over from ``previous``: its clutch demand, and the engine torque measured in ``y``.

        The engine input of the design model is the engine torque itself (the
        request is derived from it, see :meth:`step`), so the measured torque is
        the previous input of a bumpless takeover.
        """
        if previous is not None:
            self.u_prev = np.clip([previous.clutch_torque, y.engine_torque], self._umin, self._umax)
            self.clutch_demand = float(self.u_prev[0])
        else:
            self.u_prev = None

    def parameter(self, y: Measurement, ref: ReferenceSample) -> NDArray[np.float64]:
        """``theta`` of the sample ``y`` and the reference ``ref``."""
        self._y = y
        if self.u_prev is None:
            self.u_prev = np.clip([abs(y.clutch_torque), y.engine_torque], self._umin, self._umax)
        self._adapt_clutch_gain(y)
        i = self.plant.gear_ratio
        u = self.u_prev
        return np.array([y.engine_speed, y.engine_speed - y.clutch_speed, y.clutch_speed / i - y.wheel_speed,
                         y.shaft_torque, u[0], u[1], ref.r, ref.r_d1])

    def _adapt_clutch_gain(self, y: Measurement) -> None:
        """Update the friction ratio ``g`` = transmitted torque / actuator capacity while the clutch slips.

        The capacity is the controller's own model of the actuator (set point
        rate-limited to ``clutch_rate_max``, then the lag ``clutch_actuator_tau``)
        driven by the demands it issued.
        """
        if self._set_point is None:
            self._set_point = self._capacity = abs(y.clutch_torque) / self.clutch_gain
            return
        if not self.clutch_gain_adaptation or abs(y.slip_speed) <= 2.0 * self.config.stick_band:
            return
        if self._capacity < _GAIN_MIN_CAPACITY:
            return
        measured = abs(y.clutch_torque) / self._capacity
        gain = self.clutch_gain + _GAIN_FILTER * (measured - self.clutch_gain)
        self.clutch_gain = float(min(max(gain, _GAIN_RANGE[0]), _GAIN_RANGE[1]))

    def _advance_actuator(self, demand: float) -> None:
        """Capacity of the actuator model at the next sample, for the demand ``demand`` (Nm)."""
        p = self.plant
        start = self._set_point if self._set_point is not None else 0.0
        goal = min(max(demand, 0.0), p.clutch_torque_max)
        step = p.clutch_rate_max * p.sample_time
        end = start + min(max(goal - start, -step), step)
        # Exact first-order response to the set point's linear ramp over the sample.
        slope_tau = (end - start) / p.sample_time * p.clutch_actuator_tau
        self._capacity = end - slope_tau + (self._capacity - start + slope_tau) * self._clutch_lag
        self._set_point = end

    def in_box(self, theta: NDArray[np.float64]) -> bool:
        return bool(np.all(theta >= self._lo) and np.all(theta <= self._hi))

    def _finish(self, u: NDArray[np.float64] | None, theta: NDArray[np.float64], *, sequence: int, region: int,
                infeasible: bool = False) -> ControlOutput:
        fallback = u is None
        if u is None:
            u = fallback_move(self.config, theta)
            self.fallback_steps += 1
            mode = 0 if theta[1] > self.config.stick_band else 1
        else:
            mode = int(self._modes[sequence]) if sequence >= 0 else 0
        self.infeasible_steps += int(infeasible)
        # Solver round-off (|excess| ~ 1e-12 Nm) must not push the next parameter out of the box.
        u = np.clip(np.asarray(u, dtype=float), self._umin, self._umax)
        slack_active = not fallback and self.uses_slack(theta, u, mode)
        self.slack_active_steps += int(slack_active)
        self.u_prev = u
        engine = float(u[1])
        if self.engine_lag_compensation and self._y is not None:
            # Request that brings the lagging engine torque to u[1] by the next sample.
            engine = (engine - self._lag * self._y.engine_torque) / (1.0 - self._lag)
        # The design model's T_c is the transmitted torque; the actuator is asked for T_c / g, within the
        # input bounds and move limits (which the actuator would impose itself).
        clutch = max(0.0, float(u[0])) / self.clutch_gain
        if self.clutch_demand is not None:
            step_lo, step_hi = self.config.step_min[0], self.config.step_max[0]
            clutch = min(max(clutch, self.clutch_demand + step_lo), self.clutch_demand + step_hi)
        clutch = min(max(clutch, max(0.0, self._umin[0])), self._umax[0])
        self.clutch_demand = clutch
        self._advance_actuator(clutch)
        return ControlOutput(command=Command(clutch_torque=clutch, engine_torque=engine),
                             mode=mode, region=region, infeasible=infeasible, fallback=fallback,
                             slack_active=slack_active)

    def uses_slack(self, theta: NDArray[np.float64], u: NDArray[np.float64], mode: int) -> bool:
        """Whether the first move ``u`` needs the slack at the first predicted step.

        The state ``x_1 = A x_0 + B u`` of the design model in ``mode`` is
        checked against the hard form of the softened constraints,
        ``w_e >= w_e,min + margin`` and ``w_e - w_c >= 0``, to within
        :data:`SLACK_TOLERANCE`. The same test serves the explicit controller
        (which stores only the first move) and the online one.
        """
        cfg = self.config
        if not cfg.soft_constraints:
            return False
        m = self.problem.model.modes[mode]
        x1 = m.A @ np.asarray(theta[:4], dtype=float) + m.B @ u
        bound = cfg.engine_speed_min + cfg.engine_speed_margin
        return bool(x1[0] < bound - SLACK_TOLERANCE or x1[1] < -SLACK_TOLERANCE)


class ExplicitMpcController(_LaunchMpc):
    """Explicit launch MPC: point location in a precomputed partition.

    Parameters
    ----------
    plant : DrivelineParams
        Nominal design parameters; they must be those the partition was built for.
    partition_file : str
        Partition from ``clutch_ros build-empc``; empty for the packaged one.
    config_file : str
        MPC design file (``config/empc.yaml`` layout); empty for the defaults.
    engine_lag_compensation : bool
        Request the engine torque through the inverse of the engine lag (module docstring).
    **overrides
        Fields of :class:`~clutch_ros.mpc.problem.EmpcConfig` (``horizon=3``, ...).

    Raises
    ------
    PartitionFormatError
        The file is missing, truncated, corrupt or not a partition.
    PartitionMismatchError
        The file was built for another model, configuration or solver version.
    """

    name = "empc"

    def __init__(self, plant: DrivelineParams, *, partition_file: str = "", config_file: str = "",
                 engine_lag_compensation: bool = True, clutch_gain_adaptation: bool = True,
                 **overrides: Any) -> None:
        config = design_config(config_file, **overrides)
        super().__init__(plant, config, engine_lag_compensation, clutch_gain_adaptation)
        path = Path(partition_file) if partition_file else packaged_partition_path()
        identity = self.problem.identity(SOLVER_VERSION)
        self.partition: Partition = load_partition(path, expected_digest=str(identity["digest"]),
                                                   expected_header=identity)
        self.partition_file = str(path)
        self._center, self._halfwidth = self.partition.center, self.partition.halfwidth
        if self.partition.cost_quadratic is None:
            self.locator: TreeLocator | PointLocator = TreeLocator(self.partition, problem=self.problem)
            self._normalise = False
        else:
            self.locator = PointLocator(self.partition)
            self._normalise = True

    def reset(self) -> None:
        super().reset()
        locator = getattr(self, "locator", None)
        if isinstance(locator, TreeLocator):
            locator.reset()

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        theta = self.parameter(y, ref)
        if not self.in_box(theta):
            return self._finish(None, theta, sequence=-1, region=-1)
        th = (theta - self._center) / self._halfwidth if self._normalise else theta
        u, loc = self.locator.first_move(th)
        sequence = int(self.partition.sequence[loc.region]) if loc.region >= 0 else -1
        return self._finish(u, theta, sequence=sequence, region=loc.region)


class OnlineMpcController(_LaunchMpc):
    """The launch MPC solved online at every step.

    Parameters
    ----------
    plant : DrivelineParams
        Nominal design parameters.
    solver : str
        ``"daqp"`` (the regularised QP that the explicit solution stores),
        ``"highs"`` (the plain LP of a norm cost), or ``"auto"`` (default): DAQP up
        to :data:`LONG_HORIZON` samples, HiGHS beyond (the dense QP's active-set
        solve grows past the sample time there, and HiGHS restarts from its basis).
    search : str
        Mode-sequence search of :class:`~clutch_ros.mpc.online.OnlineSolver`:
        ``"all"``, ``"bound"``, ``"local"``, or ``"auto"`` (default): all up to
        :data:`LONG_HORIZON`, beyond it bound (exact) with HiGHS, local with DAQP.
    config_file : str
        MPC design file; empty for the defaults.
    engine_lag_compensation : bool
        Request the engine torque through the inverse of the engine lag (module docstring).
    input_blocks : tuple of int, "auto" or None
        Input blocks of the online program (HiGHS only): ``"auto"`` (default) is
        :func:`default_blocks` above :data:`LONG_HORIZON` with HiGHS and none otherwise;
        ``None`` is one input per step.
    **overrides
        Fields of :class:`~clutch_ros.mpc.problem.EmpcConfig`.
    """

    name = "mpc"

    def __init__(self, plant: DrivelineParams, *, solver: str = "auto", search: str = "auto", config_file: str = "",
                 engine_lag_compensation: bool = True, clutch_gain_adaptation: bool = True,
                 input_blocks: tuple[int, ...] | str | None = "auto", **overrides: Any) -> None:
        if solver not in ("auto", "daqp", "highs"):
            raise ParameterError("solver", f"{solver!r} is not one of auto, daqp, highs")
        if search not in ("auto", *SEARCHES):
            raise ParameterError("search", f"{search!r} is not one of auto, {', '.join(SEARCHES)}")
        config = design_config(config_file, **overrides)
        super().__init__(plant, config, engine_lag_compensation, clutch_gain_adaptation)
        long = config.horizon > LONG_HORIZON
        if solver == "auto":
            solver = "highs" if long and config.cost != "quadratic" else "daqp"
        if search == "auto":
            search = ("bound" if solver == "highs" else "local") if long else "all"
        if isinstance(input_blocks, str):
            if input_blocks != "auto":
                raise ParameterError("input_blocks", f"{input_blocks!r} is neither 'auto' nor a tuple of block lengths")
            input_blocks = default_blocks(config.horizon) if long and solver == "highs" else None
        self.input_blocks = None if input_blocks is None else tuple(int(b) for b in input_blocks)
        self.solver = OnlineSolver(self.problem, backend=solver, search=search, blocks=self.input_blocks)

    def reset(self) -> None:
        super().reset()
        solver = getattr(self, "solver", None)
        if solver is not None:
            solver.reset()

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        theta = self.parameter(y, ref)
        if not self.in_box(theta):
            return self._finish(None, theta, sequence=-1, region=-1)
        solution = self.solver.solve(theta)
        if not solution.feasible:
            return self._finish(None, theta, sequence=-1, region=-1, infeasible=True)
        return self._finish(solution.u, theta, sequence=solution.sequence, region=-1)
