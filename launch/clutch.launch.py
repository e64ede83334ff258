"""ros2 launch clutch_ros clutch.launch.py controller:=pwlq duration:=3.0 ...

The same launch as ``clutch_ros launch``: recorder, reference, controller and
plant as separate processes; when the plant has finished the launch, the
controller and reference stop, then the recorder, and the bag is analysed
(metrics table and figure next to the bag).
"""

import datetime
import json
import os
import pathlib
import signal
import sys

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
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.events.matchers import matches_action
from launch.events.process import SignalProcess
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from clutch_ros import __version__
from clutch_ros.control.base import strategy_names
from clutch_ros.core.params import RPM
from clutch_ros.ros.launcher import LOCKSTEP_COMMAND_TIMEOUT, check_domain, enclave, secure_environment
from launch import LaunchDescription

ARGUMENTS = {
    "controller": ("pwlq", " | ".join(strategy_names() + ["open_loop"])
                   + " (open_loop: fixed clutch profile, no controller node)"),
    "duration": ("3.0", "simulated launch duration (s)"),
    "bag": ("", "bag directory (default bags/<time>_<controller>)"),
    "mu": ("", "true clutch friction coefficient (default from the parameters)"),
    "engine_rpm": ("", "initial engine speed (rpm)"),
    "plant": ("reduced", "reduced | extended"),
    "mode": ("lockstep", "lockstep | realtime"),
    "params_file": ("", "ROS parameter file passed to every node"),
    "free_domain": ("false", "true: when ROS_DOMAIN_ID already holds clutch_ros nodes or writers of the launch's "
                             "topics, run on a free domain instead of refusing"),
    "keystore": ("", "SROS2 keystore: each node runs under its enclave /clutch_ros/<node>, security enforced"),
}


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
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
    controller = value["controller"]
    open_loop = controller == "open_loop"
    bag = value["bag"] or os.path.join(
        "bags", datetime.datetime.now().strftime("%Y%m%d_%H%M%S") + "_" + controller)
    files = [value["params_file"]] if value["params_file"] else []
    mu = float(value["mu"]) if value["mu"] else None
    engine_rpm = float(value["engine_rpm"]) if value["engine_rpm"] else None
    # The same parameters and run configuration as 'clutch_ros launch' (clutch_ros/ros/launcher.py).
    plant_params = {"mode": value["mode"], "duration": float(value["duration"]), "plant_model": value["plant"],
                    "open_loop": open_loop, "wait_for_subscribers": 1 if open_loop else 2}
    if value["mode"] == "lockstep":
        plant_params["command_timeout"] = LOCKSTEP_COMMAND_TIMEOUT
    if mu is not None:
        plant_params["clutch_mu"] = mu
    if engine_rpm is not None:
        plant_params["initial_engine_speed"] = engine_rpm * RPM
    run_config = {"controller": controller, "duration": float(value["duration"]), "mu": mu,
                  "plant": value["plant"], "mode": value["mode"], "engine_rpm": engine_rpm,
                  "params_files": files, "version": __version__}
    recorder = Node(package="clutch_ros", executable="recorder", name="recorder", output="screen",
                    **_secure(secured, "recorder"),
                    parameters=files + [{"bag": bag, "run_config": json.dumps(run_config)}])
    reference = Node(package="clutch_ros", executable="reference", name="reference", output="screen",
                     **_secure(secured, "reference"), parameters=files)
    control = Node(package="clutch_ros", executable="controller", name="controller", output="screen",
                   **_secure(secured, "controller"), parameters=files + [{"strategy": controller}])
    plant = Node(package="clutch_ros", executable="plant", name="plant", output="screen",
                 **_secure(secured, "plant"), parameters=files + [plant_params])

    def interrupt(action):
        return EmitEvent(event=SignalProcess(signal_number=signal.SIGINT, process_matcher=matches_action(action)))

    # The interpreter running this launch file imports clutch_ros in every install layout,
    # whether or not the 'clutch_ros' console script is on PATH.
    analyze = ExecuteProcess(cmd=[sys.executable, "-m", "clutch_ros", "analyze", bag,
                                  "--plot", os.path.join(bag, "launch.png")], output="screen")
    nodes = [recorder, reference] if open_loop else [recorder, reference, control]
    return environment + nodes + [
        TimerAction(period=2.0, actions=[plant]),
        RegisterEventHandler(OnProcessExit(target_action=plant, on_exit=[
            LogInfo(msg="launch finished; stopping the nodes"),
            *[interrupt(node) for node in reversed(nodes[1:])],
            TimerAction(period=0.5, actions=[interrupt(recorder)]),
        ])),
        RegisterEventHandler(OnProcessExit(target_action=recorder, on_exit=[analyze])),
        RegisterEventHandler(OnProcessExit(target_action=analyze, on_exit=[EmitEvent(event=Shutdown())])),
    ]


def _secure(secured: bool, name: str) -> dict:
    """The enclave of node ``name`` as a ROS argument when a keystore is given."""
    return {"ros_arguments": ["--enclave", enclave(name)]} if secured else {}


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
