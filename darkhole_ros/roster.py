"""The roster of nodes: every node of the package, in one table.

``setup.py``'s console scripts, the launch file, ``run_loop``'s processes and their
arguments (:mod:`darkhole_ros.experiments.ros_run`), the orchestrator's ready checks
(:class:`darkhole_ros.experiments.ros_client.LoopClient`) and the contract's publisher column
(:data:`darkhole_ros.nodes.contract.TOPICS`) are all read from it. A new controller is its
node module and one :class:`NodeEntry` here (and, in process, one row of
:data:`darkhole_ros.experiments.evaluation.CONTROLLERS`, which holds every choice of
:data:`CONTROLLERS`); a lab's DM + camera driver is its node modules, their entries (role
``bench``) and a line of :data:`BENCHES`.

Only the standard library is imported: ``setup.py`` reads this file before anything is
installed.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["BENCHES", "CONTROLLERS", "NODES", "ORCHESTRATOR", "NodeEntry", "entry", "loop_nodes",
           "module_of", "publishers_of"]

ORCHESTRATOR = "run_loop"  # the node name of run_loop's client, which publishes bench/reset


class NodeEntry(NamedTuple):
    """One node of the package.

    Attributes
    ----------
    name : str
        Node name and console script.
    role : str
        ``bench`` (a DM and/or camera driver), ``estimator``, ``controller``, ``recorder`` (these
        four make a loop) or ``monitor`` (optional, started on request).
    ready : str
        A topic the node subscribes to once it is up (the orchestrator checks the graph for it).
    publishes : tuple of str
        The contract topics it publishes.
    parameters : tuple of str
        What ``run_loop`` gives it, in order: ``files`` (the parameter files), ``steps``
        (``wfsc.steps``), ``active`` (from :attr:`serves`), ``policy``, ``calibration`` (the
        iEFC calibration file), ``output`` (the recorder's folder and the files it copies).
    serves : dict
        Controllers only: ``{--controller choice: whether it commands the DM}``; the node runs
        for every choice it names.
    module : str
        The module with the node's ``main`` (default :func:`module_of` ``name``; a lab's driver
        names its own).
    """

    name: str
    role: str
    ready: str
    publishes: tuple[str, ...] = ()
    parameters: tuple[str, ...] = ("files",)
    serves: dict[str, bool] = {}
    module: str = ""

    @property
    def target(self) -> str:
        """The module that runs the node (``python -m``, console script ``<target>:main``)."""
        return self.module or module_of(self.name)


_ESTIMATES = ("wfsc/science", "wfsc/step", "wfsc/probes", "wfsc/estimate", "wfsc/valid", "wfsc/conditioning")
NODES: tuple[NodeEntry, ...] = (
    NodeEntry("bench_sim", "bench", "bench/reset",
              ("bench/episode", "dm/saturation", "dm/surface", "camera/image")),
    NodeEntry("dm_sim", "bench", "bench/reset", ("bench/episode", "dm/saturation", "dm/surface")),
    NodeEntry("camera_sim", "bench", "dm/surface", ("camera/image",)),
    NodeEntry("pwp_estimator", "estimator", "camera/image", ("dm/probe", *_ESTIMATES), ("files", "steps")),
    NodeEntry("efc_controller", "controller", "wfsc/step", ("dm/correction", "efc/proposal"),
              ("files", "active"), {"efc": True, "rl": False}),
    NodeEntry("rl_policy", "controller", "efc/proposal", ("dm/correction",), ("files", "active", "policy"),
              {"rl": True}),
    NodeEntry("iefc_controller", "controller", "wfsc/probes", ("dm/correction",),
              ("files", "active", "calibration"), {"iefc": True}),
    NodeEntry("episode_recorder", "recorder", "dm/probe", (), ("output",)),
    NodeEntry("dashboard", "monitor", "wfsc/step", (), ("files", "steps")),
)

# --bench choice -> the nodes that together are the DM + camera driver
BENCHES: dict[str, tuple[str, ...]] = {"sim": ("bench_sim",), "split": ("dm_sim", "camera_sim")}
CONTROLLERS: tuple[str, ...] = tuple(sorted({choice for node in NODES for choice in node.serves}))


def entry(name: str) -> NodeEntry:
    """The roster entry of node ``name``.

    Raises
    ------
    ValueError
        If no entry has that name.
    """
    for node in NODES:
        if node.name == name:
            return node
    raise ValueError(f"{name}: not a node of the roster (one of {[node.name for node in NODES]})")


def module_of(name: str) -> str:
    """The module that runs node ``name``: its entry's :attr:`NodeEntry.target`, and
    ``darkhole_ros.nodes.<name>`` for a name the roster does not list."""
    for node in NODES:
        if node.name == name and node.module:
            return node.module
    return f"darkhole_ros.nodes.{name}"


def publishers_of(topic: str) -> tuple[str, ...]:
    """The nodes (and :data:`ORCHESTRATOR`, for ``bench/reset``) that publish ``topic``."""
    return tuple(node.name for node in NODES if topic in node.publishes) + \
        ((ORCHESTRATOR,) if topic == "bench/reset" else ())


def loop_nodes(controller: str, bench: str = "sim") -> tuple[NodeEntry, ...]:
    """The nodes of a closed loop, in start order: the bench's, the estimator, the controllers
    that serve ``controller``, the recorder."""
    return (*(entry(name) for name in BENCHES[bench]),
            *(node for node in NODES if node.role == "estimator"),
            *(node for node in NODES if controller in node.serves),
            *(node for node in NODES if node.role == "recorder"))
