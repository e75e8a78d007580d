"""Disturbance observer, reaction force observer and the nominal robot model (numpy only).

Sign convention (DESIGN.md §2): with ``J θ̈ = τ_motor − τ_dis``, the DOB estimates
``τ_dis`` (load, gravity, friction, inertia error) and the RFOB returns
``τ_res = τ̂_dis − τ_g(θ) − τ_f(ω)``: the torque the robot exerts on what it touches.
The per-period updates work in preallocated buffers (no allocation in the 1 kHz path).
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

    def gravity(self, theta: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Torque ``(B, 3)`` that holds the arm against gravity at ``theta``.

        ``τ_g1 = 0``, ``τ_g2 = a cos θ2 + b cos(θ2+θ3)``, ``τ_g3 = b cos(θ2+θ3)``.
        """
        if out is None:
            out = np.zeros_like(theta)
        else:
            out[:, 0] = 0.0
        c23 = out[:, 2]
        np.add(theta[:, 1], theta[:, 2], out=c23)
        np.cos(c23, out=c23)
        c23 *= self.b
        g2 = out[:, 1]
        np.cos(theta[:, 1], out=g2)
        g2 *= self.a
        g2 += c23
        return out

    def friction(self, omega: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Friction torque ``(B, 3)`` opposing motion at ``omega`` (smoothed Coulomb + viscous)."""
        if out is None:
            return self.coulomb * np.tanh(omega / self.omega_s) + self.viscous * omega
        np.divide(omega, self.omega_s, out=out)
        np.tanh(out, out=out)
        out *= self.coulomb
        out += self.viscous * omega
        return out


class DisturbanceObserver:
    """DOB: ``τ̂_dis = g/(s+g)·(τ_motor + J_n g ω) − J_n g ω`` (Ohnishi et al. 1996).

    Equivalent to low-pass filtering ``τ_motor − J_n θ̈`` without differentiating twice.
    """

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        self.j_n_g = config.j_n * config.dob_cutoff_rad_s  # (3,)
        self._lpf = LowPass(config.dob_cutoff_rad_s, config.control_period_s, (batch_size, 3))
        self.tau_dis = np.zeros((batch_size, 3))
        self._jgw = np.zeros((batch_size, 3))
        self._u = np.zeros((batch_size, 3))

    @property
    def lpf(self) -> LowPass:
        """The low-pass filter of ``τ_motor + J_n g ω`` (its state ``y`` and coefficients)."""
        return self._lpf

    def reset(self, tau_dis: np.ndarray | float = 0.0, omega: np.ndarray | float = 0.0) -> None:
        self._lpf.reset(np.asarray(tau_dis) + self.j_n_g * np.asarray(omega))
        self.tau_dis[...] = tau_dis

    def update(self, tau_motor_prev: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """One period: ``tau_motor_prev`` is the torque applied over the last period."""
        jgw = np.multiply(omega, self.j_n_g, out=self._jgw)
        self._lpf.update(np.add(tau_motor_prev, jgw, out=self._u))
        np.subtract(self._lpf.y, jgw, out=self.tau_dis)
        return self.tau_dis


class ReactionForceObserver:
    """RFOB: ``τ_res = τ̂_dis − τ_g(θ) − τ_f(ω)`` (Murakami et al. 1993), DOB's cut-off."""

    def __init__(self, config: ControllerConfig, batch_size: int, out: np.ndarray | None = None) -> None:
        self.model = NominalModel(config)
        self.tau_res = np.zeros((batch_size, 3)) if out is None else out
        self._g = np.zeros((batch_size, 3))
        self._f = np.zeros((batch_size, 3))

    def update(self, tau_dis: np.ndarray, theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
        np.subtract(tau_dis, self.model.gravity(theta, self._g), out=self.tau_res)
        self.tau_res -= self.model.friction(omega, self._f)
        return self.tau_res
