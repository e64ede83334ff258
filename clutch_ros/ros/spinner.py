"""The recorder's lean wait loop, with the executor kept for everything else.

The other nodes spin rclpy's executors (:func:`clutch_ros.ros.runner.make_executor`).
The recorder needs the message info of every message at the rate of a lock-step run,
which neither of rclpy's single-threaded executors gives (rclpy 7.1.5): EventsExecutor
raises SystemError on a callback that takes the info, and SingleThreadedExecutor
falls behind (docs/ros.md). rclpy has no public wait set, so this loop builds one
from ``rclpy.impl`` (its wait set and the subscriptions' take): the one place in clutch_ros that
uses rclpy's internals.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.subscription import Subscription


def _takes_info(callback: Callable[..., Any]) -> bool:
    """Whether a subscription callback gets the message info too: rclpy's rule, callable with one argument or not."""
    try:
        inspect.signature(callback).bind(object())
    except TypeError:
        return True
    return False


class Spinner:
    """Waits on a node's subscriptions and calls their callbacks straight from the wait.

    rclpy's ``SingleThreadedExecutor.spin_once`` rebuilds its wait set from
    every entity of the node (the parameter services, each publisher's and
    subscription's event handlers) on every call, creates a timer for its
    time-out, and runs each callback as a task: a few hundred microseconds a
    message here, which caps a lock-step launch through four processes well
    below ten times real time.

    This loop keeps one wait set of the subscriptions, services, clients and
    timers, and the guard condition that SIGINT triggers. A message is taken
    and handed to its callback at once. Anything else that is ready (a
    service request, a timer, a client's answer) goes to the executor, which
    also gets a pass every ``housekeeping`` seconds for the rest (QoS events,
    tasks such as a future's done callbacks). Single-threaded, like the
    executor it stands in for.
    """

    def __init__(self, node: Node, executor: SingleThreadedExecutor, *, housekeeping: float = 0.02) -> None:
        self.node, self.executor = node, executor
        self.housekeeping_ns = round(housekeeping * 1e9)
        self._next_housekeeping = 0
        self._sigint = SignalHandlerGuardCondition(context=node.context)
        self._key: tuple[int, ...] = ()
        self._wait_set = None
        self._subscriptions: list[Subscription] = []
        self._with_info: list[bool] = []

    def _refresh(self) -> None:
        """(Re)build the wait set when the node has gained or lost entities."""
        node = self.node
        subscriptions, services = list(node.subscriptions), list(node.services)
        clients, timers = list(node.clients), list(node.timers)
        key = tuple(id(e) for group in (subscriptions, services, clients, timers) for e in group)
        if key == self._key and self._wait_set is not None:
            return
        self._key, self._subscriptions = key, subscriptions
        self._with_info = [_takes_info(sub.callback) for sub in subscriptions]
        self._others = (services, clients, timers)
        self._wait_set = _rclpy.WaitSet(len(subscriptions), 1, len(timers), len(clients), len(services), 0,
                                        node.context.handle)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait up to ``timeout_sec`` (None: until something arrives) and handle what is ready."""
        self._refresh()
        wait_set = self._wait_set
        services, clients, timers = self._others
        wait_set.clear_entities()
        for sub in self._subscriptions:
            wait_set.add_subscription(sub.handle)
        for srv in services:
            wait_set.add_service(srv.handle)
        for cli in clients:
            wait_set.add_client(cli.handle)
        for tmr in timers:
            wait_set.add_timer(tmr.handle)
        wait_set.add_guard_condition(self._sigint.handle)
        now = time.monotonic_ns()
        until_housekeeping = max(0, self._next_housekeeping - now)
        timeout_ns = until_housekeeping if timeout_sec is None else min(round(timeout_sec * 1e9), until_housekeeping)
        wait_set.wait(timeout_ns)
        if not self.node.context.ok():
            raise ExternalShutdownException()
        ready = wait_set.get_ready_entities("subscription")
        for sub, with_info in zip(self._subscriptions, self._with_info):
            if sub.handle.pointer in ready:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is not None:
                    if with_info:
                        sub.callback(*taken)
                    else:
                        sub.callback(taken[0])
        others = (wait_set.get_ready_entities("service") or wait_set.get_ready_entities("client")
                  or wait_set.get_ready_entities("timer"))
        now = time.monotonic_ns()
        if others or now >= self._next_housekeeping:
            self._next_housekeeping = now + self.housekeeping_ns
            self.executor.spin_once(timeout_sec=0)

    def spin(self) -> None:
        """Handle work until the context shuts down."""
        while self.node.context.ok():
            self.spin_once()
        raise ExternalShutdownException()
