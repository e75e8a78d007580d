"""Position, force and 4-channel bilateral control laws (DESIGN.md §3, paper Sec. II).

All controllers are acceleration based with DOB compensation (the paper's controller
figure): the law gives a torque reference ``τ_ref = J_n · θ̈_ref``, and the motor torque
is ``τ_ref + τ̂_dis``, clipped to the actuator limit. Arrays are ``(B, 3)``.

4ch law (Sakaino/Tsuji form), per joint:

    τ_ref_m = J_n/2 · [Kp(θ_s − θ_m) + Kd(ω_s − ω_m)] − Kf/2 · (τ_m + τ_s)
    τ_ref_s = J_n/2 · [Kp(θ_m − θ_s) + Kd(ω_m − ω_s)] − Kf/2 · (τ_m + τ_s)

so the differential mode obeys ë + Kd ė + Kp e = 0 (goal θ_m − θ_s = 0, eq. 1) and the
common mode drives τ_m + τ_s to 0 (eq. 2). The autonomous slave uses the same slave law
with the master replaced by the command (θ_cmd, ω_cmd, τ_cmd) (eqs. 3–5, 12–14).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bilateral_il.control.config import ControllerConfig
from bilateral_il.control.filters import PseudoDerivative
from bilateral_il.control.observers import DisturbanceObserver, ReactionForceObserver


@dataclass
class RobotEstimate:
    """What one robot knows after reading its encoders: all ``(B, 3)`` views (do not keep)."""

    theta: np.ndarray
    omega: np.ndarray
    tau_dis: np.ndarray
    tau_res: np.ndarray


class JointEstimator:
    """Encoder angles → ω (pseudo-derivative), τ̂_dis (DOB), τ_res (RFOB) for B robots."""

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        self.config = config
        self.batch_size = batch_size
        dt = config.control_period_s
        self.velocity = PseudoDerivative(config.velocity_cutoff_rad_s, dt, (batch_size, 3))
        self.dob = DisturbanceObserver(config, batch_size)
        self.rfob = ReactionForceObserver(config, batch_size)
        self.theta = np.zeros((batch_size, 3))

    def reset(self, theta: np.ndarray) -> None:
        """Start at rest at ``theta``, the DOB primed with the nominal gravity torque."""
        self.theta[...] = theta
        self.velocity.reset(theta)
        self.dob.reset(self.rfob.model.gravity(self.theta))

    def update(self, theta: np.ndarray, tau_motor_prev: np.ndarray) -> RobotEstimate:
        self.theta[...] = theta
        omega = self.velocity.update(self.theta)
        tau_dis = self.dob.update(tau_motor_prev, omega)
        tau_res = self.rfob.update(tau_dis, self.theta, omega)
        return RobotEstimate(self.theta, omega, tau_dis, tau_res)


class _Law:
    """Shared pieces: half-gains per joint and the clipped motor torque."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.half_jkp = 0.5 * config.j_n * config.kp
        self.half_jkd = 0.5 * config.j_n * config.kd
        self.half_kf = 0.5 * config.kf
        self.limit = config.tau_limit

    def motor(self, tau_ref: np.ndarray, tau_dis: np.ndarray) -> np.ndarray:
        return np.clip(tau_ref + tau_dis, -self.limit, self.limit)


@dataclass
class BilateralStep:
    """One 4ch control period: the robots' estimates, references and motor torques."""

    theta_m: np.ndarray
    omega_m: np.ndarray
    tau_res_m: np.ndarray
    tau_dis_m: np.ndarray
    theta_s: np.ndarray
    omega_s: np.ndarray
    tau_res_s: np.ndarray
    tau_dis_s: np.ndarray
    tau_ref_m: np.ndarray
    tau_ref_s: np.ndarray
    tau_motor_m: np.ndarray
    tau_motor_s: np.ndarray


