"""Driveline plant node: publishes the state at 100 Hz and applies /clutch/command."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping, MutableMapping, Sequence
from typing import Any

from geometry_msgs.msg import AccelStamped, TwistStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.analysis.sim import StepDisturbance
from clutch_ros.control.failsafe import FOREIGN_WRITER, CommandGuard
from clutch_ros.core.params import LOCKSTEP_COMMAND_TIMEOUT, DrivelineParams, PlantNodeParams
from clutch_ros.core.provenance import DATA_DIR
from clutch_ros.plant.driveline import Driveline, open_loop_profile
from clutch_ros.plant.sensors import SensorModel, SensorParams
from clutch_ros.ros import messages
from clutch_ros.ros.ros_params import ParameterSet, check_parameter_names
from clutch_ros.ros.runner import Waiter, lower_priority, raise_priority, released_on_failure, run_node
from clutch_ros.ros.writers import BoundWriter

OPEN_LOOP_PACE = 0.1
"""Wall time per sample of an open-loop lock-step run, as a fraction of the sample time."""

REBIND_SILENCE_NS = 500_000_000
"""Wall time without a valid command from the bound controller, the fail-safe tripped, before another may bind."""


def command_timeout_ns(values: PlantNodeParams) -> int:
    """The fail-safe time-out in force (ns): ``command_timeout``, in lock-step at least
    :data:`~clutch_ros.core.params.LOCKSTEP_COMMAND_TIMEOUT` however the plant was started."""
    timeout = values.command_timeout
    if values.mode == "lockstep":
        timeout = max(timeout, LOCKSTEP_COMMAND_TIMEOUT)
    return round(timeout * 1e9)


def make_disturbance(values: PlantNodeParams) -> StepDisturbance | None:
    """The torque disturbance the parameters ask for, the same object the headless simulator takes."""
    if values.disturbance_engine_torque == 0.0 and values.disturbance_clutch_torque == 0.0:
        return None
    return StepDisturbance(start=values.disturbance_start, engine_torque=values.disturbance_engine_torque,
                           clutch_torque=values.disturbance_clutch_torque,
                           duration=values.disturbance_duration or float("inf"))


class PlantNode(Node):
    """Hybrid driveline plant; real-time or lock-step clocked, with a command fail-safe."""

    @released_on_failure
    def __init__(self, **node_options: Any) -> None:
        super().__init__("plant", allow_undeclared_parameters=True, **node_options)
        physics, settings, sensors = NODE_PARAMETERS["plant"]
        self.physics = ParameterSet(self, DrivelineParams, group=physics, on_change=self._physics_changed)
        self.settings = ParameterSet(self, PlantNodeParams, group=settings, on_change=self._settings_changed)
        self.sensor_params = ParameterSet(self, SensorParams, group=sensors, on_change=self._physics_changed)
        check_parameter_names(self)
        self.dt_ns = round(self.physics.values.sample_time * 1e9)
        self.guard = CommandGuard(command_timeout_ns(self.settings.values))
        qos = messages.LOCKSTEP_QOS if self.settings.values.mode == "lockstep" else messages.DATA_QOS
        self.pub_state = self.create_publisher(JointState, "/driveline/joint_states", qos)
        self.pub_sensors = self.create_publisher(JointState, "/driveline/sensors", qos)
        self.pub_clock = self.create_publisher(Clock, "/clock", qos)
        # No controller reads the vehicle topics: they keep the deep history in both modes,
        # so a recorder that falls behind under load still gets every sample.
        self.pub_twist = self.create_publisher(TwistStamped, "/vehicle/twist", messages.LOCKSTEP_QOS)
        self.pub_accel = self.create_publisher(AccelStamped, "/vehicle/accel", messages.LOCKSTEP_QOS)
        self.pub_status = self.create_publisher(messages.DiagnosticArray, "/driveline/status", qos)
        # Launch starts are rare events: the controller and the reference follow them here
        # rather than reading every status sample.
        self.pub_launch = self.create_publisher(messages.DiagnosticArray, "/driveline/launch", messages.LATCHED_QOS)
        self.create_subscription(JointState, "/clutch/command", self._on_command, messages.DATA_QOS)
        # The plant obeys one controller: the writer of the first valid command of a launch.
        self.command_writer = BoundWriter(self, "/clutch/command", self.settings.values.command_writer_node)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.launch = 0
        self.controlled = False
        self.offset_ns = 0
        self.missed_deadlines = 0
        self.deadline_error_us = 0.0
        self.round_trip_us = float("nan")
        self.published_wall_ns = 0
        self.plant = Driveline(self.physics.values)
        self.sensors = self.make_sensors()
        self.measured_stamp = -1
        self.sample = self.plant.reset()
        self.disturbance = make_disturbance(self.settings.values)
        self.publish_launch()

    def make_sensors(self) -> SensorModel:
        """The sensor model of the parameters in force (the plant's sample time), reset."""
        physics = self.physics.values
        params = self.sensor_params.values.replace(sample_time=physics.sample_time)
        return SensorModel(params, physics)

    @property
    def stamp_ns(self) -> int:
        return self.offset_ns + self.plant.stamp_ns

    # -- callbacks -----------------------------------------------------------------
    def _on_command(self, msg: JointState, info: Mapping[str, int]) -> None:
        now = time.monotonic_ns()
        stamp = messages.stamp_ns(msg.header.stamp)
        writer = msg.header.frame_id
        if not self._from_bound_writer(writer, now):
            return
        # Lock-step acts only on the command for the current sample; real time
        # holds a command for at most the time-out.
        lockstep = self.settings.values.mode == "lockstep"
        oldest = self.stamp_ns if lockstep else self.stamp_ns - self.guard.timeout_ns
        reason = self.guard.offer(msg.name, msg.effort, stamp, now, newest_ns=self.stamp_ns, oldest_ns=oldest)
        if not reason and stamp == self.stamp_ns:
            # From the state's publication to the command's arrival in this process's reader
            # (the middleware's receive time): what the loop needs, whatever this process
            # was still busy publishing when the command came in.
            self.round_trip_us = (messages.received_wall_ns(info) - self.published_wall_ns) * 1e-3
        if reason:
            self.get_logger().warning(f"rejected command: {reason} ({self.guard.rejected_total} so far)",
                                      throttle_duration_sec=1.0)
        elif self.command_writer.bind(writer):
            self.get_logger().info(f"commands from {self.command_writer.describe(writer)} "
                                   f"at t = {self.stamp_ns * 1e-9:.2f} s; other writers are refused")

    def _from_bound_writer(self, writer: str, now: int) -> bool:
        """Whether a command of ``writer`` may be offered; counts and logs it as foreign otherwise.

        The binding moves to another writer only once the bound one has left the
        graph, or the fail-safe has tripped and the bound writer has sent no valid
        command for :data:`REBIND_SILENCE_NS` (a stall of a loaded machine that
        trips the fail-safe does not hand the plant to whoever answers next).
        """
        bound = self.command_writer
        if bound.binding.is_foreign(writer):
            silent_ns = now - self.guard.received_at_ns if self.guard.received_at_ns is not None else REBIND_SILENCE_NS
            stopped = self.guard.failsafe and self.guard.stale(now) and silent_ns >= REBIND_SILENCE_NS
            if stopped or bound.left():
                why = "the fail-safe has tripped" if stopped else "it has left the graph"
                self.get_logger().warning(f"writer {bound.describe(bound.writer)} no longer bound: {why}")
                bound.release()
        if not bound.binding.is_foreign(writer) and (bound.writer is not None or bound.may_bind(writer)):
            return True
        bound.binding.refuse(writer)
        self.guard.rejected[FOREIGN_WRITER] += 1
        obeyed = bound.describe(bound.writer) if bound.writer is not None else bound.expected
        self.get_logger().warning(f"rejected command from {bound.describe(writer)}: the plant obeys "
                                  f"{obeyed} ({bound.binding.foreign_total} foreign so far)",
                                  throttle_duration_sec=1.0)
        return False

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.offset_ns = self.stamp_ns + self.dt_ns
        self.plant = Driveline(self.physics.values)
        self.sensors = self.make_sensors()
        self.sample = self.plant.reset()
        self.guard.reset()
        self.command_writer.release()
        self.controlled = False
        self.launch += 1
        self.get_logger().info(f"launch {self.launch} starts at t = {self.stamp_ns * 1e-9:.2f} s")
        self.publish_launch()
        self.publish()
        response.success, response.message = True, f"launch {self.launch} started"
        return response

    def _physics_changed(self, values: DrivelineParams | SensorParams, changed: set[str]) -> None:
        self.get_logger().info(f"{', '.join(sorted(changed))} changed; takes effect at the next ~/reset")

    def _settings_changed(self, values: PlantNodeParams, changed: set[str]) -> None:
        self.guard.timeout_ns = command_timeout_ns(values)
        self.disturbance = make_disturbance(values)

    def publish_launch(self) -> None:
        """Announce the launch that starts at the current sample (latched for late subscribers)."""
        self.pub_launch.publish(messages.status_msg(self.stamp_ns, "plant", {
            "launch": self.launch, "plant_model": self.physics.values.plant_model, "mode": self.settings.values.mode,
            "sensor_model": self.sensors.params.sensor_model}))

    # -- one sample ------------------------------------------------------------------
    def publish(self) -> None:
        s, stamp = self.sample, self.stamp_ns
        header_stamp = messages.time_msg(stamp)
        # The state goes first: it is what the controller waits for.
        self.published_wall_ns = time.time_ns()
        self.pub_state.publish(messages.joint_state(s, stamp))
        # What the TCU reads goes next: the estimator waits for it (measured once per sample, in order).
        if self.sensing:
            if self.measured_stamp != stamp:
                self.measured = self.sensors.measure(s)
                self.measured_stamp = stamp
            self.pub_sensors.publish(messages.values_msg(self.measured, stamp))
        self.pub_clock.publish(Clock(clock=header_stamp))
        twist = TwistStamped()
        twist.header.stamp, twist.header.frame_id = header_stamp, "base_link"
        twist.twist.linear.x = s.vehicle_speed
        self.pub_twist.publish(twist)
        accel = AccelStamped()
        accel.header.stamp, accel.header.frame_id = header_stamp, "base_link"
        accel.accel.linear.x = s.vehicle_accel
        self.pub_accel.publish(accel)
        guard = self.guard
        self.pub_status.publish(messages.status_msg(stamp, "plant", {
            "mode": "stick" if s.locked else "slip", "stalled": s.stalled, "failsafe": guard.failsafe,
            "failsafe_events": guard.failsafe_events, "rejected_commands": guard.rejected_total,
            "clutch_capacity": s.clutch_capacity, "clutch_demand": s.clutch_demand, "launch": self.launch,
            "missed_deadlines": self.missed_deadlines, "deadline_error_us": self.deadline_error_us,
            "round_trip_us": self.round_trip_us, "command_writer": self.command_writer.writer or "",
            "foreign_commands": self.command_writer.binding.foreign_total,
            "foreign_writers": ",".join(self.command_writer.binding.foreign_writers()),
        }, level=1 if guard.failsafe or s.stalled else 0,
            message="fail-safe: clutch opening" if guard.failsafe else ("engine stalled" if s.stalled else "")))

    def advance(self, now_ns: int) -> None:
        if self.settings.values.open_loop:
            command = open_loop_profile(self.plant.stamp_ns * 1e-9)
        else:
            was_failsafe = self.guard.failsafe
            command = self.guard.command(now_ns)
            if self.guard.failsafe and not was_failsafe:
                self.get_logger().error(f"no valid command for {self.guard.timeout_ns * 1e-6:.0f} ms "
                                        f"at t = {self.stamp_ns * 1e-9:.2f} s: fail-safe opens the clutch")
            elif was_failsafe and not self.guard.failsafe:
                self.get_logger().info(f"valid commands again at t = {self.stamp_ns * 1e-9:.2f} s")
            if not self.controlled and self.guard.latest_stamp_ns >= 0 and not self.guard.failsafe:
                self.controlled = True
                self.get_logger().info(f"under control from t = {self.stamp_ns * 1e-9:.2f} s")
        if self.disturbance is not None:
            command = self.disturbance(self.plant.stamp_ns * 1e-9, command)
        self.sample = self.plant.step(command)

    @property
    def sample_publishers(self) -> tuple[Any, ...]:
        """The publishers of every sample (the latched launch topic is not one)."""
        sensors = (self.pub_sensors,) if self.sensing else ()
        return (self.pub_state, *sensors, self.pub_clock, self.pub_twist, self.pub_accel, self.pub_status)

    @property
    def sensing(self) -> bool:
        """Whether ``/driveline/sensors`` is published: production sensors, or an injected fault."""
        params = self.sensors.params
        return params.sensor_model == "production" or bool(self.sensors.faults)

    def finished(self) -> bool:
        duration = self.settings.values.duration
        return duration > 0 and self.plant.stamp_ns >= round(duration * 1e9)


MATCH_GRACE = 2.0
"""Seconds the plant waits, once its peers are in the graph, for its writers to match every one of their readers."""


def wait_for_peers(node: PlantNode, executor: Waiter) -> bool:
    """Spin until the subscribers and (unless open loop) a command publisher are there.

    The command publisher looked for is the node named by ``command_writer_node``;
    another writer of the topic will do once it has been alone for :data:`MATCH_GRACE`.

    Being in the graph is not yet being matched: a sample published before a
    reader has matched the writer is lost to it (volatile durability). So the
    plant then waits, up to :data:`MATCH_GRACE`, until each of its publishers
    has matched every subscription the graph shows for its topic (a reader with
    incompatible QoS never matches, hence the bound).
    """
    settings = node.settings.values
    deadline = time.monotonic() + settings.start_timeout
    present_at = None
    writer_at = None
    publishers = node.sample_publishers
    expected = node.command_writer.expected
    while time.monotonic() < deadline:
        ready = node.count_subscribers("/driveline/joint_states") >= settings.wait_for_subscribers
        if not settings.open_loop:
            writers = {name for name, _ in node.command_writer.endpoints()}
            ready = ready and bool(writers)
            if ready and expected and expected not in writers:
                # Another writer is there first: give the expected controller MATCH_GRACE to appear,
                # so that the first sample is not answered, and the plant bound, by whoever came first.
                writer_at = time.monotonic() if writer_at is None else writer_at
                ready = time.monotonic() - writer_at > MATCH_GRACE
        if ready:
            present_at = time.monotonic() if present_at is None else present_at
            matched = all(pub.get_subscription_count() >= node.count_subscribers(pub.topic_name) for pub in publishers)
            if matched or time.monotonic() - present_at > MATCH_GRACE:
                return True
        executor.spin_once(timeout_sec=0.05)
    return False


FIRST_OFFER_NS = 100_000_000
"""In lock-step, how often the plant offers sample 0 again while nothing has answered it."""


def run_lockstep(node: PlantNode, executor: Waiter) -> None:
    """Advance one sample each time the command stamped for the current sample has arrived."""
    started = node.settings.values.open_loop
    wall_start = time.monotonic_ns()
    while node.context.ok() and not node.finished():
        limit = node.settings.values.lockstep_speed_limit
        if limit > 0.0:
            # Not ahead of `limit` times real time: sample k goes out no earlier than k dt / limit.
            due = wall_start + round(node.stamp_ns / limit)
            while time.monotonic_ns() < due:
                executor.spin_once(timeout_sec=(due - time.monotonic_ns()) * 1e-9)
        node.publish()
        if not node.settings.values.open_loop:
            published = time.monotonic_ns()
            # Until the first answer, sample 0 goes out again every FIRST_OFFER_NS: an offer
            # made before every reader had matched is lost to it, and need not cost a time-out.
            patience = node.guard.timeout_ns if started else min(node.guard.timeout_ns, FIRST_OFFER_NS)
            while node.guard.latest_stamp_ns != node.stamp_ns:
                waited = time.monotonic_ns() - published
                if waited > patience:
                    break
                executor.spin_once(timeout_sec=(patience - waited) * 1e-9)
            if node.guard.latest_stamp_ns != node.stamp_ns and not started:
                continue  # nothing has answered yet: offer the first sample again
            started = True
            # Either the command for this very sample arrived, or a whole time-out
            # has passed since the last one and the guard reports it stale.
            node.advance(time.monotonic_ns())
        else:
            # No command paces an open-loop lock-step run: hold it to ten times
            # real time, which keeps a recorder within the publishers' history.
            executor.spin_once(timeout_sec=OPEN_LOOP_PACE * node.physics.values.sample_time)
            node.advance(time.monotonic_ns())
    node.publish()


def run_realtime(node: PlantNode, executor: Waiter) -> None:
    """A 100 Hz loop against absolute deadlines, holding the latest command between samples."""
    dt = node.dt_ns
    node.publish()
    if not node.settings.values.open_loop:
        # As in lock-step, the clock starts with the first answer: until the controller has
        # answered the first sample (its first law evaluation can take longer than the time-out),
        # the plant offers that sample again each time-out rather than count the wait as a fail-safe.
        # An answer the guard rejects (a NaN, say) starts the clock too: the fail-safe is for that.
        guard = node.guard
        give_up = time.monotonic_ns() + round(node.settings.values.start_timeout * 1e9)
        offered = time.monotonic_ns()

        def answered() -> bool:
            return guard.latest_stamp_ns >= 0 or guard.rejected_total > guard.rejected[FOREIGN_WRITER]

        while node.context.ok() and not answered() and time.monotonic_ns() < give_up:
            executor.spin_once(timeout_sec=guard.timeout_ns * 1e-9)
            if not answered() and time.monotonic_ns() - offered > guard.timeout_ns:
                node.publish()
                offered = time.monotonic_ns()
    # The clock and the command time-out start once the first sample is answered.
    deadline = time.monotonic_ns()
    node.guard.received_at_ns = deadline
    while node.context.ok() and not node.finished():
        deadline += dt
        while True:
            remaining = deadline - time.monotonic_ns()
            if remaining <= 300_000:
                break
            executor.spin_once(timeout_sec=(remaining - 300_000) * 1e-9)
        while time.monotonic_ns() < deadline:
            pass
        lateness = time.monotonic_ns() - deadline
        node.deadline_error_us = lateness * 1e-3
        if lateness > dt:
            node.missed_deadlines += 1
            deadline += (lateness // dt) * dt
        node.advance(time.monotonic_ns())
        node.publish()


WRITER_PROFILE = DATA_DIR / "fastdds_plant.xml"
"""Fast DDS profile of the plant's writers: a 50 ms heartbeat (the file says why)."""

PROFILE_VARIABLES = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")


def use_writer_profile(environ: MutableMapping[str, str]) -> bool:
    """Name :data:`WRITER_PROFILE` in ``environ`` for Fast DDS, unless a profile file is named there already.

    Returns whether it did. Fast DDS reads the file when the process's first
    participant is created, so this must run before ``rclpy.init``.
    """
    if any(environ.get(name) for name in PROFILE_VARIABLES) or not WRITER_PROFILE.is_file():
        return False
    if environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") not in ("rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp"):
        return False
    environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(WRITER_PROFILE)
    return True


def main(argv: Sequence[str] | None = None) -> int:
    use_writer_profile(os.environ)
    return run_node(PlantNode, argv, body=_body, message_info=True)


def _body(node: PlantNode, executor: Waiter) -> int:
    if not wait_for_peers(node, executor):
        node.get_logger().error("gave up waiting for the controller and subscribers "
                                f"after {node.settings.values.start_timeout:.0f} s")
        return 1
    time.sleep(0.3)  # let both sides of every new match settle
    raise_priority(node, node.settings.values.thread_priority)
    start = time.monotonic()
    node.get_logger().info(f"launch starts ({node.settings.values.mode}, {node.physics.values.plant_model} plant)")
    if node.settings.values.mode == "lockstep":
        run_lockstep(node, executor)
    else:
        run_realtime(node, executor)
    wall = time.monotonic() - start
    lower_priority()
    node.get_logger().info(f"finished at t = {node.stamp_ns * 1e-9:.2f} s after {wall:.2f} s wall clock "
                           f"({node.stamp_ns * 1e-9 / max(wall, 1e-9):.1f}x real time); "
                           f"{node.guard.rejected_total} rejected commands "
                           f"({node.command_writer.binding.foreign_total} from foreign writers), "
                           f"{node.guard.failsafe_events} fail-safe events")
    # Deliver what is still queued: every reliable subscriber (the recorder above all)
    # acknowledges the last samples before this process takes its history with it.
    for publisher in (*node.sample_publishers, node.pub_launch):
        if not publisher.wait_for_all_acked(Duration(seconds=10.0)):
            node.get_logger().warning(f"{publisher.topic_name}: not every subscriber acknowledged the last samples")
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    return 0


if __name__ == "__main__":
    sys.exit(main())
