"""K LSTM models of one configuration as one batched model (issue 28: candidates in one training).

At the project's sizes (32 hidden units, 1 layer, 240 rows) about four fifths of an
autoregressive step alone are the per-operator overhead of the interpreter and of the LSTM
kernel, one fifth arithmetic (docs/training.md, "Candidates in one training"), so K models
stepped as one cost less than K steps alone (5 for ~2.4x one). :class:`StackedLSTM` holds
the weights of K :class:`~bilateral_il.policies.base.BilateralModel` of one kind and size with a leading K
dimension and steps all K with one batched matrix product per layer (``torch.baddbmm``):
the LSTM cell written out (gate order i, f, g, o as ``nn.LSTM``), the linear head, the
residual "next = current" guess and the feedback, each candidate with its own normalisation
statistics. Nothing mixes the candidates: every operation is per slice of the K dimension,
so candidate k's outputs and gradients are those of model k alone, up to the rounding of a
different kernel (``nn.LSTM`` runs oneDNN's; the tolerance is stated in docs/training.md and
tested in tests/training/test_candidates.py).

Anything global to one training stays per candidate here: the loss is one value per
candidate (:func:`masked_mse_k`), summed only for ``backward`` (each candidate's gradient is
that of its own loss), and gradient-norm clipping uses each candidate's own norm
(:func:`clip_grad_norm_k`). Adam is elementwise, so one Adam over the stacked weights is K
Adams.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from bilateral_il.policies.base import BilateralModel, LSTMState
from bilateral_il.signals import STATE_DIM


def _names(model: BilateralModel) -> list[str]:
    return [n for n, _ in model.named_parameters()]


def _key(name: str) -> str:
    return name.replace(".", "__")  # a ParameterDict key cannot hold dots


class StackedLSTM(nn.Module):
    """The weights of K models of one kind and size, stacked: every parameter ``(K, *shape)``.

    Built from K models (each drawn from its own seed, :func:`~bilateral_il.policies.base.
    make_model`); :meth:`candidate_state` gives candidate k's ``state_dict`` in the models'
    own layout (what its checkpoint holds), :meth:`load_candidate` writes one back.
    """

    def __init__(self, models: Sequence[BilateralModel]) -> None:
        super().__init__()
        if not models:
            raise ValueError("StackedLSTM needs at least one model")
        first = models[0]
        for m in models[1:]:
            if type(m) is not type(first) or m.config != first.config:
                raise ValueError("StackedLSTM stacks models of one kind and config only")
        self.k = len(models)
        self.kind = first.kind
        self.config = first.config
        self.input_parts, self.output_parts = first.input_parts, first.output_parts
        self.can_feed_back = first.can_feed_back
        self.names = _names(first)
        states = [m.state_dict() for m in models]
        self.params = nn.ParameterDict(
            {_key(n): nn.Parameter(torch.stack([s[n].detach() for s in states]).clone()) for n in self.names}
        )
        for b in ("s_mean", "s_std", "m_mean", "m_std"):
            self.register_buffer(b, torch.stack([s[b] for s in states]).clone())  # (K, 9)
        self.register_buffer("_mirror", first._mirror.clone(), persistent=False)
        hid = first.config.hidden_size
        scale = torch.ones(4 * hid)
        scale[2 * hid : 3 * hid] = 2.0  # the cell gate g (nn.LSTM's order: i, f, g, o)
        self.register_buffer("_gate_scale", scale, persistent=False)
        self.num_layers = first.config.num_layers
        self.feedback_layer = first.backbone.lower is not None
        fed = first.input_parts if self.can_feed_back else ()
        self._feed_idx = [first.output_parts.index(p) for p in fed]
        # input channel of each output channel's "next = current" guess (S for a predicted M)
        src = [first.input_parts.index(p if p in first.input_parts else "s") for p in first.output_parts]
        self._guess_src = None if src == list(range(len(first.input_parts))) else src

    # -- candidates' own weights ----------------------------------------------------------
    def p(self, name: str) -> torch.Tensor:
        return self.params[_key(name)]

    def candidate_state(self, k: int) -> dict[str, torch.Tensor]:
        """Candidate k's ``state_dict`` in the layout of its own model (detached copies)."""
        out = {n: self.p(n).detach()[k].clone() for n in self.names}
        for b in ("s_mean", "s_std", "m_mean", "m_std"):
            out[b] = getattr(self, b)[k].clone()
        return out

    @torch.no_grad()
    def load_candidate(self, k: int, state: dict[str, torch.Tensor]) -> None:
        """Write candidate k's weights (and statistics) from a model's ``state_dict``."""
        for n in self.names:
            self.p(n)[k].copy_(state[n])
        for b in ("s_mean", "s_std", "m_mean", "m_std"):
            getattr(self, b)[k].copy_(state[b])

    def feedback(self, y: torch.Tensor) -> torch.Tensor:
        """:meth:`BilateralModel.feedback`: the fed-back channels of a prediction."""
        if len(self._feed_idx) == 1:
            i = self._feed_idx[0]
            return y[..., i * STATE_DIM : (i + 1) * STATE_DIM]
        return torch.cat([y[..., i * STATE_DIM : (i + 1) * STATE_DIM] for i in self._feed_idx], dim=-1)

    # -- one step of all K models ---------------------------------------------------------
    def _weights(self) -> dict[str, Any]:
        """What every step of a rollout reuses, computed once per rollout (the weights change
        only between optimiser steps).

        Per layer ``W^T (K, d + H, 4H)`` (``[W_ih, W_hh]``, one product per step) and
        ``b (K, 1, 4H)``, the cell gate's rows times 2 (tanh(z) = 2 σ(2z) − 1, so one sigmoid
        covers all four gates: torch's tanh costs ~10x its sigmoid on this CPU, docs/training.md);
        the residual guess as ``x_parts · a + b`` per candidate
        (:meth:`BilateralModel.current_guess` written as one affine map), ``b`` folded into the
        head's bias.
        """
        scale = self._gate_scale[:, None]  # (4H, 1)
        layers = []
        for layer in range(self.num_layers):
            w = torch.cat([self.p(f"backbone.lstm.weight_ih_l{layer}"),
                           self.p(f"backbone.lstm.weight_hh_l{layer}")], dim=2)  # (K, 4H, d + H)  # fmt: skip
            b = self.p(f"backbone.lstm.bias_ih_l{layer}") + self.p(f"backbone.lstm.bias_hh_l{layer}")
            layers.append(((w * scale).transpose(1, 2), (b * self._gate_scale)[:, None]))
        head_b = self.p("backbone.head.bias")[:, None]  # (K, 1, d_out)
        a = None
        if self.config.residual:
            a, b0 = self._guess_affine()
            head_b = head_b + b0
        return {"layers": layers, "head_w": self.p("backbone.head.weight").transpose(1, 2), "head_b": head_b,
                "guess_a": a}  # fmt: skip

    def _guess_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`BilateralModel.current_guess` as ``x_parts · a + b`` (x's parts in the order
        of the outputs), ``a, b (K, 1, d_out)``."""
        a, b = [], []
        ones = torch.ones_like(self.s_std)  # (K, 9)
        for p in self.output_parts:
            if p in self.input_parts:  # copied
                a.append(ones)
                b.append(torch.zeros_like(ones))
            else:  # the master from S: ((x σ_s + μ_s) · mirror − μ_m) / σ_m
                a.append(self.s_std * self._mirror / self.m_std)
                b.append((self.s_mean * self._mirror - self.m_mean) / self.m_std)
        return torch.cat(a, dim=-1)[:, None], torch.cat(b, dim=-1)[:, None]

    def _step(self, x: torch.Tensor, state: list[tuple[torch.Tensor, torch.Tensor]], wts: dict[str, Any]):
        """One step: ``x (K, B, d_in)``, per layer ``(h, c)`` each ``(K, B, H)`` → ``(K, B, d_out)``."""
        inp, new = x, []
        for (w, b), (h_prev, c_prev) in zip(wts["layers"], state, strict=True):
            gates = torch.baddbmm(b, torch.cat([inp, h_prev], dim=-1), w)  # (K, B, 4H), g's rows x 2
            i, f, g, o = torch.sigmoid(gates).chunk(4, dim=-1)
            c = f * c_prev + i * (2.0 * g - 1.0)  # g = tanh of the cell gate
            h = o * (2.0 * torch.sigmoid(2.0 * c) - 1.0)  # o · tanh(c)
            new.append((h, c))
            inp = h
        y = torch.baddbmm(wts["head_b"], inp, wts["head_w"])  # (K, B, d_out), the guess's offset in
        if self.feedback_layer:  # head(h) + MLP([h, x])
            z = torch.cat([inp, x], dim=-1)
            z = torch.tanh(torch.baddbmm(self.p("backbone.lower.0.bias")[:, None], z,
                                         self.p("backbone.lower.0.weight").transpose(1, 2)))  # fmt: skip
            y = y + torch.baddbmm(self.p("backbone.lower.2.bias")[:, None], z,
                                  self.p("backbone.lower.2.weight").transpose(1, 2))  # fmt: skip
        if wts["guess_a"] is not None:  # + the "next = current" guess, x's parts in the outputs' order
            src = self._guess_src
            parts = [x[..., i * STATE_DIM : (i + 1) * STATE_DIM] for i in src] if src is not None else [x]
            xs = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
            y = torch.addcmul(y, xs, wts["guess_a"])
        return y, new

    def zero_state(self, rows: int, like: torch.Tensor) -> LSTMState:
        h = like.new_zeros((self.num_layers, self.k, rows, self.config.hidden_size))
        return h, h.clone()

    def rollout(
        self,
        x_rec: torch.Tensor,
        autoregression: int,
        state: LSTMState | None = None,
        *,
        t0: int = 0,
        detach_feedback: bool = False,
        feedback_noise_std: float = 0.0,
        generators: Sequence[torch.Generator] | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """:meth:`BilateralModel.rollout` of all K: ``x_rec (K, B, T, d_in) → y (K, B, T, d_out)``.

        ``state`` is ``(h, c)``, each ``(layers, K, B, H)``. The feedback noise of candidate k
        is drawn from ``generators[k]`` in the order model k alone draws it.
        """
        n = autoregression
        if n < 1:
            raise ValueError(f"autoregression must be >= 1, got {n}")
        if n > 1 and not self.can_feed_back:
            raise ValueError(f"model {self.kind!r} cannot feed back its outputs (N must be 1)")
        if t0 % n:
            raise ValueError(f"t0={t0} must be a multiple of N={n}")
        k, b, t_len, _ = x_rec.shape
        h0, c0 = self.zero_state(b, x_rec) if state is None else state
        layers = [(h0[i], c0[i]) for i in range(self.num_layers)]
        weights = self._weights()
        outputs: list[torch.Tensor] = []
        y_prev: torch.Tensor | None = None
        for t in range(t_len):
            if t % n == 0 or y_prev is None:
                x_t = x_rec[:, :, t]  # (K, B, d_in) recorded state at a window start
            else:
                x_t = self.feedback(y_prev)  # (K, B, d_in) own prediction of step t
                if feedback_noise_std > 0:
                    assert generators is not None, "feedback noise needs one generator per candidate"
                    noise = torch.stack([torch.randn((b, 1, x_t.shape[-1]), generator=g, dtype=x_t.dtype)
                                         for g in generators])[:, :, 0]  # fmt: skip
                    x_t = x_t + feedback_noise_std * noise.to(x_t.device)
            y_t, layers = self._step(x_t, layers, weights)
            outputs.append(y_t)
            y_prev = y_t.detach() if detach_feedback else y_t
        state = (torch.stack([h for h, _ in layers]), torch.stack([c for _, c in layers]))
        return torch.stack(outputs, dim=2), state  # (K, B, T, d_out)


def masked_mse_k(
    y: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """The trainer's masked, channel-weighted MSE of each candidate: ``(K, B, T, d) → (K,)``.

    ``mask`` ``(K, B, T)``; ``weight`` ``(K, d)`` (each candidate's own loss weights) or None.
    """
    sq = (y - target) ** 2
    err = (sq * weight[:, None, None]).mean(dim=-1) if weight is not None else sq.mean(dim=-1)  # (K, B, T)
    return (err * mask).sum(dim=(1, 2)) / mask.sum(dim=(1, 2))


@torch.no_grad()
def clip_grad_norm_k(params: Sequence[torch.Tensor], max_norm: float, active: torch.Tensor | None = None):
    """``clip_grad_norm_`` of each candidate on its own (the K slices of stacked parameters).

    The norm of candidate k is that of the gradients of its own weights (as
    ``torch.nn.utils.clip_grad_norm_`` computes it for the model alone: the 2-norm of the
    per-parameter 2-norms); each candidate's gradients are scaled by
    ``min(1, max_norm / (norm + 1e-6))``. Returns the K norms.
    """
    grads = [p.grad for p in params if p.grad is not None]
    k = grads[0].shape[0]
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(k, -1), 2.0, dim=1) for g in grads])  # (P, K)
    total = torch.linalg.vector_norm(norms, 2.0, dim=0)  # (K,)
    coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef.reshape(k, *([1] * (g.dim() - 1))))
    return total


def supported(cfg) -> str | None:
    """Why a training config cannot run batched (None: it can). The others train one by one."""
    if cfg.autoregression < 2:
        return "N = 1 runs nn.LSTM's fused kernel over the whole sequence already"
    if cfg.feedback != "own":
        return "feedback through the slave model"
    if cfg.ema_decay > 0:
        return "a weight average"
    if cfg.height_shift > 0:
        return "the height shift"
    return None


__all__ = ["StackedLSTM", "clip_grad_norm_k", "masked_mse_k", "supported"]
