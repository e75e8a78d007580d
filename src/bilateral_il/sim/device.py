"""The simulated Touch devices seen through the device interface (DESIGN.md §10)."""

from __future__ import annotations

import numpy as np

from bilateral_il.devices.base import DEVICES, Device
from bilateral_il.sim.world import TouchWorld


@DEVICES.register("sim-slave")
class SimSlaveDevice(Device):
    """The slave robots of a :class:`TouchWorld` (master idle), for autonomous execution.

    ``send_action`` steps the whole world one period, so call it once per period.
    """

    def __init__(self, world: TouchWorld) -> None:
        self.world = world
        self.batch_size = world.batch_size
        self.torque_limit_nm = np.asarray(world.config.torque_limit_nm, dtype=float)
        self._motor = np.zeros((world.batch_size, 2, 3))

    def get_observation(self) -> np.ndarray:
        return self.world.read_encoders()[:, 1]

    def send_action(self, tau_motor_nm: np.ndarray) -> np.ndarray:
        self._motor[:, 1] = tau_motor_nm
        # the idle master is only damped (0.05 N m s/rad, not recorded); nothing holds it against gravity
        self._motor[:, 0] = -0.05 * self.world.qvel[:, 0]
        return self.world.step(self._motor)[:, 1]
