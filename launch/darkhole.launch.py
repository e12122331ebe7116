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
defaults to ``LOCALHOST`` (:mod:`darkhole_ros.environment`); a value set by the user is kept.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import EnvironmentVariable, LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from darkhole_ros import roster
from darkhole_ros.environment import DISCOVERY_RANGE, LOCALHOST

# the roster's controllers but those whose node needs a calibration file (iEFC: run_loop measures it)
CONTROLLERS = [choice for choice in roster.CONTROLLERS
               if not any("calibration" in node.parameters for node in roster.NODES if choice in node.serves)]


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


def controller_in(choices: list[str]) -> PythonExpression:
    """``True`` when the ``controller`` argument is one of ``choices``."""
    return PythonExpression(["'", LaunchConfiguration("controller"), f"' in {choices!r}"])


def roster_node(node: roster.NodeEntry, params: list[str]) -> Node:
    """The required node of a roster entry, with the parameters its entry names (``files``: the
    shipped bench.yaml and wfsc.yaml; ``active``: whether the chosen controller is one it
    commands the DM for; ``policy``, ``output``: the launch arguments); a controller node only
    for the controllers it serves."""
    parameters = [*params] if "files" in node.parameters else []
    given = {"active": lambda: controller_in([c for c, active in node.serves.items() if active]),
             "policy": lambda: ParameterValue(LaunchConfiguration("policy"), value_type=str),
             "output": lambda: ParameterValue(LaunchConfiguration("bag"), value_type=str)}
    for name in set(node.parameters) & given.keys():
        value = given[name]()
        parameters.append({name: ParameterValue(value, value_type=bool) if name == "active" else value})
    served = [choice for choice in CONTROLLERS if choice in node.serves]
    condition = {} if node.role != "controller" or served == CONTROLLERS else \
        {"condition": IfCondition(controller_in(served))}
    return required_node(node.name, parameters=parameters, **condition)


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("darkhole_ros"), "config")
    params = [os.path.join(config, "bench.yaml"), os.path.join(config, "wfsc.yaml")]
    # every node any launchable controller needs, in the roster's start order (bench: bench_sim)
    needed = {node.name for controller in CONTROLLERS for node in roster.loop_nodes(controller)}
    return LaunchDescription([
        # a default, not an override: the user's own setting wins
        SetEnvironmentVariable(DISCOVERY_RANGE,
                               EnvironmentVariable(DISCOVERY_RANGE, default_value=LOCALHOST)),
        DeclareLaunchArgument("controller", default_value="efc", choices=CONTROLLERS,
                              description="which controller commands the DM: efc (PWP+EFC) or rl (the "
                                          "SAC policy; the shipped one's actor is zero: exactly PWP+EFC)"),
        DeclareLaunchArgument("policy", default_value="", description="SAC zip (empty: shipped)"),
        DeclareLaunchArgument("bag", default_value="episode_bag",
                              description="recorder output folder (its bag/ must not exist yet)"),
        *(roster_node(node, params) for node in roster.NODES if node.name in needed),
    ])
