"""The driveline plant: the reduced model of the paper or the extended model, stepped per sample.

:class:`Driveline` is the one object the plant node and the headless simulator
step. It holds the commands for one sample (zero-order hold), advances exactly
``sample_time`` and returns a :class:`PlantSample` at the new sample time:

.. code-block:: python

    plant = Driveline(DrivelineParams())
    s = plant.reset()
    for k in range(300):
        s = plant.step(open_loop_profile(s.time))

Both models share the clutch actuator (torque capacity to normal force at the
nominal friction coefficient, rate limit, lag) and the engine controller
(torque limits, idle governor, stall), applied once per sample as an ECU would.

* ``plant_model='reduced'`` (:mod:`clutch_ros.plant.reduced`): paper
  section 3.2; exact per-mode discretization with located lock, breakaway and
  engine-stop events.
* ``plant_model='extended'`` (:mod:`clutch_ros.plant.extended`): paper
  section 2; torsion damper, tyre slip, separate wheel and vehicle, road loads;
  RK4 with located events.

:class:`DrivelineBatch` (:mod:`clutch_ros.plant.batch`) steps many reduced
launches at once with a leading launch axis, for sweeps.
"""

from __future__ import annotations

import math

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.plant.base import (
    CLUTCH_STATES,
    SLIP_NEGATIVE,
    SLIP_POSITIVE,
    STICK,
    CommandError,
    EnergyAccount,
    ModeEvent,
    PlantSample,
)
from clutch_ros.plant.batch import BatchEvent, BatchSample, DrivelineBatch
from clutch_ros.plant.extended import ExtendedDriveline, extended_rhs
from clutch_ros.plant.reduced import ReducedDriveline, reduced_mechanics, reduced_rhs, stuck_clutch_torque

__all__ = [
    "Driveline", "PlantSample", "EnergyAccount", "ModeEvent", "CommandError", "open_loop_profile",
    "DrivelineBatch", "BatchSample", "BatchEvent",
    "reduced_mechanics", "reduced_rhs", "stuck_clutch_torque", "extended_rhs",
    "SLIP_POSITIVE", "SLIP_NEGATIVE", "STICK", "CLUTCH_STATES",
    "OPEN_LOOP_ENGINE_TORQUE", "OPEN_LOOP_CLUTCH_TORQUE", "OPEN_LOOP_RAMP_TIME",
]


class Driveline:
    """The launch driveline plant.

    Parameters
    ----------
    params : DrivelineParams
        Physical parameters; ``params.plant_model`` chooses the model.
    substeps : int, optional
        Internal substeps per sample. Defaults: 4 for the reduced model (its
        substeps only detect mode switches, the map is exact), 10 for the
        extended one (RK4 at 1 ms for a 10 ms sample).

    Attributes
    ----------
    events : list of ModeEvent
        Every located mode switch since the last reset.
    """

    def __init__(self, params: DrivelineParams, *, substeps: int | None = None) -> None:
        if not isinstance(params, DrivelineParams):
            raise TypeError(f"params must be DrivelineParams, got {type(params).__name__}")
        self.params = params
        if params.plant_model == "reduced":
            self._core: ReducedDriveline | ExtendedDriveline = ReducedDriveline(params, substeps=substeps or 4)
        else:
            self._core = ExtendedDriveline(params, substeps=substeps or 10)

    def reset(self, engine_speed: float | None = None, vehicle_speed: float | None = None) -> PlantSample:
        """Restart a launch at rest (or at ``vehicle_speed``, m/s) with the clutch open.

        ``engine_speed`` (rad/s) and ``vehicle_speed`` default to
        ``params.initial_engine_speed`` and ``params.initial_vehicle_speed``.
        Returns the sample at t = 0.
        """
        return self._core.reset(engine_speed, vehicle_speed)

    def step(self, command: Command) -> PlantSample:
        """Hold ``command`` for one sample, advance ``sample_time`` and return the new sample."""
        return self._core.step(command)

    def sample(self) -> PlantSample:
        """The current sample, without advancing."""
        return self._core.sample()

    def measurement(self) -> Measurement:
        """The current sample as a ``/driveline/joint_states`` measurement."""
        return self._core.sample().measurement()

    def energy(self) -> EnergyAccount:
        """Cumulative energy account since the last reset."""
        return self._core.energy()

    @property
    def stamp_ns(self) -> int:
        """Simulation time of the current sample: ``k * round(sample_time * 1e9)`` ns."""
        return self._core.stamp_ns

    @property
    def events(self) -> list[ModeEvent]:
        return self._core.events

    @property
    def mode_switches(self) -> int:
        """Number of clutch and engine mode switches since the last reset."""
        return self._core.switches

    @property
    def model(self) -> str:
        return self.params.plant_model


OPEN_LOOP_ENGINE_TORQUE = 60.0
"""Engine torque request the open-loop launch ramps to (Nm)."""
OPEN_LOOP_CLUTCH_TORQUE = 80.0
"""Clutch torque demand the open-loop launch ramps to first (Nm)."""
OPEN_LOOP_RAMP_TIME = 0.8
"""Duration of the first clutch ramp (s)."""


def _smoothstep(s: float) -> float:
    """0 -> 1 with zero slope at both ends, for s in [0, 1]."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * s)


def open_loop_profile(t: float, params: DrivelineParams | None = None) -> Command:
    """Open-loop launch commands at time ``t`` (s).

    The engine request rises smoothly to :data:`OPEN_LOOP_ENGINE_TORQUE` over
    0.3 s; the clutch demand rises smoothly to :data:`OPEN_LOOP_CLUTCH_TORQUE`
    over :data:`OPEN_LOOP_RAMP_TIME`, then on to full clamp
    (``params.clutch_torque_max``) over the next 0.6 s. With the default
    parameters the clutch locks after about 1.1 s.
    """
    full = (params or _DEFAULTS).clutch_torque_max
    engine = OPEN_LOOP_ENGINE_TORQUE * _smoothstep(t / 0.3)
    if t <= OPEN_LOOP_RAMP_TIME:
        clutch = OPEN_LOOP_CLUTCH_TORQUE * _smoothstep(t / OPEN_LOOP_RAMP_TIME)
    else:
        clutch = OPEN_LOOP_CLUTCH_TORQUE + (full - OPEN_LOOP_CLUTCH_TORQUE) * _smoothstep(
            (t - OPEN_LOOP_RAMP_TIME) / 0.6)
    return Command(clutch_torque=clutch, engine_torque=engine)


_DEFAULTS = DrivelineParams()
