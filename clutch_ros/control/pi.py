"""The PI launch controller the paper compares against (its section 4 and Fig. 7).

Two independent paths, both driven by the accelerator pedal through the
reference:

* **Clutch torque closes an engine-speed loop** (C_2 of Fig. 7). The engine
  speed reference is

  .. math::

      \\omega_{ref} = \\max(\\omega_{launch}^*, \\omega_{idle}, \\omega_c),

  where :math:`\\omega_{launch}^*` moves from the engine speed at the first
  sample to the pedal's launch speed :math:`\\omega_{launch}` at no more than
  ``pi_launch_speed_slew`` (so a launch that starts above the launch speed does
  not begin with a clutch grab). The clutch torque demand is

  .. math::

      T_{c,dem} = k_{ff} T_e + K_p e + K_i \\int e \\, dt, \\qquad e = \\omega_e - \\omega_{ref},

  where the measured engine torque is a decoupling feedforward
  (``pi_torque_feedforward`` :math:`k_{ff}`): with the engine speed on its
  reference the clutch carries what the engine delivers, and the PI only
  corrects the difference, including the error of the actuator's torque map
  when the true friction coefficient differs from the nominal one.

* **Engine torque is set open loop** from the drive-shaft torque reference
  (C_1 of Fig. 7): :math:`\\hat T_e = r / i`, the engine torque that gives
  the shaft torque ``r`` through the ratio while the engine speed is held.

Anti-windup and actuator limits: the demand is limited to
``0 <= T_c <= T_c,max`` and to the actuator's rate ``clutch_rate_max``. While
a limit holds the demand and the error pushes further into that limit, the
integrator stops (conditional integration), so it never winds up against a
limit and the demand leaves a limit as soon as the error reverses. (Resetting
the integrator to the limited output instead would cancel the proportional
term at every rate-limited sample and slow the engagement to the integral
rate.) The engine request is limited to ``T_e,min <= T_e <= T_e,max(w_e)``.

Once the clutch speed reaches the launch speed the clutch sticks and the
engine has to accelerate with the vehicle; the engine torque request stays at
``r / i``, so the shaft carries only the locked-driveline share
:math:`J_v / (J_{tot} + J_v)` of it and the drive-shaft torque drops below
``r``, the behaviour the paper reports and criticizes.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from clutch_ros.core.params import DrivelineParams, ParamsBase, spec
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample
from clutch_ros.core.trace import DEFAULT_LOCK_BAND

__all__ = ["PiParams", "PiController"]


@dataclasses.dataclass(frozen=True)
class PiParams(ParamsBase):
    """Tuning of the PI launch controller (see ``config/pi.yaml`` for the reasoning)."""

    node_name: ClassVar[str] = "controller"

    pi_speed_kp: float = spec(1.84, "proportional gain from engine speed error to clutch torque",
                              unit="Nm s/rad", lo=0.0, hi=100.0)
    pi_speed_ki: float = spec(10.0, "integral gain from engine speed error to clutch torque",
                              unit="Nm/rad", lo=0.0, hi=1000.0)
    pi_launch_speed_slew: float = spec(50.0, "rate at which the launch speed target moves from the initial engine "
                                       "speed to w_launch; 0 steps at once", unit="rad/s^2", lo=0.0, hi=1e5)
    pi_torque_feedforward: float = spec(1.0, "share of the measured engine torque fed forward to the clutch demand",
                                        unit="", lo=0.0, hi=1.0)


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
        :class:`~clutch_ros.core.params.ParameterError`.
    """

    name = "pi"

    def __init__(self, plant: DrivelineParams, **options: Any) -> None:
        self.plant = plant
        self.params = PiParams.from_mapping(options)
        self.dt = plant.sample_time
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.launch_speed: float | None = None
        self.previous_demand = 0.0

    def _reference_speed(self, y: Measurement, ref: ReferenceSample) -> float:
        slew = self.params.pi_launch_speed_slew
        if slew == 0.0:
            self.launch_speed = ref.engine_launch_speed
        elif self.launch_speed is None:
            self.launch_speed = y.engine_speed
        else:
            step = slew * self.dt
            self.launch_speed += min(max(ref.engine_launch_speed - self.launch_speed, -step), step)
        return max(self.launch_speed, self.plant.idle_speed, y.clutch_speed)

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        """Take over so that the first demand continues ``previous`` without a step."""
        self.reset()
        if previous is None:
            return
        reference_speed = self._reference_speed(y, ref)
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
        engine_request = min(max(engine_request, plant.engine_torque_min), plant.engine_torque_limit(y.engine_speed))

        mode = 1 if abs(y.engine_speed - y.clutch_speed) < DEFAULT_LOCK_BAND else 0
        return ControlOutput(command=Command(clutch_torque=demand, engine_torque=engine_request), mode=mode)
