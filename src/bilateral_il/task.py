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


#: Surfaces a pen can press on, and the contact of each (``SimConfig`` fields over the
#: user's; MuJoCo's soft contact: ``solref`` time constant and damping ratio, ``solimp``
#: width [m] over which the impedance rises). "board" is the paper on the desk as
#: touch_pair.xml has it; the pen presses into "foam" about 2 mm and into "sponge" about
#: 5 mm more than into the board at 1 N (docs/tasks.md, "wipe", measured there).
SURFACES: dict[str, dict] = {
    "board": {},
    "foam": {"contact_solref": (0.05, 1.0), "contact_solimp": (0.5, 0.95, 0.003)},
    "sponge": {"contact_solref": (0.08, 1.0), "contact_solimp": (0.5, 0.95, 0.006)},
}


@dataclass(frozen=True)
class HeightSchedule:
    """Paper height over time: ``heights_mm[i]`` holds from ``times_s[i]`` on (times_s[0] = 0).

    Written on the command line as ``45`` (constant) or ``45,31@6`` (45 mm, then 31 mm from
    t = 6 s; more changes as ``45,31@6,55@9``). A surface other than the paper on the desk
    follows a slash: ``45/sponge`` (:data:`SURFACES`: what the pen presses on, the same for
    the whole episode; docs/tasks.md, "wipe").
    """

    heights_mm: tuple[float, ...]
    times_s: tuple[float, ...] = (0.0,)
    surface: str | None = None
    """The surface under the pen (a key of :data:`SURFACES`); None: the paper on the desk."""

    def __post_init__(self) -> None:
        if len(self.heights_mm) != len(self.times_s) or not self.heights_mm:
            raise UserError("a height schedule needs one start time per height")
        if (
            not all(np.isfinite(self.times_s))
            or self.times_s[0] != 0.0
            or any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False))
        ):
            raise UserError(
                f"height change times must be finite, start at 0 and increase, got {self.times_s}"
            )
        for h in self.heights_mm:
            check_height_mm(h)
        if self.surface is not None and self.surface not in SURFACES:
            raise UserError(f"unknown surface {self.surface!r}; choose one of {', '.join(SURFACES)}")

    @classmethod
    def constant(cls, height_mm: float, surface: str | None = None) -> HeightSchedule:
        return cls((float(height_mm),), (0.0,), surface)

    @classmethod
    def parse(cls, text: str) -> HeightSchedule:
        """Parse ``"45"``, ``"45,31@6"`` or ``"45/sponge"``; a bad string raises a one-line UserError."""
        heights, times = [], []
        text, slash, surface = str(text).partition("/")
        surface = surface.strip() if slash else None
        try:
            for i, part in enumerate(str(text).split(",")):
                h, _, t = part.strip().partition("@")
                heights.append(float(h))
                times.append(float(t) if t else 0.0 if i == 0 else float("nan"))
        except ValueError:
            raise UserError(
                f"cannot read height schedule {text!r}; write e.g. 45 or 45,31@6 (mm, then mm@s)"
            ) from None
        if any(np.isnan(times)):
            raise UserError(f"height schedule {text!r}: every change after the first needs @time_s")
        return cls(tuple(heights), tuple(times), surface)

    def height_m_at(self, t_s: float) -> float:
        i = int(np.searchsorted(np.asarray(self.times_s), t_s, side="right")) - 1
        return self.heights_mm[i] / 1000.0

    @property
    def initial_mm(self) -> float:
        return self.heights_mm[0]

    def label(self) -> str:
        parts = [f"{self.heights_mm[0]:g}"]
        parts += [f"{h:g}@{t:g}" for h, t in zip(self.heights_mm[1:], self.times_s[1:], strict=False)]
        return ",".join(parts) + (f"/{self.surface}" if self.surface else "")
