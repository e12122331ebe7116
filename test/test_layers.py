"""The cores import no ROS and nothing above them: optics < driver kit < wfsc < rl, with the
ROS-free utilities beside them; experiments and nodes are built on the cores, never the reverse."""

import ast
from pathlib import Path

import pytest
from conftest import ROOT

PACKAGE = ROOT / "darkhole_ros"
# what each core (and ROS-free utility) may import of darkhole_ros
ALLOWED = {
    "optics": {"optics", "config_schema"},
    "driver.py": {"driver", "optics"},
    "wfsc": {"optics", "driver", "wfsc", "config_schema"},
    "rl": {"optics", "driver", "wfsc", "rl", "config_schema", "commandline", "outputs"},
    "outputs.py": set(),
    "environment.py": set(),
}


def imported(path: Path) -> set[str]:
    """Every module a file imports, function-level imports included (relative ones resolved)."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(filter(None, [base, node.module or ""]))
            names.add(module)
            names.update(f"{module}.{alias.name}" for alias in node.names)
    return names


@pytest.mark.parametrize("part", sorted(ALLOWED))
def test_a_core_imports_no_ros_and_nothing_above_it(part):
    files = [PACKAGE / part] if part.endswith(".py") else sorted((PACKAGE / part).rglob("*.py"))
    allowed = {name.removesuffix(".py") for name in ALLOWED[part]}
    for path in files:
        for name in imported(path):
            top = name.split(".")[0]
            assert top not in {"rclpy", "rosbags", "launch", "std_msgs", "sensor_msgs"}, (path, name)
            if top == "darkhole_ros" and name != "darkhole_ros":
                assert name.split(".")[1] in allowed, (path, name)
