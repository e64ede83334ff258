"""Controller node: answers each driveline state with a stamped clutch and engine command."""

from __future__ import annotations

import json
import sys
import time
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.control.base import STRATEGIES, Controller, UnknownStrategyError, make_controller
from clutch_ros.control.failsafe import StampFilter
from clutch_ros.control.loader import BuildResult, StrategyLoader, preload
from clutch_ros.control.pi import PiParams
from clutch_ros.control.supervisor import ControllerParams, Supervisor, controller_options
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Measurement, ReferenceSample
from clutch_ros.ros import messages
from clutch_ros.ros.ros_params import ParameterSet, check_parameter_names
from clutch_ros.ros.runner import StartupError, released_on_failure, run_node
from clutch_ros.ros.writers import BoundWriter

MAX_PENDING = 200

STRATEGY_FILES = {"pwlq": "pwlq_gains_file", "pwlq_paper": "pwlq_gains_file", "pwlq_integral": "pwlq_gains_file",
                  "empc": "empc_file"}
"""The parameter naming each strategy's file."""
STRATEGY_FIELDS = ("strategy", "pwlq_gains_file", "empc_file")
"""What a failed build sets back to the running strategy's values."""

REFERENCE_SILENCE_NS = 1_000_000_000
"""Wall time without a reference from the bound writer after which another writer's references are taken."""


