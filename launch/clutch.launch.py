"""ros2 launch clutch_ros clutch.launch.py controller:=pwlq duration:=3.0 ...

The same launch as ``clutch_ros launch``: recorder, reference, controller and
plant as separate processes; when the plant has finished the launch, the
controller and reference stop, then the recorder, and the bag is analysed
(metrics table and figure next to the bag).
"""

import datetime
import math
import os
import signal
import sys

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, ExecuteProcess, LogInfo, OpaqueFunction,
                            RegisterEventHandler, TimerAction)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.events.process import SignalProcess
from launch.events.matchers import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {
    "controller": ("pwlq", "pwlq | pwlq_paper | pwlq_integral | empc | mpc | pi"),
    "duration": ("3.0", "simulated launch duration (s)"),
    "bag": ("", "bag directory (default bags/<time>_<controller>)"),
    "mu": ("", "true clutch friction coefficient (default from the parameters)"),
    "engine_rpm": ("", "initial engine speed (rpm)"),
    "plant": ("reduced", "reduced | extended"),
    "mode": ("lockstep", "lockstep | realtime"),
    "params_file": ("", "ROS parameter file passed to every node"),
}


def _nodes(context):
    value = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    controller = value["controller"]
    bag = value["bag"] or os.path.join(
        "bags", datetime.datetime.now().strftime("%Y%m%d_%H%M%S") + "_" + controller)
    files = [value["params_file"]] if value["params_file"] else []
    plant_params = {"mode": value["mode"], "duration": float(value["duration"]),
                    "plant_model": value["plant"], "wait_for_subscribers": 2}
    if value["mu"]:
        plant_params["clutch_mu"] = float(value["mu"])
    if value["engine_rpm"]:
        plant_params["initial_engine_speed"] = float(value["engine_rpm"]) * 2.0 * math.pi / 60.0
    recorder = Node(package="clutch_ros", executable="recorder", name="recorder", output="screen",
                    parameters=files + [{"bag": bag, "run_config": str(value)}])
    reference = Node(package="clutch_ros", executable="reference", name="reference", output="screen",
                     parameters=files)
    control = Node(package="clutch_ros", executable="controller", name="controller", output="screen",
                   parameters=files + [{"strategy": controller}])
    plant = Node(package="clutch_ros", executable="plant", name="plant", output="screen",
                 parameters=files + [plant_params])

    def interrupt(action):
        return EmitEvent(event=SignalProcess(signal_number=signal.SIGINT, process_matcher=matches_action(action)))

    # The interpreter running this launch file imports clutch_ros on every install layout; the
    # 'clutch_ros' console script is not on PATH in a colcon install (it lives in lib/clutch_ros).
    analyze = ExecuteProcess(cmd=[sys.executable, "-m", "clutch_ros", "analyze", bag,
                                  "--plot", os.path.join(bag, "launch.png")], output="screen")
    return [
        recorder, reference, control,
        TimerAction(period=2.0, actions=[plant]),
        RegisterEventHandler(OnProcessExit(target_action=plant, on_exit=[
            LogInfo(msg="launch finished; stopping the nodes"),
            interrupt(control), interrupt(reference),
            TimerAction(period=0.5, actions=[interrupt(recorder)]),
        ])),
        RegisterEventHandler(OnProcessExit(target_action=recorder, on_exit=[analyze])),
        RegisterEventHandler(OnProcessExit(target_action=analyze, on_exit=[EmitEvent(event=Shutdown())])),
    ]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
