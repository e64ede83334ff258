"""Plain data that crosses block boundaries: measurements, references, commands.

These are the arrays of the ROS messages in the docs/interface.md contract, as
Python objects. Nodes convert messages to and from these; the core never sees
a message.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["Measurement", "ReferenceSample", "Command", "ControlOutput", "stamp_to_ns", "ns_to_time"]


def stamp_to_ns(sec: int, nanosec: int) -> int:
    return int(sec) * 1_000_000_000 + int(nanosec)


def ns_to_time(ns: int) -> float:
    return ns * 1e-9


@dataclasses.dataclass(frozen=True, slots=True)
class Measurement:
    """One sample of ``/driveline/joint_states`` (SI units).

    ``engine_speed`` w_e, ``clutch_speed`` w_c and ``wheel_speed`` w_wheel in rad/s;
    ``engine_torque`` T_e, transmitted ``clutch_torque`` T_c and drive-shaft
    torque ``shaft_torque`` T_s in Nm; ``stamp_ns`` the simulation time of the sample.
    """

    stamp_ns: int
    engine_speed: float
    clutch_speed: float
    wheel_speed: float
    engine_torque: float
    clutch_torque: float
    shaft_torque: float

    @property
    def time(self) -> float:
        return self.stamp_ns * 1e-9

    @property
    def slip_speed(self) -> float:
        return self.engine_speed - self.clutch_speed

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.engine_speed, self.clutch_speed, self.wheel_speed,
                                               self.engine_torque, self.clutch_torque, self.shaft_torque))


@dataclasses.dataclass(frozen=True, slots=True)
class ReferenceSample:
    """Drive-shaft torque reference r(t) with its first three derivatives.

    ``r`` in Nm, ``r_d1`` Nm/s, ``r_d2`` Nm/s^2, ``r_d3`` Nm/s^3;
    ``engine_launch_speed`` the launch speed w_launch from the pedal (rad/s);
    ``pedal`` the accelerator position in [0, 1].
    """

    stamp_ns: int
    r: float
    r_d1: float = 0.0
    r_d2: float = 0.0
    r_d3: float = 0.0
    engine_launch_speed: float = 0.0
    pedal: float = 0.0

    @property
    def time(self) -> float:
        return self.stamp_ns * 1e-9


@dataclasses.dataclass(frozen=True, slots=True)
class Command:
    """Actuator demands: clutch torque capacity (Nm, >= 0) and engine torque request (Nm)."""

    clutch_torque: float
    engine_torque: float


@dataclasses.dataclass(frozen=True, slots=True)
class ControlOutput:
    """What a controller returns for one sample.

    ``mode`` is the design-model mode the controller used (0 slip, 1 stick);
    ``region`` the explicit-MPC region index, or -1; ``infeasible`` and
    ``fallback`` flag steps where the optimiser failed or a fallback law acted;
    ``slack_active`` steps whose plan relies on the slack of a softened state
    constraint (the MPC: its first predicted state violates the hard bound).
    """

    command: Command
    mode: int = 0
    region: int = -1
    infeasible: bool = False
    fallback: bool = False
    slack_active: bool = False
