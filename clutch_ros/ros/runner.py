"""The one ``main()`` shape every clutch_ros node shares."""

from __future__ import annotations

import contextlib
import functools
import gc
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from clutch_ros.core.params import ParameterError
from clutch_ros.ros.spinner import Spinner

N = TypeVar("N", bound=Node)


class Waiter(Protocol):
    """What a node's body spins: an rclpy executor, or the recorder's :class:`Spinner`."""

    def spin_once(self, timeout_sec: float | None = None) -> None: ...


def make_executor(node: Node, *, message_info: bool = False, high_rate: bool = False) -> Waiter:
    """What serves ``node`` in its process, with the node added to it (docs/ros.md has the figures).

    * rclpy's EventsExecutor, as fast as :class:`Spinner` on the control path
      and with a shorter tail;
    * a SingleThreadedExecutor for a node with a subscription whose callback
      takes the message info (``message_info``: the plant's round trip):
      EventsExecutor raises SystemError on such a callback (rclpy 7.1.5);
    * a :class:`Spinner` over one when such a node must also keep up with
      every topic of a lock-step run (``high_rate``: the recorder):
      SingleThreadedExecutor falls more than the 100-sample history of the
      controller's topics behind and loses their messages.
    """
    executor: Executor
    if not message_info:
        executor = EventsExecutor(context=node.context)
    else:
        executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return Spinner(node, executor) if message_info and high_rate else executor


def spin(executor: Waiter, node: Node) -> None:
    """Serve the node until its context shuts down; then raise :class:`ExternalShutdownException`.

    A loop of ``spin_once``: ``EventsExecutor.spin()`` does not return when the
    context shuts down (rclpy 7.1.5), SIGINT included; its ``spin_once`` raises.
    """
    while node.context.ok():
        executor.spin_once(timeout_sec=0.1)
    raise ExternalShutdownException()


def raise_priority(node: Node, priority: int) -> None:
    """Run this process under SCHED_FIFO at ``priority`` (1-99) if the system allows it; 0 leaves it alone.

    The plant and the controller are the control path: under the real-time
    scheduler they preempt the recorder and other work on a busy machine.
    Every thread of the process gets the policy, not only the caller: the
    middleware's receive and event threads, started with the node, deliver
    each state and command, and left at the normal policy they would queue
    behind the recorder.
    """
    if priority <= 0:
        return
    try:
        threads = _set_policy(os.SCHED_FIFO, priority)
        node.get_logger().info(f"running under SCHED_FIFO, priority {priority} ({threads} threads)")
    except (PermissionError, OSError, AttributeError) as exc:
        node.get_logger().warning(f"could not set SCHED_FIFO priority {priority} ({exc}); "
                                  "running with the normal scheduler")


def lower_priority() -> None:
    """Return every thread of this process to the normal scheduler once its real-time work is over.

    Tearing down a node (freeing its heap, destroying the middleware's
    entities) takes a hundred milliseconds or more; under SCHED_FIFO that
    would hold the CPUs away from everything else on the machine.
    """
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            _set_policy(os.SCHED_OTHER, 0)
    except (PermissionError, OSError, AttributeError):
        pass


def _set_policy(policy: int, priority: int) -> int:
    try:
        threads = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        threads = [0]
    for tid in threads:
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except ProcessLookupError:
            continue  # a thread that ended meanwhile
    return len(threads)


def freeze_heap() -> None:
    """Move everything built at start-up out of the garbage collector's reach.

    A full collection walks every object the imports and the node created
    (tens of thousands: 15-25 ms here, far more on a busy machine), and it
    runs whenever the collector decides to, in the middle of a sample. Frozen,
    those objects are never scanned again; what the loop allocates later is
    collected as usual.
    """
    gc.collect()
    gc.freeze()


class StartupError(RuntimeError):
    """A node cannot start: the message says why and names the offending input."""


F = TypeVar("F", bound=Callable[..., None])


def released_on_failure(init: F) -> F:
    """Wrap a node's ``__init__`` so that a constructor which raises destroys the half-built node at once.

    Without it, the publishers, subscriptions and services created before the
    failure live on until the garbage collector finds the node (the traceback
    keeps it alive), possibly after its context has shut down. Fast DDS does not
    always survive entities torn down that late.
    """
    @functools.wraps(init)
    def wrapper(self: Node, *args: Any, **kwargs: Any) -> None:
        try:
            init(self, *args, **kwargs)
        except BaseException:
            with contextlib.suppress(Exception):  # the node never got as far as owning a handle
                self.destroy_node()
            raise
    return wrapper  # type: ignore[return-value]


def run_node(factory: Callable[[], N], argv: Sequence[str] | None,
             body: Callable[[N, Waiter], int] | None = None, *, message_info: bool = False, high_rate: bool = False,
             priority: Callable[[N], int] | None = None,
             stop_handler: Callable[[N], Callable[[int, Any], None]] | None = None,
             close: Callable[[N], None] | None = None) -> int:
    """Initialise rclpy, build the node, spin it (or run ``body``), and shut down cleanly.

    A bad parameter at start-up ends the process with exit code 2 and one line
    naming the parameter, never a traceback. SIGINT ends it with exit code 0.
    With ``stop_handler``, rclpy installs no signal handlers: SIGINT and SIGTERM
    call the node's handler instead (the recorder drains before it closes), and
    ``close`` runs before the node is destroyed. ``message_info`` and
    ``high_rate`` choose what serves the node (see :func:`make_executor`).
    """
    args = [sys.argv[0]] + list(sys.argv[1:] if argv is None else argv)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO if stop_handler else SignalHandlerOptions.ALL)
    node: N | None = None
    code = 0
    try:
        node = factory()
        if stop_handler is not None:
            handler = stop_handler(node)
            signal.signal(signal.SIGINT, handler)
            signal.signal(signal.SIGTERM, handler)
        if priority is not None:
            raise_priority(node, priority(node))
        executor = make_executor(node, message_info=message_info, high_rate=high_rate)
        freeze_heap()
        if body is None:
            spin(executor, node)
        else:
            code = body(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except (ParameterError, StartupError, InvalidParameterValueException, InvalidParameterTypeException,
            ParameterException) as exc:
        name = (node.get_name() if node is not None
                else getattr(factory, "__name__", "node").removesuffix("Node").lower())
        print(f"{name}: {exc}", file=sys.stderr)
        code = 2
    finally:
        # A terminal Ctrl-C under ros2 launch arrives twice (terminal and launch):
        # the second must not interrupt the clean-up.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        lower_priority()
        if node is not None:
            if close is not None:
                close(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
