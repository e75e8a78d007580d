"""One policy step, shared by every runner (DESIGN.md §8): the batch loop in Python, the
compiled loop (:mod:`bilateral_il.sim.fastrun`, its 1 ms periods in C) and the real-time
runtime (:mod:`bilateral_il.runtime.steps`).

:class:`PolicyKernel` holds what lives between two policy steps: it calls the policy
(NaN predictions and an error string when it raises), turns the predictions into the
slave's command with the command generator (conv: eqs. 3–5, fb: eqs. 12–14), keeps the two
commands the hold moves between (``x_prev`` for frame k − 1, ``x_next`` for frame
k + P − 1), gives each frame its command (the hold with the policy latency δ, then the 1 ms
LPF of eq. 15), and keeps the predictions Ŝ/M̂ to record from the frame they are for.
:func:`run_meta` is the run metadata all runners write.

The policy period P (1 ms steps per policy step) is the policy's: ``policy.period_steps``
when it has one, else :data:`~bilateral_il.signals.STEPS_PER_POLICY` (20 ms).
"""

from __future__ import annotations

import numpy as np

from bilateral_il import __version__
from bilateral_il.errors import UserError
from bilateral_il.execution.command import make_command
from bilateral_il.signals import MAX_PERIOD_STEPS, STEPS_PER_POLICY


def policy_period_steps(policy) -> int:
    """Control periods (1 ms) per policy step: ``policy.period_steps``, default 20.

    Raises UserError for anything but a whole number in 1 .. :data:`MAX_PERIOD_STEPS`.
    """
    p = getattr(policy, "period_steps", None)
    if p is None:
        return STEPS_PER_POLICY
    whole = isinstance(p, (int, np.integer)) and not isinstance(p, bool)
    if not whole or not 1 <= p <= MAX_PERIOD_STEPS:
        raise UserError(
            f"policy period_steps must be a whole number of ms in 1..{MAX_PERIOD_STEPS}, got {p!r}"
        )
    return int(p)


def call_policy(policy, s_res: np.ndarray, m_prev: np.ndarray | None):
    """``(Ŝ, M̂, error)``: the policy's predictions, or NaN (Ŝ None for S2M) and
    ``"Type: message"`` when it raised (a broken policy must not crash a runner)."""
    try:
        s_hat, m_hat = policy.step(s_res, m_prev)
        return s_hat, m_hat, ""
    except Exception as exc:
        b = len(s_res)
        s_hat = np.full((b, 9), np.nan) if policy.kind != "s2m" else None
        return s_hat, np.full((b, 9), np.nan), f"{type(exc).__name__}: {exc}"


def lpf_mode(settings) -> int:
    """How the fb command's LPF runs, as the compiled loops take it: 0 not at 1 ms (conv, or
    ``lpf_rate="policy"``), 1 every 1 ms, 2 every 1 ms with the linear hold leading by the
    filter's delay (``RunSettings.lpf_lead``)."""
    if settings.command != "fb" or settings.lpf_rate != "control":
        return 0
    return 2 if settings.lpf_lead and settings.command_hold == "linear" else 1


