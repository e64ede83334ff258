"""Actuator limits, post-lock clamping and bumpless strategy switching around any controller.

The controller node and the headless simulator both wrap their controller in a
:class:`Supervisor`, so a run through ROS and a headless run apply exactly the
same limits.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from ..params import DrivelineParams, ParamsBase, spec
from ..signals import Command, ControlOutput, Measurement, ReferenceSample
from .base import STRATEGIES, Controller

__all__ = ["ControllerParams", "Supervisor"]


@dataclasses.dataclass(frozen=True)
class ControllerParams(ParamsBase):
    """Parameters of the controller node and of headless closed-loop runs."""

    node_name: ClassVar[str] = "controller"

    strategy: str = spec("pwlq", "launch control strategy", choices=tuple(STRATEGIES))
    lock_band: float = spec(0.5, "slip speed below which the clutch counts as stuck (eta)", unit="rad/s", lo=0.0, hi=50.0)
    lock_confirm_samples: int = spec(3, "consecutive samples inside the band before the clutch counts as locked", lo=1, hi=100)
    clamp_rate: float = spec(780.0, "rate at which the clutch demand ramps to full clamp after lock-up", unit="Nm/s", lo=0.0, hi=1e5)
    switch_clutch_rate: float = spec(780.0, "clutch demand rate limit while a strategy switch blends in", unit="Nm/s", lo=1.0, hi=1e5)
    switch_engine_rate: float = spec(1000.0, "engine request rate limit while a strategy switch blends in", unit="Nm/s", lo=1.0, hi=1e5)
    thread_priority: int = spec(50, "SCHED_FIFO priority of the controller process (0 keeps the normal scheduler); "
                                "ignored by headless runs", lo=0, hi=99)
    pwlq_gains_file: str = spec("", "PWLQ gains file from 'clutch_ros synthesize-pwlq'; empty for the packaged one")
    empc_file: str = spec("", "explicit MPC partition from 'clutch_ros build-empc'; empty for the packaged one")


class Supervisor:
    """Wraps a :class:`Controller` and makes its command safe to apply.

    Per sample it (1) asks the controller, (2) after a confirmed lock-up raises
    the clutch demand towards full clamp at ``clamp_rate``, (3) while a strategy
    switch blends in, rate-limits the change from the last applied command, and
    (4) clamps to ``0 <= T_c <= T_c,max`` and ``T_e,min <= T_e <= T_e,max(w_e)``.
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
        self.last_command: Command | None = None
        self._last_y: Measurement | None = None
        self._last_ref: ReferenceSample | None = None

    def switch(self, controller: Controller) -> None:
        """Hand over to ``controller``; its command blends in within the switch rate limits."""
        if self._last_y is not None and self._last_ref is not None:
            controller.initialize(self._last_y, self._last_ref, self.last_command)
        self.controller = controller
        self._blending = self.last_command is not None

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        out = self.controller.step(y, ref)
        clutch, engine = out.command.clutch_torque, out.command.engine_torque
        p = self.params

        if abs(y.engine_speed - y.clutch_speed) < p.lock_band:
            self._band_count += 1
        else:
            self._band_count = 0
            self.locked = False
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

    @property
    def blending(self) -> bool:
        return self._blending
