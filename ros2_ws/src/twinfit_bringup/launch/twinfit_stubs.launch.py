"""The twinfit suite on driver stubs (what ``make up`` runs without ``ros2 launch``).

    ros2 launch twinfit_bringup twinfit_stubs.launch.py [record:=false] [bag:=bags/run1]

The processes and their parameters come from ``config/suite_stubs.yaml`` (the same file the
launch-free runner ``ros2 run twinfit_ros suite`` reads), so both start the same suite.
"""

from __future__ import annotations

import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _config(name: str) -> str:
    return os.path.join(get_package_share_directory("twinfit_bringup"), "config", name)


def generate_launch_description() -> LaunchDescription:
    with open(_config("suite_stubs.yaml")) as fh:
        suite = yaml.safe_load(fh)
    actions: list = [
        DeclareLaunchArgument("record", default_value="true"),
        DeclareLaunchArgument("bag", default_value=""),
    ]
    for proc in suite["processes"]:
        params: list = []
        if proc.get("params_file"):
            params.append(_config(os.path.basename(proc["params_file"])))
        if proc["executable"] == "planner_node":  # plans checked against the streamer's operation
            params.append({"execution_params": _config("execution.yaml")})
        is_recorder = proc.get("role") == "recorder"
        if is_recorder:
            params.append({"output": LaunchConfiguration("bag")})
        actions.append(Node(
            package=proc.get("package", "twinfit_ros"),
            executable=proc["executable"],
            name=None,
            output="screen",
            parameters=params,
            ros_arguments=list(proc.get("args") or []),
            condition=IfCondition(LaunchConfiguration("record")) if is_recorder else None,
        ))
    return LaunchDescription(actions)
