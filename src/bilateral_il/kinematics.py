"""Forward kinematics and Jacobian of the Touch-like 3-DOF device (numpy, batch-first).

The geometry matches ``sim/touch_pair.xml``: yaw joint 1 about +z, shoulder (joint 2) at
``shoulder_height_m`` above the desk, pitch joints 2 and 3 about −y (positive raises),
upper arm and forearm of ``link_m`` each, the tip at the forearm's end. Angles are
``(B, 3)``; positions are in the device's desk frame.

    ρ = l1 cos θ2 + l2 cos(θ2 + θ3)
    p = (ρ cos θ1, ρ sin θ1, h + l1 sin θ2 + l2 sin(θ2 + θ3))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TouchGeometry:
    """Link lengths and shoulder height of the simulated Touch (metres)."""

    link1_m: float = 0.133
    link2_m: float = 0.133
    shoulder_height_m: float = 0.12


GEOMETRY = TouchGeometry()


def forward(theta: np.ndarray, geom: TouchGeometry = GEOMETRY) -> np.ndarray:
    """Tip position ``(B, 3)`` for joint angles ``theta`` ``(B, 3)``."""
    t1, t2, t3 = theta[..., 0], theta[..., 1], theta[..., 2]
    t23 = t2 + t3
    rho = geom.link1_m * np.cos(t2) + geom.link2_m * np.cos(t23)
    z = geom.shoulder_height_m + geom.link1_m * np.sin(t2) + geom.link2_m * np.sin(t23)
    return np.stack([rho * np.cos(t1), rho * np.sin(t1), z], axis=-1)


def jacobian(theta: np.ndarray, geom: TouchGeometry = GEOMETRY, out: np.ndarray | None = None) -> np.ndarray:
    """Positional Jacobian ``∂p/∂θ`` of the tip, ``(B, 3, 3)`` (rows x, y, z).

    ``out`` (``(B, 3, 3)``) receives the result without allocating the matrix.
    """
    t1, t2, t3 = theta[..., 0], theta[..., 1], theta[..., 2]
    t23 = t2 + t3
    l1, l2 = geom.link1_m, geom.link2_m
    l1c2 = l1 * np.cos(t2)
    l2c23 = l2 * np.cos(t23)
    drho3 = -l2 * np.sin(t23)
    drho2 = -l1 * np.sin(t2) + drho3
    rho = l1c2 + l2c23
    c1, s1 = np.cos(t1), np.sin(t1)
    jac = np.empty(theta.shape[:-1] + (3, 3)) if out is None else out
    np.multiply(-rho, s1, out=jac[..., 0, 0])
    np.multiply(drho2, c1, out=jac[..., 0, 1])
    np.multiply(drho3, c1, out=jac[..., 0, 2])
    np.multiply(rho, c1, out=jac[..., 1, 0])
    np.multiply(drho2, s1, out=jac[..., 1, 1])
    np.multiply(drho3, s1, out=jac[..., 1, 2])
    jac[..., 2, 0] = 0.0
    jac[..., 2, 1] = rho
    jac[..., 2, 2] = l2c23
    return jac


def inverse(position: np.ndarray, geom: TouchGeometry = GEOMETRY) -> np.ndarray:
    """Joint angles ``(B, 3)`` putting the tip at ``position`` ``(B, 3)`` (elbow-up branch).

    Raises ValueError for a point out of reach.
    """
    position = np.asarray(position, dtype=float)
    x, y, z = position[..., 0], position[..., 1], position[..., 2]
    l1, l2 = geom.link1_m, geom.link2_m
    rho = np.hypot(x, y)
    dz = z - geom.shoulder_height_m
    c3 = (rho**2 + dz**2 - l1**2 - l2**2) / (2 * l1 * l2)
    if np.any(np.abs(c3) > 1):
        raise ValueError("target out of the device's reach")
    t3 = -np.arccos(c3)  # elbow up: forearm bends down
    t2 = np.arctan2(dz, rho) - np.arctan2(l2 * np.sin(t3), l1 + l2 * np.cos(t3))
    t1 = np.arctan2(y, x)
    return np.stack([t1, t2, t3], axis=-1)
