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
from bilateral_il.control.link import DelayLine, LinkConfig
from bilateral_il.control.observers import DisturbanceObserver, ReactionForceObserver


@dataclass
class RobotEstimate:
    """What one robot knows after reading its encoders: all ``(B, 3)`` views (do not keep)."""

    theta: np.ndarray
    omega: np.ndarray
    tau_dis: np.ndarray
    tau_res: np.ndarray


class JointEstimator:
    """Encoder angles → ω (pseudo-derivative), τ̂_dis (DOB), τ_res (RFOB) for B robots.

    The response lives in one array :attr:`state` ``(3, B, 3)`` = ``[θ, ω, τ_res]`` (the
    robot state of DESIGN.md §2, quantity first), so a caller can record it with one copy;
    :attr:`theta`, :attr:`omega` and :attr:`tau_res` are its contiguous ``(B, 3)`` parts
    (contiguous operands keep numpy's per-call cost low at large B).
    """

    def __init__(self, config: ControllerConfig, batch_size: int) -> None:
        self.config = config
        self.batch_size = batch_size
        dt = config.control_period_s
        self.state = np.zeros((3, batch_size, 3))  # [θ, ω, τ_res]
        self.theta, self.omega, self.tau_res = self.state
        self.velocity = PseudoDerivative(config.velocity_cutoff_rad_s, dt, (batch_size, 3), out=self.omega)
        self.dob = DisturbanceObserver(config, batch_size)
        self.rfob = ReactionForceObserver(config, batch_size, out=self.tau_res)
        self._estimate = RobotEstimate(self.theta, self.omega, self.dob.tau_dis, self.tau_res)

    def reset(self, theta: np.ndarray) -> None:
        """Start at rest at ``theta``, the DOB primed with the nominal gravity torque."""
        self.theta[...] = theta
        self.velocity.reset(theta)
        self.tau_res[...] = 0.0
        self.dob.reset(self.rfob.model.gravity(self.theta))

    def update(self, theta: np.ndarray, tau_motor_prev: np.ndarray) -> RobotEstimate:
        """One period from the measured angles and the torque applied over the last one."""
        self.theta[...] = theta
        self.velocity.update(self.theta)
        self.dob.update(tau_motor_prev, self.omega)
        self.rfob.update(self.dob.tau_dis, self.theta, self.omega)
        return self._estimate


