"""What serves each node (runner.make_executor): every kind of entity a node owns is served by each kind."""

from __future__ import annotations

import time

import pytest
from conftest import RosPeer
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
from std_srvs.srv import Trigger

from clutch_ros.ros.runner import make_executor, spin
from clutch_ros.ros.spinner import Spinner

pytestmark = pytest.mark.ros

QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


KINDS = {"events": {}, "single": {"message_info": True}, "spinner": {"message_info": True, "high_rate": True}}


@pytest.fixture(params=list(KINDS))
def pair(request):
    owner, peer = RosPeer("executor_owner"), RosPeer("executor_peer")
    executor = make_executor(owner.node, **KINDS[request.param])
    yield owner, executor, peer, request.param
    getattr(executor, "executor", executor).shutdown()
    peer.close()
    owner.close()


def spin_both(executor, peer: RosPeer, until, timeout: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end and not until():
        executor.spin_once(timeout_sec=0.005)
        peer.executor.spin_once(timeout_sec=0.005)
    return bool(until())


def matched(publisher, count: int = 1):  # type: ignore[no-untyped-def]
    return lambda: publisher.get_subscription_count() >= count


def test_the_kind_follows_the_flags(pair):
    owner, executor, _, kind = pair
    if kind == "events":
        assert type(executor).__name__ == "EventsExecutor" and not isinstance(executor, SingleThreadedExecutor)
        assert owner.node.executor is executor
    elif kind == "single":
        assert isinstance(executor, SingleThreadedExecutor) and owner.node.executor is executor
    else:
        assert isinstance(executor, Spinner) and isinstance(owner.node.executor, SingleThreadedExecutor)


def test_every_message_reaches_its_callback_in_order(pair):
    owner, executor, peer, kind = pair
    message_info = kind != "events"
    plain: list[int] = []
    with_info: list[tuple[int, int]] = []
    owner.node.create_subscription(Int32, "/exec/data", lambda m: plain.append(m.data), QOS)
    subscriptions = 1
    if message_info:
        owner.node.create_subscription(Int32, "/exec/data",
                                       lambda m, info: with_info.append((m.data, info["received_timestamp"])), QOS)
        subscriptions = 2
    pub = peer.node.create_publisher(Int32, "/exec/data", QOS)
    assert spin_both(executor, peer, matched(pub, subscriptions))
    for i in range(100):
        pub.publish(Int32(data=i))
    assert spin_both(executor, peer, lambda: len(plain) == 100 and len(with_info) == (100 if message_info else 0))
    assert plain == list(range(100))
    if message_info:
        assert [d for d, _ in with_info] == list(range(100))
        assert all(stamp > 0 for _, stamp in with_info)


def test_a_subscription_made_while_spinning_is_served(pair):
    owner, executor, peer, _ = pair
    pub = peer.node.create_publisher(Int32, "/exec/late", QOS)
    executor.spin_once(timeout_sec=0.01)
    got: list[int] = []
    owner.node.create_subscription(Int32, "/exec/late", lambda m: got.append(m.data), QOS)
    assert spin_both(executor, peer, matched(pub))
    pub.publish(Int32(data=7))
    assert spin_both(executor, peer, lambda: got == [7])


def test_services_timers_and_done_callbacks_are_served(pair):
    owner, executor, peer, _ = pair
    calls: list[str] = []

    def serve(request, response):  # type: ignore[no-untyped-def]
        calls.append("served")
        response.success = True
        return response

    owner.node.create_service(Trigger, "/exec/owner_trigger", serve)
    ticks: list[float] = []
    owner.node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    # The owner's service answers the peer's client ...
    client = peer.node.create_client(Trigger, "/exec/owner_trigger")
    assert spin_both(executor, peer, client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert spin_both(executor, peer, future.done)
    assert future.result().success and calls == ["served"]
    # ... and the owner's own client gets its answer, with the done callback run.
    peer.node.create_service(Trigger, "/exec/peer_trigger", serve)
    own_client = owner.node.create_client(Trigger, "/exec/peer_trigger")
    assert spin_both(executor, peer, own_client.service_is_ready)
    answered: list[bool] = []
    own_client.call_async(Trigger.Request()).add_done_callback(lambda f: answered.append(f.result().success))
    assert spin_both(executor, peer, lambda: answered == [True])
    # The timer kept its period meanwhile.
    ticks.clear()
    spin_both(executor, peer, lambda: False, timeout=0.5)
    assert 15 <= len(ticks) <= 30, len(ticks)


def test_a_shut_down_context_ends_spin(pair):
    owner, executor, _, _ = pair
    import rclpy

    owner.node.create_timer(0.05, lambda: rclpy.try_shutdown(context=owner.context))
    started = time.monotonic()
    with pytest.raises(ExternalShutdownException):
        spin(executor, owner.node)
    assert time.monotonic() - started < 5.0
