"""Slave command generation from a policy's predictions: ``conv`` and ``fb`` (paper Sec. III-C).

Every policy step (20 ms) the policy has just predicted ``M̂[t+1]`` (and, for the
autoregressive models SM2SM and S2SM, ``Ŝ[t+1]``). A command generator turns that into
the slave command ``[θ_cmd, ω_cmd, τ_cmd]`` that the 1 ms slave controller follows until
the next policy step (DESIGN.md §8).

Conventional (``"conv"``, paper eqs. 3–5)::

    θ_cmd = θ̂_m,   ω_cmd = ω̂_m,   τ_cmd = τ̂_m

Command feedback (``"fb"``, paper eqs. 12–14 with the low-pass filter of eq. 15)::

    θ_cmd = LPF{ θ̂_m + (θ̂_s − θ_s_res) }       (12)
    ω_cmd = LPF{ ω̂_m + (ω̂_s − ω_s_res) }       (13)
    τ_cmd = LPF{ τ̂_m − (τ̂_s − τ_s_res) }       (14)
    y_t   = K · y_{t−1} + (1 − K) · x_t,  K = 0.5 (15)

Signs. Write the slave's prediction error as ``e = Ŝ − S_res``. The angle and velocity
commands are shifted *by* ``+e`` (if the slave lags behind its own prediction, the command
is pushed further ahead), while the torque command is shifted by ``−e``: in 4ch bilateral
control the master and slave reaction torques have opposite signs (``τ_m + τ_s = 0``,
eq. 2), so an error in the slave's torque maps onto the master's torque with the opposite
sign (eq. 11/14). We implement eqs. 12–14 exactly as printed. (Note that eqs. 6–8, from
which the paper derives 9–11, would give the opposite sign in every channel; eqs. 9–14 are
the form the paper uses and the one whose effect Table III measures, a reduced
``Ŝ − S_res`` difference, so that is the form implemented here.)

Timing. ``Ŝ`` in eqs. 12–14 is the slave prediction *for the current time* ``t``, i.e. the
``Ŝ[t]`` the policy made one policy step earlier, compared with the slave state ``S_res[t]``
measured now; ``M̂`` is the fresh prediction ``M̂[t+1]``. A generator's LPF (eq. 15) is
updated once per call, i.e. once per policy step, so ``K = 0.5`` means a time constant of
about 29 ms (``−0.02 s / ln 0.5``); this is the runner's ``lpf_rate="policy"``. The
runner's default, ``lpf_rate="control"``, builds the generator with ``K = 0`` and filters
every 1 ms itself (docs/execution.md). The filter state is initialised with the first
input, so there is no start-up transient from zero.
"""

from __future__ import annotations

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.registry import Registry
from bilateral_il.signals import OMEGA, STATE_DIM, TAU, THETA

__all__ = [
    "COMMANDS",
    "CommandGenerator",
    "ConvCommand",
    "FeedbackCommand",
    "MODEL_PREDICTS_SLAVE",
    "check_compatible",
    "make_command",
]

#: Command generators by name (``"conv"``, ``"fb"``).
COMMANDS: Registry[type[CommandGenerator]] = Registry("command")

#: Whether each policy kind predicts the slave state Ŝ (DESIGN.md §7).
MODEL_PREDICTS_SLAVE: dict[str, bool] = {
    "s2m": False,
    "sm2sm": True,
    "s2sm": True,
    "act": True,
    "lerobot_act": True,
}  # LeRobot's own ACT (baseline)


