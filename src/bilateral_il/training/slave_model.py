"""A one-step model of the slave under 4ch control, for autoregressive training *through the slave*.

In autonomous execution the next input a policy sees is not its own prediction Ŝ[t+1] but
what the slave does in 20 ms with the command the prediction makes (the predicted master
M̂[t+1], DESIGN.md §8). In the demonstrations the slave follows the master under 4ch
bilateral control (docs/training.md: its 20 ms step is the master's lead on it, slope 1.00),
so a linear map fitted on them,

``ŝ[t+1] = W · [s[t], m[t+1], 1]``   (normalised units, least squares with a small ridge),

stands in for that answer. With ``TrainConfig.feedback = "slave"`` the rollout feeds
``ŝ[t+1]`` (from the input it was given at step t and its own M̂[t+1]) back inside a
window instead of Ŝ[t+1], and the gradient flows through the map into M̂: the window's
loss is then the loss of the model's own closed loop (through this slave) over N steps,
which the open-loop loss of the model's own Ŝ is not (docs/training.md, "Closed-loop speed").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from bilateral_il.signals import STATE_DIM
from bilateral_il.training.sequences import stack_sequences

#: Ridge on the normalised features (relative to the number of samples).
RIDGE = 1e-4


@dataclass(frozen=True)
class SlaveMap:
    """``ŝ[t+1] = [s[t], m[t+1], 1] @ weight`` in normalised units; ``weight`` is ``(19, 9)``."""

    weight: torch.Tensor
    #: Coefficient of determination of the 20 ms *change* of each S channel on the fitting data.
    r2_step: tuple[float, ...]

    def __call__(self, s: torch.Tensor, m_next: torch.Tensor) -> torch.Tensor:
        ones = torch.ones(*s.shape[:-1], 1, dtype=s.dtype, device=s.device)
        return torch.cat([s, m_next, ones], dim=-1) @ self.weight.to(s.device)  # (..., 9)


def fit_slave_map(model: Any, sequences: Sequence[Any]) -> SlaveMap:
    """Least-squares fit of :class:`SlaveMap` on the 20 ms ``sequences`` (the training split)."""
    s_np, m_np, mask = stack_sequences(sequences)
    with torch.no_grad():
        s = model.normalize_targets(torch.as_tensor(s_np), torch.as_tensor(m_np))  # (B, T, d_out)
    z = s.numpy().astype(np.float64)
    zs, zm = z[..., :STATE_DIM], z[..., STATE_DIM : 2 * STATE_DIM]
    keep = (mask[:, 1:] & mask[:, :-1]).reshape(-1)
    feats = np.concatenate([zs[:, :-1], zm[:, 1:], np.ones_like(zs[:, :-1, :1])], axis=-1)
    feats = feats.reshape(-1, 2 * STATE_DIM + 1)[keep]
    target = zs[:, 1:].reshape(-1, STATE_DIM)[keep]
    gram = feats.T @ feats
    gram += RIDGE * len(feats) * np.eye(gram.shape[0])
    weight = np.linalg.solve(gram, feats.T @ target)  # (19, 9)
    step = target - zs[:, :-1].reshape(-1, STATE_DIM)[keep]
    resid = target - feats @ weight
    r2 = 1.0 - resid.var(axis=0) / np.maximum(step.var(axis=0), 1e-12)
    return SlaveMap(torch.as_tensor(weight, dtype=torch.float32), tuple(float(v) for v in r2))


def _check_through_slave(model: Any) -> None:
    """ValueError unless ``model`` takes S in and predicts S and M (so N > 1 is possible)."""
    if not ("m" in model.output_parts and "s" in model.input_parts and model.can_feed_back):
        raise ValueError(
            f"model {model.kind!r} cannot be trained through the slave (needs S in, S and M out)"
        )


def slave_feedback(model: Any, slave: SlaveMap) -> Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor]:
    """``feedback_fn(x_t, y_t, t_next) → x_{t+1}`` for :meth:`BilateralModel.rollout`.

    ``x_t`` is the normalised input given at step t, ``y_t`` the prediction of step t+1
    (``t_next``, its index, is not needed here). The slave part of the next input is the
    slave's answer to M̂[t+1]; a master part of the input (SM2SM) is M̂[t+1] itself, as at
    run time.
    """
    _check_through_slave(model)
    i_m = model.output_parts.index("m")
    i_s_in = model.input_parts.index("s")

    def fn(x_t: torch.Tensor, y_t: torch.Tensor, t_next: int) -> torch.Tensor:
        m_next = y_t[..., i_m * STATE_DIM : (i_m + 1) * STATE_DIM]
        s_t = x_t[..., i_s_in * STATE_DIM : (i_s_in + 1) * STATE_DIM]
        s_next = slave(s_t, m_next)
        parts = {"s": s_next, "m": m_next}
        return torch.cat([parts[p] for p in model.input_parts], dim=-1)

    return fn


class ErrorFeedback:
    """``feedback="error"``: the slave's answer to the model's *command error*, on the record.

    :func:`slave_feedback` feeds the linear slave's whole answer ŝ[t+1] = W·[s[t], m̂[t+1], 1],
    so every fed state carries the map's own error even where M̂ is exact (R² of τ's 20 ms
    change ≈ 0.6): the model learns to drive a plant that is not the slave
    (docs/training.md). This feeds the recorded state plus the *deviation* that the
    linear slave predicts from the deviations so far:

    ``x[t+1] = s_rec[t+1] + (x[t] − s_rec[t]) · W_s + (m̂[t+1] − m_rec[t+1]) · W_m``

    (normalised units; ``W_s``, ``W_m`` the state and command blocks of :class:`SlaveMap`),
    the map's error dynamics along the demonstration. Where the model commands the recorded
    master, it reads the recorded slave, so the map's own error never enters; where its
    command is off, the state it reads next is off as the slave would be, and the loss on
    the steps after asks it to answer that, as the closed loop will. (At run time the state
    a policy reads is moved by its command errors, not by its state-prediction errors, which
    is what ``feedback="own"`` trains on.)

    :meth:`bind` gives it the rollout's recorded inputs and targets before each rollout.
    """

    def __init__(self, model: Any, slave: SlaveMap) -> None:
        _check_through_slave(model)
        self.input_parts = tuple(model.input_parts)
        self.i_m = model.output_parts.index("m")
        self.i_s = self.input_parts.index("s")
        self.w_s = slave.weight[:STATE_DIM]
        self.w_m = slave.weight[STATE_DIM : 2 * STATE_DIM]
        self._x: torch.Tensor | None = None
        self._y: torch.Tensor | None = None

    def bind(self, x_rec: torch.Tensor, y_rec: torch.Tensor) -> ErrorFeedback:
        """The recorded inputs ``(B, T, d_in)`` and targets ``(B, T, d_out)`` of the next rollout."""
        self._x, self._y = x_rec, y_rec
        return self

    def _part(self, v: torch.Tensor, i: int) -> torch.Tensor:
        return v[..., i * STATE_DIM : (i + 1) * STATE_DIM]

    def __call__(self, x_t: torch.Tensor, y_t: torch.Tensor, t_next: int) -> torch.Tensor:
        if self._x is None or self._y is None:
            raise RuntimeError("ErrorFeedback.bind(x_rec, y_rec) must come before the rollout")
        w_s, w_m = self.w_s.to(x_t.device), self.w_m.to(x_t.device)
        s_rec_prev = self._part(self._x[:, t_next - 1 : t_next], self.i_s)
        s_rec_next = self._part(self._x[:, t_next : t_next + 1], self.i_s)
        m_rec_next = self._part(self._y[:, t_next - 1 : t_next], self.i_m)  # target of step t = M[t+1]
        m_next = self._part(y_t, self.i_m)
        s_next = s_rec_next + (self._part(x_t, self.i_s) - s_rec_prev) @ w_s + (m_next - m_rec_next) @ w_m
        parts = {"s": s_next, "m": m_next}
        return torch.cat([parts[p] for p in self.input_parts], dim=-1)
