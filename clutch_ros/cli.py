"""The ``clutch_ros`` command: one entry point for every executable of the package.

``clutch_ros plant --ros-args -p mode:=lockstep`` runs the same node as
``ros2 run clutch_ros plant --ros-args -p mode:=lockstep``; everything after the
command name passes through unchanged.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

# command -> ("module:function", one-line help). Each function takes the
# remaining arguments and returns an exit code.
COMMANDS: dict[str, tuple[str, str]] = {
    "plant": ("clutch_ros.ros.plant:main", "driveline plant node"),
    "controller": ("clutch_ros.ros.controller:main", "launch controller node (strategy parameter)"),
    "reference": ("clutch_ros.ros.reference:main", "drive-shaft torque reference node"),
    "recorder": ("clutch_ros.ros.recorder:main", "MCAP recorder node"),
    "estimator": ("clutch_ros.ros.estimator:main", "state estimator node: /driveline/sensors to /driveline/estimate"),
    "launch": ("clutch_ros.ros.launcher:main", "start plant, reference, controller and recorder; report the launch"),
    "sim": ("clutch_ros.analysis.sim:main", "one headless launch on the core, no ROS"),
    "sweep": ("clutch_ros.analysis.sweep:main", "a headless parameter study"),
    "tune": ("clutch_ros.analysis.tune:main", "tune a strategy's parameters against the common launch objective"),
    "analyze": ("clutch_ros.analysis.analyze:main", "launch metrics and figures from MCAP bags"),
    "replay": ("clutch_ros.ros.replay:main", "republish a bag, or replay it against a controller"),
    "synthesize-pwlq": ("clutch_ros.control.pwlq_synthesis:main", "PWLQ gains by piecewise quadratic LMI synthesis"),
    "build-empc": ("clutch_ros.control.empc_build:main", "build the explicit MPC partition offline"),
    "paper": ("clutch_ros.experiments.paper.report:main", "rerun the paper's experiments, figures and report"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: clutch_ros COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"clutch_ros: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name, _, function = COMMANDS[name][0].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("clutch_ros"):
            print(f"clutch_ros: command {name!r} is not available in this build ({exc.name})", file=sys.stderr)
            return 2
        raise
    result = getattr(module, function)(rest)
    return int(result or 0)
