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
from .params import bench_config, wfsc_config
from .runtime import run_node

__all__ = ["EfcController", "main"]


class EfcController(ControllerNode):
    """ROS shell over :class:`darkhole_ros.wfsc.EFC`."""

    def __init__(self) -> None:
        super().__init__("efc_controller", active=True)
        model = synthetic_model(bench_config(self))
        self.n_actuators, self.image_shape = model.n_actuators, model.dark_hole.shape
        self._efc = EFC(model, wfsc_config(self).efc)
        self._names = actuator_names(model.n_actuators)
        self._proposal = self.create_publisher(JointState, "efc/proposal", TOPICS["efc/proposal"][1])

    def increment(self, step: int, command: np.ndarray, estimate: FieldEstimate, parts: dict[str, Any],
                  stamp: Time) -> np.ndarray:
        delta = self._efc.correction(estimate, command, step)
        self._proposal.publish(joint_state(stamp, self._names, delta))
        return delta


def main(args: list[str] | None = None) -> int:
    """Console script ``efc_controller``."""
    return run_node(EfcController, args)


if __name__ == "__main__":
    raise SystemExit(main())
