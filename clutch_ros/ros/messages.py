"""Conversions between ROS messages and the core's plain data (``clutch_ros.core.signals``)."""

from __future__ import annotations

import math
import secrets
import time
from collections.abc import Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from clutch_ros.core.signals import Command, Measurement, ReferenceSample
from clutch_ros.core.topics import JOINTS, REFERENCE_FIELDS

DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
"""QoS of every clutch_ros data topic: reliable, so a lock-step run loses nothing."""

LOCKSTEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
"""QoS of the plant's publishers in lock-step: history for a recorder that falls up to 1000
samples behind a run faster than real time, and of the vehicle topics in both modes. In real
time the control topics keep the short history of ``DATA_QOS``, so that no queue of stale
samples builds up behind an outage."""


LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""QoS of ``/driveline/launch``: the last launch start, kept for subscribers that join later."""


SPEED_LIMIT = 2000.0
"""Largest plausible driveline speed (rad/s); faster states are rejected as garbage."""
TORQUE_LIMIT = 1e5
"""Largest plausible driveline torque (Nm)."""


def time_msg(stamp_ns: int) -> Time:
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def received_wall_ns(info: Mapping[str, int]) -> int:
    """When the middleware received a message (system clock, ns), from a subscription's message info.

    Round trips end here, so that they do not include the time a busy process
    takes to get to the message. Falls back to now where the middleware gives no time.
    """
    return info.get("received_timestamp") or time.time_ns()


def joint_state(sample: object, stamp: int) -> JointState:
    """``/driveline/joint_states`` from a plant sample (docs/interface.md)."""
    msg = JointState()
    msg.header.stamp = time_msg(stamp)
    msg.name = list(JOINTS)
    s = sample
    msg.position = [s.engine_angle, s.clutch_angle, s.wheel_angle]  # type: ignore[attr-defined]
    msg.velocity = [s.engine_speed, s.clutch_speed, s.wheel_speed]  # type: ignore[attr-defined]
    msg.effort = [s.engine_torque, s.clutch_torque, s.shaft_torque]  # type: ignore[attr-defined]
    return msg


def values_msg(y: Measurement, stamp: int, writer: str = "") -> JointState:
    """``/driveline/sensors`` or ``/driveline/estimate`` from a measurement: the layout of
    ``/driveline/joint_states`` with the angles NaN (docs/interface.md); NaN stays NaN."""
    msg = JointState()
    msg.header.stamp = time_msg(stamp)
    msg.header.frame_id = writer
    msg.name = list(JOINTS)
    msg.position = [math.nan] * 3
    msg.velocity = [y.engine_speed, y.clutch_speed, y.wheel_speed]
    msg.effort = [y.engine_torque, y.clutch_torque, y.shaft_torque]
    return msg


def _joint_values(msg: JointState) -> Measurement:
    """The speeds and torques of a JointState in the joint-state layout, joints looked up by name.

    Raises KeyError or IndexError for a missing joint or a short array.
    """
    index = {name: k for k, name in enumerate(msg.name)}
    e, c, w = (index[j] for j in JOINTS)
    return Measurement(stamp_ns=stamp_ns(msg.header.stamp),
                       engine_speed=float(msg.velocity[e]), clutch_speed=float(msg.velocity[c]),
                       wheel_speed=float(msg.velocity[w]), engine_torque=float(msg.effort[e]),
                       clutch_torque=float(msg.effort[c]), shaft_torque=float(msg.effort[w]))


def sensor_measurement(msg: JointState) -> tuple[Measurement | None, str]:
    """Measurement from ``/driveline/sensors``: NaN is a value the TCU does not have this sample."""
    try:
        y = _joint_values(msg)
    except (KeyError, IndexError) as exc:
        return None, f"malformed sensor values ({exc!r})"
    speeds = (y.engine_speed, y.clutch_speed, y.wheel_speed)
    torques = (y.engine_torque, y.clutch_torque, y.shaft_torque)
    if any(math.isinf(v) for v in (*speeds, *torques)):
        return None, "infinite sensor value"
    if (max((abs(v) for v in speeds if math.isfinite(v)), default=0.0) > SPEED_LIMIT
            or max((abs(v) for v in torques if math.isfinite(v)), default=0.0) > TORQUE_LIMIT):
        return None, f"implausible sensor values (speeds {speeds}, torques {torques})"
    return y, ""


def measurement(msg: JointState) -> tuple[Measurement | None, str]:
    """Measurement from ``/driveline/joint_states``, joints looked up by name."""
    try:
        y = _joint_values(msg)
    except (KeyError, IndexError) as exc:
        return None, f"malformed joint state ({exc!r})"
    if not y.is_finite():
        return None, "non-finite joint state"
    speeds = (y.engine_speed, y.clutch_speed, y.wheel_speed)
    torques = (y.engine_torque, y.clutch_torque, y.shaft_torque)
    if max(map(abs, speeds)) > SPEED_LIMIT or max(map(abs, torques)) > TORQUE_LIMIT:
        return None, f"implausible joint state (speeds {speeds}, torques {torques})"
    return y, ""


def writer_id(node: object) -> str:
    """A writer identity for the messages a node publishes: ``"<node>#<nonce>"``, fresh in every process.

    The plant and the controller bind to the identity of the first valid message
    on a topic (:class:`clutch_ros.control.failsafe.WriterBinding`); it travels in
    the ``frame_id`` of the header. rclpy 7.1 (Jazzy) gives no publisher GID with
    a message, so the identity is the one its writer claims: it keeps a second
    clutch_ros node apart, not a writer that copies it (docs/interface.md, security).
    """
    return f"{node.get_fully_qualified_name()}#{secrets.token_hex(8)}"  # type: ignore[attr-defined]


def command_msg(command: Command, stamp: int, writer: str = "") -> JointState:
    msg = JointState()
    msg.header.stamp = time_msg(stamp)
    msg.header.frame_id = writer
    msg.name = ["clutch", "engine"]
    msg.effort = [command.clutch_torque, command.engine_torque]
    return msg


def reference_msg(ref: ReferenceSample, writer: str = "") -> JointState:
    msg = JointState()
    msg.header.stamp = time_msg(ref.stamp_ns)
    msg.header.frame_id = writer
    msg.name = list(REFERENCE_FIELDS)
    msg.position = [ref.r, ref.r_d1, ref.r_d2, ref.r_d3, ref.engine_launch_speed, ref.pedal]
    return msg


def reference(msg: JointState) -> tuple[ReferenceSample | None, str]:
    try:
        values = dict(zip(msg.name, msg.position, strict=True))
        r, d1, d2, d3, launch, pedal = (float(values[k]) for k in REFERENCE_FIELDS)
    except (KeyError, ValueError) as exc:
        return None, f"malformed reference ({exc!r})"
    if not all(math.isfinite(v) for v in (r, d1, d2, d3, launch, pedal)):
        return None, "non-finite reference"
    if abs(r) > TORQUE_LIMIT or not 0.0 <= pedal <= 1.0 or not 0.0 <= launch <= SPEED_LIMIT:
        return None, f"implausible reference (r {r!r}, pedal {pedal!r}, launch speed {launch!r})"
    return ReferenceSample(stamp_ns=stamp_ns(msg.header.stamp), r=r, r_d1=d1, r_d2=d2, r_d3=d3,
                           engine_launch_speed=launch, pedal=pedal), ""


def status_msg(stamp: int, name: str, values: Mapping[str, object], *, level: int = 0,
               message: str = "") -> DiagnosticArray:
    """A one-status ``DiagnosticArray`` with the given key-value pairs."""
    msg = DiagnosticArray()
    msg.header.stamp = time_msg(stamp)
    status = DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="clutch_ros")
    status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
    msg.status = [status]
    return msg


def _text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def launch_counter(msg: DiagnosticArray) -> int | None:
    """The plant's ``launch`` counter from a ``/driveline/launch`` or ``/driveline/status`` message, if any."""
    for status in msg.status:
        if status.name != "plant" or status.hardware_id != "clutch_ros":
            continue
        for kv in status.values:
            if kv.key == "launch" and kv.value.isdigit() and len(kv.value) < 10:
                return int(kv.value)
    return None


def status_faults(msg: DiagnosticArray) -> dict[str, str] | None:
    """The faults of an ``/estimator/status`` message (channel -> kind), ``None`` if it is not one."""
    for status in msg.status:
        if status.name != "estimator" or status.hardware_id != "clutch_ros":
            continue
        for kv in status.values:
            if kv.key == "faults":
                pairs = [item.split(":", 1) for item in kv.value.split(",") if item]
                return {c: k for c, k in pairs}
    return None
