"""Helpers of the ROS integration tests (``test_ros_*.py``): one DDS domain per test,
loopback-only discovery, nodes as subprocesses that never outlive the test."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

# The node processes run BLAS on one thread (darkhole_ros.environment.ros_environment), so the
# in-process references computed here do too: with two threads OpenBLAS sums in another order,
# and a perturbed, slowly converging loop carries that to 4e-6 relative after 3 steps.
threadpool_limits(1, user_api="blas")

ROOT = Path(__file__).resolve().parents[1]
PARAMS = [str(ROOT / "config" / "bench.yaml"), str(ROOT / "config" / "wfsc.yaml")]
# Every integration test has its own DDS domain, ``DOMAIN_BASE + offset``. pytest-xdist's
# workers (``make test`` runs two) each take the next 64 domains: the default suite's gw0 takes
# 40..103 and gw1 104..167, so a second suite on the same machine runs in one process above
# them (``PYTEST_WORKERS=0 DARKHOLE_TEST_DOMAIN_BASE=168 make test``).
DOMAIN_OFFSETS = 64  # DDS domain ids end at 232; the default suite's first worker takes 40..103
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
_SUITE_BASE = int(os.environ.get("DARKHOLE_TEST_DOMAIN_BASE", "40"))
DOMAIN_BASE = _SUITE_BASE + DOMAIN_OFFSETS * _WORKER
if not 0 <= DOMAIN_BASE <= 232 - DOMAIN_OFFSETS:
    raise ValueError(f"DARKHOLE_TEST_DOMAIN_BASE: must be in [0, {232 - DOMAIN_OFFSETS * (_WORKER + 1)}] "
                     f"with {_WORKER + 1} pytest-xdist workers, got {_SUITE_BASE}")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: a study of minutes, run by `make test-slow`, not `make test`")


def domain(offset: int) -> int:
    """The DDS domain id of the integration test numbered ``offset`` (0..63)."""
    if not 0 <= offset < DOMAIN_OFFSETS:
        raise ValueError(f"domain offset must be in [0, {DOMAIN_OFFSETS}), got {offset}")
    return DOMAIN_BASE + offset


def params_args(*overrides: str) -> list[str]:
    """``--params-file`` for the shipped configuration, then ``-p`` overrides."""
    args = [a for path in PARAMS for a in ("--params-file", path)]
    for override in overrides:
        args += ["-p", override]
    return args


def bags(output: Path) -> list[Path]:
    """The per-episode bag folders the recorder wrote under ``output/bag``, in name order."""
    return sorted(path for path in (output / "bag").iterdir() if path.is_dir())


def domain_processes(domain_id: int) -> list[int]:
    """Pids of live darkhole_ros node processes in ``domain_id`` (read from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            command = (entry / "cmdline").read_bytes()
            environ = (entry / "environ").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().split(") ")[1][0]
        except OSError:
            continue
        if b"darkhole_ros.nodes." in command and f"ROS_DOMAIN_ID={domain_id}".encode() in environ \
                and state != "Z":
            found.append(int(entry.name))
    return found


@contextmanager
def ros_domain(domain_id: int, logs: Path) -> Iterator:
    """``(group, client)`` in ``domain_id``: the test process joins the domain with a
    :class:`LoopClient`; every node started with ``group.start`` is stopped (SIGINT, then
    SIGKILL) on exit."""
    import rclpy

    from darkhole_ros.environment import prepare_dds, ros_environment
    from darkhole_ros.experiments.processes import ProcessGroup
    from darkhole_ros.experiments.ros_client import LoopClient

    prepare_dds(keep_users=False)
    rclpy.init(domain_id=domain_id)
    group = ProcessGroup(ros_environment(domain_id), logs)
    client = LoopClient(group, name="test_client")
    try:
        yield group, client
    finally:
        group.stop()
        client.destroy_node()
        rclpy.shutdown()


@pytest.fixture
def ros(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator:
    """``(group, client)`` (:func:`ros_domain`) in the domain of the test's offset,
    ``@pytest.mark.parametrize('ros', [offset], indirect=True)``, stopped at teardown (the
    offset, not the domain, names the test: every pytest-xdist worker collects the same ids)."""
    with ros_domain(domain(request.param), tmp_path / "logs") as group_and_client:
        yield group_and_client


def call_service(client, service_type, name: str, request, what: str, already_done=None):
    """Call ``name`` and return its response, asking again when no reply comes in 10 s.

    A server that has just started can answer before it has matched the client's reply
    reader: the reply is then lost although the request was served. ``already_done()``
    (when given) tells whether a lost reply's request took effect; a request is otherwise
    sent again (the tests' requests give the same answer twice).
    """
    service = client.create_client(service_type, name)
    try:
        client.wait_for(service.service_is_ready, 30, name)
        for _ in range(3):
            future = service.call_async(request)
            try:
                client.wait_for(future.done, 10, what)
                return future.result()
            except TimeoutError:
                if already_done is not None and already_done():
                    return None
        raise TimeoutError(f"no reply to {what} after 3 requests")
    finally:
        client.destroy_client(service)


# lifecycle transition -> the state it reaches
_GOALS = {1: "inactive", 2: "unconfigured", 3: "active", 4: "inactive", 5: "finalized", 6: "finalized",
          7: "finalized"}


def change_state(client, node: str, transition: int) -> bool:
    """Ask ``node`` for a lifecycle transition through its ``change_state`` service."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    request = ChangeState.Request(transition=Transition(id=transition))
    response = call_service(client, ChangeState, f"{node}/change_state", request,
                            f"transition {transition} of {node}",
                            lambda: lifecycle_state(client, node) == _GOALS.get(transition))
    return True if response is None else response.success


def lifecycle_state(client, node: str) -> str:
    """Label of the lifecycle state of ``node`` (``get_state`` service)."""
    from lifecycle_msgs.srv import GetState

    return call_service(client, GetState, f"{node}/get_state", GetState.Request(),
                        f"state of {node}").current_state.label


def set_parameter(client, node: str, name: str, value):
    """``rcl_interfaces/srv/SetParameters`` on ``node``: its ``SetParametersResult``."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    return call_service(client, SetParameters, f"{node}/set_parameters", request,
                        f"{node}: {name} := {value!r}").results[0]


def pwp_efc_episode(bench, seed: int, steps: int, wfsc_config) -> np.ndarray:
    """The in-process PWP + EFC episode's noiseless contrast per step (what ``--controller efc`` runs)."""
    from darkhole_ros.wfsc import run_episode

    return run_episode(bench, "pwp", seed, steps, wfsc_config).contrast


def rounding_bound(bench_config, seed: int, steps: int, wfsc_config, draws: int = 2,
                   episode=pwp_efc_episode) -> float:
    """Largest relative change of an episode's contrast when every image the loop reads is
    moved by one float32 ulp, in random directions (largest of ``draws`` draws).

    Two processes running the same kernels can still differ by where a 32FC1 pixel's
    rounding falls (a float64 sum whose order depends on memory alignment); this is how
    far one such ulp per pixel travels through this episode's loop, measured, not guessed.
    ``episode(bench, seed, steps, wfsc_config)`` runs the in-process episode (default: PWP + EFC).
    """
    from darkhole_ros.optics import Bench

    reference = episode(Bench(bench_config), seed, steps, wfsc_config)
    largest = 0.0
    for draw in range(draws):
        rng, bench = np.random.default_rng(draw), Bench(bench_config)
        exact = bench.image

        def nudged(*args, exact=exact, rng=rng, **kwargs):
            frame = exact(*args, **kwargs)
            up = rng.random(frame.shape) < 0.5
            return np.nextafter(frame, np.where(up, np.float32(np.inf), np.float32(-np.inf)))

        bench.image = nudged
        contrast = episode(bench, seed, steps, wfsc_config)
        largest = max(largest, float(np.max(np.abs(contrast / reference - 1.0))))
    return largest


def assert_as_in_process(contrast, bench_config, seed: int, steps: int, wfsc_config,
                         episode=pwp_efc_episode) -> None:
    """A ROS episode's contrast equals the in-process episode (``episode``, as in
    :func:`rounding_bound`; default PWP + EFC) within :func:`rounding_bound` (a wrong state,
    stamp or order moves it by percents)."""
    from darkhole_ros.optics import Bench

    reference = episode(Bench(bench_config), seed, steps, wfsc_config)
    bound = rounding_bound(bench_config, seed, steps, wfsc_config, episode=episode)
    np.testing.assert_allclose(contrast, reference, rtol=max(bound, 1e-12))


def readme_commands(script: str) -> list[list[str]]:
    """The README's command lines that run ``scripts/<script>``, continuation lines joined."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text().replace("\\\n", " ")
    commands = []
    prefix = f".venv/bin/python scripts/{script} "
    for line in text.splitlines():
        if line.strip().startswith(prefix):
            commands.append(shlex.split(line.split("  #")[0])[2:])
    return commands


# The README's run_loop commands (those run on this host, not the ``sudo`` one of --hosts), in order
RUN_LOOP_COMMANDS = readme_commands("run_loop.py")


def readme_command(controller: str) -> list[str]:
    """The first README run_loop command with ``--controller controller``."""
    return next(c for c in RUN_LOOP_COMMANDS if c[c.index("--controller") + 1] == controller)


def readme_seeds(command: list[str], episodes: int) -> list[int]:
    """The seeds a README command runs when given ``episodes`` episodes (its own ``--seed-start``)."""
    start = int(command[command.index("--seed-start") + 1]) if "--seed-start" in command else 0
    return list(range(start, start + episodes))


def run_readme_command(command: list[str], out: Path, domain_id: int, episodes: int, steps: int) -> str:
    """Run a README run_loop command as written, with ``episodes`` episodes of ``steps`` steps, its
    ``--out`` replaced by ``out``, in ``domain_id``; assert that it succeeds and return its output."""
    arguments = [a.replace("results/", f"{out.parent}/") for a in command]
    assert arguments[-2] == "--out", arguments  # replaced by out
    arguments = arguments[:-2]
    arguments[arguments.index("--episodes") + 1] = str(episodes)
    process = subprocess.run([sys.executable, "-m", "darkhole_ros.experiments.ros_run", "--out", str(out),
                              "--domain-id", str(domain_id), *arguments, "--steps", str(steps)], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=180)
    assert process.returncode == 0, (command, process.stdout)
    return process.stdout


# The README's ``run_loop --controller efc`` command, 2 episodes of 3 steps (efc_run)
EFC_RUN_STEPS = 3
EFC_RUN_SEEDS = readme_seeds(readme_command("efc"), 2)
EFC_RUN_DOMAIN = domain(11)


@pytest.fixture(scope="session")
def efc_run(tmp_path_factory) -> Path:
    """The output folder of the README's PWP + EFC run_loop command, run once for the session
    (test_ros_loop.py reads its results, bags and records; test_hosts.py compares a run across
    two hosts with it): ``EFC_RUN_SEEDS``, ``EFC_RUN_STEPS`` steps each, in ``EFC_RUN_DOMAIN``."""
    out = tmp_path_factory.mktemp("ros_efc") / "out"
    run_readme_command(readme_command("efc"), out, EFC_RUN_DOMAIN, len(EFC_RUN_SEEDS), EFC_RUN_STEPS)
    assert json.loads((out / "results.json").read_text())["seeds"] == EFC_RUN_SEEDS
    return out


class LabDevices:
    """A bench as a lab has it, a DM and a camera without :class:`BenchTruth`: the simulator behind only
    :class:`BenchDevice`'s methods."""

    def __init__(self, simulator) -> None:
        self._simulator = simulator
        self.config, self.n_actuators = simulator.config, simulator.n_actuators
        self.dark_hole = simulator.dark_hole

    def reset(self, seed=None):
        self._simulator.reset(seed=seed)

    def image(self, command):
        return self._simulator.image(command)

    def step(self, command):
        self._simulator.step(command)

    def contrast(self, image):
        return self._simulator.contrast(image)
