"""The closed loop on a full ROS 2 install: ``ros2 launch darkhole_ros darkhole.launch.py``.

Arguments: ``controller:=efc|rl``, ``policy:=<zip>``, ``bag:=<folder>``. Episodes are
started by publishing a seed on ``bench/reset`` (``ros2 topic pub --once /bench/reset
std_msgs/msg/UInt32 "{data: 3}"``); ``scripts/run_loop.py`` does the same without launch.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("darkhole_ros"), "config")
    params = [os.path.join(config, "bench.yaml"), os.path.join(config, "wfsc.yaml")]
    controller = LaunchConfiguration("controller")
    is_rl = PythonExpression(["'", controller, "' == 'rl'"])
    return LaunchDescription([
        SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
        DeclareLaunchArgument("controller", default_value="efc", description="efc | rl"),
        DeclareLaunchArgument("policy", default_value="", description="SAC zip (empty: shipped)"),
        DeclareLaunchArgument("bag", default_value="episode_bag", description="recorder output folder"),
        Node(package="darkhole_ros", executable="bench_sim", parameters=params),
        Node(package="darkhole_ros", executable="pwp_estimator", parameters=params),
        Node(package="darkhole_ros", executable="efc_controller",
             parameters=[*params, {"active": ParameterValue(PythonExpression(["'", controller, "' == 'efc'"]),
                                                  value_type=bool)}]),
        Node(package="darkhole_ros", executable="rl_policy", condition=IfCondition(is_rl),
             parameters=[*params, {"active": True,
                                      "policy": ParameterValue(LaunchConfiguration("policy"), value_type=str)}]),
        Node(package="darkhole_ros", executable="episode_recorder",
             parameters=[{"output": ParameterValue(LaunchConfiguration("bag"), value_type=str)}]),
    ])
