"""ament_python package: ``colcon build`` + ``ros2 run darkhole_ros <node>`` on a full
ROS 2 install, ``pip install -e .`` in the project's virtual environment.

Dependency versions are pinned in requirements.txt (pip) and named in package.xml
(rosdep); this file only lists the package's own contents.
"""

from glob import glob
from runpy import run_path

from setuptools import find_packages, setup

PACKAGE = "darkhole_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*", "dashboard/static/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/msg_docs", glob("msg_docs/*.md")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="darkhole_ros developers",
    maintainer_email="darkhole-ros@example.org",
    description="PWP+EFC and RL dark-hole control of a coronagraphic testbed over ROS 2",
    license="BSD-3-Clause",
    entry_points={"console_scripts": [
        # every node of the roster (darkhole_ros/roster.py, read without importing the package)
        f"{node.name} = {node.target}:main" for node in run_path(f"{PACKAGE}/roster.py")["NODES"]
    ] + [
        # the experiment commands (scripts/*.py call the same functions)
        f"darkhole-evaluate = {PACKAGE}.experiments.cli:evaluate_main",
        f"darkhole-train = {PACKAGE}.rl.pipeline:train_main",
        f"darkhole-tune = {PACKAGE}.rl.tuning:tune_main",
        f"darkhole-ladder = {PACKAGE}.rl.ladder:ladder_main",
        f"darkhole-run-loop = {PACKAGE}.experiments.ros_run:run_loop_main",
        f"darkhole-robustness = {PACKAGE}.experiments.robustness:robustness_main",
        f"darkhole-lab-finetune = {PACKAGE}.experiments.lab_finetune:lab_finetune_main",
        f"darkhole-coronagraph-sampling = {PACKAGE}.experiments.coronagraph_sampling:sampling_main",
        f"darkhole-demo = {PACKAGE}.experiments.demo:demo_main",
        f"darkhole-recover = {PACKAGE}.experiments.recover:recover_main",
        f"darkhole-dashboard = {PACKAGE}.dashboard.replay:dashboard_main",
        f"darkhole-rl-targets = {PACKAGE}.experiments.rl_targets:rl_targets_main",
        f"darkhole-critic-divergence = {PACKAGE}.experiments.critic_divergence:critic_divergence_main",
        f"darkhole-map-error = {PACKAGE}.experiments.map_error:map_error_main",
        *(f"darkhole-benchmark-{part} = {PACKAGE}.benchmarks.{part}:main"
          for part in ("optics", "wfsc", "ros", "rl", "table")),
    ]},
)
