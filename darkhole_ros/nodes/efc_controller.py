"""``efc_controller``: EFC increment for every estimate, published as ``efc/proposal``;
commands the DM when ``active`` (default true)."""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from darkhole_ros.wfsc import EFC, FieldEstimate, synthetic_model

from .contract import TOPICS, actuator_names, joint_state
from .controller import ControllerNode
from .params import bench_config, declare_section, guard_parameters, section_names, wfsc_config
from .runtime import StateSender, run_node

__all__ = ["EfcController", "main"]

# Applied at run time (the others are read-only: the model is built at start-up).
LIVE = [name for name in section_names("wfsc") if name.startswith("wfsc.efc.")]


class EfcController(ControllerNode):
    """ROS shell over :class:`darkhole_ros.wfsc.EFC`."""

    def __init__(self) -> None:
        super().__init__("efc_controller", active=True)
        declare_section(self, "bench")
        declare_section(self, "wfsc", live=LIVE)
        self._model = synthetic_model(bench_config(self))
        self.n_actuators, self.image_shape = self._model.n_actuators, self._model.dark_hole.shape
        self._efc = EFC(self._model, wfsc_config(self).efc)
        self._names = actuator_names(self._model.n_actuators)
        self._proposal = self.create_publisher(JointState, "efc/proposal", TOPICS["efc/proposal"][1])
        self._states = StateSender(self)
        guard_parameters(self, on_change=self._on_parameters)

    def _on_parameters(self, names: set[str]) -> None:
        """``wfsc.efc.*`` changed: a new EFC (same model) from the next estimate."""
        self._efc = EFC(self._model, wfsc_config(self).efc)
        self.get_logger().info(f"EFC settings from the next estimate: {self._efc.config}")

    def increment(self, step: int, command: np.ndarray, estimate: FieldEstimate, parts: dict[str, Any],
                  stamp: Time) -> np.ndarray:
        return self._efc.increment(estimate, command, step)

    def after_command(self, stamp: Time, increment: np.ndarray | None) -> None:
        """``efc/proposal`` (active or not), after the correction: rl_policy reads it when EFC is
        inactive, and then no correction goes first."""
        if increment is not None:
            self._states.publish(self._proposal, joint_state(stamp, self._names, increment))


def main(args: list[str] | None = None) -> int:
    """Console script ``efc_controller``."""
    return run_node(EfcController, args)


if __name__ == "__main__":
    raise SystemExit(main())
