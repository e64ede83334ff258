"""What ``clutch_ros launch`` and ``launch/clutch.launch.py`` share: arguments, node parameters, readiness.

One source for both front ends, importable without ``launch`` or ``launch_ros``:

* :data:`LAUNCH_ARGUMENTS`, the arguments with their defaults and choices, and
  :class:`LaunchSettings`, their checked values (a bad choice is refused
  before any node starts);
* :func:`node_parameters`, the parameters the launch sets on each node, and
  :func:`write_override_files`, one parameter file per node that is passed
  *after* the user's ``--params-file`` files. Its values sit under both the
  ``/**`` and the node's own section: rcl merges the sections of every file
  by name and applies the node's matching sections in the order they first
  appeared, so a value under one of them only would lose to a user file
  with the other section later (a ``plant:`` section after ``/**:``);
  under both, the launch's value is the last word in each section;
* :func:`readiness_command`, the probe process whose exit code 0 says the
  nodes are in the graph and the recorder subscribes to every publisher the
  plant waits for: the plant is started after it;
* :class:`ExitMonitor`, what the launch does when one of its processes exits
  (start the plant, stop the nodes, analyse the bag, end the launch, or fail
  it with a message and a non-zero result): ``clutch.launch.py`` turns each
  :class:`ExitDecision` into ``launch`` actions, and raises :class:`LaunchFailed`
  for a failed launch, which ``ros2 launch`` reports as an error, exit code 1.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from clutch_ros.analysis.configuration import check_duration
from clutch_ros.control.base import strategy_names
from clutch_ros.core.params import LOCKSTEP_COMMAND_TIMEOUT, RPM, ParameterError
from clutch_ros.core.topics import TOPICS

__all__ = ["ANALYZE", "LAUNCH_ARGUMENTS", "LOCKSTEP_COMMAND_TIMEOUT", "READINESS", "ExitDecision", "ExitMonitor",
           "LaunchArgument", "LaunchArgumentError", "LaunchFailed", "LaunchSettings", "NODE_ORDER",
           "node_arguments", "node_parameters", "plant_readiness_command", "readiness_command", "ready_topics",
           "remove_empty_bag",
           "settings_from_namespace", "write_override_files"]

NODE_ORDER = ("recorder", "reference", "estimator", "controller", "plant")
"""Start order; the stop order is the reverse, with the plant ending by itself."""
READINESS = "readiness"
"""The name :class:`ExitMonitor` knows the readiness probe's process by."""
ANALYZE = "analyze"
"""The name :class:`ExitMonitor` knows the process analysing the bag by."""

class LaunchArgumentError(ParameterError):
    """A launch argument is not one of its choices, or not a number where one is needed; names the argument."""


@dataclass(frozen=True)
class LaunchArgument:
    """One launch argument: its default (as the text ``ros2 launch`` passes), choices and description."""

    name: str
    default: str
    description: str
    choices: tuple[str, ...] = ()


def _controller_choices() -> tuple[str, ...]:
    return (*strategy_names(), "open_loop")


LAUNCH_ARGUMENTS: dict[str, LaunchArgument] = {a.name: a for a in (
    LaunchArgument("controller", "pwlq", "control strategy; open_loop: fixed clutch profile, no controller node",
                   _controller_choices()),
    LaunchArgument("duration", "3.0", "simulated launch duration (s)"),
    LaunchArgument("bag", "", "bag directory (default bags/<time>_<controller>)"),
    LaunchArgument("mu", "", "true clutch friction coefficient of the plant (default from the parameters)"),
    LaunchArgument("engine_rpm", "", "initial engine speed (rpm, default from the parameters)"),
    LaunchArgument("plant", "reduced", "plant model", ("reduced", "extended")),
    LaunchArgument("mode", "lockstep", "plant clocking", ("lockstep", "realtime")),
    LaunchArgument("params_file", "", "ROS parameter file passed to every node; the launch arguments win over it"),
    LaunchArgument("sensors", "ideal", "what the TCU reads: the true values or production sensors",
                   ("ideal", "production")),
    LaunchArgument("state_source", "measured", "the controller reads the sensors (measured) or the estimator's "
                   "estimate (estimated, starts the estimator node)", ("measured", "estimated")),
)}
"""The arguments of ``clutch.launch.py``; ``clutch_ros launch`` has the same ones as options."""


