"""Names and types of every clutch_ros topic (the ROS interface contract).

Kept free of ROS imports: types are ``package/msg/Name`` strings, which nodes,
the recorder and the analysis resolve as they need.
"""

from __future__ import annotations

import dataclasses

__all__ = ["Topic", "TOPICS", "JOINTS", "REFERENCE_FIELDS", "topic"]


@dataclasses.dataclass(frozen=True)
class Topic:
    name: str
    type: str
    publisher: str
    description: str


JOINTS = ("engine", "clutch", "wheel")
"""Joint names of ``/driveline/joint_states`` and ``/clutch/command``."""

REFERENCE_FIELDS = (
    "shaft_torque", "shaft_torque_d1", "shaft_torque_d2", "shaft_torque_d3", "engine_launch_speed", "pedal",
)
"""Joint names of ``/driveline/reference``; values are in ``position``."""

TOPICS: tuple[Topic, ...] = (
    Topic("/driveline/joint_states", "sensor_msgs/msg/JointState", "plant",
          "100 Hz. velocity: w_e, w_c, w_wheel (rad/s); effort: T_e, transmitted T_c, T_s on 'wheel' (Nm); "
          "position: angles (rad)"),
    Topic("/clutch/command", "sensor_msgs/msg/JointState", "controller",
          "effort of 'clutch': clutch torque demand (Nm, >= 0); effort of 'engine': engine torque request (Nm); "
          "stamp of the state it answers"),
    Topic("/clock", "rosgraph_msgs/msg/Clock", "plant", "simulation time, published each sample"),
    Topic("/driveline/reference", "sensor_msgs/msg/JointState", "reference",
          "position of 'shaft_torque' r (Nm) and its derivatives 'shaft_torque_d1..d3' (Nm/s, Nm/s^2, Nm/s^3), "
          "'engine_launch_speed' (rad/s), 'pedal' (0..1)"),
    Topic("/vehicle/twist", "geometry_msgs/msg/TwistStamped", "plant", "linear.x: vehicle speed (m/s)"),
    Topic("/vehicle/accel", "geometry_msgs/msg/AccelStamped", "plant", "linear.x: vehicle acceleration (m/s^2)"),
    Topic("/driveline/status", "diagnostic_msgs/msg/DiagnosticArray", "plant",
          "each sample: clutch mode (slip/stick), stalled, failsafe, rejected command count, clutch capacity"),
    Topic("/driveline/launch", "diagnostic_msgs/msg/DiagnosticArray", "plant",
          "once per launch, latched: the launch counter, stamped with the launch's first sample"),
    Topic("/controller/status", "diagnostic_msgs/msg/DiagnosticArray", "controller",
          "each command: strategy, mode, region, compute time (us), infeasible/fallback flags, strategy switches"),
    Topic("/driver/pedal", "std_msgs/msg/Float64", "driver", "accelerator pedal position, 0..1"),
    Topic("/driveline/sensors", "sensor_msgs/msg/JointState", "plant",
          "100 Hz, what the TCU reads (plant parameter sensor_model): the layout of /driveline/joint_states, "
          "effort of 'engine' the ECU's torque estimate, of 'clutch' the actuator's torque at nominal mu; "
          "NaN where no value arrived (shaft torque and angles always NaN under production)"),
    Topic("/driveline/estimate", "sensor_msgs/msg/JointState", "estimator",
          "the estimator's state for a sample, stamped with that sample: the layout of /driveline/joint_states, "
          "effort of 'clutch' the modelled transmitted T_c, angles NaN"),
    Topic("/estimator/status", "diagnostic_msgs/msg/DiagnosticArray", "estimator",
          "each estimate: mode, mu and its std, standard deviations of the states, NIS, diverged, faults and "
          "their detection times"),
)


def topic(name: str) -> Topic:
    for t in TOPICS:
        if t.name == name:
            return t
    raise KeyError(name)
