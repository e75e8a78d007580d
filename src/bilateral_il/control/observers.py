"""Disturbance observer, reaction force observer and the nominal robot model (numpy only).

Sign convention (DESIGN.md §2): with ``J θ̈ = τ_motor − τ_dis``, the DOB estimates
``τ_dis`` (load, gravity, friction, inertia error) and the RFOB returns
``τ_res = τ̂_dis − τ_g(θ) − τ_f(ω)``: the torque the robot exerts on what it touches.
"""

from __future__ import annotations

import numpy as np

from bilateral_il.control.config import ControllerConfig
from bilateral_il.control.filters import LowPass


class NominalModel:
    """Identified gravity and friction models with nominal parameters."""

    def __init__(self, config: ControllerConfig) -> None:
        self.a, self.b = (float(v) for v in config.gravity_coeff_nm)
        self.coulomb = np.asarray(config.coulomb_nm, dtype=float)
        self.viscous = np.asarray(config.viscous_nms, dtype=float)
        self.omega_s = config.friction_smoothing_rad_s

    def gravity(self, theta: np.ndarray) -> np.ndarray:
        """Torque ``(B, 3)`` that holds the arm against gravity at ``theta``."""
        c23 = self.b * np.cos(theta[:, 1] + theta[:, 2])
        out = np.zeros_like(theta)
        out[:, 1] = self.a * np.cos(theta[:, 1]) + c23
        out[:, 2] = c23
        return out

    def friction(self, omega: np.ndarray) -> np.ndarray:
        """Friction torque ``(B, 3)`` opposing motion at ``omega`` (smoothed Coulomb + viscous)."""
        return self.coulomb * np.tanh(omega / self.omega_s) + self.viscous * omega


class DisturbanceObserver:
    """DOB: ``τ̂_dis = g/(s+g)·(τ_motor + J_n g ω) − J_n g ω`` (Ohnishi et al. 1996).

    Equivalent to low-pass filtering ``τ_motor − J_n θ̈`` without differentiating twice.
    """

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        self.j_n_g = config.j_n * config.dob_cutoff_rad_s  # (3,)
        self._lpf = LowPass(config.dob_cutoff_rad_s, config.control_period_s, (batch_size, 3))
        self.tau_dis = np.zeros((batch_size, 3))

    def reset(self, tau_dis: np.ndarray | float = 0.0, omega: np.ndarray | float = 0.0) -> None:
        self._lpf.reset(np.asarray(tau_dis) + self.j_n_g * np.asarray(omega))
        self.tau_dis[...] = tau_dis

    def update(self, tau_motor_prev: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """One period: ``tau_motor_prev`` is the torque applied over the last period."""
        jgw = self.j_n_g * omega
        self._lpf.update(tau_motor_prev + jgw)
        np.subtract(self._lpf.y, jgw, out=self.tau_dis)
        return self.tau_dis


class ReactionForceObserver:
    """RFOB: ``τ_res = τ̂_dis − τ_g(θ) − τ_f(ω)`` (Murakami et al. 1993), DOB's cut-off."""

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        self.model = NominalModel(config)
        self.tau_res = np.zeros((batch_size, 3))

    def update(self, tau_dis: np.ndarray, theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
        np.subtract(tau_dis, self.model.gravity(theta), out=self.tau_res)
        self.tau_res -= self.model.friction(omega)
        return self.tau_res