def _number(name: str, text: str) -> float | None:
    if text.strip() == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise LaunchArgumentError(name, f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise LaunchArgumentError(name, f"must be finite, got {text!r}")
    return value


@dataclass(frozen=True)
class LaunchSettings:
    """The checked arguments of one launch.

    Raises
    ------
    LaunchArgumentError
        A choice not among those of :data:`LAUNCH_ARGUMENTS`, or a friction
        coefficient or engine speed that is not positive.
    ParameterError
        A duration outside the plant's range (from
        :func:`~clutch_ros.analysis.configuration.check_duration`).
    """

    controller: str = "pwlq"
    duration: float = 3.0
    bag: str = ""
    mu: float | None = None
    engine_rpm: float | None = None
    plant: str = "reduced"
    mode: str = "lockstep"
    params_files: tuple[str, ...] = ()
    sensors: str = "ideal"
    state_source: str = "measured"

    def __post_init__(self) -> None:
        for name in ("controller", "plant", "mode", "sensors", "state_source"):
            value, choices = getattr(self, name), LAUNCH_ARGUMENTS[name].choices
            if value not in choices:
                raise LaunchArgumentError(name, f"{value!r} is not one of {', '.join(choices)}")
        check_duration(self.duration)
        if self.sensors == "production" and self.state_source == "measured" and not self.open_loop:
            raise LaunchArgumentError("state_source", "production sensors give NaN where a sensor has no value and "
                                      "no shaft torque; the controller needs state_source estimated with them")
        if self.sensors == "ideal" and self.state_source == "estimated":
            raise LaunchArgumentError("state_source", "estimated needs sensors production: the plant publishes "
                                      "/driveline/sensors, which the estimator reads, only for production sensors")
        if self.open_loop and self.state_source == "estimated":
            raise LaunchArgumentError("state_source", "estimated needs a controller; open_loop has none")
        for name in ("mu", "engine_rpm"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise LaunchArgumentError(name, f"must be positive, got {value!r}")
        for path in self.params_files:
            if not Path(path).is_file():
                raise LaunchArgumentError("params_file", f"{path!r} is not a file")

    @classmethod
    def from_strings(cls, values: Mapping[str, str]) -> LaunchSettings:
        """The settings from the argument texts ``ros2 launch`` passes (missing or empty ones take defaults)."""
        unknown = sorted(set(values) - set(LAUNCH_ARGUMENTS))
        if unknown:
            raise LaunchArgumentError(unknown[0], f"is not a launch argument; they are {', '.join(LAUNCH_ARGUMENTS)}")
        text = {name: values.get(name, arg.default) for name, arg in LAUNCH_ARGUMENTS.items()}
        duration = _number("duration", text["duration"] or LAUNCH_ARGUMENTS["duration"].default)
        assert duration is not None
        return cls(controller=text["controller"], duration=duration, bag=text["bag"],
                   mu=_number("mu", text["mu"]), engine_rpm=_number("engine_rpm", text["engine_rpm"]),
                   plant=text["plant"], mode=text["mode"],
                   params_files=(text["params_file"],) if text["params_file"] else (),
                   sensors=text["sensors"], state_source=text["state_source"])

    @property
    def open_loop(self) -> bool:
        return self.controller == "open_loop"

    def nodes(self) -> tuple[str, ...]:
        """The nodes of this launch, in start order (no controller when open loop, an estimator when estimated)."""
        return tuple(n for n in NODE_ORDER if not (self.open_loop and n == "controller")
                     and not (n == "estimator" and self.state_source != "estimated"))

    def run_config(self, version: str) -> dict[str, Any]:
        """The run configuration the recorder writes into the bag."""
        return {"controller": self.controller, "duration": self.duration, "mu": self.mu, "plant": self.plant,
                "mode": self.mode, "engine_rpm": self.engine_rpm, "params_files": list(self.params_files),
                "sensors": self.sensors, "state_source": self.state_source, "version": version}

    def replace(self, **changes: Any) -> LaunchSettings:
        return dataclasses.replace(self, **changes)


def ready_topics(settings: LaunchSettings) -> list[str]:
    """The topics whose publishers must be up before the plant starts (the controller's, unless open loop)."""
    return [t.name for t in TOPICS if t.publisher in ("controller", "reference", "estimator")
            and not (settings.open_loop and t.publisher == "controller")
            and not (t.publisher == "estimator" and "estimator" not in settings.nodes())]


def node_parameters(settings: LaunchSettings, bag: str | Path, version: str) -> dict[str, dict[str, Any]]:
    """The parameters the launch sets on each of its nodes; they override the user's parameter files."""
    plant: dict[str, Any] = {"mode": settings.mode, "duration": float(settings.duration),
                             "plant_model": settings.plant, "open_loop": settings.open_loop,
                             "wait_for_subscribers": 1 if settings.open_loop else 2,
                             "sensor_model": settings.sensors}
    if settings.mu is not None:
        plant["clutch_mu"] = float(settings.mu)
    if settings.engine_rpm is not None:
        plant["initial_engine_speed"] = float(settings.engine_rpm) * RPM
    parameters = {
        "recorder": {"bag": str(bag), "run_config": json.dumps(settings.run_config(version)),
                     "ready_topics": ready_topics(settings)},
        "reference": {},
        "estimator": {"sensor_model": settings.sensors},
        "controller": {"strategy": settings.controller, "state_source": settings.state_source},
        "plant": plant,
    }
    return {name: parameters[name] for name in settings.nodes()}


def override_document(node: str, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """A parameter file's content setting ``parameters`` on ``node`` under both ``/**`` and ``/<node>``."""
    # Two copies: rcl's parser refuses the YAML aliases one shared object would be written as.
    return {"/**": {"ros__parameters": copy.deepcopy(dict(parameters))},
            f"/{node}": {"ros__parameters": copy.deepcopy(dict(parameters))}}


def write_override_files(settings: LaunchSettings, bag: str | Path, version: str,
                         directory: Path) -> dict[str, Path]:
    """One parameter file per node in ``directory`` with the launch's parameters (see the module docstring)."""
    directory.mkdir(parents=True, exist_ok=True)
    files = {}
    for node, parameters in node_parameters(settings, bag, version).items():
        path = directory / f"{node}.launch.yaml"
        path.write_text(yaml.safe_dump(override_document(node, parameters), sort_keys=False))
        files[node] = path
    return files


def node_arguments(settings: LaunchSettings, overrides: Mapping[str, Path]) -> dict[str, list[str]]:
    """The command line of each node after ``clutch_ros``: the user's parameter files, then the launch's."""
    common: list[str] = []
    for path in settings.params_files:
        common += ["--params-file", str(path)]
    return {name: [name, "--ros-args", *common, "--params-file", str(overrides[name])] for name in settings.nodes()}


def readiness_command(nodes: Sequence[str], recorded: Sequence[str] = (), timeout: float = 60.0) -> list[str]:
    """The probe (:mod:`clutch_ros.ros.graph_wait`) that exits with 0 once ``nodes`` are in the graph and each
    ``recorded`` topic has a publisher and the recorder's subscription; with 1, saying what is missing."""
    return [sys.executable, "-m", "clutch_ros.ros.graph_wait", "--timeout", str(timeout),
            *[arg for topic in recorded for arg in ("--recorded", topic)], *nodes]


def plant_readiness_command(settings: LaunchSettings, timeout: float = 60.0) -> list[str]:
    """The probe whose success starts the plant: every other node up, the recorder on :func:`ready_topics`."""
    return readiness_command([n for n in settings.nodes() if n != "plant"], ready_topics(settings), timeout)


def settings_from_namespace(args: Any, files: Sequence[str | Path]) -> LaunchSettings:
    """The settings of ``clutch_ros launch``'s parsed options."""
    return LaunchSettings(controller=args.controller, duration=float(args.duration), bag=str(args.bag or ""),
                          mu=args.mu, engine_rpm=args.engine_rpm, plant=args.plant, mode=args.mode,
                          params_files=tuple(str(p) for p in files), sensors=args.sensors,
                          state_source=args.state_source)


def remove_empty_bag(bag: str | Path) -> bool:
    """Remove the bag directory ``bag`` if it holds no message (a launch that ended before its start).

    Returns whether it was removed. A bag with messages, or a path that is no
    bag directory, is left alone.
    """
    from clutch_ros.bag import BagError, BagReader
    from clutch_ros.bag.reader import EmptyBagError

    path = Path(bag)
    if not path.is_dir():
        return False
    try:
        empty = BagReader(path).message_count == 0
    except EmptyBagError:
        empty = True
    except BagError:
        empty = False  # unreadable: left for a look
    if empty:
        shutil.rmtree(path, ignore_errors=True)
    return empty


class LaunchFailed(RuntimeError):
    """A launch ended because a process failed; the message names it, its exit code, and what became of the bag."""


@dataclass(frozen=True)
class ExitDecision:
    """What the launch does after a process exited.

    Attributes
    ----------
    action : str
        ``"none"`` (nothing: the launch is stopping already), ``"start_plant"``,
        ``"stop"`` (interrupt the processes of ``interrupt``, the recorder last
        and once the others have had time to stop), ``"analyze"`` (start the
        analysis of the bag), ``"shutdown"`` (the launch is done, result 0) or
        ``"fail"`` (end the launch with ``message``, a non-zero result).
    message : str
        What to log; for ``"fail"``, why the launch failed.
    interrupt : tuple of str
        For ``"stop"``: the processes to interrupt (SIGINT), in this order.
    """

    action: str
    message: str = ""
    interrupt: tuple[str, ...] = ()


class ExitMonitor:
    """The decisions of ``clutch.launch.py`` when one of its processes exits, without ``launch``.

    Parameters
    ----------
    nodes : sequence of str
        The launch's nodes (:meth:`LaunchSettings.nodes`).
    bag : str or Path
        The bag directory; a failed launch removes it when it holds no message.
    remove_bag : callable, optional
        ``remove_bag(bag) -> bool``, whether it removed the bag (default :func:`remove_empty_bag`).

    Every exit of a process goes to :meth:`exited`. The plant exiting with 0
    ends the launch normally: the controller and the reference are stopped,
    then the recorder, and the bag is analysed. Any node that exits before the
    plant has finished fails the launch, and so do the plant or the analysis
    exiting with a non-zero code and the readiness probe giving up: the other
    processes are stopped, the recorder last, and once it has closed the bag the
    launch ends with a :class:`LaunchFailed` message naming the process and its
    exit code.

    Raises
    ------
    LaunchArgumentError
        A node that is not one of :data:`NODE_ORDER`.
    """

    def __init__(self, nodes: Sequence[str], bag: str | Path, remove_bag: Any = None) -> None:
        unknown = sorted(set(nodes) - set(NODE_ORDER))
        if unknown:
            raise LaunchArgumentError("nodes", f"{unknown[0]!r} is not one of {', '.join(NODE_ORDER)}")
        self.nodes = tuple(nodes)
        self.bag = str(bag)
        self._remove_bag = remove_bag or remove_empty_bag
        self.stopping = False
        self.failure = ""

    @property
    def failed(self) -> bool:
        return bool(self.failure)

    def _stop(self, exited: str, failure: str = "") -> ExitDecision:
        """Stop all but ``exited``: the readiness probe, the nodes in reverse start order, the recorder last."""
        self.stopping, self.failure = True, self.failure or failure
        message = f"clutch.launch.py: {failure}; ending the launch" if failure else \
            "launch finished; stopping the nodes"
        order = (READINESS, *reversed([n for n in self.nodes if n != "recorder"]), "recorder")
        return ExitDecision("stop", message, tuple(n for n in order if n != exited))

    def _fail(self) -> ExitDecision:
        kept = "removed the empty bag" if self._remove_bag(self.bag) else "kept the bag"
        return ExitDecision("fail", f"clutch.launch.py: {self.failure}; {kept} {self.bag}")

    def exited(self, name: str, returncode: int) -> ExitDecision:
        """The decision after process ``name`` (a node, :data:`READINESS` or :data:`ANALYZE`) ended with ``returncode``.

        Raises
        ------
        LaunchArgumentError
            ``name`` is none of the launch's processes.
        """
        if name not in (*self.nodes, READINESS, ANALYZE):
            raise LaunchArgumentError("process", f"{name!r} is not a process of this launch")
        if name == ANALYZE:
            if returncode == 0:
                return ExitDecision("shutdown")
            self.failure = f"the analysis exited with code {returncode}"
            return ExitDecision("fail", f"clutch.launch.py: {self.failure}; kept the bag {self.bag}")
        if name == "recorder":
            if not self.stopping:
                self.failure = f"node 'recorder' exited with code {returncode} before the launch ended"
                self.stopping = True
            elif returncode != 0 and not self.failed:
                self.failure = f"node 'recorder' exited with code {returncode} while closing the bag"
            return self._fail() if self.failed else ExitDecision("analyze")
        if self.stopping:
            return ExitDecision("none")  # stopped by the launch, or ending on its own meanwhile
        if name == READINESS:
            if returncode == 0:
                return ExitDecision("start_plant")
            return self._stop(name, f"the nodes were not ready (readiness probe exit code {returncode})")
        if name == "plant" and returncode == 0:
            return self._stop(name)
        if name == "plant":
            return self._stop(name, f"node 'plant' exited with code {returncode}")
        return self._stop(name, f"node {name!r} exited with code {returncode} before the launch ended")
