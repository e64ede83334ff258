"""Actuator limits, post-lock clamping and bumpless strategy switching around any controller.

The controller node and the headless simulator both wrap their controller in a
:class:`Supervisor`, so a run through ROS and a headless run apply exactly the
same limits.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from clutch_ros.control.base import STRATEGIES, Controller
from clutch_ros.core.params import DrivelineParams, ParamsBase, spec
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample
from clutch_ros.mpc.problem import EMPC_HORIZON_MAX, EmpcConfig

__all__ = ["ControllerParams", "Supervisor", "controller_options"]


@dataclasses.dataclass(frozen=True)
class ControllerParams(ParamsBase):
    """Parameters of the controller node and of headless closed-loop runs."""

    node_name: ClassVar[str] = "controller"

    strategy: str = spec("pwlq", "launch control strategy", choices=tuple(STRATEGIES))
    lock_band: float = spec(0.5, "slip speed below which the clutch counts as stuck (eta)", unit="rad/s", lo=0.0,
                            hi=50.0)
    lock_confirm_samples: int = spec(3, "consecutive samples inside the band before the clutch counts as locked", lo=1,
                                     hi=100)
    clamp_rate: float = spec(780.0, "rate at which the clutch demand ramps to full clamp after lock-up", unit="Nm/s",
                             lo=0.0, hi=1e5)
    switch_clutch_rate: float = spec(780.0, "clutch demand rate limit while a strategy switch blends in", unit="Nm/s",
                                     lo=1.0, hi=1e5)
    switch_engine_rate: float = spec(1000.0, "engine request rate limit while a strategy switch blends in", unit="Nm/s",
                                     lo=1.0, hi=1e5)
    stall_guard_speed: float = spec(75.4,
                                    "engine speed the stall guard defends while the clutch slips (0 turns it off); "
                                    "the default, 720 rpm, is below the engine speed of a nominal launch",
                                    unit="rad/s", lo=0.0, hi=300.0)
    stall_guard_horizon: float = spec(0.1, "time constant of the engine speed's approach to the guard speed",
                                      unit="s", lo=0.001, hi=2.0)
    stall_guard_gain: float = spec(2.0, "clutch demand taken off per Nm of transmitted torque above the guard's "
                                   "limit", unit="", lo=0.0, hi=20.0)
    thread_priority: int = spec(50, "SCHED_FIFO priority of every thread of the controller process (0 keeps the "
                                "normal scheduler); ignored by headless runs", lo=0, hi=99)
    reference_writer_node: str = spec("reference", "node whose references the controller follows whenever it "
                                      "writes /driveline/reference (a relative name is taken in the controller's "
                                      "namespace); another writer is followed only while no node of this name writes "
                                      "the topic; empty: the first writer; ignored by headless runs", read_only=True)
    pwlq_gains_file: str = spec("", "PWLQ gains file from 'clutch_ros synthesize-pwlq'; empty for the packaged one")
    empc_file: str = spec("", "explicit MPC partition from 'clutch_ros build-empc'; empty for the packaged one")
    state_source: str = spec("measured", "what the controller reads: /driveline/joint_states (measured) or the "
                             "estimator's /driveline/estimate (estimated); switchable at run time",
                             choices=("measured", "estimated"))
    mpc_horizon: int = spec(EmpcConfig().horizon, "prediction horizon N of the online MPC (strategy mpc); the "
                            "default is the horizon of config/empc.yaml", unit="samples", lo=1,
                            hi=EMPC_HORIZON_MAX, read_only=True)


class Supervisor:
    r"""Wraps a :class:`Controller` and makes its command safe to apply.

    Per sample it (1) asks the controller, (2) while the clutch slips, applies
    the stall guard, (3) after a confirmed lock-up raises the clutch demand
    towards full clamp at ``clamp_rate``, (4) while a strategy switch blends in,
    rate-limits the change from the last applied command, and (5) clamps to
    ``0 <= T_c <= T_c,max`` and ``T_e,min <= T_e <= T_e,max(w_e)``.

    The stall guard keeps the engine's deceleration within
    :math:`\dot w_e \ge -(w_e - w_g)/T_h`, so that w_e approaches the guard
    speed w_g no faster than exponentially. From the engine balance
    :math:`J_e \dot w_e = T_e - T_c` this bounds the transmitted clutch torque by

    .. math::

        T_{c,lim} = T_e + J_e (w_e - w_g) / T_h .

    When the measured T_c exceeds it, the clutch demand is cut by
    ``stall_guard_gain`` times the excess and the engine is asked for full
    torque. The guard acts on the measured transmitted torque, so it holds when
    the lining grips more than the controller's nominal friction assumes (the
    feedforward then over-delivers). On a nominal launch it stays idle.

    Sensor faults. Once :meth:`sensor_fault` has been called (the estimator has
    latched a frozen or dropped speed or a biased engine-torque estimate), a
    launch that has not locked up is abandoned: from the last applied command
    the clutch demand falls to zero at the actuator's rate limit
    ``clutch_rate_max``, and the engine request is the torque the clutch still
    transmits (the state's ``clutch_torque``, within the engine's limits), so
    the opening does not drag the engine down; once the clutch is open that is
    zero, which leaves the engine to its idle governor. A clutch already locked up is held closed: its
    demand rises to full clamp at ``clamp_rate`` and stays there, whatever
    slip the faulty state shows, and the engine request stays the controller's.
    The fault stays latched until :meth:`reset`.
    """

    def __init__(self, controller: Controller, plant: DrivelineParams, params: ControllerParams | None = None) -> None:
        self.plant = plant
        self.params = params or ControllerParams()
        self.controller = controller
        self.dt = plant.sample_time
        self.reset()

    def reset(self) -> None:
        self.controller.reset()
        self.locked = False
        self._band_count = 0
        self._clamp = 0.0
        self._blending = False
        self.guarding = False
        self.guard_samples = 0
        self.last_command: Command | None = None
        self.faulted = False
        self.opening = False
        self.holding = False
        self._last_y: Measurement | None = None
        self._last_ref: ReferenceSample | None = None

    def switch(self, controller: Controller) -> None:
        """Hand over to ``controller``; its command blends in within the switch rate limits."""
        if self._last_y is not None and self._last_ref is not None:
            controller.initialize(self._last_y, self._last_ref, self.last_command)
        self.controller = controller
        self._blending = self.last_command is not None

    def sensor_fault(self) -> None:
        """A sensor has failed: open the clutch at its rate limit unless it has locked up (latched)."""
        if not self.faulted:
            self.faulted = True
            self.opening = not self.locked
            self.holding = self.locked

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        out = self.controller.step(y, ref)
        if self.opening:
            previous = self.last_command.clutch_torque if self.last_command is not None else 0.0
            clutch = max(0.0, previous - self.plant.clutch_rate_max * self.dt)
            # the engine is asked for the torque the clutch still takes, so that the opening does not drag it down
            engine = min(max(abs(y.clutch_torque), self.plant.engine_torque_min),
                         self.plant.engine_torque_limit(y.engine_speed))
            command = Command(clutch_torque=clutch, engine_torque=engine)
            self.last_command = command
            self._last_y, self._last_ref = y, ref
            return dataclasses.replace(out, command=command, fallback=True)
        if self.holding:
            previous = self.last_command.clutch_torque if self.last_command is not None else 0.0
            clutch = min(self.plant.clutch_torque_max, previous + self.params.clamp_rate * self.dt)
            engine = min(max(out.command.engine_torque, self.plant.engine_torque_min),
                         self.plant.engine_torque_limit(y.engine_speed))
            command = Command(clutch_torque=clutch, engine_torque=engine)
            self.last_command = command
            self._last_y, self._last_ref = y, ref
            return dataclasses.replace(out, command=command)
        clutch, engine = out.command.clutch_torque, out.command.engine_torque
        p = self.params

        if abs(y.engine_speed - y.clutch_speed) < p.lock_band:
            self._band_count += 1
        else:
            self._band_count = 0
            self.locked = False
        clutch, engine = self._stall_guard(y, clutch, engine)
        if not self.locked and self._band_count >= p.lock_confirm_samples:
            self.locked = True
            self._clamp = self.last_command.clutch_torque if self.last_command else clutch
        if self.locked:
            self._clamp = min(self.plant.clutch_torque_max, self._clamp + p.clamp_rate * self.dt)
            clutch = max(clutch, self._clamp)

        if self._blending and self.last_command is not None:
            dc, de = p.switch_clutch_rate * self.dt, p.switch_engine_rate * self.dt
            prev = self.last_command
            limited_c = min(max(clutch, prev.clutch_torque - dc), prev.clutch_torque + dc)
            limited_e = min(max(engine, prev.engine_torque - de), prev.engine_torque + de)
            if limited_c == clutch and limited_e == engine:
                self._blending = False
            clutch, engine = limited_c, limited_e

        clutch = min(max(clutch, 0.0), self.plant.clutch_torque_max)
        engine = min(max(engine, self.plant.engine_torque_min), self.plant.engine_torque_limit(y.engine_speed))
        command = Command(clutch_torque=clutch, engine_torque=engine)
        self.last_command = command
        self._last_y, self._last_ref = y, ref
        return dataclasses.replace(out, command=command)

    def _stall_guard(self, y: Measurement, clutch: float, engine: float) -> tuple[float, float]:
        p = self.params
        self.guarding = False
        if self.locked or p.stall_guard_speed <= 0.0 or self._band_count:
            return clutch, engine
        margin = y.engine_speed - p.stall_guard_speed
        limit = y.engine_torque + self.plant.engine_inertia * margin / p.stall_guard_horizon
        excess = y.clutch_torque - limit
        if excess <= 0.0:
            return clutch, engine
        self.guarding = True
        self.guard_samples += 1
        return clutch - p.stall_guard_gain * excess, self.plant.engine_torque_max

    @property
    def blending(self) -> bool:
        return self._blending


def controller_options(name: str, params: ControllerParams, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Constructor options for strategy ``name`` from the controller parameters.

    The same mapping as the controller node: ``pwlq_gains_file`` for the PWLQ
    strategies, ``empc_file`` for the explicit MPC, ``mpc_horizon`` for the online MPC; ``extra`` adds
    strategy-specific options (for example the ``pi_*`` tuning of a params file).
    """
    options: dict[str, Any] = {}
    if name.startswith("pwlq") and params.pwlq_gains_file:
        options["gains_file"] = params.pwlq_gains_file
    if name == "empc" and params.empc_file:
        options["partition_file"] = params.empc_file
    if name == "mpc":
        options["horizon"] = params.mpc_horizon
    options.update(extra or {})
    return options
