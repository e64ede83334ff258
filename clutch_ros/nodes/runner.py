"""The one ``main()`` shape every clutch_ros node shares."""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from ..params import ParameterError

N = TypeVar("N", bound=Node)


class StartupError(RuntimeError):
    """A node cannot start: the message says why and names the offending input."""


def run_node(factory: Callable[[], N], argv: Sequence[str] | None,
             body: Callable[[N, SingleThreadedExecutor], int] | None = None) -> int:
    """Initialise rclpy, build the node, spin it (or run ``body``), and shut down cleanly.

    A bad parameter at start-up ends the process with exit code 2 and one line
    naming the parameter, never a traceback. SIGINT ends it with exit code 0.
    """
    args = [sys.argv[0]] + list(sys.argv[1:] if argv is None else argv)
    rclpy.init(args=args)
    node: N | None = None
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        if body is None:
            executor.spin()
        else:
            code = body(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except (ParameterError, StartupError, InvalidParameterValueException, InvalidParameterTypeException,
            ParameterException) as exc:
        print(f"{getattr(node, 'get_name', lambda: 'node')()}: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
