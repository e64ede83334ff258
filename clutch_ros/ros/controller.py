"""Controller node: answers each driveline state with a stamped clutch and engine command."""

from __future__ import annotations

import sys
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import JointState

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.control.base import Controller, UnknownStrategyError, make_controller
from clutch_ros.control.failsafe import StampFilter
from clutch_ros.control.pi import PiParams
from clutch_ros.control.supervisor import ControllerParams, Supervisor, controller_options
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Measurement, ReferenceSample
from clutch_ros.ros import messages
from clutch_ros.ros.ros_params import ParameterSet, check_parameter_names
from clutch_ros.ros.runner import StartupError, released_on_failure, run_node
from clutch_ros.ros.writers import BoundWriter

MAX_PENDING = 200

REFERENCE_SILENCE_NS = 1_000_000_000
"""Wall time without a reference from the bound writer after which another writer's references are taken."""


class ControllerNode(Node):
    """Runs the selected strategy behind the Supervisor; ``strategy`` can be switched live."""

    @released_on_failure
    def __init__(self, **node_options: Any) -> None:
        super().__init__("controller", allow_undeclared_parameters=True, **node_options)
        physics, settings, pi = NODE_PARAMETERS["controller"]
        self.physics = ParameterSet(self, DrivelineParams, group=physics)
        self.settings = ParameterSet(self, ControllerParams, group=settings, check=self._check,
                                     on_change=self._changed)
        self.pi_params = ParameterSet(self, PiParams, group=pi, on_change=self._pi_changed)
        check_parameter_names(self)
        self._candidate: Controller | None = None
        try:
            controller = self._build(self.settings.values)
        except (UnknownStrategyError, ParameterError, OSError, ValueError, ImportError) as exc:
            raise StartupError(f"strategy {self.settings.values.strategy!r} cannot start: {exc}") from exc
        self.supervisor = Supervisor(controller, self.physics.values, self.settings.values)
        self.strategy = self.settings.values.strategy
        self.switches = 0
        self.rejected = 0
        self.answered_ns = -1
        self.launch = 0
        sample_ns = round(self.physics.values.sample_time * 1e9)
        self.state_stamps = StampFilter(sample_ns)
        # References come one sample ahead and may be offered again: allow a sample of reordering.
        self.reference_stamps = StampFilter(sample_ns, reorder_ns=sample_ns)
        self.references: OrderedDict[int, ReferenceSample] = OrderedDict()
        self.pending: OrderedDict[int, Measurement] = OrderedDict()
        self.pub_command = self.create_publisher(JointState, "/clutch/command", messages.DATA_QOS)
        self.pub_status = self.create_publisher(messages.DiagnosticArray, "/controller/status", messages.DATA_QOS)
        self.create_subscription(JointState, "/driveline/joint_states", self._on_state, messages.DATA_QOS)
        self.create_subscription(JointState, "/driveline/reference", self._on_reference, messages.DATA_QOS)
        self.writer = messages.writer_id(self)
        # The controller follows one reference: the writer of the first valid reference.
        self.reference_writer = BoundWriter(self, "/driveline/reference")
        self.create_subscription(messages.DiagnosticArray, "/driveline/launch", self._on_launch, messages.LATCHED_QOS)
        self.get_logger().info(f"strategy {self.strategy!r}")

    # -- strategy switching ----------------------------------------------------------
    def _build(self, values: ControllerParams, pi: PiParams | None = None) -> Controller:
        extra = (pi or self.pi_params.values).to_dict() if values.strategy == "pi" else None
        return make_controller(values.strategy, self.physics.values,
                               controller_options(values.strategy, values, extra))

    def _pi_changed(self, values: PiParams, changed: set[str]) -> None:
        if self.strategy == "pi":
            self.supervisor.switch(self._build(self.settings.values, values))
            self.switches += 1
            self.get_logger().info(f"PI retuned ({', '.join(sorted(changed))})")

    def _check(self, values: ControllerParams, changed: set[str]) -> None:
        """Build the new controller while validating, so a failure becomes the refusal's reason."""
        self._candidate = None
        files = {"pwlq_gains_file"} if values.strategy.startswith("pwlq") else (
            {"empc_file"} if values.strategy == "empc" else set())
        if values.strategy != self.strategy or changed & files:
            try:
                self._candidate = self._build(values)
            except UnknownStrategyError:
                raise
            except (OSError, ValueError, ImportError) as exc:
                raise ValueError(f"strategy {values.strategy!r} cannot start, keeping {self.strategy!r}: "
                                 f"{exc}") from exc

    def _changed(self, values: ControllerParams, changed: set[str]) -> None:
        self.supervisor.params = values
        if self._candidate is not None:
            previous = self.strategy
            self.supervisor.switch(self._candidate)
            self._candidate = None
            self.strategy = values.strategy
            self.switches += 1
            what = f"from {previous!r} to {self.strategy!r}" if previous != self.strategy else \
                f"{self.strategy!r} reloaded"
            self.get_logger().info(f"strategy switched {what} at t = {max(self.answered_ns, 0) * 1e-9:.2f} s")

    # -- data ------------------------------------------------------------------------------
    def _on_launch(self, msg: messages.DiagnosticArray) -> None:
        launch = messages.launch_counter(msg)
        if launch is not None and launch != self.launch:
            self.launch = launch
            self.supervisor.reset()

    def _on_reference(self, msg: JointState) -> None:
        now, writer, bound = time.monotonic_ns(), msg.header.frame_id, self.reference_writer
        if bound.binding.is_foreign(writer):
            if now - self.reference_stamps.accepted_at_ns > REFERENCE_SILENCE_NS or bound.left():
                self.get_logger().warning(f"reference writer {bound.describe(bound.writer)} no longer bound")
                bound.release()
            else:
                bound.binding.refuse(writer)
                self._reject(f"reference from {bound.describe(writer)}, following {bound.describe(bound.writer)}")
                return
        ref, reason = messages.reference(msg)
        if ref is not None:
            reason = self.reference_stamps.check(ref.stamp_ns, now, allow_equal=True)
        if reason:
            self._reject(reason)
            return
        if bound.bind(writer):
            self.get_logger().info(f"references from {bound.describe(writer)}; other writers are refused")
        self.references[ref.stamp_ns] = ref
        while len(self.references) > MAX_PENDING:
            self.references.popitem(last=False)
        if ref.stamp_ns in self.pending:
            self._answer(self.pending.pop(ref.stamp_ns), ref)

    def _on_state(self, msg: JointState) -> None:
        y, reason = messages.measurement(msg)
        if y is not None:
            reason = self.state_stamps.check(y.stamp_ns, time.monotonic_ns(), allow_equal=True)
        if reason:
            self._reject(reason)
            return
        if y.stamp_ns <= self.answered_ns:
            return  # a sample offered again, or out of order: each stamp is answered once
        ref = self.references.get(y.stamp_ns)
        if ref is None:
            self.pending[y.stamp_ns] = y
            while len(self.pending) > MAX_PENDING:
                self.pending.popitem(last=False)
            return
        self._answer(y, ref)

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.get_logger().warning(f"rejected input: {reason} ({self.rejected} so far)", throttle_duration_sec=1.0)

    def _answer(self, y: Measurement, ref: ReferenceSample) -> None:
        if y.stamp_ns <= self.answered_ns:
            return
        start = time.perf_counter_ns()
        out = self.supervisor.step(y, ref)
        compute_us = (time.perf_counter_ns() - start) * 1e-3
        self.pub_command.publish(messages.command_msg(out.command, y.stamp_ns, self.writer))
        self.answered_ns = y.stamp_ns
        for stamp in [s for s in self.pending if s <= y.stamp_ns]:
            del self.pending[stamp]
        self.pub_status.publish(messages.status_msg(y.stamp_ns, "controller", {
            "strategy": self.strategy, "mode": out.mode, "region": out.region, "compute_time_us": compute_us,
            "infeasible": out.infeasible, "fallback": out.fallback, "slack_active": out.slack_active,
            "locked": self.supervisor.locked,
            "blending": self.supervisor.blending, "stall_guard": self.supervisor.guarding, "switches": self.switches,
            "rejected_inputs": self.rejected, "command_writer": self.writer,
            "reference_writer": self.reference_writer.writer or "",
            "foreign_references": self.reference_writer.binding.foreign_total,
        }, level=1 if out.infeasible or out.fallback else 0))


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ControllerNode, argv, priority=lambda node: node.settings.values.thread_priority)


if __name__ == "__main__":
    sys.exit(main())
