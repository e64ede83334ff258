"""ros2 launch clutch_ros clutch.launch.py controller:=pwlq duration:=3.0 ...

The same launch as ``clutch_ros launch``: recorder, reference, controller and
plant as separate processes; when the plant has finished the launch, the
controller and reference stop, then the recorder, and the bag is analysed
(metrics table and figure next to the bag).

Arguments, node parameters and the readiness wait come from
:mod:`clutch_ros.ros.launch_args`, as for ``clutch_ros launch``: a bad choice
ends the launch before any node starts; the launch's values win over
``params_file:=``; the plant starts once the readiness probe has seen the
other nodes and the recorder on their topics; a node that exits before the
launch has ended ends it with a message naming the node and its exit code,
and a non-zero result, and leaves no empty bag behind
(:class:`~clutch_ros.ros.launch_args.ExitMonitor` decides, and is tested
without ``launch``).
"""

import datetime
import os
import pathlib
import shutil
import signal
import sys
import tempfile

from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    ExecuteProcess,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    SetEnvironmentVariable,
    TimerAction,
)
from launch.event_handlers import OnProcessExit, OnShutdown
from launch.events import Shutdown
from launch.events.matchers import matches_action
from launch.events.process import SignalProcess
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from clutch_ros import __version__
from clutch_ros.core.params import ParameterError
from clutch_ros.ros.launch_args import (
    ANALYZE,
    LAUNCH_ARGUMENTS,
    READINESS,
    ExitMonitor,
    LaunchFailed,
    LaunchSettings,
    plant_readiness_command,
    write_override_files,
)
from clutch_ros.ros.launcher import check_domain, enclave, secure_environment
from launch import LaunchDescription

ARGUMENTS = {
    **{name: (arg.default, arg.description + (f" ({' | '.join(arg.choices)})" if arg.choices else ""))
       for name, arg in LAUNCH_ARGUMENTS.items()},
    "free_domain": ("false", "true: when ROS_DOMAIN_ID already holds clutch_ros nodes or writers of the launch's "
                             "topics, run on a free domain instead of refusing"),
    "keystore": ("", "SROS2 keystore: each node runs under its enclave /clutch_ros/<node>, security enforced"),
}


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    # The same checks as 'clutch_ros launch', before any node starts.
    try:
        settings = LaunchSettings.from_strings({name: value[name] for name in LAUNCH_ARGUMENTS})
    except ParameterError as exc:
        raise RuntimeError(f"clutch.launch.py: {exc}") from None
    # The same domain check as 'clutch_ros launch', before any node starts.
    env = dict(os.environ)
    if value["keystore"]:
        env = secure_environment(env, pathlib.Path(value["keystore"]))
    refused = check_domain(env, free_domain=value["free_domain"].lower() == "true",
                           free_hint="free_domain:=true", prefix="clutch.launch.py")
    if refused:
        raise RuntimeError(f"clutch.launch.py: {refused}")
    environment = [SetEnvironmentVariable(k, v) for k, v in env.items() if os.environ.get(k) != v]
    secured = bool(value["keystore"])
    bag = settings.bag or os.path.join(
        "bags", datetime.datetime.now().strftime("%Y%m%d_%H%M%S") + "_" + settings.controller)
    if os.path.exists(bag):
        raise RuntimeError(f"clutch.launch.py: {bag} exists already; choose another bag:=")
    # The same node parameters as 'clutch_ros launch', in files passed after the user's: they win.
    parameter_dir = pathlib.Path(tempfile.mkdtemp(prefix="clutch_ros_launch_params_"))  # removed at shutdown
    overrides = write_override_files(settings, bag, __version__, parameter_dir)
    files = [pathlib.Path(p) for p in settings.params_files]
    started = {name: Node(package="clutch_ros", executable=name, name=name, output="screen",
                          **_secure(secured, name), parameters=[*files, overrides[name]])
               for name in settings.nodes()}
    plant = started["plant"]
    others = [started[name] for name in settings.nodes() if name != "plant"]
    # The plant starts once every other node is up and the recorder subscribes to their topics.
    ready = ExecuteProcess(cmd=plant_readiness_command(settings), name=READINESS, output="screen")
    # The interpreter running this launch file imports clutch_ros in every install layout,
    # whether or not the 'clutch_ros' console script is on PATH.
    analyze = ExecuteProcess(cmd=[sys.executable, "-m", "clutch_ros", "analyze", bag,
                                  "--plot", os.path.join(bag, "launch.png")], name=ANALYZE, output="screen")
    processes = {**started, READINESS: ready, ANALYZE: analyze}
    # What happens when a process exits is decided by the shared code (tested without launch).
    monitor = ExitMonitor(settings.nodes(), bag)

    def interrupt(name):
        return EmitEvent(event=SignalProcess(signal_number=signal.SIGINT,
                                             process_matcher=matches_action(processes[name])))

    def fail(message):
        raise LaunchFailed(message)  # ros2 launch: "Caught exception in launch ...", exit code 1

    def on_exit(name):
        def handler(event, _context):
            decision = monitor.exited(name, event.returncode)
            log = [LogInfo(msg=decision.message)] if decision.message else []
            if decision.action == "start_plant":
                return [plant]
            if decision.action == "stop":
                now = [interrupt(n) for n in decision.interrupt if n != "recorder"]
                last = [TimerAction(period=0.5, actions=[interrupt("recorder")])] \
                    if "recorder" in decision.interrupt else []
                return [*log, *now, *last]
            if decision.action == "analyze":
                return [analyze]
            if decision.action == "shutdown":
                return [EmitEvent(event=Shutdown())]
            if decision.action == "fail":
                return [OpaqueFunction(function=lambda _c: fail(decision.message))]
            return log
        return handler

    return environment + others + [
        ready,
        *[RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit(name)))
          for name, action in processes.items()],
        RegisterEventHandler(OnShutdown(on_shutdown=[OpaqueFunction(
            function=lambda _context: shutil.rmtree(parameter_dir, ignore_errors=True))])),
    ]


def _secure(secured: bool, name: str) -> dict:
    """The enclave of node ``name`` as a ROS argument when a keystore is given."""
    return {"ros_arguments": ["--enclave", enclave(name)]} if secured else {}


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
