"""Test publisher: numbered messages on every clutch_ros topic at a fixed rate.

Run as ``python test/bag_publisher.py LOG --count N --rate HZ``. It waits until
each topic has a subscriber, then publishes sample k (k = 0, 1, ...) on every
topic, with k encoded in the message (stamp k * 10 ms; first joint velocity,
effort or field value k), and appends one line ``k wall_time_ns`` to LOG after
sample k went out on all topics. ``--count 0`` publishes until SIGINT.
The rate starts once every subscriber has acknowledged sample 0 (it has
matched the publisher as well), and the publisher ends once every subscriber
has acknowledged the last sample.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, TwistStamped
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)
DT_NS = 10_000_000


def stamp(k: int) -> Time:
    ns = k * DT_NS
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def messages(k: int) -> dict[str, object]:
    """One numbered sample of every topic; ``k`` can be read back from each."""
    state = JointState(name=["engine", "clutch", "wheel"], velocity=[float(k), 2.0, 3.0],
                       effort=[10.0, 20.0, 30.0], position=[0.1, 0.2, 0.3])
    state.header.stamp = stamp(k)
    command = JointState(name=["clutch", "engine"], effort=[float(k), 50.0])
    command.header.stamp = stamp(k)
    reference = JointState(name=["shaft_torque", "shaft_torque_d1", "shaft_torque_d2", "shaft_torque_d3",
                                 "engine_launch_speed", "pedal"], position=[float(k), 0.0, 0.0, 0.0, 160.0, 0.5])
    reference.header.stamp = stamp(k)
    twist = TwistStamped()
    twist.header.stamp, twist.twist.linear.x = stamp(k), float(k)
    accel = AccelStamped()
    accel.header.stamp, accel.accel.linear.x = stamp(k), float(k)

    def values() -> JointState:
        msg = JointState(name=["engine", "clutch", "wheel"], velocity=[float(k), 2.0, float("nan")],
                         effort=[10.0, 20.0, float("nan")], position=[float("nan")] * 3)
        msg.header.stamp = stamp(k)
        return msg

    def status(name: str, values: dict[str, str]) -> DiagnosticArray:
        msg = DiagnosticArray()
        msg.header.stamp = stamp(k)
        msg.status = [DiagnosticStatus(name=name, values=[KeyValue(key=a, value=b) for a, b in values.items()])]
        return msg

    return {
        "/clock": Clock(clock=stamp(k)),
        "/driveline/joint_states": state,
        "/clutch/command": command,
        "/driveline/reference": reference,
        "/vehicle/twist": twist,
        "/vehicle/accel": accel,
        "/driveline/status": status("plant", {"mode": "slip", "stalled": "false", "index": str(k)}),
        "/driveline/launch": status("plant", {"launch": "0", "index": str(k)}),
        "/controller/status": status("controller", {"strategy": "test", "mode": "0", "region": "-1",
                                                    "compute_time_us": "5.0", "index": str(k)}),
        "/driver/pedal": Float64(data=float(k)),
        "/driveline/sensors": values(),
        "/driveline/estimate": values(),
        "/estimator/status": status("estimator", {"mode": "slip", "faults": "", "index": str(k)}),
    }


def spin_until(node: object, deadline: float) -> None:
    while (remaining := deadline - time.monotonic()) > 0:
        rclpy.spin_once(node, timeout_sec=remaining)


def wait_acked(node: object, publishers: dict[str, object], timeout: float) -> bool:
    """Spin (answering parameter services) until every subscriber has acknowledged every sample, or ``timeout``."""
    deadline = time.monotonic() + timeout
    pending = list(publishers.values())
    while True:
        pending = [p for p in pending if not p.wait_for_all_acked(Duration(nanoseconds=0))]  # type: ignore[attr-defined]
        if not pending or time.monotonic() >= deadline:
            return not pending
        rclpy.spin_once(node, timeout_sec=0.01)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("log")
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--only", nargs="+", help="publish only these topics")
    parser.add_argument("--rename", help="publish the (single) --only topic under this name")
    parser.add_argument("--switch-at", type=int, default=-1,
                        help="declare parameter 'strategy' = 'first' and set it to 'second' at this sample")
    args = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher_extra" if args.rename else "bag_test_publisher")
    names = {name: name for name in (args.only or messages(0))}
    if args.rename:
        names = {name: args.rename for name in names}
    publishers = {name: node.create_publisher(type(messages(0)[name]), names[name], QOS) for name in names}
    if args.switch_at >= 0:
        node.declare_parameter("strategy", "first")
    try:
        while not all(p.get_subscription_count() >= args.subscribers for p in publishers.values()):
            rclpy.spin_once(node, timeout_sec=0.05)
        period = 1.0 / args.rate
        start = time.monotonic()
        k = 0
        with open(args.log, "w", buffering=1) as log:
            while args.count == 0 or k < args.count:
                for name, msg in messages(k).items():
                    if name in publishers:
                        publishers[name].publish(msg)
                if k == 0:
                    if not wait_acked(node, publishers, timeout=60.0):
                        print("bag_publisher: sample 0 was not acknowledged by every subscriber in 60 s",
                              file=sys.stderr)
                        return 1
                    start = time.monotonic()
                log.write(f"{k} {time.time_ns()}\n")
                if k == args.switch_at:
                    node.set_parameters([Parameter("strategy", value="second")])
                k += 1
                spin_until(node, start + k * period)  # answers parameter service requests meanwhile
        if not wait_acked(node, publishers, timeout=30.0):
            print("bag_publisher: the last samples were not acknowledged by every subscriber in 30 s", file=sys.stderr)
            return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
