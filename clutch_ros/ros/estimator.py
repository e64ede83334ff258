"""Estimator node: /driveline/sensors and /clutch/command in, /driveline/estimate and /estimator/status out.

A thin wrapper of :class:`~clutch_ros.estimation.hybrid.DrivelineEstimator`.
Sample k is estimated once its sensor values and the command answering sample
k-1 (the one the plant held over the last sample) have arrived; the first
sample of a launch has no command before it. In real time a command that has
not come by the time the next sample's values arrive is taken as the last one
received, as the plant holds it. The estimate for sample k is published
stamped with k, before the status of k; the controller with ``state_source``
``estimated`` answers sample k only once it has both.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.control.failsafe import StampFilter
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.estimation.hybrid import STATE_NAMES, DrivelineEstimator, Estimate, EstimatorParams
from clutch_ros.plant.sensors import SensorParams
from clutch_ros.ros import messages
from clutch_ros.ros.ros_params import ParameterSet, check_parameter_names
from clutch_ros.ros.runner import released_on_failure, run_node

MAX_PENDING = 200

STATUS_STDS = (("std_w_e", "w_e"), ("std_w_c", "w_c"), ("std_w_v", "w_v"), ("std_T_s", "T_s"), ("std_T_e", "T_e"))
"""Keys of /estimator/status holding the standard deviation of a state of :data:`STATE_NAMES`."""
assert all(name in STATE_NAMES for _, name in STATUS_STDS)


def status_values(estimate: Estimate, rejected: int) -> dict[str, object]:
    """The key-value pairs of one ``/estimator/status`` message (docs/interface.md)."""
    health = estimate.health
    values: dict[str, object] = {"mode": "stick" if estimate.mode else "slip", "clutch_mu": estimate.clutch_mu,
                                 "clutch_mu_std": estimate.clutch_mu_std}
    values.update({key: estimate.std(name) for key, name in STATUS_STDS})
    values.update({
        "nis": health.nis, "nis_rows": health.nis_rows, "nis_mean": health.nis_mean, "diverged": health.diverged,
        "faults": ",".join(f"{c}:{k}" for c, k in sorted(health.faults.items())),
        "fault_times": ",".join(f"{c}:{t!r}" for c, t in sorted(health.fault_times.items())),
        "rejected_inputs": rejected,
    })
    return values


class EstimatorNode(Node):
    """Estimates each sample of ``/driveline/sensors`` from it and the commands (see the module docstring)."""

    @released_on_failure
    def __init__(self, **node_options: Any) -> None:
        super().__init__("estimator", allow_undeclared_parameters=True, **node_options)
        design, sensors, settings = NODE_PARAMETERS["estimator"]
        self.design = ParameterSet(self, DrivelineParams, group=design).values
        self.sensor_params = ParameterSet(self, SensorParams, group=sensors).values.replace(
            sample_time=self.design.sample_time)
        self.params = ParameterSet(self, EstimatorParams, group=settings).values
        check_parameter_names(self)
        self.estimator = DrivelineEstimator(self.params, self.design, self.sensor_params)
        self.dt_ns = round(self.design.sample_time * 1e9)
        self.stamps = StampFilter(self.dt_ns)
        self.launch = 0
        self.origin_ns: int | None = None  # stamp of the first sample of the launch
        self.estimated_ns = -1
        self.rejected = 0
        self.pending: OrderedDict[int, Measurement] = OrderedDict()
        self.commands: OrderedDict[int, Command] = OrderedDict()
        self.held: Command | None = None
        self.writer = messages.writer_id(self)
        self.pub_estimate = self.create_publisher(JointState, "/driveline/estimate", messages.DATA_QOS)
        self.pub_status = self.create_publisher(messages.DiagnosticArray, "/estimator/status", messages.DATA_QOS)
        self.create_subscription(JointState, "/driveline/sensors", self._on_sensors, messages.DATA_QOS)
        self.create_subscription(JointState, "/clutch/command", self._on_command, messages.DATA_QOS)
        self.create_subscription(messages.DiagnosticArray, "/driveline/launch", self._on_launch, messages.LATCHED_QOS)

    def _on_launch(self, msg: messages.DiagnosticArray) -> None:
        launch = messages.launch_counter(msg)
        if launch is not None and (launch != self.launch or self.origin_ns is None):
            self.launch = launch
            self.origin_ns = messages.stamp_ns(msg.header.stamp)
            self.estimator.reset()
            self.estimated_ns = self.origin_ns - 1
            self.held = None
            for stamp in [s for s in self.pending if s < self.origin_ns]:
                del self.pending[stamp]
            self._drain()

    def _on_command(self, msg: JointState) -> None:
        try:
            values = dict(zip(msg.name, msg.effort, strict=True))
            command = Command(clutch_torque=float(values["clutch"]), engine_torque=float(values["engine"]))
        except (KeyError, ValueError, TypeError) as exc:
            self._reject(f"malformed command ({exc!r})")
            return
        stamp = messages.stamp_ns(msg.header.stamp)
        self.commands[stamp] = command
        while len(self.commands) > MAX_PENDING:
            self.commands.popitem(last=False)
        self._drain()

    def _on_sensors(self, msg: JointState) -> None:
        y, reason = messages.sensor_measurement(msg)
        if y is not None:
            reason = self.stamps.check(y.stamp_ns, time.monotonic_ns(), allow_equal=True)
        if reason:
            self._reject(reason)
            return
        if y.stamp_ns <= self.estimated_ns:
            return  # a sample offered again: each is estimated once
        self.pending[y.stamp_ns] = y
        while len(self.pending) > MAX_PENDING:
            self.pending.popitem(last=False)
        self._drain()

    def _drain(self) -> None:
        """Estimate the pending samples in order, each once its command has come (or a later sample has)."""
        if self.origin_ns is None:
            return
        while self.pending:
            stamp, y = next(iter(self.pending.items()))
            if stamp < self.origin_ns:
                del self.pending[stamp]
                continue
            first = stamp == self.origin_ns or self.estimated_ns < self.origin_ns
            command = None if first else self.commands.get(stamp - self.dt_ns)
            if command is None and not first:
                if len(self.pending) < 2:
                    return  # wait for the command of the sample before
                command = self.held  # real time: the plant held the last command it had
            del self.pending[stamp]
            self._estimate(y, command)

    def _estimate(self, y: Measurement, command: Command | None) -> None:
        assert self.origin_ns is not None
        if command is not None:
            self.held = command
        stamp = y.stamp_ns
        relative = dataclasses.replace(y, stamp_ns=stamp - self.origin_ns)
        estimate = self.estimator.step(relative, command)
        state = dataclasses.replace(self.estimator.measurement(estimate, relative), stamp_ns=stamp)
        self.pub_estimate.publish(messages.values_msg(state, stamp, self.writer))
        health = estimate.health
        self.pub_status.publish(messages.status_msg(stamp, "estimator", status_values(estimate, self.rejected),
                                                    level=1 if health.faults or health.diverged else 0,
                                                    message=_message(estimate)))
        self.estimated_ns = stamp
        for old in [s for s in self.commands if s < stamp - self.dt_ns]:
            del self.commands[old]

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.get_logger().warning(f"rejected input: {reason} ({self.rejected} so far)", throttle_duration_sec=1.0)


def _message(estimate: Estimate) -> str:
    health = estimate.health
    parts = [f"{c} {k} at {health.fault_times[c]:.2f} s" for c, k in sorted(health.faults.items())]
    if health.diverged:
        parts.append("diverged")
    return "; ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(EstimatorNode, argv)


if __name__ == "__main__":
    sys.exit(main())