class FourChannelBilateral(_Law):
    """4ch bilateral controller for B master/slave pairs (one estimator of 2B robots)."""

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        super().__init__(config)
        self.batch_size = batch_size
        self.estimator = JointEstimator(config, 2 * batch_size)
        self._theta = np.zeros((2 * batch_size, 3))
        self._tau_prev = np.zeros((2 * batch_size, 3))

    def reset(self, theta_m: np.ndarray, theta_s: np.ndarray) -> None:
        b = self.batch_size
        self._theta[:b], self._theta[b:] = theta_m, theta_s
        self.estimator.reset(self._theta)
        self._tau_prev[...] = self.estimator.dob.tau_dis

    def step(
        self, theta_m: np.ndarray, theta_s: np.ndarray, tau_applied_m: np.ndarray,
        tau_applied_s: np.ndarray,
    ) -> BilateralStep:  # fmt: skip
        """One period from measured angles and the torques the motors really applied last."""
        b = self.batch_size
        self._theta[:b], self._theta[b:] = theta_m, theta_s
        self._tau_prev[:b], self._tau_prev[b:] = tau_applied_m, tau_applied_s
        est = self.estimator.update(self._theta, self._tau_prev)
        th, om, tr, td = est.theta, est.omega, est.tau_res, est.tau_dis
        d_theta = th[b:] - th[:b]  # θ_s − θ_m
        d_omega = om[b:] - om[:b]
        pos = self.half_jkp * d_theta + self.half_jkd * d_omega  # (B, 3)
        force = self.half_kf * (tr[:b] + tr[b:])
        tau_ref_m = pos - force
        tau_ref_s = -pos - force
        return BilateralStep(
            theta_m=th[:b].copy(), omega_m=om[:b].copy(), tau_res_m=tr[:b].copy(),
            tau_dis_m=td[:b].copy(), theta_s=th[b:].copy(), omega_s=om[b:].copy(),
            tau_res_s=tr[b:].copy(), tau_dis_s=td[b:].copy(), tau_ref_m=tau_ref_m,
            tau_ref_s=tau_ref_s, tau_motor_m=self.motor(tau_ref_m, td[:b]),
            tau_motor_s=self.motor(tau_ref_s, td[b:]),
        )  # fmt: skip


@dataclass
class SlaveStep:
    """One autonomous control period of the slave."""

    theta: np.ndarray
    omega: np.ndarray
    tau_res: np.ndarray
    tau_dis: np.ndarray
    tau_ref: np.ndarray
    tau_motor: np.ndarray


class CommandFollower(_Law):
    """The slave half of the 4ch law following a command ``(B, 9)`` (paper eqs. 3–5, 12–14).

    ``τ_ref = J_n/2·[Kp(θ_cmd − θ) + Kd(ω_cmd − ω)] − Kf/2·(τ_cmd + τ_res)``.
    """

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        super().__init__(config)
        self.batch_size = batch_size
        self.estimator = JointEstimator(config, batch_size)

    def reset(self, theta: np.ndarray) -> None:
        self.estimator.reset(theta)

    @property
    def tau_rest(self) -> np.ndarray:
        """Motor torque at rest after reset (the DOB's primed gravity estimate)."""
        return self.estimator.dob.tau_dis.copy()

    def step(self, theta: np.ndarray, command: np.ndarray, tau_applied: np.ndarray) -> SlaveStep:
        est = self.estimator.update(theta, tau_applied)
        tau_ref = (
            self.half_jkp * (command[:, 0:3] - est.theta)
            + self.half_jkd * (command[:, 3:6] - est.omega)
            - self.half_kf * (command[:, 6:9] + est.tau_res)
        )
        return SlaveStep(
            est.theta.copy(), est.omega.copy(), est.tau_res.copy(), est.tau_dis.copy(), tau_ref,
            self.motor(tau_ref, est.tau_dis),
        )


class PositionController(_Law):
    """PD position control with DOB: ``τ_ref = J_n·[Kp(θ_cmd − θ) + Kd(ω_cmd − ω)]``."""

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        super().__init__(config)
        self.estimator = JointEstimator(config, batch_size)

    def reset(self, theta: np.ndarray) -> None:
        self.estimator.reset(theta)

    def step(
        self, theta: np.ndarray, theta_cmd: np.ndarray, omega_cmd: np.ndarray,
        tau_applied: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        est = self.estimator.update(theta, tau_applied)
        tau_ref = 2 * self.half_jkp * (theta_cmd - est.theta) + 2 * self.half_jkd * (
            omega_cmd - est.omega
        )
        return self.motor(tau_ref, est.tau_dis)


class ForceController(_Law):
    """P force control with DOB: ``τ_ref = Kf·(τ_cmd − τ_res)``."""

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        super().__init__(config)
        self.estimator = JointEstimator(config, batch_size)

    def reset(self, theta: np.ndarray) -> None:
        self.estimator.reset(theta)

    def step(self, theta: np.ndarray, tau_cmd: np.ndarray, tau_applied: np.ndarray) -> np.ndarray:
        est = self.estimator.update(theta, tau_applied)
        return self.motor(2 * self.half_kf * (tau_cmd - est.tau_res), est.tau_dis)
