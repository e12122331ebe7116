"""Nodes as child processes: started together, always stopped together.

Each node runs in its own session with the parent-death signal set, so neither a node
that dies nor a killed parent leaves a process behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

from darkhole_ros import roster
from darkhole_ros.environment import LOCALHOST

__all__ = ["NodeProcess", "ProcessGroup", "run_discovery", "HOSTS_ENV"]

# Set by ``run_loop --hosts`` for the run it starts inside a network namespace: JSON
# ``{"discovery": "SUBNET", "prefixes": {node: [command prefix], ...}}`` (e.g. ``ip netns
# exec <bench namespace>`` for bench_sim). Absent: every node on this host, loopback DDS.
HOSTS_ENV = "DARKHOLE_HOSTS"


def _hosts() -> dict:
    return json.loads(os.environ.get(HOSTS_ENV, json.dumps({"discovery": LOCALHOST, "prefixes": {}})))


def run_discovery() -> str:
    """The discovery range of a run's processes (:func:`darkhole_ros.environment.ros_environment`):
    :data:`~darkhole_ros.environment.SUBNET` inside the namespaces of ``run_loop --hosts``, else
    loopback only."""
    return _hosts()["discovery"]


# Exec the node with PR_SET_PDEATHSIG = SIGTERM: it stops when its parent dies, even by SIGKILL.
_EXEC_WITH_PARENT_DEATH_SIGNAL = (
    "import ctypes, os, sys; ctypes.CDLL(None).prctl(1, 15); "
    "os.execv(sys.executable, [sys.executable, '-m', *sys.argv[1:]])"
)


class NodeProcess:
    """One node of the roster as a child process (``python -m <its module> --ros-args ...``).

    Parameters
    ----------
    node : str
        Its name in :data:`darkhole_ros.roster.NODES` (``bench_sim``, ...; see
        :func:`darkhole_ros.roster.module_of`).
    ros_args : list of str
        Arguments after ``--ros-args`` (``--params-file``, ``-p name:=value``).
    env : dict
        Environment (see :func:`darkhole_ros.environment.ros_environment`).
    log : Path
        File receiving the node's stdout and stderr.
    prefix : iterable of str
        Command that runs the node on another host (``ip netns exec <namespace>``).
    """

    def __init__(self, node: str, ros_args: list[str], env: dict[str, str], log: Path,
                 prefix: Iterable[str] = ()) -> None:
        self.node, self.log = node, Path(log)
        self.command = [*prefix, sys.executable, "-c", _EXEC_WITH_PARENT_DEATH_SIGNAL,
                        roster.module_of(node), "--ros-args", *ros_args]
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with self.log.open("ab") as stream:
            self.popen = subprocess.Popen(self.command, env=env, stdout=stream, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.popen.poll() is None

    def output(self) -> str:
        """Everything the node has logged so far."""
        return self.log.read_text(errors="replace")

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout`` s, to the node's whole process group."""
        if self.alive:
            self._signal(signal.SIGINT)
            try:
                return self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        self.kill()
        return self.popen.returncode

    def kill(self) -> None:
        """SIGKILL the process group and reap it."""
        self._signal(signal.SIGKILL)
        self.popen.wait()

    def _signal(self, number: int) -> None:
        try:
            os.killpg(self.popen.pid, number)
        except ProcessLookupError:
            pass


class ProcessGroup:
    """Nodes started together and always stopped together (context manager)."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env, self.log_dir = env, Path(log_dir)
        self.processes: dict[str, NodeProcess] = {}

    def start(self, node: str, ros_args: Iterable[str] = ()) -> NodeProcess:
        """Start ``node`` (replacing a dead process of the same name)."""
        prefix = _hosts()["prefixes"].get(node, ())
        process = NodeProcess(node, list(ros_args), self.env, self.log_dir / f"{node}.log", prefix)
        self.processes[node] = process
        return process

    def check(self) -> None:
        """Raise if a node has exited on its own: one line, with the last line of its log (quoted as
        that: the cause may be earlier in the log)."""
        for name, process in self.processes.items():
            if not process.alive:
                code = process.popen.returncode
                how = (f"was killed by {signal.Signals(-code).name}" if code < 0
                       else f"exited with status {code}")
                lines = process.output().strip().splitlines() or ["(empty log)"]
                last = lines[-1].strip()
                raise RuntimeError(f"{name} {how} (its last log line: {last!r}; log: {process.log})")

    def stop(self) -> None:
        """Stop the recorder first, then every other node in start order.

        The recorder drains what it has received while every publisher still exists. One
        CI run (of five) recorded the whole run but the last episode's ``bench/episode``
        marker, with the bench stopped before the recorder; not reproduced in four runs
        under load. Stopping the recorder first closes the window in which a publisher's
        exit could race the recorder's drain.
        """
        recorders = [name for name in self.processes if name == "episode_recorder"]
        for name in [*recorders, *(name for name in self.processes if name not in recorders)]:
            self.processes[name].stop()

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