class PolicyKernel:
    """The policy side of autonomous execution for ``batch_size`` envs.

    Parameters
    ----------
    policy : a :class:`~bilateral_il.execution.runner.PolicyLike`.
    settings : the run's :class:`~bilateral_il.execution.runner.RunSettings` (validated there).
    theta0 : start poses ``(B, 3)``; the command rests there until the first prediction.
    """

    def __init__(self, policy, settings, theta0: np.ndarray) -> None:
        self.policy = policy
        self.period = policy_period_steps(policy)
        settings.check_period(self.period)
        self.latency = settings.policy_latency_ms
        self.linear = settings.command_hold == "linear"
        self.lpf_per_ms = lpf_mode(settings)
        self.lpf_k = settings.lpf_k
        # the hold's lead by the 1 ms LPF's delay on a ramp, K / (1 - K) frames (mode 2)
        self.lead = self.lpf_k / (1.0 - self.lpf_k) if self.lpf_per_ms == 2 else 0.0
        b = len(theta0)
        # with the 1 ms LPF the generator gives the unfiltered x of eqs. 12-14 (K = 0 there)
        k = 0.0 if self.lpf_per_ms else settings.lpf_k
        self.command = make_command(settings.command, batch_size=b, lpf_k=k)
        self.rest = np.concatenate([theta0, np.zeros((b, 6))], axis=1)
        self.reset()

    def reset(self) -> None:
        self.command.reset()
        self.cmd = self.rest.copy()  # the command of the last frame
        self.x_prev = self.rest.copy()  # the commands for frames k - 1 and k + P - 1
        self.x_next = self.rest.copy()
        self.s_hat_now = self.m_hat_now = None  # the latest predictions (for frame k + P - 1)
        self.s_hat_corr = None  # the Ŝ that fb compares with the next S_res (None: no correction)
        self.s_hat_rec = self.m_hat_rec = None  # the latest predictions whose frame has come

    def call(self, s_seen: np.ndarray):
        """Call the policy on the S_res it sees (SM2SM also gets its own last M̂): ``(Ŝ, M̂, error)``."""
        return call_policy(self.policy, s_seen, self.m_hat_now)

    def update(self, s_hat: np.ndarray | None, m_hat: np.ndarray, s_seen: np.ndarray) -> np.ndarray:
        """Take new predictions made from ``s_seen``; returns them as one array ``(B, 9|18)``
        (what the watchdog checks)."""
        x = self.command.update(m_hat, self.s_hat_corr, s_seen)
        self.x_prev, self.x_next = self.x_next, x
        self.s_hat_now, self.m_hat_now = s_hat, m_hat
        self.s_hat_corr = s_hat
        return m_hat if s_hat is None else np.hstack([s_hat, m_hat])

    def forget_correction(self) -> None:
        """The next S_res is not for the instant of the last Ŝ (a late prediction): no fb correction."""
        self.s_hat_corr = None

    def x_at(self, phase: int) -> np.ndarray:
        """The held command ``phase`` frames after the policy step of the current predictions."""
        if phase < self.latency:  # not there yet: the previous segment's last command
            return self.x_prev
        if self.linear:  # first-order hold, this frame's own instant; held at the end when late
            if self.lead:  # ... plus the LPF's delay, extrapolated past the segment's end by as much
                w = min((self.period + self.lead) / self.period, (phase + 1 + self.lead) / self.period)
                return self.x_prev + w * (self.x_next - self.x_prev)
            return self.x_prev + min(1.0, (phase + 1) / self.period) * (self.x_next - self.x_prev)
        return self.x_next

    def frame_command(self, phase: int, first: bool) -> np.ndarray:
        """This frame's command: the hold at ``phase``, then eq. 15 at 1 ms (``first``: its first input)."""
        x_now = self.x_at(phase)
        if self.lpf_per_ms and not first:
            self.cmd = self.lpf_k * self.cmd + (1.0 - self.lpf_k) * x_now  # eq. 15 at the control period
        else:
            self.cmd = x_now.copy()  # no 1 ms LPF, or its first input
        return self.cmd

    def arrived(self) -> None:
        """The frame the latest predictions are for has come (phase P − 1): record them from now on."""
        self.s_hat_rec, self.m_hat_rec = self.s_hat_now, self.m_hat_now


def run_meta(settings, schedule, seed: int, kind: str, period_steps: int, stop_reason: str,
             stop_time_s: float | None, duration_s: float | None = None) -> dict:  # fmt: skip
    """The metadata of one autonomous run, the same keys from every runner."""
    s = settings
    return {
        "paper_height_mm": schedule.initial_mm,
        "height_schedule": schedule.label(),
        "duration_s": s.duration_s if duration_s is None else duration_s,
        "seed": int(seed),
        "command": s.command,
        "lpf_k": s.lpf_k,
        "lpf_rate": s.lpf_rate,
        "lpf_lead": s.lpf_lead,
        "command_hold": s.command_hold,
        "policy_latency_ms": s.policy_latency_ms,
        "policy_period_steps": int(period_steps),
        "policy_kind": kind,
        "stop_reason": str(stop_reason),
        "stop_time_s": stop_time_s,
        "controller": s.controller.to_dict(),
        "sim": s.sim.to_dict(),
        "task": s.task.to_dict(),
        "watchdog": s.watchdog.to_dict(),
        "link": s.link.to_dict(),
        "package_version": __version__,
    }
