"""Reference node: publishes the drive-shaft torque reference r(t) on the plant's clock."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.control.failsafe import StampFilter
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import ReferenceSample
from clutch_ros.ros import messages
from clutch_ros.ros.ros_params import ParameterSet, check_parameter_names
from clutch_ros.ros.runner import released_on_failure, run_node


class ReferenceNode(Node):
    """On each /clock sample t_k, publishes the reference for t_k and, one sample ahead, for t_k+1."""

    @released_on_failure
    def __init__(self, **node_options: Any) -> None:
        super().__init__("reference", allow_undeclared_parameters=True, **node_options)
        physics, settings = NODE_PARAMETERS["reference"]
        self.physics = ParameterSet(self, DrivelineParams, group=physics, on_change=lambda *_: self._rebuild())
        self.settings = ParameterSet(self, ReferenceParams, group=settings, on_change=lambda *_: self._rebuild())
        check_parameter_names(self)
        self.dt_ns = round(self.physics.values.sample_time * 1e9)
        self.pedal: float | None = None
        self.rejected = 0
        self.launch = 0
        self.origin_ns = 0
        self.last_ns: int | None = None
        self.clock_stamps = StampFilter(self.dt_ns)
        self.last_clock_ns: int | None = None
        self.sent: dict[int, ReferenceSample] = {}
        self._rebuild()
        self.writer = messages.writer_id(self)
        self.pub = self.create_publisher(JointState, "/driveline/reference", messages.DATA_QOS)
        self.create_subscription(Clock, "/clock", self._on_clock, messages.DATA_QOS)
        self.create_subscription(Float64, "/driver/pedal", self._on_pedal, messages.DATA_QOS)
        self.create_subscription(messages.DiagnosticArray, "/driveline/launch", self._on_launch, messages.LATCHED_QOS)

    def _rebuild(self) -> None:
        self.generator = ReferenceGenerator(self.settings.values, self.physics.values)
        self.generator.reset()

    def _on_pedal(self, msg: Float64) -> None:
        if not math.isfinite(msg.data) or not 0.0 <= msg.data <= 1.0:
            self.rejected += 1
            self.get_logger().warning(f"rejected pedal value {msg.data!r}: must be in [0, 1] "
                                      f"({self.rejected} rejected inputs so far)",
                                      throttle_duration_sec=1.0)
            return
        self.pedal = float(msg.data)

    def _on_launch(self, msg: messages.DiagnosticArray) -> None:
        launch = messages.launch_counter(msg)
        if launch is not None and launch != self.launch:
            # A new launch restarts the profile at the plant's current time.
            self.launch = launch
            self.origin_ns = messages.stamp_ns(msg.header.stamp)
            self.last_ns = self.origin_ns - 1
            self.generator.reset()

    def _on_clock(self, msg: Clock) -> None:
        now = messages.stamp_ns(msg.clock)
        reason = self.clock_stamps.check(now, time.monotonic_ns(), allow_equal=True)
        if reason:
            self.rejected += 1
            self.get_logger().warning(f"rejected clock: {reason} ({self.rejected} rejected inputs so far)",
                                      throttle_duration_sec=1.0)
            return
        # The same clock again means the plant offers that sample again (a lock-step
        # start): publish both references again, for subscribers that missed them.
        again = now == self.last_clock_ns
        self.last_clock_ns = now
        for stamp in (now, now + self.dt_ns):
            if self.last_ns is None or stamp > self.last_ns:
                ref = self.generator.sample(stamp - self.origin_ns, pedal=self.pedal)
                self.sent[stamp] = dataclasses.replace(ref, stamp_ns=stamp)
                self.last_ns = stamp
            elif not (again and stamp in self.sent):
                continue
            self.pub.publish(messages.reference_msg(self.sent[stamp], self.writer))
        for old in [k for k in self.sent if k < now]:
            del self.sent[old]


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ReferenceNode, argv)


if __name__ == "__main__":
    sys.exit(main())
