"""The launch's own writer wins the binding: a stray writer that answers first at the start is refused.

The plant prefers the node named by ``command_writer_node`` and the controller the node named by
``reference_writer_node`` whenever that node writes the topic; a writer of another name is obeyed
only while no such node is in the graph.
"""

from __future__ import annotations

import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from clutch_ros.control.failsafe import FOREIGN_WRITER, Command
from clutch_ros.core.topics import REFERENCE_FIELDS
from clutch_ros.ros import messages

pytestmark = pytest.mark.ros


def _reference(stamp_ns: int, writer: str, shaft_torque: float) -> JointState:
    msg = JointState()
    msg.header.stamp = messages.time_msg(stamp_ns)
    msg.header.frame_id = writer
    msg.name = list(REFERENCE_FIELDS)
    msg.position = [shaft_torque, 0.0, 0.0, 0.0, 150.0, 0.5]
    return msg


def _writer_in_graph(ros_peer, name: str, topic: str):  # type: ignore[no-untyped-def]
    """A node called ``name`` in the test's context that has a publisher on ``topic``, once the graph shows it."""
    node = rclpy.create_node(name, context=ros_peer.context)
    node.create_publisher(JointState, topic, messages.DATA_QOS)
    assert ros_peer.spin_until(lambda: any(i.node_name == name for i in
                                           ros_peer.node.get_publishers_info_by_topic(topic)), 10.0)
    return node


def test_the_controller_follows_its_own_reference_node_though_a_stray_one_answers_first(ros_peer):
    from clutch_ros.ros.controller import ControllerNode

    controller = ControllerNode(context=ros_peer.context, parameter_overrides=[Parameter("strategy", value="pi")])
    reference = _writer_in_graph(ros_peer, "reference", "/driveline/reference")
    try:
        controller._on_reference(_reference(0, "", 400.0))                  # a stray writer, first
        assert controller.reference_writer.writer is None
        assert controller.reference_writer.binding.foreign_total == 1
        controller._on_reference(_reference(0, "/reference#1a2b", 0.0))     # the launch's reference
        assert controller.reference_writer.writer == "/reference#1a2b"
        assert controller.references[0].r == 0.0
        controller._on_reference(_reference(10_000_000, "/rogue#9f", 400.0))
        assert 10_000_000 not in controller.references
        assert controller.reference_writer.binding.foreign_writers() == ["/rogue", "?"]
    finally:
        reference.destroy_node()
        controller.destroy_node()


def test_a_writer_of_another_name_is_followed_while_the_expected_node_is_absent(ros_peer):
    from clutch_ros.ros.controller import ControllerNode

    controller = ControllerNode(context=ros_peer.context, parameter_overrides=[Parameter("strategy", value="pi")])
    try:
        controller._on_reference(_reference(0, "/my_reference#77", 300.0))
        assert controller.reference_writer.writer == "/my_reference#77"
        assert controller.references[0].r == 300.0
    finally:
        controller.destroy_node()


def test_the_plant_obeys_its_own_controller_node_though_a_stray_writer_answers_first(ros_peer):
    from clutch_ros.ros.plant import PlantNode

    plant = PlantNode(context=ros_peer.context, parameter_overrides=[Parameter("mode", value="lockstep")])
    controller = _writer_in_graph(ros_peer, "controller", "/clutch/command")
    info = {"source_timestamp": 0, "received_timestamp": 0}
    try:
        plant._on_command(messages.command_msg(Command(400.0, 100.0), 0, "/stray#01"), info)
        assert plant.command_writer.writer is None and plant.guard.latest is None
        assert plant.guard.rejected[FOREIGN_WRITER] == 1
        plant._on_command(messages.command_msg(Command(20.0, 60.0), 0, "/controller#c0ffee"), info)
        assert plant.command_writer.writer == "/controller#c0ffee"
        assert plant.guard.latest == Command(20.0, 60.0)
    finally:
        controller.destroy_node()
        plant.destroy_node()


def test_an_empty_expected_name_binds_the_first_writer(ros_peer):
    from clutch_ros.ros.plant import PlantNode

    plant = PlantNode(context=ros_peer.context, parameter_overrides=[
        Parameter("mode", value="lockstep"), Parameter("command_writer_node", value="")])
    controller = _writer_in_graph(ros_peer, "controller", "/clutch/command")
    info = {"source_timestamp": 0, "received_timestamp": 0}
    try:
        plant._on_command(messages.command_msg(Command(400.0, 100.0), 0, "/stray#01"), info)
        assert plant.command_writer.writer == "/stray#01"
    finally:
        controller.destroy_node()
        plant.destroy_node()
