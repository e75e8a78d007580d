"""The 1 kHz steps the runtime calls: 4ch teleoperation and the autonomous slave.

Both reuse the control code of the batch runners (:class:`FourChannelBilateral`,
:class:`CommandFollower`, the policy step of ``execution/kernel.py``, the :class:`Watchdog`);
only the source of the policy's predictions differs:
here they come from :class:`~bilateral_il.runtime.handoff.PolicyWorker` whenever they
are ready. A step is split in two so that the clock can put the device in between:
``compute`` (angles → motor torque) and ``commit`` (torque really applied → record).
Records are ``{column: (T, k)}`` as in ``signals.COLUMNS``, preallocated (NaN).
"""

from __future__ import annotations

import math

import numpy as np

from bilateral_il.control import CommandFollower, ControllerConfig, FourChannelBilateral
from bilateral_il.errors import UserError
from bilateral_il.execution.kernel import PolicyKernel, policy_period_steps
from bilateral_il.execution.watchdog import Watchdog, WatchdogConfig
from bilateral_il.runtime.handoff import PolicyWorker
from bilateral_il.signals import allocate

TELEOP_COLUMNS = (
    "observation.state", "action", "control.tau_ref_m", "control.tau_ref_s",
    "control.tau_motor_m", "control.tau_motor_s", "control.tau_dis_m", "control.tau_dis_s",
)  # fmt: skip
RUN_COLUMNS = (
    "observation.state", "command.state", "prediction.slave", "prediction.master",
    "control.tau_ref_s", "control.tau_motor_s", "control.tau_dis_s",
)  # fmt: skip


class RealtimeWatchdog(Watchdog):
    """:class:`Watchdog` with a fast path for the usual all-clear tick (same decisions).

    The base check costs ~150 µs at B = 1 (object arrays, many small numpy calls); here a
    tick with finite values inside the joint limits and no sustained saturation only
    updates the saturation counters. Anything else (even a possibly non-finite sum)
    defers, with no state touched, to the base check, so the stops are the same.
    """

    def check(self, theta, omega, tau_motor, tau_limit=None, command=None, prediction=None):
        total = theta.sum() + omega.sum() + tau_motor.sum()
        for x in (command, prediction):
            if x is not None:
                total += x.sum()
        if (
            not math.isfinite(total)
            or self.stop_step.max() >= 0  # something stopped already: the base check handles it
            or (theta > self._hi).any()
            or (theta < self._lo).any()
        ):
            return super().check(theta, omega, tau_motor, tau_limit, command, prediction)
        cfg = self.config
        limit = cfg.torque_limit_nm if tau_limit is None else tau_limit
        saturated = np.abs(tau_motor) >= np.multiply(cfg.saturation_fraction, limit)
        count = np.where(saturated, self._sat_count + 1, 0)
        if count.max() >= cfg.saturation_steps:
            return super().check(theta, omega, tau_motor, tau_limit, command, prediction)
        self._sat_count = count
        self._step += 1
        return self.reasons


class TeleopStep:
    """4ch bilateral control of one master/slave pair; robots ``(2, 3)``: master, slave."""

    n_robots = 2

    def __init__(self, controller: ControllerConfig, watchdog: WatchdogConfig, steps: int) -> None:
        self.ctrl = FourChannelBilateral(controller, 1)
        self.watchdog = RealtimeWatchdog(watchdog, 2)
        self.record = allocate(TELEOP_COLUMNS, steps)
        self.tau_applied = np.zeros((2, 3))

    def reset(self, theta: np.ndarray) -> None:
        self.ctrl.reset(theta[0:1], theta[1:2])
        self.tau_applied = self.ctrl.tau_rest[0]  # (2, 3)
        self.watchdog.reset()

    @property
    def stop_reason(self) -> str:
        for role, r in zip(("master", "slave"), self.watchdog.reasons, strict=True):
            if r:
                return f"{role}: {r}"
        return ""

    def compute(self, j: int, theta: np.ndarray) -> np.ndarray:
        motor = self.ctrl.advance(theta[None], self.tau_applied[None])[0]  # (2, 3)
        th, om = self.ctrl.state[0][:, 0], self.ctrl.state[1][:, 0]  # (2, 3) each
        self.watchdog.check(th, om, motor, self.ctrl.limit)
        return self.watchdog.safe_torque(motor, om)

    def commit(self, j: int, applied: np.ndarray) -> None:
        self.tau_applied = np.asarray(applied, dtype=float).reshape(2, 3)
        st = self.ctrl.state  # (3, 2, 1, 3)
        r = self.record
        r["action"][j] = st[:, 0, 0].reshape(9)
        r["observation.state"][j] = st[:, 1, 0].reshape(9)
        r["control.tau_ref_m"][j], r["control.tau_ref_s"][j] = self.ctrl.tau_ref[:, 0]
        r["control.tau_dis_m"][j], r["control.tau_dis_s"][j] = self.ctrl.tau_dis[:, 0]
        r["control.tau_motor_m"][j], r["control.tau_motor_s"][j] = self.tau_applied


