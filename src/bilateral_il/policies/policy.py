"""The policy the autonomous loop calls every 20 ms (DESIGN.md §8, ARCHITECTURE.md)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from bilateral_il.policies.base import BilateralModel, LSTMState
from bilateral_il.signals import STATE_DIM, STEPS_PER_POLICY, TAU


class Policy:
    """A trained model with its LSTM state kept between calls of :meth:`step`.

    Parameters
    ----------
    model : BilateralModel
        The trained model (physical units at its boundary).
    checkpoint_config : dict, optional
        The checkpoint's ``config.json`` contents, kept as :attr:`checkpoint_config`.

    Notes
    -----
    SM2SM needs the master state M[t] as input; during execution that is its own previous
    prediction M̂[t]. At the very first step there is none: pass the measured or initial
    master estimate, or ``None``, in which case the slave state stands in for it as
    ``[θ_s, ω_s, −τ_s]``, since under 4ch bilateral control θ_m ≈ θ_s and τ_m ≈ −τ_s
    (paper eqs. 1, 2).
    """

    def __init__(self, model: BilateralModel, checkpoint_config: dict[str, Any] | None = None) -> None:
        self.model = model.eval().to("cpu")
        self.checkpoint_config = checkpoint_config or {}
        self._state: LSTMState | None = None
        self._batch_size = 0
        self._steps = 0

    @property
    def kind(self) -> str:
        """``"s2m"``, ``"sm2sm"`` or ``"s2sm"``."""
        return self.model.kind

    @property
    def references(self) -> dict[float, Any]:
        """The demonstrations' references per paper height (mm) stored at training, or {}."""
        from bilateral_il.tasks.base import references_of

        return references_of(self.checkpoint_config)

    @property
    def period_steps(self) -> int:
        """1 ms frames per policy step: the checkpoint's policy period (20 = 20 ms).

        ``policy_period_steps`` of ``config.json``, else the training stride, else 20.
        """
        cfg = self.checkpoint_config
        steps = cfg.get("policy_period_steps") or (cfg.get("training") or {}).get("stride")
        return int(steps or STEPS_PER_POLICY)

    @property
    def autoregression(self) -> int:
        """The autoregression number N the model was trained with."""
        return self.model.config.autoregression

    def reset(self, batch_size: int) -> None:
        """Start new episodes: zero LSTM state for ``batch_size`` environments."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self._state = None
        self._batch_size = batch_size
        self._steps = 0

    def step(
        self, s_res: np.ndarray, m_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """Predict the next states from the measured slave state.

        Parameters
        ----------
        s_res : np.ndarray
            ``(B, 9)`` measured slave state S_res[t] (rad, rad/s, N m).
        m_prev : np.ndarray, optional
            ``(B, 9)`` master state for SM2SM: its own previous M̂ (see the class Notes for
            the first step). Ignored by S2M and S2SM.

        Returns
        -------
        s_hat : np.ndarray or None
            ``(B, 9)`` float64 prediction Ŝ[t+1]; None for S2M.
        m_hat : np.ndarray
            ``(B, 9)`` float64 prediction M̂[t+1].
        """
        s_res = np.asarray(s_res, dtype=np.float64)
        if self._batch_size == 0:
            self.reset(s_res.shape[0] if s_res.ndim == 2 else 1)
        expected = (self._batch_size, STATE_DIM)
        if s_res.shape != expected:
            raise ValueError(f"s_res must have shape {expected} (see reset), got {s_res.shape}")
        m_in: torch.Tensor | None = None
        if "m" in self.model.input_parts:
            if m_prev is None:
                if self._steps > 0:
                    raise ValueError("sm2sm needs m_prev (its own previous M̂) after the first step")
                m_prev = s_res.copy()
                m_prev[:, TAU] = -s_res[:, TAU]  # stand-in: θ_m≈θ_s, ω_m≈ω_s, τ_m≈−τ_s
            m_prev = np.asarray(m_prev, dtype=np.float64)
            if m_prev.shape != expected:
                raise ValueError(f"m_prev must have shape {expected}, got {m_prev.shape}")
            m_in = torch.from_numpy(m_prev).to(torch.float32)[:, None]  # (B, 1, 9)
        with torch.inference_mode():
            s_in = torch.from_numpy(s_res).to(torch.float32)[:, None]  # (B, 1, 9)
            x = self.model.normalize_inputs(s_in, m_in)  # (B, 1, d_in)
            y, self._state = self.model.predict(x, self._state)  # (B, 1, d_out)
            s_hat, m_hat = self.model.denormalize_outputs(y[:, 0])  # (B, 9) each
        self._steps += 1
        s_out = None if s_hat is None else s_hat.to(torch.float64).numpy()
        return s_out, m_hat.to(torch.float64).numpy()


#: Run-time policy classes of model kinds that need their own (ACT: history and chunk
#: buffers; registered by :mod:`bilateral_il.policies.act.policy_act`); others use Policy.
RUNTIME_POLICIES: dict[str, type[Policy]] = {}


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Load a checkpoint folder (or a training run folder holding ``checkpoint/``).

    Never unpickles; a checkpoint of another format version or a damaged file is refused
    with :class:`~bilateral_il.errors.UserError`.
    """
    from bilateral_il.policies.checkpoint import load_checkpoint
    from bilateral_il.policies.lerobot_act import is_lerobot_checkpoint, load_lerobot_act

    if is_lerobot_checkpoint(path):  # LeRobot's own ACT (the baseline; needs lerobot importable)
        return load_lerobot_act(path)  # type: ignore[return-value]
    from bilateral_il.policies.lerobot_bilateral import (
        is_lerobot_bilateral_checkpoint,
        load_lerobot_bilateral,
    )

    if is_lerobot_bilateral_checkpoint(path):  # lerobot-train --policy.type=bilateral[_act] (docs/lerobot.md)
        return runtime_policy(*load_lerobot_bilateral(path))
    return runtime_policy(*load_checkpoint(path))


def runtime_policy(model, checkpoint_config: dict[str, Any]) -> Policy:
    """The run-time policy of ``model`` (its kind's class of :data:`RUNTIME_POLICIES`, else Policy)."""
    return RUNTIME_POLICIES.get(model.kind, Policy)(model, checkpoint_config)
