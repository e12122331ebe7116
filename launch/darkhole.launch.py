"""The closed loop on a colcon build: ``ros2 launch darkhole_ros darkhole.launch.py``.

Arguments: ``controller:=efc|rl`` (anything else is refused), ``policy:=<zip>``,
``bag:=<folder>``. Nothing runs until an episode is asked for: episodes are started by
publishing a seed on ``bench/reset`` (``ros2 topic pub --once /bench/reset
std_msgs/msg/UInt32 "{data: 3}"``); ``scripts/run_loop.py`` does the same without launch.
Every node is required: when one exits (a recorder refusing an existing bag, a missing
policy, a crash) the whole launch shuts down. ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults
to ``LOCALHOST``; a value set by the user is kept.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, EqualsSubstitution, LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

CONTROLLERS = ["efc", "rl"]
DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def required_node(executable: str, **kwargs) -> Node:
    """A darkhole_ros node whose exit, for any reason, shuts the launch down."""
    return Node(package="darkhole_ros", executable=executable, output="screen",
                on_exit=Shutdown(reason=f"{executable} exited (a required node of the loop)"), **kwargs)


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("darkhole_ros"), "config")
    params = [os.path.join(config, "bench.yaml"), os.path.join(config, "wfsc.yaml")]
    controller = LaunchConfiguration("controller")
    return LaunchDescription([
        # a default, not an override: the user's own setting wins
        SetEnvironmentVariable(DISCOVERY_RANGE,
                               EnvironmentVariable(DISCOVERY_RANGE, default_value="LOCALHOST")),
        DeclareLaunchArgument("controller", default_value="efc", choices=CONTROLLERS,
                              description="which controller commands the DM"),
        DeclareLaunchArgument("policy", default_value="", description="SAC zip (empty: shipped)"),
        DeclareLaunchArgument("bag", default_value="episode_bag",
                              description="recorder output folder (its bag/ must not exist yet)"),
        required_node("bench_sim", parameters=params),
        required_node("pwp_estimator", parameters=params),
        required_node("efc_controller", parameters=[
            *params, {"active": ParameterValue(EqualsSubstitution(controller, "efc"), value_type=bool)}]),
        required_node("rl_policy", condition=IfCondition(EqualsSubstitution(controller, "rl")),
                      parameters=[*params, {"active": True, "policy": ParameterValue(
                          LaunchConfiguration("policy"), value_type=str)}]),
        required_node("episode_recorder",
                      parameters=[{"output": ParameterValue(LaunchConfiguration("bag"), value_type=str)}]),
    ])
