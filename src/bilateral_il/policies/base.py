"""LSTM backbone, the shared model class, the policy registry (paper Sec. III-B, DESIGN.md §7).

Every model maps a 20 ms sequence of robot states to the states one step later:

- ``s2m``:   S[t] → M[t+1]
- ``sm2sm``: (S[t], M[t]) → (S[t+1], M[t+1])
- ``s2sm``:  S[t] → (S[t+1], M[t+1])

A model is an LSTM with a linear head. Normalisation lives inside the model's boundary:
:meth:`BilateralModel.forward` takes and returns physical units (rad, rad/s, N m); the
per-channel statistics are buffers, saved in ``model.safetensors`` with the weights.
Training works one level down, in normalised units (:meth:`BilateralModel.rollout`), so
that the loss is the MSE in normalised units (DESIGN.md §6).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import ClassVar

import torch
from torch import nn

from bilateral_il.registry import Registry
from bilateral_il.signals import STATE_DIM, TAU

#: Model classes by kind (``"s2m"``, ``"sm2sm"``, ``"s2sm"``); see :func:`make_model`.
POLICIES: Registry[type[BilateralModel]] = Registry("policy model")

LSTMState = tuple[torch.Tensor, torch.Tensor]


@dataclass
class PolicyConfig:
    """Sizes of the LSTM backbone and the autoregression number N (DESIGN.md §7).

    Defaults (1 layer × 32 hidden) were chosen by experiment, see ``docs/training.md``:
    on 15 demonstrations they beat 2 × 64 at equal wall time and every configuration of
    the paper's Table I trains in under 3 minutes on a 2-core CPU.
    """

    kind: ClassVar[str] = ""
    #: LSTM hidden units per layer.
    hidden_size: int = 32
    #: Number of stacked LSTM layers.
    num_layers: int = 1
    #: Autoregression number N: window length in 20 ms steps; N = 1 is teacher forcing.
    autoregression: int = 1
    #: Predict the change: output = "next = current" guess + linear head (see
    #: :meth:`BilateralModel.predict`). Trains far faster than predicting the state itself.
    residual: bool = True
    #: The layer under the LSTM: ``"linear"`` (the paper's head on the hidden state) or
    #: ``"feedback"``: memory upstream, a memoryless layer downstream, after the lab's later
    #: models (arXiv 2411.12255, 2602.06620): ``head(h) + MLP([h, x])``, a one-hidden-layer
    #: tanh MLP of the LSTM's output and the *current* input, so that the re-anchoring on
    #: the measured state does not pass through the memory (docs/training.md, issue 24).
    lower: str = "linear"

    def __post_init__(self) -> None:
        if not isinstance(self.residual, bool):
            raise ValueError(f"{type(self).__name__}.residual must be a bool, got {self.residual!r}")
        if self.lower not in ("linear", "feedback"):
            raise ValueError(
                f"{type(self).__name__}.lower must be 'linear' or 'feedback', got {self.lower!r}"
            )
        for name in ("hidden_size", "num_layers", "autoregression"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be an integer >= 1, got {value!r}")

    def to_dict(self) -> dict[str, int | str | bool]:
        """The config as JSON-able dict, with its ``kind``."""
        return {"kind": self.kind, **asdict(self)}


class LSTMBackbone(nn.Module):
    """Stacked LSTM followed by a linear head: ``(B, T, d_in) → (B, T, d_out)``."""

    def __init__(
        self, input_dim: int, output_dim: int, hidden_size: int, num_layers: int, lower: str = "linear"
    ) -> None:
        super().__init__()
        self.lstm = nn.LSTM(input_dim, hidden_size, num_layers, batch_first=True)
        self.head = nn.Linear(hidden_size, output_dim)
        # "feedback": a memoryless layer of [h, x] beside the head (PolicyConfig.lower)
        self.lower = (
            nn.Sequential(
                nn.Linear(hidden_size + input_dim, hidden_size), nn.Tanh(), nn.Linear(hidden_size, output_dim)
            )  # fmt: skip
            if lower == "feedback"
            else None
        )

    def forward(self, x: torch.Tensor, state: LSTMState | None = None) -> tuple[torch.Tensor, LSTMState]:
        h, state = self.lstm(x, state)  # (B, T, hidden)
        y = self.head(h)  # (B, T, d_out)
        if self.lower is not None:
            y = y + self.lower(torch.cat([h, x], dim=-1))
        return y, state


class BilateralModel(nn.Module):
    """An LSTM policy model; subclasses name what goes in and what comes out.

    ``input_parts`` and ``output_parts`` are tuples of ``"s"`` (slave S) and ``"m"``
    (master M), each a 9-vector ``[θ1..3, ω1..3, τ1..3]``; the input and output vectors are
    their concatenations in that order. A model whose inputs are all among its outputs can
    feed its predictions back (autoregression, N > 1).
    """

    kind: ClassVar[str] = ""
    config_class: ClassVar[type[PolicyConfig]] = PolicyConfig
    input_parts: ClassVar[tuple[str, ...]] = ()
    output_parts: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = LSTMBackbone(
            STATE_DIM * len(self.input_parts),
            STATE_DIM * len(self.output_parts),
            config.hidden_size,
            config.num_layers,
            config.lower,
        )
        if config.residual:  # start exactly at the "next = current" guess
            for last in self._last_layers():
                nn.init.zeros_(last.weight)
                nn.init.zeros_(last.bias)
        mirror = torch.ones(STATE_DIM)
        mirror[TAU] = -1.0
        self.register_buffer("_mirror", mirror, persistent=False)
        # Normalisation statistics (DESIGN.md §6); identity until set_normalization().
        for part in ("s", "m"):
            self.register_buffer(f"{part}_mean", torch.zeros(STATE_DIM))
            self.register_buffer(f"{part}_std", torch.ones(STATE_DIM))

    @torch.no_grad()
    def init_weights(self, generator: torch.Generator) -> None:
        """Draw every weight from ``generator``, with PyTorch's default distributions.

        LSTM and linear layers alike: ``U(-1/sqrt(fan), 1/sqrt(fan))`` with ``fan`` the
        hidden size (LSTM) or the input width (linear weight and bias), as
        ``nn.LSTM.reset_parameters`` and ``nn.Linear.reset_parameters`` draw them. A
        residual model's head starts at zero (the "next = current" guess).
        """
        lstm, head = self.backbone.lstm, self.backbone.head
        k = 1.0 / math.sqrt(lstm.hidden_size)
        for w in lstm.parameters():
            w.uniform_(-k, k, generator=generator)
        linears = [head] + ([m for m in self.backbone.lower if isinstance(m, nn.Linear)]
                            if self.backbone.lower is not None else [])  # fmt: skip
        for lin in linears:
            k = 1.0 / math.sqrt(lin.in_features)
            lin.weight.uniform_(-k, k, generator=generator)
            lin.bias.uniform_(-k, k, generator=generator)
        if self.config.residual:
            for last in self._last_layers():
                last.weight.zero_()
                last.bias.zero_()

    def _last_layers(self) -> list[nn.Linear]:
        """The layers whose zero weights make the model start at the "next = current" guess."""
        out = [self.backbone.head]
        if self.backbone.lower is not None:
            out.append(self.backbone.lower[-1])
        return out

    # -- normalisation -------------------------------------------------------------------
    def set_normalization(self, stats: dict[str, torch.Tensor]) -> None:
        """Copy ``s_mean, s_std, m_mean, m_std`` (each ``(9,)``) into the buffers."""
        with torch.no_grad():
            for name in ("s_mean", "s_std", "m_mean", "m_std"):
                getattr(self, name).copy_(torch.as_tensor(stats[name], dtype=torch.float32))

    def _stats(self, parts: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        mean = torch.cat([getattr(self, f"{p}_mean") for p in parts])
        std = torch.cat([getattr(self, f"{p}_std") for p in parts])
        return mean, std

    def normalize_inputs(self, s: torch.Tensor, m: torch.Tensor | None) -> torch.Tensor:
        """Physical ``S`` (and ``M``) ``(..., 9)`` → normalised model input ``(..., d_in)``."""
        parts = {"s": s, "m": m}
        if any(parts[p] is None for p in self.input_parts):
            raise ValueError(f"model {self.kind!r} needs inputs {self.input_parts}")
        x = torch.cat([parts[p] for p in self.input_parts], dim=-1)
        mean, std = self._stats(self.input_parts)
        return (x - mean) / std

    def normalize_targets(self, s: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """Physical ``S``, ``M`` ``(..., 9)`` → normalised target vector ``(..., d_out)``."""
        parts = {"s": s, "m": m}
        y = torch.cat([parts[p] for p in self.output_parts], dim=-1)
        mean, std = self._stats(self.output_parts)
        return (y - mean) / std

    def denormalize_outputs(self, y: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor]:
        """Normalised output ``(..., d_out)`` → physical ``(s_hat or None, m_hat)``."""
        mean, std = self._stats(self.output_parts)
        y = y * std + mean
        out: dict[str, torch.Tensor | None] = {"s": None, "m": None}
        for i, p in enumerate(self.output_parts):
            out[p] = y[..., i * STATE_DIM : (i + 1) * STATE_DIM]
        m_hat = out["m"]
        assert m_hat is not None  # every model predicts M
        return out["s"], m_hat

    # -- one step -------------------------------------------------------------------------
    def current_guess(self, x: torch.Tensor) -> torch.Tensor:
        """The "next state = current state" guess, normalised ``(..., d_in) → (..., d_out)``.

        A predicted part that is also an input is copied. The master, when only S is an
        input (S2M, S2SM), is guessed as ``[θ_s, ω_s, −τ_s]``: under 4ch bilateral control
        θ_m ≈ θ_s and τ_m ≈ −τ_s (paper eqs. 1, 2).
        """
        parts = {p: x[..., i * STATE_DIM : (i + 1) * STATE_DIM] for i, p in enumerate(self.input_parts)}
        out = []
        for p in self.output_parts:
            if p in parts:
                out.append(parts[p])
            else:  # p == "m" from S: mirror the torques, renormalise with M's statistics
                s_phys = parts["s"] * self.s_std + self.s_mean
                out.append((s_phys * self._mirror - self.m_mean) / self.m_std)
        return torch.cat(out, dim=-1)

    def predict(self, x: torch.Tensor, state: LSTMState | None = None) -> tuple[torch.Tensor, LSTMState]:
        """Normalised inputs ``(B, T, d_in)`` → normalised predictions ``(B, T, d_out)``.

        With ``config.residual`` the linear head predicts the change from
        :meth:`current_guess`; otherwise it predicts the next state directly.
        """
        y, state = self.backbone(x, state)  # (B, T, d_out)
        if self.config.residual:
            y = y + self.current_guess(x)
        return y, state

    # -- autoregression ------------------------------------------------------------------
    @property
    def can_feed_back(self) -> bool:
        """Whether every input part is also predicted, so N > 1 is possible."""
        return all(p in self.output_parts for p in self.input_parts)

    def feedback(self, y: torch.Tensor) -> torch.Tensor:
        """Next input from a normalised prediction ``(..., d_out) → (..., d_in)``.

        Inputs and outputs of the same part share their statistics, so feeding back is a
        selection of channels (SM2SM: Ŝ and M̂; S2SM: Ŝ).
        """
        idx = [self.output_parts.index(p) for p in self.input_parts]
        return torch.cat([y[..., i * STATE_DIM : (i + 1) * STATE_DIM] for i in idx], dim=-1)

    def rollout(
        self,
        x_rec: torch.Tensor,
        autoregression: int,
        state: LSTMState | None = None,
        *,
        t0: int = 0,
        detach_feedback: bool = False,
        feedback_noise_std: float = 0.0,
        generator: torch.Generator | None = None,
        feedback_fn: Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, LSTMState]:
        """Autoregressive rollout in normalised units (DESIGN.md §7).

        Parameters
        ----------
        x_rec : torch.Tensor
            ``(B, T, d_in)`` recorded, normalised inputs for steps ``t0 … t0+T-1``.
        autoregression : int
            N: the sequence is cut into consecutive windows of N steps (counted from step
            0 of the whole sequence, so ``t0`` must be a multiple of N). In each window the
            first input is the recorded one, every later input is the model's own
            prediction of the step before. N = 1 is teacher forcing.
        state : tuple of torch.Tensor, optional
            LSTM ``(h, c)``; it runs on across windows (and across calls, for truncated
            BPTT).
        t0 : int
            Index of the first step within the whole sequence.
        detach_feedback : bool
            If True, fed-back predictions are detached. The default keeps the gradient
            through them (backpropagation through the feedback loop, as an unrolled
            recurrent net), which is what makes the model learn to correct its own errors.
        feedback_noise_std : float
            Std of Gaussian noise (normalised units) added to every fed-back prediction
            (training only; ``generator`` seeds it). 0 = none.
        generator : torch.Generator, optional
            Random generator for ``feedback_noise_std``.
        feedback_fn : callable, optional
            ``feedback_fn(x_t, y_t, t + 1) → x_{t+1}``: the next input from the input given at
            step t, the prediction of step t+1 and that step's index within ``x_rec`` (training
            through a slave model, :mod:`bilateral_il.training.slave_model`). Default:
            :meth:`feedback` of ``y_t``.

        Returns
        -------
        y : torch.Tensor
            ``(B, T, d_out)`` normalised predictions of the states at ``t0+1 … t0+T``.
        state : tuple of torch.Tensor
            LSTM state after the last step.
        """
        if autoregression < 1:
            raise ValueError(f"autoregression must be >= 1, got {autoregression}")
        if autoregression > 1 and not self.can_feed_back:
            raise ValueError(f"model {self.kind!r} cannot feed back its outputs (N must be 1)")
        if t0 % autoregression:
            raise ValueError(f"t0={t0} must be a multiple of N={autoregression}")
        if autoregression == 1:
            return self.predict(x_rec, state)  # one fused LSTM call over all steps
        outputs: list[torch.Tensor] = []
        y_prev: torch.Tensor | None = None
        x_t = x_rec[:, :1]
        for t in range(x_rec.shape[1]):
            if t % autoregression == 0 or y_prev is None:
                x_t = x_rec[:, t : t + 1]  # (B, 1, d_in) recorded state at a window start
            else:  # (B, 1, d_in) own prediction of step t (or the slave's answer to it)
                x_t = self.feedback(y_prev) if feedback_fn is None else feedback_fn(x_t, y_prev, t)
                if feedback_noise_std > 0:
                    noise = torch.randn(x_t.shape, generator=generator, dtype=x_t.dtype)
                    x_t = x_t + feedback_noise_std * noise.to(x_t.device)
            y_t, state = self.predict(x_t, state)  # (B, 1, d_out)
            outputs.append(y_t)
            y_prev = y_t.detach() if detach_feedback else y_t
        return torch.cat(outputs, dim=1), state  # (B, T, d_out)

    def forward(
        self,
        s: torch.Tensor,
        m: torch.Tensor | None = None,
        *,
        autoregression: int = 1,
        state: LSTMState | None = None,
    ) -> tuple[torch.Tensor | None, torch.Tensor, LSTMState]:
        """Physical units in and out: ``S[0..T-1]`` (and ``M``) ``(B, T, 9)`` → predictions.

        Returns ``(s_hat, m_hat, state)`` with ``s_hat``/``m_hat`` ``(B, T, 9)`` the
        predictions of steps ``1..T`` (``s_hat`` is None for S2M).
        """
        x = self.normalize_inputs(s, m)  # (B, T, d_in)
        y, state = self.rollout(x, autoregression, state)
        s_hat, m_hat = self.denormalize_outputs(y)
        return s_hat, m_hat, state


def make_model(config: PolicyConfig, generator: torch.Generator | None = None) -> BilateralModel:
    """Build the registered model for ``config.kind``.

    With ``generator`` the initial weights are drawn from it (:meth:`BilateralModel.init_weights`),
    so a run's weights depend on its own seed only, never on the global torch RNG.
    """
    cls = POLICIES.get(config.kind)
    model = cls(config)
    if generator is not None:
        model.init_weights(generator)
    return model


def make_config(kind: str, **fields: int | bool) -> PolicyConfig:
    """Build and validate the config of model ``kind`` (UserError for an unknown kind)."""
    cls = POLICIES.get(kind)
    return cls.config_class(**fields)