class _Law:
    """Shared pieces: half-gains per joint and the clipped motor torque."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.half_jkp = 0.5 * config.j_n * config.kp
        self.half_jkd = 0.5 * config.j_n * config.kd
        self.half_kf = 0.5 * config.kf
        self.limit = config.tau_limit
        self._neg_limit = -self.limit

    def motor(self, tau_ref: np.ndarray, tau_dis: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``clip(τ_ref + τ̂_dis, −limit, limit)`` (into ``out`` when given)."""
        out = np.add(tau_ref, tau_dis, out=out)
        np.minimum(out, self.limit, out=out)
        np.maximum(out, self._neg_limit, out=out)
        return out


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
    """4ch bilateral controller for B master/slave pairs (one estimator of 2B robots).

    The estimator's rows are the B masters, then the B slaves. :meth:`advance` is the
    allocation-free form of :meth:`step` for loops that own their buffers: it takes and
    returns the ``(B, 2, 3)`` layout of a simulated world (role 0 master, 1 slave). After
    either, :attr:`state` ``(3, 2, B, 3)`` (quantity θ/ω/τ_res, role, pair, joint),
    :attr:`tau_dis`, :attr:`tau_ref` and :attr:`tau_motor` ``(2, B, 3)`` hold this period.

    With a ``link`` delay of d periods each side computes its own law from the other side's
    state as sent d periods ago (``θ_s[k−d]`` etc. in the master's law, ``θ_m[k−d]`` in the
    slave's): the time-delayed 4ch loop of a real pair. d = 0 (default) is the law above.
    """

    def __init__(self, config: ControllerConfig, batch_size: int, link: LinkConfig | None = None) -> None:
        super().__init__(config)
        self.batch_size = b = batch_size
        self.estimator = est = JointEstimator(config, 2 * b)
        self.state = est.state.reshape(3, 2, b, 3)
        self.tau_dis = est.dob.tau_dis.reshape(2, b, 3)
        self.tau_ref = np.zeros((2, b, 3))
        self.tau_motor = np.zeros((2, b, 3))
        self._tau_motor_world = self.tau_motor.transpose(1, 0, 2)  # (B, 2, 3) view
        self._theta_in = np.zeros((2, b, 3))
        self._tau_in = np.zeros((2, b, 3))
        self._th_m, self._th_s = est.theta[:b], est.theta[b:]
        self._om_m, self._om_s = est.omega[:b], est.omega[b:]
        self._tr_m, self._tr_s = est.tau_res[:b], est.tau_res[b:]
        self._d_theta = np.zeros((b, 3))
        self._d_omega = np.zeros((b, 3))
        self._pos = np.zeros((b, 3))
        self._force = np.zeros((b, 3))
        steps = 0 if link is None else link.delay_steps
        self._line = DelayLine(steps, self.state.shape) if steps else None

    def reset(self, theta_m: np.ndarray, theta_s: np.ndarray) -> None:
        self._theta_in[0], self._theta_in[1] = theta_m, theta_s
        self.estimator.reset(self._theta_in.reshape(-1, 3))
        self.tau_ref[...] = 0.0
        self.tau_motor[...] = self.tau_dis
        if self._line is not None:
            self._line.reset(self.state)

    @property
    def tau_rest(self) -> np.ndarray:
        """Motor torques ``(B, 2, 3)`` at rest after reset (the DOB's primed gravity estimate)."""
        return self.tau_dis.transpose(1, 0, 2).copy()

    def advance(self, theta: np.ndarray, tau_applied: np.ndarray) -> np.ndarray:
        """One period from measured angles ``(B, 2, 3)`` and the torques applied last period.

        Returns the motor torques as a ``(B, 2, 3)`` view of :attr:`tau_motor` (overwritten
        every period).
        """
        self._theta_in[...] = theta.transpose(1, 0, 2)
        self._tau_in[...] = tau_applied.transpose(1, 0, 2)
        self._law()
        return self._tau_motor_world

    def _law(self) -> None:
        b2 = 2 * self.batch_size
        self.estimator.update(self._theta_in.reshape(b2, 3), self._tau_in.reshape(b2, 3))
        if self._line is not None:
            self._delayed_law(self._line.push(self.state))
            return
        d_theta = np.subtract(self._th_s, self._th_m, out=self._d_theta)  # θ_s − θ_m
        d_theta *= self.half_jkp
        d_omega = np.subtract(self._om_s, self._om_m, out=self._d_omega)
        d_omega *= self.half_jkd
        pos = np.add(d_theta, d_omega, out=self._pos)  # (B, 3)
        force = np.add(self._tr_m, self._tr_s, out=self._force)
        force *= self.half_kf
        np.subtract(pos, force, out=self.tau_ref[0])
        ref_s = np.negative(pos, out=self.tau_ref[1])
        ref_s -= force
        self.motor(self.tau_ref, self.tau_dis, out=self.tau_motor)

    def _delayed_law(self, remote: np.ndarray) -> None:
        """Each side's law with the other side's state ``remote`` ``(3, 2, B, 3)`` from the link."""
        (th_m, th_s), (om_m, om_s), (tr_m, tr_s) = self.state
        (th_md, th_sd), (om_md, om_sd), (tr_md, tr_sd) = remote
        self.tau_ref[0] = self.half_jkp * (th_sd - th_m) + self.half_jkd * (om_sd - om_m)
        self.tau_ref[0] -= self.half_kf * (tr_m + tr_sd)
        self.tau_ref[1] = self.half_jkp * (th_md - th_s) + self.half_jkd * (om_md - om_s)
        self.tau_ref[1] -= self.half_kf * (tr_md + tr_s)
        self.motor(self.tau_ref, self.tau_dis, out=self.tau_motor)

    def step(
        self, theta_m: np.ndarray, theta_s: np.ndarray, tau_applied_m: np.ndarray,
        tau_applied_s: np.ndarray,
    ) -> BilateralStep:  # fmt: skip
        """One period from measured angles and the torques the motors really applied last."""
        self._theta_in[0], self._theta_in[1] = theta_m, theta_s
        self._tau_in[0], self._tau_in[1] = tau_applied_m, tau_applied_s
        self._law()
        (th_m, th_s), (om_m, om_s), (tr_m, tr_s) = self.state
        td, ref, mot = self.tau_dis, self.tau_ref, self.tau_motor
        return BilateralStep(
            theta_m=th_m.copy(), omega_m=om_m.copy(), tau_res_m=tr_m.copy(),
            tau_dis_m=td[0].copy(), theta_s=th_s.copy(), omega_s=om_s.copy(),
            tau_res_s=tr_s.copy(), tau_dis_s=td[1].copy(), tau_ref_m=ref[0].copy(),
            tau_ref_s=ref[1].copy(), tau_motor_m=mot[0].copy(), tau_motor_s=mot[1].copy(),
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
            est.theta.copy(),
            est.omega.copy(),
            est.tau_res.copy(),
            est.tau_dis.copy(),
            tau_ref,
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
        tau_ref = 2 * self.half_jkp * (theta_cmd - est.theta) + 2 * self.half_jkd * (omega_cmd - est.omega)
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
