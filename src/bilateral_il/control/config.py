"""Gains, cut-offs and nominal parameters of the controllers (DESIGN.md §3), in one place.

How they were chosen (docs/control.md has the sweep): the nominal inertias are the
diagonal of the simulated device's mass matrix at the mid-height drawing pose, rounded
(the off-diagonal coupling and the pose dependence are left to the DOB, as on the real
device). The cut-offs are as high as the 1 kHz loop and the encoder quantisation allow
without audible chatter (velocity noise below 0.1 rad/s RMS). Kp and Kd place the
differential (position) mode of the 4ch loop at 50 rad/s, critically damped; Kf = 1 is
the usual full force feedback of acceleration-based bilateral control.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from bilateral_il.errors import UserError


def _vec(values: tuple[float, ...] | list[float] | np.ndarray) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(3)


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the per-joint controllers; 3-tuples are per joint (j1, j2, j3)."""

    control_period_s: float = 0.001
    """Control period (1 kHz, paper Sec. II)."""
    inertia_nominal_kgm2: tuple[float, float, float] = (1.45e-3, 1.5e-3, 7.3e-4)
    """Nominal joint inertia J_n [kg m²] used by the DOB and the acceleration controllers."""
    velocity_cutoff_rad_s: float = 150.0
    """Pseudo-derivative cut-off g_v [rad/s]: ω = g_v s/(s + g_v) θ."""
    dob_cutoff_rad_s: float = 150.0
    """Disturbance-observer cut-off g_dis [rad/s] (the RFOB shares it)."""
    kp: float = 2500.0
    """Position gain Kp [1/s²] (acceleration per rad)."""
    kd: float = 100.0
    """Velocity gain Kd [1/s]."""
    kf: float = 1.0
    """Force gain Kf [-] (torque error to torque reference)."""
    gravity_coeff_nm: tuple[float, float] = (0.0731, 0.0241)
    """Nominal gravity model (a, b) [N m]: τ_g2 = a cos θ2 + b cos(θ2+θ3), τ_g3 = b cos(θ2+θ3)."""
    coulomb_nm: tuple[float, float, float] = (0.003, 0.003, 0.003)
    """Nominal Coulomb friction per joint [N m] (smoothed by tanh(ω/ω_s))."""
    viscous_nms: tuple[float, float, float] = (0.0015, 0.0015, 0.0015)
    """Nominal viscous friction per joint [N m s/rad]."""
    friction_smoothing_rad_s: float = 0.05
    """Velocity scale ω_s of the smoothed Coulomb model [rad/s]."""
    torque_limit_nm: tuple[float, float, float] = (0.5, 0.5, 0.5)
    """Motor torque limits [N m]; commands are clipped to ±limit."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(value)):
                raise UserError(f"ControllerConfig.{f.name} must be finite, got {value.tolist()}")
        positive = (
            "control_period_s", "velocity_cutoff_rad_s", "dob_cutoff_rad_s",
            "friction_smoothing_rad_s", "inertia_nominal_kgm2", "torque_limit_nm",
        )  # fmt: skip
        for name in positive:
            value = np.asarray(getattr(self, name), dtype=float)
            if not np.all(value > 0):
                raise UserError(f"ControllerConfig.{name} must be > 0, got {value.tolist()}")
        for name in ("kp", "kd", "kf", "coulomb_nm", "viscous_nms"):
            value = np.asarray(getattr(self, name), dtype=float)
            if not np.all(value >= 0):
                raise UserError(f"ControllerConfig.{name} must be >= 0, got {value.tolist()}")
        for cutoff in ("velocity_cutoff_rad_s", "dob_cutoff_rad_s"):
            if getattr(self, cutoff) * self.control_period_s >= 1.0:
                raise UserError(
                    f"ControllerConfig.{cutoff} = {getattr(self, cutoff)} rad/s is too high for a "
                    f"{self.control_period_s * 1e3:g} ms period (need g·T < 1)"
                )

    @property
    def j_n(self) -> np.ndarray:
        return _vec(self.inertia_nominal_kgm2)

    @property
    def tau_limit(self) -> np.ndarray:
        return _vec(self.torque_limit_nm)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ControllerConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise UserError(f"unknown ControllerConfig fields: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


@dataclass(frozen=True)
class ModelMismatch:
    """Scale factors applied to the nominal model to study identification errors."""

    gravity_scale: float = 1.0
    friction_scale: float = 1.0
    inertia_scale: float = 1.0

    def apply(self, config: ControllerConfig) -> ControllerConfig:
        """Return ``config`` with its nominal parameters scaled."""
        return replace(
            config,
            inertia_nominal_kgm2=tuple(self.inertia_scale * config.j_n),
            gravity_coeff_nm=tuple(self.gravity_scale * np.asarray(config.gravity_coeff_nm)),
            coulomb_nm=tuple(self.friction_scale * np.asarray(config.coulomb_nm)),
            viscous_nms=tuple(self.friction_scale * np.asarray(config.viscous_nms)),
        )