def _as_batch(name: str, x: np.ndarray, batch_size: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (batch_size, STATE_DIM):
        raise ValueError(f"{name} must have shape ({batch_size}, {STATE_DIM}), got {x.shape}")
    return x


class CommandGenerator:
    """Base class: turns predictions into the slave command, batch-first ``(B, 9)``.

    Parameters
    ----------
    batch_size : int
        Number of environments ``B`` (1 on hardware).
    lpf_k : float
        LPF coefficient ``K`` of eq. 15, ``0 <= K < 1``. Used by ``"fb"`` only; ``"conv"``
        has no filter (eqs. 3–5) and ignores it, so a runner can pass it to either.
    """

    name: str = ""
    #: True when :meth:`update` needs ``s_hat_now`` (the model must predict Ŝ).
    requires_slave_prediction: bool = False

    def __init__(self, batch_size: int = 1, lpf_k: float = 0.5) -> None:
        if not (0.0 <= lpf_k < 1.0):
            raise UserError(f"lpf_k must be in [0, 1), got {lpf_k}")
        self.lpf_k = float(lpf_k)
        self.batch_size = 0
        self.reset(batch_size)

    def reset(self, batch_size: int | None = None) -> None:
        """Forget all state (start of an episode); optionally change ``B``."""
        if batch_size is not None:
            if int(batch_size) < 1:
                raise ValueError(f"batch_size must be >= 1, got {batch_size}")
            self.batch_size = int(batch_size)

    def update(
        self,
        m_hat_next: np.ndarray,
        s_hat_now: np.ndarray | None = None,
        s_res_now: np.ndarray | None = None,
    ) -> np.ndarray:
        """Return the command ``(B, 9)`` ``[θ_cmd, ω_cmd, τ_cmd]`` for the next 20 ms.

        Parameters
        ----------
        m_hat_next : ndarray, shape (B, 9)
            ``M̂[t+1]``, the master state the policy has just predicted.
        s_hat_now : ndarray, shape (B, 9), or None
            ``Ŝ[t]``, the slave state predicted at the previous policy step for the current
            time; None at the first policy step (no correction then).
        s_res_now : ndarray, shape (B, 9), or None
            ``S_res[t]``, the slave state measured now.
        """
        raise NotImplementedError


@COMMANDS.register("conv")
class ConvCommand(CommandGenerator):
    """Conventional command, paper eqs. 3–5: ``[θ_cmd, ω_cmd, τ_cmd] = M̂``.

    ``s_hat_now`` and ``s_res_now`` are ignored; no filter is applied.
    """

    name = "conv"
    requires_slave_prediction = False

    def update(
        self,
        m_hat_next: np.ndarray,
        s_hat_now: np.ndarray | None = None,
        s_res_now: np.ndarray | None = None,
    ) -> np.ndarray:
        m_hat_next = _as_batch("m_hat_next", m_hat_next, self.batch_size)  # (B, 9)
        return m_hat_next.copy()


@COMMANDS.register("fb")
class FeedbackCommand(CommandGenerator):
    """Command feedback, paper eqs. 12–14, filtered by the LPF of eq. 15.

    ``x = M̂[t+1] + D ⊙ (Ŝ[t] − S_res[t])`` with ``D = +1`` for θ and ω and ``D = −1`` for τ;
    ``y = K·y_prev + (1 − K)·x``, ``y`` initialised with the first ``x``. The filter is
    stepped once per call. Called once per policy step, that is the 20 ms LPF reading; the
    runner's default (``RunSettings.lpf_rate="control"``) steps the same filter every 1 ms
    itself instead (docs/execution.md).

    Non-finite inputs are not masked: a NaN prediction gives a NaN command, which the
    :class:`~bilateral_il.execution.watchdog.Watchdog` turns into a safe stop.
    """

    name = "fb"
    requires_slave_prediction = True

    #: Sign of the correction (Ŝ − S_res) per channel: + for θ, ω (eqs. 12, 13), − for τ (14).
    CORRECTION_SIGN = np.concatenate([np.ones(3), np.ones(3), -np.ones(3)])

    def reset(self, batch_size: int | None = None) -> None:
        super().reset(batch_size)
        self._y: np.ndarray | None = None  # (B, 9) LPF state, None until the first update

    def update(
        self,
        m_hat_next: np.ndarray,
        s_hat_now: np.ndarray | None = None,
        s_res_now: np.ndarray | None = None,
    ) -> np.ndarray:
        x = _as_batch("m_hat_next", m_hat_next, self.batch_size).copy()  # (B, 9)
        if s_hat_now is not None:
            if s_res_now is None:
                raise ValueError("fb command needs s_res_now whenever s_hat_now is given")
            s_hat_now = _as_batch("s_hat_now", s_hat_now, self.batch_size)
            s_res_now = _as_batch("s_res_now", s_res_now, self.batch_size)
            err = s_hat_now - s_res_now  # (B, 9) Ŝ[t] − S_res[t]
            x[:, THETA] += err[:, THETA]  # eq. 12
            x[:, OMEGA] += err[:, OMEGA]  # eq. 13
            x[:, TAU] -= err[:, TAU]  # eq. 14: opposite sign for torque
        if self._y is None:
            self._y = x  # no start-up transient from zero
        else:
            self._y = self.lpf_k * self._y + (1.0 - self.lpf_k) * x  # eq. 15
        return self._y.copy()


def make_command(name: str, batch_size: int = 1, lpf_k: float = 0.5) -> CommandGenerator:
    """Create the command generator registered as ``name`` (``"conv"`` or ``"fb"``).

    Raises
    ------
    UserError
        If ``name`` is not registered or ``lpf_k`` is outside ``[0, 1)``.
    """
    return COMMANDS.get(name)(batch_size=batch_size, lpf_k=lpf_k)


def check_compatible(command_name: str, model_kind: str) -> None:
    """Refuse a command that needs Ŝ with a model that does not predict it.

    Raises
    ------
    UserError
        For an unknown command or model kind, or for S2M with ``fb`` (eqs. 12–14 need Ŝ,
        which S2M does not predict).
    """
    cls = COMMANDS.get(command_name)
    kind = model_kind.lower()
    if kind not in MODEL_PREDICTS_SLAVE:
        raise UserError(f"unknown model kind {model_kind!r}; choose one of {', '.join(MODEL_PREDICTS_SLAVE)}")
    if cls.requires_slave_prediction and not MODEL_PREDICTS_SLAVE[kind]:
        raise UserError(
            f"{model_kind.upper()} predicts no slave state Ŝ, so command feedback "
            f"({command_name}) is not defined for it; use --command conv"
        )
