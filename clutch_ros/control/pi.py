"""The PI launch controller the paper compares against (its section 4 and Fig. 7).

Two independent paths, both driven by the accelerator pedal through the
reference:

* **Clutch torque closes an engine-speed loop** (C_2 of Fig. 7). The engine
  speed reference is

  .. math::

      \\omega_{ref} = \\max(\\omega_{launch}, \\omega_{idle}, \\hat\\omega_c),

  with :math:`\\hat\\omega_c` the clutch speed through a first-order low-pass
  of time constant ``clutch_speed_filter``. The clutch torque demand is

  .. math::

      T_{c,dem} = T_e + K_p e + K_i \\int e \\, dt, \\qquad e = \\omega_e - \\omega_{ref},

  where the measured engine torque is a decoupling feedforward: with the
  engine speed on its reference the clutch carries what the engine delivers,
  and the PI only corrects the difference.

* **Engine torque is set open loop** from the drive-shaft torque reference
  (C_1 of Fig. 7): :math:`\\hat T_e = r / i`, optionally plus
  :math:`J_e \\dot\\omega_{ref}` for the engine's own acceleration
  (``engine_inertia_compensation``; off by default, as in the paper).

Anti-windup and actuator limits: the demand is limited to
``0 <= T_c <= T_c,max`` and to the actuator's rate ``clutch_rate_max``. While
a limit holds the demand and the error pushes further into that limit, the
integrator stops (conditional integration), so it never winds up against a
limit and the demand leaves a limit as soon as the error reverses. (Resetting
the integrator to the limited output instead would cancel the proportional
term at every rate-limited sample and slow the engagement to the integral
rate.) The engine request is limited to ``T_e,min <= T_e <= T_e,max(w_e)``.

Once the clutch speed passes the launch speed, the engine has to accelerate
with the vehicle; the engine torque request stays at ``r / i``, so the
clutch passes less torque and the drive-shaft torque drops below ``r``, the
behaviour the paper reports and criticizes.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from ..params import DrivelineParams, ParamsBase, spec
from ..signals import Command, ControlOutput, Measurement, ReferenceSample
from ..trace import DEFAULT_LOCK_BAND

__all__ = ["PiParams", "PiController"]


@dataclasses.dataclass(frozen=True)
class PiParams(ParamsBase):
    """Tuning of the PI launch controller (see ``config/pi.yaml`` for the reasoning)."""

    node_name: ClassVar[str] = "controller"

    pi_speed_kp: float = spec(1.84, "proportional gain from engine speed error to clutch torque",
                              unit="Nm s/rad", lo=0.0, hi=100.0)
    pi_speed_ki: float = spec(3.7, "integral gain from engine speed error to clutch torque",
                              unit="Nm/rad", lo=0.0, hi=1000.0)
    pi_clutch_speed_filter: float = spec(0.02, "time constant of the low-pass on w_c in the speed reference",
                                         unit="s", lo=0.0, hi=1.0)
    pi_torque_feedforward: float = spec(1.0, "share of the measured engine torque fed forward to the clutch demand",
                                        unit="", lo=0.0, hi=1.0)
    pi_engine_inertia_compensation: bool = spec(False, "add J_e dw_ref/dt to the engine request")


class PiController:
    """Engine-speed PI on the clutch torque, open-loop engine torque (strategy ``pi``).

    Parameters
    ----------
    plant : DrivelineParams
        Design parameters: ``gear_ratio``, ``engine_inertia``, ``idle_speed``,
        the clutch limits ``clutch_torque_max`` and ``clutch_rate_max``, the
        engine map, and ``sample_time`` (the integration step of the PI, s).
    **options
        Fields of :class:`PiParams`; unknown names raise
        :class:`~clutch_ros.params.ParameterError`.
    """

    name = "pi"

    def __init__(self, plant: DrivelineParams, **options: Any) -> None:
        self.plant = plant
        self.params = PiParams.from_mapping(options)
        self.dt = plant.sample_time
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.clutch_speed_filtered: float | None = None
        self.previous_reference_speed: float | None = None
        self.previous_demand = 0.0

    def _reference_speed(self, y: Measurement, ref: ReferenceSample) -> float:
        tau = self.params.pi_clutch_speed_filter
        if self.clutch_speed_filtered is None or tau == 0.0:
            self.clutch_speed_filtered = y.clutch_speed
        else:
            alpha = self.dt / (tau + self.dt)
            self.clutch_speed_filtered += alpha * (y.clutch_speed - self.clutch_speed_filtered)
        return max(ref.engine_launch_speed, self.plant.idle_speed, self.clutch_speed_filtered)

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        """Take over so that the first demand continues ``previous`` without a step."""
        self.reset()
        if previous is None:
            return
        reference_speed = self._reference_speed(y, ref)
        self.previous_reference_speed = reference_speed
        error = y.engine_speed - reference_speed
        feedforward = self.params.pi_torque_feedforward * y.engine_torque
        self.integral = previous.clutch_torque - feedforward - self.params.pi_speed_kp * error
        self.previous_demand = previous.clutch_torque

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        p, plant, dt = self.params, self.plant, self.dt
        reference_speed = self._reference_speed(y, ref)
        error = y.engine_speed - reference_speed

        feedforward = p.pi_torque_feedforward * y.engine_torque
        integral = self.integral + p.pi_speed_ki * error * dt
        unlimited = feedforward + p.pi_speed_kp * error + integral
        step_limit = plant.clutch_rate_max * dt
        lower = max(0.0, self.previous_demand - step_limit)
        upper = min(plant.clutch_torque_max, self.previous_demand + step_limit)
        demand = min(max(unlimited, lower), upper)
        pushing_on_limit = (unlimited > demand and error > 0.0) or (unlimited < demand and error < 0.0)
        if not pushing_on_limit:
            self.integral = integral
        self.previous_demand = demand

        engine_request = ref.r / plant.gear_ratio
        if p.pi_engine_inertia_compensation and self.previous_reference_speed is not None:
            engine_request += plant.engine_inertia * (reference_speed - self.previous_reference_speed) / dt
        self.previous_reference_speed = reference_speed
        engine_request = min(max(engine_request, plant.engine_torque_min), plant.engine_torque_limit(y.engine_speed))

        mode = 1 if abs(y.engine_speed - y.clutch_speed) < DEFAULT_LOCK_BAND else 0
        return ControlOutput(command=Command(clutch_torque=demand, engine_torque=engine_request), mode=mode)
