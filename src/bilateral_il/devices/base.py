"""The device interface (DESIGN.md §10): what the controllers drive, sim or hardware.

A device, every control period, gives the measured joint angles ``(B, 3)`` and takes
motor torques ``(B, 3)``, clipped to its limits, reporting what it really applied.
The observers, controllers and policies never know which device they drive.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from bilateral_il.registry import Registry

DEVICES: Registry[type[Device]] = Registry("device")


class Device(ABC):
    """One or more 3-DOF robots stepped at the control period."""

    batch_size: int
    torque_limit_nm: np.ndarray  # (3,)

    def connect(self) -> None:  # noqa: B027 (optional hook)
        """Open the connection (hardware); a no-op for simulated devices."""

    def disconnect(self) -> None:  # noqa: B027
        """Release the device, motors off."""

    @abstractmethod
    def get_observation(self) -> np.ndarray:
        """Measured joint angles ``(B, 3)`` [rad] (encoders; no velocity or torque)."""

    @abstractmethod
    def send_action(self, tau_motor_nm: np.ndarray) -> np.ndarray:
        """Apply motor torques ``(B, 3)`` for one period; return what was really applied."""

    def clip(self, tau_motor_nm: np.ndarray) -> np.ndarray:
        return np.clip(tau_motor_nm, -self.torque_limit_nm, self.torque_limit_nm)


@DEVICES.register("mock")
class MockDevice(Device):
    """A rigid unit-free double integrator per joint, for tests: ``J θ̈ = τ − τ_ext``.

    ``external_torque_nm`` ``(B, 3)`` plays the role of the environment (the tests set it).
    """

    def __init__(
        self, batch_size: int = 1, inertia_kgm2: np.ndarray | float = 1e-3,
        torque_limit_nm: float = 0.5, period_s: float = 0.001,
    ) -> None:  # fmt: skip
        self.batch_size = batch_size
        self.inertia = np.broadcast_to(np.asarray(inertia_kgm2, dtype=float), (3,))
        self.torque_limit_nm = np.full(3, torque_limit_nm)
        self.dt = period_s
        self.theta = np.zeros((batch_size, 3))
        self.omega = np.zeros((batch_size, 3))
        self.external_torque_nm = np.zeros((batch_size, 3))

    def get_observation(self) -> np.ndarray:
        return self.theta.copy()

    def send_action(self, tau_motor_nm: np.ndarray) -> np.ndarray:
        applied = self.clip(tau_motor_nm)
        acc = (applied - self.external_torque_nm) / self.inertia
        self.omega += acc * self.dt  # semi-implicit Euler
        self.theta += self.omega * self.dt
        return applied