class AutonomousStep:
    """The slave alone following the policy's command (conv or fb), batch runner's semantics.

    The policy side is the batch runners' :class:`~bilateral_il.execution.kernel.PolicyKernel`
    (command generator, hold, 1 ms LPF, recorded Ŝ/M̂); only the policy call runs in the
    :class:`~bilateral_il.runtime.handoff.PolicyWorker` thread. Every P ticks (the policy's
    ``period_steps``, default 20) the measured S_res is posted to it; a prediction that
    arrives before the next post updates the command from post + δ on (``policy_latency_ms``;
    one that comes later than that is applied when it comes and counted in
    :attr:`late_predictions`), the linear ramp counted from the tick the request was posted;
    one still missing at the next post is a *policy miss*: the last command is kept, and the
    next fb correction is skipped (its Ŝ would be for another instant). A policy that raised
    stops the slave (watchdog).
    """

    n_robots = 1

    def __init__(self, settings, worker: PolicyWorker, steps: int) -> None:
        self.s = settings  # execution.runner.RunSettings (validated there)
        if settings.link.delay_steps:
            raise UserError("the real-time runtime has no simulated policy-slave link delay "
                            "(RunSettings.link); it is for the batch simulator (--device sim)")  # fmt: skip
        self.period = policy_period_steps(worker.policy)
        settings.check_period(self.period)
        self.latency = settings.policy_latency_ms  # δ: a prediction reaches the command at post + δ
        self.follower = CommandFollower(settings.controller, 1)
        self.watchdog = RealtimeWatchdog(settings.watchdog, 1)
        self.worker = worker
        self.record = allocate(RUN_COLUMNS, steps)
        self.policy_misses = 0
        self.policy_requests = 0
        self.late_predictions = 0
        """Predictions that came after post + δ (applied when they came, not at post + δ)."""

    def reset(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float).reshape(1, 3)
        self.follower.reset(theta)
        self.watchdog.reset()
        self.tau_applied = self.follower.tau_rest
        self.s_res = np.concatenate([theta, np.zeros((1, 6))], axis=1)  # at rest
        self.kernel = PolicyKernel(self.worker.policy, self.s, theta)  # holds the start pose until then
        self.j_pair = 0  # the tick the current predictions were asked at
        self.pending: tuple[int, np.ndarray] | None = None  # (seq, S_res it was asked with)
        self.ready = None  # the pending request's prediction, come, waiting for post + δ
        self.out = None

    @property
    def cmd(self) -> np.ndarray:
        return self.kernel.cmd

    @property
    def stop_reason(self) -> str:
        return str(self.watchdog.reasons[0])

    def compute(self, j: int, theta: np.ndarray) -> np.ndarray:
        if j % self.period == 0 and not self.watchdog.stopped[0]:
            if self.pending is not None:  # the last request's answer did not come in time
                self.policy_misses += 1
                self.kernel.forget_correction()
            self.worker.post(j, self.s_res)
            self.pending = (j, self.s_res)
            self.policy_requests += 1
        prediction = None
        pred = self.worker.take()
        if pred is not None and pred.error:
            self.watchdog.stop(np.ones(1, bool), f"policy raised {pred.error}")
            prediction = pred.m_hat
        elif pred is not None and self.pending is not None and pred.seq == self.pending[0]:
            self.ready = pred
        if self.ready is not None and j >= self.ready.seq + self.latency:
            pred, self.ready = self.ready, None
            if j > pred.seq + self.latency:
                self.late_predictions += 1
            prediction = self.kernel.update(pred.s_hat, pred.m_hat, self.pending[1])
            self.j_pair = pred.seq
            self.pending = None
        cmd = self.kernel.frame_command(j - self.j_pair, first=j == 0)
        out = self.follower.step(np.asarray(theta, dtype=float).reshape(1, 3), cmd, self.tau_applied)
        self.watchdog.check(out.theta, out.omega, out.tau_motor, self.follower.limit, cmd, prediction)
        self.out = out
        return self.watchdog.safe_torque(out.tau_motor, out.omega)

    def commit(self, j: int, applied: np.ndarray) -> None:
        out = self.out
        self.tau_applied = np.asarray(applied, dtype=float).reshape(1, 3)
        self.s_res = np.concatenate([out.theta, out.omega, out.tau_res], axis=1)
        r = self.record
        k = self.kernel
        r["observation.state"][j] = self.s_res[0]
        r["command.state"][j] = k.cmd[0]
        if j % self.period == self.period - 1:
            k.arrived()
        if k.s_hat_rec is not None:
            r["prediction.slave"][j] = k.s_hat_rec[0]
        if k.m_hat_rec is not None:
            r["prediction.master"][j] = k.m_hat_rec[0]
        r["control.tau_ref_s"][j] = out.tau_ref[0]
        r["control.tau_motor_s"][j] = self.tau_applied[0]
        r["control.tau_dis_s"][j] = out.tau_dis[0]
