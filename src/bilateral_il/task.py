"""The drawing task of the paper's Sec. IV-A: arcs through two marked points A and B.

Coordinates are the slave's desk frame: origin on the desk directly below the base's
yaw axis, x forward, z up (metres). A and B lie on a circle of radius ``arc_radius_m``
around the yaw axis, so a stroke from A to B is mostly a swing of joint 1, as in the
paper's figure of the angle responses (θ1 periodic like a sine, θ2 and θ3 nearly constant).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from bilateral_il.errors import UserError

#: Heights the paper trains on and tests at (mm above the desk).
TRAIN_HEIGHTS_MM = (70.0, 45.0, 19.0)
TEST_HEIGHTS_MM = (70.0, 55.0, 45.0, 31.0, 19.0)
#: Range of paper heights the simulated world accepts (mm).
MIN_HEIGHT_MM = 10.0
MAX_HEIGHT_MM = 80.0


@dataclass(frozen=True)
class DrawingTask:
    """Where A and B are and what counts as a successful drawing (DESIGN.md §9)."""

    arc_radius_m: float = 0.16
    """Horizontal distance of A and B from the yaw axis."""
    yaw_a_rad: float = 0.30
    """Yaw angle of A (positive = toward +y)."""
    yaw_b_rad: float = -0.30
    """Yaw angle of B."""
    pass_tolerance_m: float = 0.005
    """A stroke passes through a point if the pen tip, in contact, comes this close (xy)."""
    contact_force_min_n: float = 0.05
    """Normal force above which the pen counts as touching the paper."""
    min_strokes: int = 3
    """Successful runs pass A and B alternately at least this many times each."""

    def __post_init__(self) -> None:
        if not self.arc_radius_m > 0:
            raise UserError(f"DrawingTask.arc_radius_m must be > 0, got {self.arc_radius_m}")
        if not self.pass_tolerance_m > 0:
            raise UserError(f"DrawingTask.pass_tolerance_m must be > 0, got {self.pass_tolerance_m}")

    @property
    def point_a_m(self) -> np.ndarray:
        """A as (x, y) in metres."""
        return self.arc_radius_m * np.array([np.cos(self.yaw_a_rad), np.sin(self.yaw_a_rad)])

    @property
    def point_b_m(self) -> np.ndarray:
        """B as (x, y) in metres."""
        return self.arc_radius_m * np.array([np.cos(self.yaw_b_rad), np.sin(self.yaw_b_rad)])

    def to_dict(self) -> dict:
        return asdict(self)


def check_height_mm(height_mm: float) -> float:
    """Return ``height_mm`` if the world accepts it, else raise a one-line UserError."""
    if not (np.isfinite(height_mm) and MIN_HEIGHT_MM <= height_mm <= MAX_HEIGHT_MM):
        raise UserError(
            f"paper height {height_mm} mm is out of range; use {MIN_HEIGHT_MM:g}-{MAX_HEIGHT_MM:g} mm"
        )
    return float(height_mm)
