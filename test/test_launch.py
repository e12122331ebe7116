"""``launch/darkhole.launch.py`` run by ros2/launch (skipped where launch is not installed: it
has no PyPI wheel): ``controller`` refused outside its choices, the launch shut down when a
required node exits, the discovery range a default the user's setting overrides.

The nodes run from a minimal ament prefix made here (the package marker, the config
files and ``lib/darkhole_ros/<node>`` wrappers), as on a colcon build.
"""

import os
import signal
import subprocess
import sys

import pytest
from conftest import ROOT, domain, domain_processes

from darkhole_ros import roster
from darkhole_ros.environment import DISCOVERY_RANGE, LOCALHOST

pytest.importorskip("launch.launch_service", reason="ros2/launch is not installed (no PyPI wheel)")
pytest.importorskip("launch_ros", reason="ros2/launch_ros is not installed (no PyPI wheel)")

NODES = [node.name for node in roster.NODES]  # every node's lib/darkhole_ros/<node> wrapper
# Runs the launch file like ``ros2 launch``, then prints the discovery range it left in the
# environment the nodes were started with (launch's context.environment is os.environ).
RUNNER = """
import os
import sys
from launch import LaunchDescription, LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
arguments = dict(argument.split(":=", 1) for argument in sys.argv[2:])
service = LaunchService()
service.include_launch_description(LaunchDescription([IncludeLaunchDescription(
    PythonLaunchDescriptionSource(sys.argv[1]), launch_arguments=arguments.items())]))
status = service.run()
from darkhole_ros.environment import DISCOVERY_RANGE
print("discovery range:", os.environ.get(DISCOVERY_RANGE))
sys.exit(status)
"""


@pytest.fixture(scope="module")
def prefix(tmp_path_factory):
    """An ament prefix holding darkhole_ros: what ``get_package_share_directory`` and
    launch_ros's executable lookup need."""
    root = tmp_path_factory.mktemp("prefix")
    marker = root / "share" / "ament_index" / "resource_index" / "packages" / "darkhole_ros"
    marker.parent.mkdir(parents=True)
    marker.touch()
    config = root / "share" / "darkhole_ros" / "config"
    config.mkdir(parents=True)
    for name in ("bench.yaml", "wfsc.yaml"):
        (config / name).write_text((ROOT / "config" / name).read_text())
    lib = root / "lib" / "darkhole_ros"
    lib.mkdir(parents=True)
    for node in NODES:
        wrapper = lib / node
        wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m darkhole_ros.nodes.{node} "$@"\n')
        wrapper.chmod(0o755)
    return root


def launch(prefix, domain_id, *arguments, env=None, timeout=120):
    """Run the launch file to its end; return (exit status, output). A launch still running
    after ``timeout`` s is killed with every node it started (one process group)."""
    environment = dict(os.environ if env is None else env, ROS_DOMAIN_ID=str(domain_id),
                       AMENT_PREFIX_PATH=f"{prefix}{os.pathsep}{sys.prefix}", PYTHONUNBUFFERED="1")
    command = [sys.executable, "-c", RUNNER, str(ROOT / "launch" / "darkhole.launch.py"), *arguments]
    process = subprocess.Popen(command, env=environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, cwd=prefix, start_new_session=True)
    try:
        output, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        output, _ = process.communicate()
        output += f"\n(still running after {timeout} s: killed)"
    return process.returncode, output


def test_controller_outside_its_choices_is_refused(prefix):
    status, output = launch(prefix, domain(49), "controller:=bogus")
    assert status != 0 and "bogus" in output and "efc" in output and "rl" in output, output
    assert domain_processes(domain(49)) == []


@pytest.mark.parametrize("case", ["existing bag", "missing policy"])
def test_launch_shuts_down_when_a_required_node_exits(prefix, tmp_path, case):
    (tmp_path / "bag").mkdir()
    arguments = [f"bag:={tmp_path if case == 'existing bag' else tmp_path / 'new'}"]
    if case == "missing policy":
        arguments += ["controller:=rl", f"policy:={tmp_path / 'missing.zip'}"]
    _, output = launch(prefix, domain(49), *arguments)
    assert "was required: shutting down launched system" in output, output
    assert ("exists; give a new folder" if case == "existing bag" else "no such file") in output
    assert domain_processes(domain(49)) == []


@pytest.mark.parametrize("user", ["OFF", None])
def test_discovery_range_is_a_default_not_an_override(prefix, tmp_path, user):
    # OFF (no discovery at all) stands for the user's choice: nothing leaves the machine either way
    env = {name: value for name, value in os.environ.items() if name != DISCOVERY_RANGE}
    if user is not None:
        env[DISCOVERY_RANGE] = user
    (tmp_path / "bag").mkdir()  # the recorder exits at once and the launch shuts down
    _, output = launch(prefix, domain(49), f"bag:={tmp_path}", env=env)
    assert "was required" in output, output
    assert f"discovery range: {user or LOCALHOST}" in output, output


def test_a_required_node_that_fails_fails_the_launch(prefix, tmp_path):
    (tmp_path / "bag").mkdir()  # the recorder refuses it and exits 1
    status, output = launch(prefix, domain(39), f"bag:={tmp_path}")
    assert status == 1, output
    assert "episode_recorder exited with status 1" in output and "exists; give a new folder" in output, output
    assert domain_processes(domain(39)) == []


def test_the_controller_help_says_rl_with_the_shipped_policy_is_pwp_efc(prefix, monkeypatch):
    from launch.actions import DeclareLaunchArgument
    from launch.launch_description_sources import get_launch_description_from_python_launch_file

    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    description = get_launch_description_from_python_launch_file(str(ROOT / "launch" / "darkhole.launch.py"))
    arguments = {e.name: e for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    assert "shipped one's actor is zero: exactly PWP+EFC" in arguments["controller"].description
