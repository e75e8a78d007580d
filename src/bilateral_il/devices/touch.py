"""A real 3D Systems Touch, B = 1, through a small backend object (e.g. pyopenhaptics).

NOT RUN ON HARDWARE: the build machines have no Touch. The joint mapping follows what
Touch users report for OpenHaptics' HDAPI joint readings: our θ1 = −q1 (the base turns
the other way), θ2 = q2, and θ3 = q3 − q2 (HDAPI reports the elbow's absolute angle
through the parallelogram). Angles map as θ = A q, so torques map as τ_hd = Aᵀ τ.

A backend is any object with ``joint_angles() -> sequence of 3 floats`` [rad] and
``set_joint_torques(mnm: sequence of 3 floats)`` [mN m]; write one for your binding
(``pyopenhaptics``, a ROS driver, …) and pass it in. The 1 kHz timing must come from the
haptic scheduler thread of the SDK; a loop driven from Python records its jitter.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from bilateral_il.devices.base import DEVICES, Device
from bilateral_il.errors import UserError

#: θ = A q (our joints from the HDAPI joints).
JOINT_MAP = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 1.0]])


class TouchBackend(Protocol):
    def joint_angles(self) -> list[float]: ...

    def set_joint_torques(self, mnm: list[float]) -> None: ...


@DEVICES.register("touch")
class TouchDevice(Device):
    """One Touch device driven through ``backend``."""

    def __init__(self, backend: TouchBackend | None = None, torque_limit_nm: float = 0.35) -> None:
        self.backend = backend
        self.batch_size = 1
        self.torque_limit_nm = np.full(3, torque_limit_nm)

    def connect(self) -> None:
        if self.backend is None:
            raise UserError(
                "the touch device needs a backend object for your OpenHaptics binding; "
                "see bilateral_il/devices/touch.py"
            )

    def get_observation(self) -> np.ndarray:
        self.connect()
        q = np.asarray(self.backend.joint_angles(), dtype=float)[:3]
        return (JOINT_MAP @ q)[None, :]

    def send_action(self, tau_motor_nm: np.ndarray) -> np.ndarray:
        self.connect()
        applied = self.clip(tau_motor_nm)
        self.backend.set_joint_torques((JOINT_MAP.T @ applied[0] * 1000.0).tolist())
        return applied
