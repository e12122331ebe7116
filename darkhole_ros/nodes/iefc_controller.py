"""``iefc_controller``: implicit EFC (no optical model) from the probe images of every step;
commands the DM when ``active`` (default true).

It reads the four probe images ``pwp_estimator`` publishes (``wfsc/probes``) and the step
record, and sends the increment of :class:`darkhole_ros.wfsc.iefc.ImplicitEFC` for the
calibration file ``calibration`` (an :class:`~darkhole_ros.wfsc.iefc.IefcCalibration`
``.npz``: ``run_loop --controller iefc`` measures one over ROS, or reuses a file). The
model's ``bench.*`` and ``wfsc.pwp`` serve only to check that the calibration was measured
with the loop's probes and dark hole; the node refuses to start otherwise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Time

from darkhole_ros.wfsc import FieldEstimate, PairwiseProbing, synthetic_model
from darkhole_ros.wfsc.iefc import IefcCalibration, ImplicitEFC, image_differences

from .controller import ControllerNode
from .params import bench_config, declare_section, declare_value, guard_parameters, wfsc_config
from .runtime import run_node

__all__ = ["IefcController", "main"]

# Applied at run time (the others are read-only: the calibration is checked against them at start-up).
LIVE = ("wfsc.iefc.schedule", "wfsc.iefc.gain")


class IefcController(ControllerNode):
    """ROS shell over :class:`darkhole_ros.wfsc.iefc.ImplicitEFC` (see module docstring)."""

    def __init__(self) -> None:
        super().__init__("iefc_controller", active=True, extra_images={"wfsc/probes": ("64FC4",)})
        path = declare_value(self, "calibration", "", "iEFC calibration .npz (IefcCalibration.save; "
                             "run_loop --controller iefc measures one)", read_only=True)
        declare_section(self, "bench")
        declare_section(self, "wfsc", live=LIVE)
        model = synthetic_model(bench_config(self))
        self.n_actuators, self.image_shape = model.n_actuators, model.dark_hole.shape
        self._dark_hole = model.dark_hole
        if not path:
            raise ValueError("calibration: no iEFC calibration file given (-p calibration:=<file.npz>; "
                             "run_loop --controller iefc measures one)")
        self._calibration = IefcCalibration.load(path)
        probes = PairwiseProbing(model, wfsc_config(self).pwp).probe_commands
        self._calibration.check_bench(probes, int(model.dark_hole.sum()), path)
        self._iefc = ImplicitEFC(self._calibration, wfsc_config(self).iefc.efc())
        self.get_logger().info(f"iEFC calibration {path}: {self._calibration.modes.shape[0]} modes, "
                               f"{self._calibration.exposures} exposures")
        guard_parameters(self, on_change=self._on_parameters)

    def _on_parameters(self, names: set[str]) -> None:
        """``wfsc.iefc.schedule`` or ``gain`` changed: a new controller (same calibration) next step."""
        self._iefc = ImplicitEFC(self._calibration, wfsc_config(self).iefc.efc())
        self.get_logger().info(f"iEFC settings from the next step: {self._iefc.config}")

    def increment(self, step: int, command: np.ndarray, estimate: FieldEstimate, parts: dict[str, Any],
                  stamp: Time) -> np.ndarray:
        return self._iefc.increment(image_differences(parts["wfsc/probes"], self._dark_hole), step)


def main(args: list[str] | None = None) -> int:
    """Console script ``iefc_controller``."""
    return run_node(IefcController, args)


if __name__ == "__main__":
    raise SystemExit(main())
