"""The nodes' lean wait loop: every kind of entity a node owns is still served."""

from __future__ import annotations

import time

import pytest
from conftest import RosPeer
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
from std_srvs.srv import Trigger

from clutch_ros.ros.spinner import Spinner

pytestmark = pytest.mark.ros

QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def pair():
    owner, peer = RosPeer("spinner_owner"), RosPeer("spinner_peer")
    yield owner, Spinner(owner.node, owner.executor), peer
    peer.close()
    owner.close()


def spin_both(spinner: Spinner, peer: RosPeer, until, timeout: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end and not until():
        spinner.spin_once(timeout_sec=0.005)
        peer.executor.spin_once(timeout_sec=0.005)
    return bool(until())


def matched(publisher, count: int = 1):  # type: ignore[no-untyped-def]
    return lambda: publisher.get_subscription_count() >= count


def test_every_message_reaches_its_callback_in_order_with_or_without_info(pair):
    owner, spinner, peer = pair
    plain: list[int] = []
    with_info: list[tuple[int, int]] = []
    owner.node.create_subscription(Int32, "/spin/data", lambda m: plain.append(m.data), QOS)
    owner.node.create_subscription(Int32, "/spin/data",
                                   lambda m, info: with_info.append((m.data, info["received_timestamp"])), QOS)
    pub = peer.node.create_publisher(Int32, "/spin/data", QOS)
    assert spin_both(spinner, peer, matched(pub, 2))
    for i in range(100):
        pub.publish(Int32(data=i))
    assert spin_both(spinner, peer, lambda: len(plain) == 100 and len(with_info) == 100)
    assert plain == list(range(100))
    assert [d for d, _ in with_info] == list(range(100))
    assert all(stamp > 0 for _, stamp in with_info)


def test_a_subscription_made_while_spinning_is_served(pair):
    owner, spinner, peer = pair
    pub = peer.node.create_publisher(Int32, "/spin/late", QOS)
    spinner.spin_once(timeout_sec=0.01)
    got: list[int] = []
    owner.node.create_subscription(Int32, "/spin/late", lambda m: got.append(m.data), QOS)
    assert spin_both(spinner, peer, matched(pub))
    pub.publish(Int32(data=7))
    assert spin_both(spinner, peer, lambda: got == [7])


def test_services_timers_and_done_callbacks_go_through_the_executor(pair):
    owner, spinner, peer = pair
    calls: list[str] = []

    def serve(request, response):  # type: ignore[no-untyped-def]
        calls.append("served")
        response.success = True
        return response

    owner.node.create_service(Trigger, "/spin/owner_trigger", serve)
    ticks: list[float] = []
    owner.node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    # The owner's service answers the peer's client ...
    client = peer.node.create_client(Trigger, "/spin/owner_trigger")
    assert spin_both(spinner, peer, client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert spin_both(spinner, peer, future.done)
    assert future.result().success and calls == ["served"]
    # ... and the owner's own client gets its answer, with the done callback run as a task.
    peer.node.create_service(Trigger, "/spin/peer_trigger", serve)
    own_client = owner.node.create_client(Trigger, "/spin/peer_trigger")
    assert spin_both(spinner, peer, own_client.service_is_ready)
    answered: list[bool] = []
    own_client.call_async(Trigger.Request()).add_done_callback(lambda f: answered.append(f.result().success))
    assert spin_both(spinner, peer, lambda: answered == [True])
    # The timer kept its period meanwhile.
    ticks.clear()
    spin_both(spinner, peer, lambda: False, timeout=0.5)
    assert 15 <= len(ticks) <= 30, len(ticks)


def test_a_shut_down_context_ends_spin(pair):
    owner, spinner, _ = pair
    import rclpy

    owner.node.create_timer(0.05, lambda: rclpy.try_shutdown(context=owner.context))
    with pytest.raises(ExternalShutdownException):
        spinner.spin()
