r"""The closed loop on a colcon build: ``ros2 launch darkhole_ros darkhole.launch.py``.

Arguments: ``controller:=efc|rl`` (anything else is refused; ``rl`` with the shipped
policy is exactly PWP+EFC: its actor is zero, see ``darkhole_ros/data/sac_policy.md``),
``policy:=<zip>``, ``bag:=<folder>``. Nothing runs until an episode is asked for: each
episode is started by publishing a seed on ``bench/reset``::

    ros2 topic pub --once -w 2 --keep-alive 3 --max-wait-time-secs 30 \
        /bench/reset std_msgs/msg/UInt32 "{data: 3}"

``-w 2`` waits until both subscribers (bench_sim and episode_recorder) are matched: a
volatile message reaches only the readers already matched, and without it the reset goes
out when the first one (often the recorder) matches and bench_sim never sees it;
``--keep-alive 3`` keeps the writer for the reliable repair of a reader that matched it
later; ``--max-wait-time-secs 30`` fails with an error instead of waiting forever.
bench_sim logs ``reset: seed 3`` for every reset it performs. ``scripts/run_loop.py``
does the same without launch. Every node is required: when one exits (a recorder
refusing an existing bag, a missing policy, a crash) the whole launch shuts down, with
exit status 1 when that node failed (a non-zero status). ``ROS_AUTOMATIC_DISCOVERY_RANGE``
defaults to ``LOCALHOST``; a value set by the user is kept.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, EqualsSubstitution, LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

CONTROLLERS = ["efc", "rl"]
DISCOVERY_RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def required_node(executable: str, **kwargs) -> Node:
    """A darkhole_ros node whose exit, for any reason, shuts the launch down (status 1 if it failed)."""
    return Node(package="darkhole_ros", executable=executable, output="screen",
                on_exit=lambda event, context: on_required_exit(executable, event.returncode), **kwargs)


def on_required_exit(executable: str, status: int) -> list:
    """Shut the launch down; after a non-zero ``status`` also fail it, so that it exits 1.

    ros2/launch returns a non-zero status only when an action raises: the failure is raised.
    """
    actions = [Shutdown(reason=f"{executable} exited (a required node of the loop)")]
    if status != 0:
        actions.append(OpaqueFunction(function=lambda context: fail(executable, status)))
    return actions


def fail(executable: str, status: int) -> None:
    """Raise the launch's failure: ``executable`` exited with ``status``."""
    raise RuntimeError(f"{executable} exited with status {status} (its [ERROR] line above says why): "
                       "the launch stops with exit status 1")


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("darkhole_ros"), "config")
    params = [os.path.join(config, "bench.yaml"), os.path.join(config, "wfsc.yaml")]
    controller = LaunchConfiguration("controller")
    return LaunchDescription([
        # a default, not an override: the user's own setting wins
        SetEnvironmentVariable(DISCOVERY_RANGE,
                               EnvironmentVariable(DISCOVERY_RANGE, default_value="LOCALHOST")),
        DeclareLaunchArgument("controller", default_value="efc", choices=CONTROLLERS,
                              description="which controller commands the DM: efc (PWP+EFC) or rl (the "
                                          "SAC policy; the shipped one's actor is zero: exactly PWP+EFC)"),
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
