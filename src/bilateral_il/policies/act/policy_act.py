"""The ACT policy the autonomous loop calls once per policy period (DESIGN.md §8).

Every call reads the measured S_res[t] (and, with ``use_master``, the policy's own
previous M̂ as the master's state) and returns ``(Ŝ[t+1], M̂[t+1])`` as the LSTM policies
do, so the conv and fb commands and the runner are unchanged. Inside, the chunks are
combined in one of two ways (``ACTConfig.execution``):

- ``"ensemble"`` (temporal ensembling, ACT): the model is queried every step; the output for
  an instant is the weighted mean of every chunk's prediction of it, weights
  ``w_i = exp(−m·i)`` with ``i = 0`` the *oldest* prediction (LeRobot's
  ``ACTTemporalEnsembler``; m > 0 favours the older ones);
- ``"chunk"``: the model is queried every ``k`` steps and its chunk is played out
  open-loop (LeRobot's ``n_action_steps = chunk_size``).

At the first step the history is the first state repeated (as training pads the start of
an episode). With ``relative_yaw`` the first call's measured slave yaw is the run's origin
of joint 1: every θ1 read (S, and M with ``use_master``) has it subtracted, every θ1
predicted has it added back, as training saw each episode from its first frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from bilateral_il.policies.act.modeling_act import ACTModel
from bilateral_il.policies.policy import RUNTIME_POLICIES, Policy
from bilateral_il.signals import STATE_DIM, TAU


def ensemble_weights(n: int, coeff: float) -> np.ndarray:
    """Normalised weights of ``n`` predictions of one instant, oldest first: ``exp(−m·i)``."""
    w = np.exp(-float(coeff) * np.arange(n, dtype=np.float64))
    return w / w.sum()


class ACTPolicy(Policy):
    """A trained :class:`ACTModel` with its history and chunk buffers kept between calls."""

    model: ACTModel

    def __init__(self, model: ACTModel, checkpoint_config: dict[str, Any] | None = None) -> None:
        super().__init__(model, checkpoint_config)  # type: ignore[arg-type]
        self.execution = model.config.execution
        self.ensemble_coeff = float(model.config.ensemble_coeff)
        self.relative_yaw = bool(getattr(model.config, "relative_yaw", False))

    @property
    def period_steps(self) -> int:
        """1 ms frames per policy step (the checkpoint's policy period)."""
        return int(self.model.config.period_steps)

    @property
    def chunk_size(self) -> int:
        return int(self.model.config.chunk_size)

    def reset(self, batch_size: int) -> None:
        super().reset(batch_size)
        self._hist: torch.Tensor | None = None  # (B, h, d_in) normalised
        self._chunks: list[np.ndarray] = []  # physical (B, k, 18), newest last
        self._queries = 0
        self._prefix: torch.Tensor | None = None  # the model's query_prefix, once per run
        self._yaw0: np.ndarray | None = None  # (B,) the first slave yaw (relative_yaw)

    def _query(self, x_new: torch.Tensor) -> np.ndarray:
        """Push the newest normalised input ``(B, d_in)`` and return the chunk ``(B, k, 18)``."""
        h = self.model.config.history
        if self._hist is None:
            self._hist = x_new[:, None].expand(-1, h, -1).clone()
        else:
            self._hist = torch.cat([self._hist[:, 1:], x_new[:, None]], dim=1)
        with torch.inference_mode():
            if type(self.model).predict_chunk is not ACTModel.predict_chunk:  # a model of its own
                y = self.model.predict_chunk(self._hist)
            else:
                if self._prefix is None and not self.model.training:  # weights do not change in a run
                    self._prefix = self.model.query_prefix()
                y = self.model.predict_chunk(self._hist, prefix=self._prefix)  # (B, k, 18), z = 0
            s, m = self.model.denormalize_outputs(y)
        self._queries += 1
        return torch.cat([s, m], dim=-1).to(torch.float64).numpy()

    def step(
        self, s_res: np.ndarray, m_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """``(Ŝ[t+1], M̂[t+1])``, each ``(B, 9)`` float64, from the measured S_res[t] ``(B, 9)``.

        ``m_prev`` (its own previous M̂) is read only with ``use_master``; at the first step
        ``[θ_s, ω_s, −τ_s]`` stands in for it (see :class:`~bilateral_il.policies.Policy`).
        """
        s_res = np.asarray(s_res, dtype=np.float64)
        if self._batch_size == 0:
            self.reset(s_res.shape[0] if s_res.ndim == 2 else 1)
        expected = (self._batch_size, STATE_DIM)
        if s_res.shape != expected:
            raise ValueError(f"s_res must have shape {expected} (see reset), got {s_res.shape}")
        k = self.chunk_size
        if self.relative_yaw:
            if self._yaw0 is None:
                self._yaw0 = s_res[:, 0].copy()
            s_res = s_res.copy()
            s_res[:, 0] -= self._yaw0
            if m_prev is not None:
                m_prev = np.array(m_prev, dtype=np.float64)
                m_prev[:, 0] -= self._yaw0
        need_query = self.execution == "ensemble" or self._steps % k == 0
        if need_query:
            parts = [self.model.normalize(torch.from_numpy(s_res).to(torch.float32), "s")]
            if self.model.config.use_master:
                if m_prev is None:
                    if self._steps > 0:
                        raise ValueError("act with use_master needs m_prev (its own previous M̂)")
                    m_prev = s_res.copy()
                    m_prev[:, TAU] = -s_res[:, TAU]
                m_prev = np.asarray(m_prev, dtype=np.float64)
                if m_prev.shape != expected:
                    raise ValueError(f"m_prev must have shape {expected}, got {m_prev.shape}")
                parts.append(self.model.normalize(torch.from_numpy(m_prev).to(torch.float32), "m"))
            chunk = self._query(torch.cat(parts, dim=-1))
            self._chunks = (self._chunks + [chunk])[-k:]
        if self.execution == "ensemble":
            # chunk made j steps ago (j = 0 newest) predicts this step's next instant at row j
            n = len(self._chunks)
            preds = np.stack([self._chunks[n - 1 - j][:, j] for j in range(n - 1, -1, -1)])  # oldest first
            y = np.tensordot(ensemble_weights(n, self.ensemble_coeff), preds, axes=1)  # (B, 18)
        else:
            y = self._chunks[-1][:, self._steps % k]
        self._steps += 1
        s_hat, m_hat = y[:, :STATE_DIM].copy(), y[:, STATE_DIM:].copy()
        if self.relative_yaw:
            s_hat[:, 0] += self._yaw0
            m_hat[:, 0] += self._yaw0
        return s_hat, m_hat


RUNTIME_POLICIES["act"] = ACTPolicy
