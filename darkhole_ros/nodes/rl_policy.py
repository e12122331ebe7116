"""``rl_policy``: the SAC policy as a controller; commands the DM when ``active``
(default false, so that it can run beside ``efc_controller`` and be switched on).

Its observation needs the science image, the estimate, the change of the estimate and
the EFC increment of the same step (``efc/proposal``: ``efc_controller`` publishes it even
when inactive).
It reads ``bench.*`` and ``wfsc.*`` like the other nodes only to warn, at start-up, about
every setting that differs from the policy's training (a policy does not transfer to
another coronagraph, probe set or dark hole).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Time

from darkhole_ros.rl import PolicyController
from darkhole_ros.wfsc import FieldEstimate

from .controller import ControllerNode
from .params import bench_config, declare_section, declare_value, wfsc_config
from .runtime import run_node

__all__ = ["RlPolicy", "main"]


class RlPolicy(ControllerNode):
    """ROS shell over :class:`darkhole_ros.rl.PolicyController`."""

    def __init__(self) -> None:
        super().__init__("rl_policy", active=False, extra_images={"wfsc/science": ("32FC1", "64FC1")},
                         extra_records=("efc/proposal",))
        path = declare_value(self, "policy", "", "SB3 SAC zip from scripts/train.py; empty: shipped one",
                             read_only=True)
        declare_section(self, "bench")
        declare_section(self, "wfsc")
        self._controller = PolicyController.load(path or None)
        self.n_actuators = self._controller.model.action_space.shape[0]
        self.image_shape = self._controller.dark_hole.shape
        self._last_step: int | None = None
        self.get_logger().info(f"policy loaded: {path or 'shipped default'}{self._efc_note()}")
        for line in self._controller.configuration_differences(bench_config(self), wfsc_config(self)):
            self.get_logger().warning(f"not the policy's training set-up: {line}")

    def _efc_note(self) -> str:
        """What the start line adds when every increment of the policy is exactly PWP+EFC's:
        a residual policy whose actor mean is zero (the shipped one: ``data/sac_policy.md``)."""
        actor = self._controller.model.actor
        zero = not actor.use_sde and all(not p.detach().any() for p in actor.mu.parameters())
        if zero and self._controller.rl_config.formulation == "residual":
            return ("; its actor is zero, so every increment is exactly PWP+EFC's "
                    "(controller rl = PWP+EFC; see darkhole_ros/data/sac_policy.md)")
        return ""

    def increment(self, step: int, command: np.ndarray, estimate: FieldEstimate, parts: dict[str, Any],
                  stamp: Time) -> np.ndarray | None:
        if not self.active:
            self._last_step = None
            return None
        # The field-change input needs the previous step's estimate of this same episode.
        if step == 0 or self._last_step != step - 1:
            self._controller.reset()
        self._last_step = step
        return self._controller.increment(parts["wfsc/science"], estimate, parts["efc/proposal"])


def main(args: list[str] | None = None) -> int:
    """Console script ``rl_policy``."""
    return run_node(RlPolicy, args)


if __name__ == "__main__":
    raise SystemExit(main())
