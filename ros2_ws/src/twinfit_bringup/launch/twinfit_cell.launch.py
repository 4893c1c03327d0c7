"""A real two-UR5e twinfit cell: two ur_robot_driver instances, two Robotiq 2F-85, twinfit nodes, recorder.

    ros2 launch twinfit_bringup twinfit_cell.launch.py left_robot_ip:=192.168.1.101 right_robot_ip:=192.168.1.102

Each arm's driver runs in its own namespace (``left``/``right``) with a tf prefix (``left_``/``right_``),
so its controller topic is ``/<arm>/scaled_joint_trajectory_controller/joint_trajectory`` and its
joints are ``<arm>_shoulder_pan_joint`` ... (what the trajectory streamer sends). Both drivers'
joint states are remapped onto ``/joint_states`` (the streamer watches one topic). The two drivers
need distinct PC-side ports (reverse, script sender, trajectory, script command).

The grippers: ``gripper_launch_package``/``gripper_launch_file`` (default: ros2_robotiq_gripper's
``robotiq_description``/``robotiq_control.launch.py``) included once per arm in the arm's namespace.

twinfit: planner (``planner_params``), trajectory streamer (``streamer_params``) and, with
``record:=true``, the recorder writing ``bag:=<dir>`` (default ``bags/rec-<time>``).
The planner publishes its frames on ``/tf_static``; ``rviz:=true`` starts RViz with the installed
``config/twinfit.rviz``.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, IncludeLaunchDescription
from launch.conditions import IfCondition
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node, PushRosNamespace, SetRemap
from launch_ros.substitutions import FindPackageShare

ARMS = {
    # arm: (default robot ip, reverse_port, script_sender_port, trajectory_port, script_command_port)
    "left": ("192.168.56.101", 50001, 50002, 50003, 50004),
    "right": ("192.168.56.102", 50011, 50012, 50013, 50014),
}


def _bringup_config(name: str) -> str:
    return os.path.join(get_package_share_directory("twinfit_bringup"), "config", name)


def _arm_group(arm: str) -> GroupAction:
    _ip, reverse, sender, trajectory, command = ARMS[arm]
    ur_launch = os.path.join(get_package_share_directory("ur_robot_driver"), "launch", "ur_control.launch.py")
    driver = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(ur_launch),
        launch_arguments={
            "ur_type": LaunchConfiguration("ur_type"),
            "robot_ip": LaunchConfiguration(f"{arm}_robot_ip"),
            "tf_prefix": f"{arm}_",
            "reverse_port": str(reverse),
            "script_sender_port": str(sender),
            "trajectory_port": str(trajectory),
            "script_command_port": str(command),
            "kinematics_params_file": LaunchConfiguration(f"{arm}_kinematics"),
            "initial_joint_controller": "scaled_joint_trajectory_controller",
            "launch_rviz": "false",
            "headless_mode": LaunchConfiguration("headless_mode"),
        }.items(),
    )
    gripper = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(
            PathJoinSubstitution([
                FindPackageShare(LaunchConfiguration("gripper_launch_package")),
                "launch",
                LaunchConfiguration("gripper_launch_file"),
            ])
        ),
        condition=IfCondition(LaunchConfiguration("grippers")),
    )
    return GroupAction([
        PushRosNamespace(arm),
        SetRemap(src="joint_states", dst="/joint_states"),
        driver,
        gripper,
    ])


def generate_launch_description() -> LaunchDescription:
    args = [
        DeclareLaunchArgument("ur_type", default_value="ur5e"),
        DeclareLaunchArgument("headless_mode", default_value="true"),
        DeclareLaunchArgument("grippers", default_value="true"),
        DeclareLaunchArgument("gripper_launch_package", default_value="robotiq_description"),
        DeclareLaunchArgument("gripper_launch_file", default_value="robotiq_control.launch.py"),
        DeclareLaunchArgument("planner_params", default_value=_bringup_config("planner.yaml")),
        DeclareLaunchArgument("streamer_params", default_value=_bringup_config("execution.yaml")),
        DeclareLaunchArgument("recorder_params", default_value=_bringup_config("recorder.yaml")),
        DeclareLaunchArgument("record", default_value="true"),
        DeclareLaunchArgument("bag", default_value=""),
        DeclareLaunchArgument("rviz", default_value="false"),
    ]
    for arm, (ip, *_ports) in ARMS.items():
        args.append(DeclareLaunchArgument(f"{arm}_robot_ip", default_value=ip))
        args.append(DeclareLaunchArgument(
            f"{arm}_kinematics",
            default_value=os.path.join(get_package_share_directory("ur_description"), "config", "ur5e",
                                       "default_kinematics.yaml"),
            description=f"calibration of the {arm} arm (ur_calibration output)",
        ))
    twinfit = [
        # the planner checks plans against the operation the streamer runs: the streamer's file
        Node(package="twinfit_ros", executable="planner_node", name="twinfit_planner", output="screen",
             parameters=[LaunchConfiguration("planner_params"),
                         {"execution_params": LaunchConfiguration("streamer_params")}]),
        Node(package="twinfit_ros", executable="trajectory_streamer", output="screen",
             parameters=[LaunchConfiguration("streamer_params")]),
        Node(package="twinfit_ros", executable="recorder", name="twinfit_recorder", output="screen",
             parameters=[LaunchConfiguration("recorder_params"), {"output": LaunchConfiguration("bag")}],
             condition=IfCondition(LaunchConfiguration("record"))),
        Node(package="rviz2", executable="rviz2", name="rviz2", arguments=["-d", _bringup_config("twinfit.rviz")],
             condition=IfCondition(LaunchConfiguration("rviz"))),
    ]
    return LaunchDescription([*args, _arm_group("left"), _arm_group("right"), *twinfit])