class ControllerNode(Node):
    """Runs the selected strategy behind the Supervisor; ``strategy`` can be switched live.

    A switch is built and warmed up by a :class:`~clutch_ros.control.loader.StrategyLoader`
    while the running strategy keeps answering; the set-parameters call checks only what is
    quick to check (the name, the file) and returns. The new strategy takes over between two
    samples once it is ready; a build that fails is logged and the parameters are set back.
    """

    @released_on_failure
    def __init__(self, **node_options: Any) -> None:
        super().__init__("controller", allow_undeclared_parameters=True, **node_options)
        physics, settings, pi = NODE_PARAMETERS["controller"]
        self.physics = ParameterSet(self, DrivelineParams, group=physics)
        self.settings = ParameterSet(self, ControllerParams, group=settings, check=self._check,
                                     on_change=self._changed)
        self.pi_params = ParameterSet(self, PiParams, group=pi, on_change=self._pi_changed)
        check_parameter_names(self)
        self.loader = StrategyLoader()
        # Every strategy's module, imported before the node spins: a live switch then only unpickles.
        preload_s = preload()
        self._request: tuple[ControllerParams, set[str], ControllerParams] | None = None
        self._before_request: ControllerParams | None = None
        self._reverting = False
        self.last_input: tuple[Measurement, ReferenceSample] | None = None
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
        # With state_source estimated the state is the estimator's, and sample k is answered only
        # once its estimate and the estimator's status (its faults) for k have both arrived.
        self.source_stamps = {"measured": self.state_stamps, "estimated": StampFilter(sample_ns)}
        self.recent: dict[str, OrderedDict[int, Measurement]] = {"measured": OrderedDict(),
                                                                  "estimated": OrderedDict()}
        self.faults: OrderedDict[int, dict[str, str]] = OrderedDict()
        self.create_subscription(JointState, "/driveline/estimate", self._on_estimate, messages.DATA_QOS)
        self.create_subscription(messages.DiagnosticArray, "/estimator/status", self._on_estimator_status,
                                 messages.DATA_QOS)
        self.create_subscription(JointState, "/driveline/reference", self._on_reference, messages.DATA_QOS)
        self.writer = messages.writer_id(self)
        # The controller follows one reference: the writer of the first valid reference, the
        # launch's own reference node whenever that node writes the topic.
        self.reference_writer = BoundWriter(self, "/driveline/reference", self.settings.values.reference_writer_node)
        self.create_subscription(messages.DiagnosticArray, "/driveline/launch", self._on_launch, messages.LATCHED_QOS)
        self.create_timer(0.1, self._take_switch)
        self.get_logger().info(f"strategy {self.strategy!r} (strategy modules imported in {preload_s:.1f} s)")

    def destroy_node(self) -> None:
        loader = getattr(self, "loader", None)  # absent when the constructor failed early
        if loader is not None:
            loader.cancel()  # ends the child process of a build still running
        super().destroy_node()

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
        """Check what is quick to check of a new strategy (its name, its file); the build runs elsewhere."""
        self._request = None
        if self._reverting:
            return
        file_field = STRATEGY_FILES.get(values.strategy)
        if values.strategy != self.strategy or (file_field is not None and file_field in changed):
            if values.strategy not in STRATEGIES:
                raise UnknownStrategyError(values.strategy)
            try:
                _check_strategy_file(getattr(values, file_field) if file_field else "")
            except (OSError, ValueError) as exc:
                raise ValueError(f"strategy {values.strategy!r} cannot start, keeping {self.strategy!r}: "
                                 f"{exc}") from exc
            self._request = (values, changed, self.settings.values)
        elif self.loader.pending and "strategy" in changed:
            # back to the running strategy: the pending build is dropped
            self._request = (values, set(), self.settings.values)

    def _changed(self, values: ControllerParams, changed: set[str]) -> None:
        self.supervisor.params = values
        if "state_source" in changed:
            # what is pending came from the other source: offer what the new one has sent
            self.pending.clear()
            self.get_logger().info(f"state source {values.state_source!r} from t = "
                                   f"{max(self.answered_ns, 0) * 1e-9:.2f} s")
            for y in list(self.recent[values.state_source].values()):
                self._offer(y)
        if self._request is None:
            return
        _, requested, before = self._request
        self._request = None
        if not requested:
            self.get_logger().info(f"pending switch to {self.loader.pending!r} dropped; keeping {self.strategy!r}")
            self.loader.cancel()
            self._before_request = None
            return
        if self._before_request is None:
            self._before_request = before  # the values the running strategy was built from
        self.loader.start(values.strategy, self.physics.values, controller_options(values.strategy, values),
                          warm_input=self.last_input)
        self.get_logger().info(f"strategy {values.strategy!r} requested: building it, {self.strategy!r} keeps "
                               "control until it is ready")

    def _take_switch(self) -> None:
        """Hand over to a strategy the loader has finished building (between two samples)."""
        result = self.loader.poll()
        if result is None:
            return
        if result.controller is None:
            self._refuse_late(result)
            return
        previous = self.strategy
        self.supervisor.switch(result.controller)
        self.strategy = result.strategy
        self.switches += 1
        self._before_request = None
        what = f"from {previous!r} to {self.strategy!r}" if previous != self.strategy else \
            f"{self.strategy!r} reloaded"
        self.get_logger().info(f"strategy switched {what} at t = {max(self.answered_ns, 0) * 1e-9:.2f} s "
                               f"(built in {result.build_s:.2f} s)")

    def _refuse_late(self, result: BuildResult) -> None:
        """A build that failed: log why and set the parameters back to the running strategy's."""
        self.get_logger().error(f"strategy {result.strategy!r} cannot start, keeping {self.strategy!r}: "
                                f"{result.error}")
        before, self._before_request = self._before_request, None
        if before is None:
            return
        current = self.settings.values
        restore = [Parameter(name, value=getattr(before, name)) for name in STRATEGY_FIELDS
                   if getattr(before, name) != getattr(current, name)]
        self._reverting = True
        try:
            self.set_parameters(restore)
        finally:
            self._reverting = False

    @property
    def pending_strategy(self) -> str:
        """The strategy being built for a switch, or ``""``."""
        return self.loader.pending

    # -- data ------------------------------------------------------------------------------
    def _on_launch(self, msg: messages.DiagnosticArray) -> None:
        launch = messages.launch_counter(msg)
        if launch is not None and launch != self.launch:
            self.launch = launch
            self.supervisor.reset()

    def _on_reference(self, msg: JointState) -> None:
        now, writer, bound = time.monotonic_ns(), msg.header.frame_id, self.reference_writer
        if bound.binding.is_foreign(writer) and (
                now - self.reference_stamps.accepted_at_ns > REFERENCE_SILENCE_NS or bound.left()):
            self.get_logger().warning(f"reference writer {bound.describe(bound.writer)} no longer bound")
            bound.release()
        if bound.binding.is_foreign(writer) or (bound.writer is None and not bound.may_bind(writer)):
            bound.binding.refuse(writer)
            followed = bound.describe(bound.writer) if bound.writer is not None else bound.expected
            self._reject(f"reference from {bound.describe(writer)}, following {followed}")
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
        if ref.stamp_ns in self.pending and (not self.estimated or ref.stamp_ns in self.faults):
            self._answer(self.pending.pop(ref.stamp_ns), ref)

    @property
    def estimated(self) -> bool:
        return self.settings.values.state_source == "estimated"

    def _on_state(self, msg: JointState) -> None:
        self._take_state(msg, "measured")

    def _on_estimate(self, msg: JointState) -> None:
        self._take_state(msg, "estimated")

    def _on_estimator_status(self, msg: messages.DiagnosticArray) -> None:
        faults = messages.status_faults(msg)
        if faults is None:
            return
        stamp = messages.stamp_ns(msg.header.stamp)
        self.faults[stamp] = faults
        while len(self.faults) > MAX_PENDING:
            self.faults.popitem(last=False)
        if self.estimated and stamp in self.pending and stamp in self.references:
            self._answer(self.pending.pop(stamp), self.references[stamp])

    def _take_state(self, msg: JointState, source: str) -> None:
        """A state from ``source`` (measured: /driveline/joint_states, estimated: /driveline/estimate).

        Both are kept for a few samples, so that a switch of ``state_source`` finds the
        current sample's state from the new source if it came before the switch; only the
        one in force is answered.
        """
        active = source == self.settings.values.state_source
        y, reason = messages.measurement(msg)
        if y is not None:
            reason = self.source_stamps[source].check(y.stamp_ns, time.monotonic_ns(), allow_equal=True)
        if reason:
            if active:
                self._reject(reason)
            return
        recent = self.recent[source]
        recent[y.stamp_ns] = y
        while len(recent) > 4:
            recent.popitem(last=False)
        if active:
            self._offer(y)

    def _offer(self, y: Measurement) -> None:
        if y.stamp_ns <= self.answered_ns:
            return  # a sample offered again, or out of order: each stamp is answered once
        ref = self.references.get(y.stamp_ns)
        if ref is None or (self.estimated and y.stamp_ns not in self.faults):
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
        self._take_switch()
        self.last_input = (y, ref)
        if self.estimated and self.faults.get(y.stamp_ns) and not self.supervisor.faulted:
            self.supervisor.sensor_fault()
            self.get_logger().error(f"sensor fault at t = {y.stamp_ns * 1e-9:.2f} s "
                                    f"({', '.join(f'{c} {k}' for c, k in self.faults[y.stamp_ns].items())}): "
                                    + ("the clutch opens at its rate limit" if self.supervisor.opening
                                       else "the clutch is locked up and held closed"))
        start = time.perf_counter_ns()
        out = self.supervisor.step(y, ref)
        compute_us = (time.perf_counter_ns() - start) * 1e-3
        self.pub_command.publish(messages.command_msg(out.command, y.stamp_ns, self.writer))
        self.answered_ns = y.stamp_ns
        for stamp in [s for s in self.pending if s <= y.stamp_ns]:
            del self.pending[stamp]
        for stamp in [s for s in self.faults if s < y.stamp_ns]:
            del self.faults[stamp]
        self.pub_status.publish(messages.status_msg(y.stamp_ns, "controller", {
            "strategy": self.strategy, "pending_strategy": self.loader.pending, "mode": out.mode, "region": out.region,
            "compute_time_us": compute_us,
            "infeasible": out.infeasible, "fallback": out.fallback, "slack_active": out.slack_active,
            "locked": self.supervisor.locked, "state_source": self.settings.values.state_source,
            "sensor_fault": self.supervisor.faulted,
            "blending": self.supervisor.blending, "stall_guard": self.supervisor.guarding, "switches": self.switches,
            "rejected_inputs": self.rejected, "command_writer": self.writer,
            "reference_writer": self.reference_writer.writer or "",
            "foreign_references": self.reference_writer.binding.foreign_total,
        }, level=1 if out.infeasible or out.fallback else 0))


def _check_strategy_file(path: str) -> None:
    """Refuse a strategy file that is missing, unreadable or (JSON gains) not valid JSON; ``""`` is the packaged one.

    Raises
    ------
    OSError
        The file cannot be read; the message names it.
    ValueError
        A ``.json`` file that does not parse, naming the file.
    """
    if not path:
        return
    file = Path(path)
    if file.suffix == ".json":
        try:
            json.loads(file.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{file}: not valid JSON ({exc})") from None
    else:
        with file.open("rb"):
            pass


def main(argv: Sequence[str] | None = None) -> int:
    return run_node(ControllerNode, argv, priority=lambda node: node.settings.values.thread_priority)


if __name__ == "__main__":
    sys.exit(main())
