"""The action-chunking transformer (Bi-ACT style; DESIGN.md §7, docs/training.md "ACT").

Normalised units inside (per-channel statistics of S and M as buffers, like the LSTM
models, saved in ``model.safetensors``). Shapes, with ``h = history``, ``k = chunk_size``,
``d_in = 9 · len(input_parts)``:

- :meth:`ACTModel.predict_chunk`: history ``(B, h, d_in)`` → chunk ``(B, k, 18)``, row ``j``
  the normalised ``[S, M]`` of the policy step ``t + 1 + j``;
- the encoder reads one token per history state (plus one latent token with ``use_vae``),
  the decoder has ``k`` learned queries that attend to the encoder's memory, and a linear
  head maps each query to ``[S, M]``; with ``residual`` the head predicts the change from
  the "next = current" guess of the newest state (zero-initialised, as the LSTM models).
- With ``use_vae`` (ACT's CVAE) a small transformer encodes ``[cls, S[t], chunk]`` to
  ``(μ, log σ²)``; training samples ``z = μ + σ·ε`` and adds the KL term; at run time z = 0.
"""

from __future__ import annotations

import math
from typing import ClassVar

import torch
from torch import nn

from bilateral_il.policies.act.configuration_act import ACTConfig
from bilateral_il.policies.base import POLICIES
from bilateral_il.signals import STATE_DIM, TAU

OUT_DIM = 2 * STATE_DIM  # [S, M]


def _encoder(cfg: ACTConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        cfg.dim_model, cfg.n_heads, cfg.dim_feedforward, cfg.dropout, batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


@POLICIES.register("act")
class ACTModel(nn.Module):
    """Recent S (and optionally M) → a chunk of ``k`` future (S, M) pairs."""

    kind: ClassVar[str] = "act"
    config_class: ClassVar[type[ACTConfig]] = ACTConfig
    output_parts: ClassVar[tuple[str, ...]] = ("s", "m")

    def __init__(self, config: ACTConfig) -> None:
        super().__init__()
        self.config = config
        d = config.dim_model
        self.input_parts = config.input_parts
        d_in = STATE_DIM * len(self.input_parts)
        self.in_proj = nn.Linear(d_in, d)
        self.pos = nn.Parameter(torch.zeros(config.history, d))
        self.encoder = _encoder(config, config.n_encoder_layers)
        self.queries = nn.Parameter(torch.zeros(config.chunk_size, d))
        dec_layer = nn.TransformerDecoderLayer(
            d, config.n_heads, config.dim_feedforward, config.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(dec_layer, config.n_decoder_layers)
        self.out_norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, OUT_DIM)
        if config.use_vae:
            self.latent_in = nn.Linear(config.latent_dim, d)
            self.vae_state = nn.Linear(d_in, d)
            self.vae_chunk = nn.Linear(OUT_DIM, d)
            self.vae_cls = nn.Parameter(torch.zeros(1, d))
            self.vae_pos = nn.Parameter(torch.zeros(config.chunk_size + 2, d))
            self.vae_encoder = _encoder(config, 1)
            self.vae_out = nn.Linear(d, 2 * config.latent_dim)
        mirror = torch.ones(STATE_DIM)
        mirror[TAU] = -1.0
        self.register_buffer("_mirror", mirror, persistent=False)
        for part in ("s", "m"):
            self.register_buffer(f"{part}_mean", torch.zeros(STATE_DIM))
            self.register_buffer(f"{part}_std", torch.ones(STATE_DIM))
        if self.pos.device.type != "meta":  # (a meta build only reads the shapes; drawing there
            self.init_weights(torch.Generator().manual_seed(0))  # costs ~1.3 s of one-time imports)

    # -- weights ---------------------------------------------------------------------------
    @torch.no_grad()
    def init_weights(self, generator: torch.Generator) -> None:
        """Draw every weight from ``generator`` (never the global RNG).

        Matrices ``U(±sqrt(6 / (fan_in + fan_out)))`` (Xavier, as ``nn.Transformer``
        initialises them), positional embeddings and queries ``N(0, 0.02²)``, biases 0,
        layer norms 1; with ``residual`` the head starts at zero (the "next = current" guess).
        """
        for name, p in self.named_parameters():
            if name in ("pos", "queries", "vae_cls", "vae_pos"):
                p.copy_(0.02 * torch.randn(p.shape, generator=generator))
            elif p.dim() >= 2:
                fan_out, fan_in = p.shape[0], p.shape[1]
                a = math.sqrt(6.0 / (fan_in + fan_out))
                p.uniform_(-a, a, generator=generator)
            elif "norm" in name and name.endswith("weight"):
                p.fill_(1.0)
            else:
                p.zero_()
        if self.config.residual:
            self.head.weight.zero_()
            self.head.bias.zero_()

    # -- normalisation (the LSTM models' interface) -----------------------------------------
    def set_normalization(self, stats: dict[str, torch.Tensor]) -> None:
        """Copy ``s_mean, s_std, m_mean, m_std`` (each ``(9,)``) into the buffers."""
        with torch.no_grad():
            for name in ("s_mean", "s_std", "m_mean", "m_std"):
                getattr(self, name).copy_(torch.as_tensor(stats[name], dtype=torch.float32))

    def normalize(self, x: torch.Tensor, part: str) -> torch.Tensor:
        """Physical ``(..., 9)`` of part ``"s"`` or ``"m"`` → normalised."""
        return (x - getattr(self, f"{part}_mean")) / getattr(self, f"{part}_std")

    def denormalize_outputs(self, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised ``(..., 18)`` → physical ``(s_hat, m_hat)``, each ``(..., 9)``."""
        s = y[..., :STATE_DIM] * self.s_std + self.s_mean
        m = y[..., STATE_DIM:] * self.m_std + self.m_mean
        return s, m

    def current_guess(self, x_last: torch.Tensor) -> torch.Tensor:
        """The "next = current" guess ``(B, d_in) → (B, 18)``, normalised.

        S is copied; M is the input M when there is one, else ``[θ_s, ω_s, −τ_s]``
        (θ_m ≈ θ_s and τ_m ≈ −τ_s under 4ch bilateral control, paper eqs. 1, 2).
        """
        s = x_last[..., :STATE_DIM]
        if self.config.use_master:
            m = x_last[..., STATE_DIM : 2 * STATE_DIM]
        else:
            s_phys = s * self.s_std + self.s_mean
            m = (s_phys * self._mirror - self.m_mean) / self.m_std
        return torch.cat([s, m], dim=-1)

    # -- forward ---------------------------------------------------------------------------
    def encode_latent(self, x: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """CVAE encoder: history ``(B, h, d_in)`` and chunk ``(B, k, 18)`` → ``(μ, log σ²)``."""
        b = x.shape[0]
        tokens = torch.cat(
            [self.vae_cls.expand(b, 1, -1), self.vae_state(x[:, -1:]), self.vae_chunk(target)], dim=1
        )
        h = self.vae_encoder(tokens + self.vae_pos)
        mu, logvar = self.vae_out(h[:, 0]).chunk(2, dim=-1)
        return mu, logvar

    def query_prefix(self) -> torch.Tensor:
        """The first decoder layer's self-attention over the learned queries, ``(1, k, d)``.

        It reads only the weights (the queries are the same for every input), so a run, whose
        weights do not change, computes it once (:class:`~bilateral_il.policies.act.policy_act.
        ACTPolicy`) and hands it to :meth:`predict_chunk`: the same numbers, bit for bit
        (tested), one block fewer per query.
        """
        first = self.decoder.layers[0]
        q = self.queries[None]
        return q + first._sa_block(first.norm1(q), None, None)

    def _decode(self, memory: torch.Tensor, prefix: torch.Tensor) -> torch.Tensor:
        """``self.decoder(queries, memory)`` from the first layer's :meth:`query_prefix` on
        (each layer as ``nn.TransformerDecoderLayer`` with ``norm_first``)."""
        first = self.decoder.layers[0]
        h = prefix.expand(memory.shape[0], -1, -1)
        h = h + first._mha_block(first.norm2(h), memory, None, None)
        h = h + first._ff_block(first.norm3(h))
        for layer in self.decoder.layers[1:]:
            h = layer(h, memory)
        return h if self.decoder.norm is None else self.decoder.norm(h)

    def predict_chunk(
        self, x: torch.Tensor, z: torch.Tensor | None = None, prefix: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Normalised history ``(B, h, d_in)`` → normalised chunk ``(B, k, 18)``.

        ``z`` ``(B, latent_dim)`` is the CVAE latent (``use_vae`` only; None = 0, run time).
        ``prefix``: :meth:`query_prefix` of these weights (run time; None: computed here).
        """
        b = x.shape[0]
        tokens = self.in_proj(x) + self.pos  # (B, h, d)
        if self.config.use_vae:
            if z is None:
                z = torch.zeros(b, self.config.latent_dim, dtype=x.dtype, device=x.device)
            tokens = torch.cat([self.latent_in(z)[:, None], tokens], dim=1)  # (B, 1 + h, d)
        memory = self.encoder(tokens)
        if prefix is not None:
            y = self.head(self.out_norm(self._decode(memory, prefix)))
        else:
            q = self.queries.expand(b, -1, -1)  # (B, k, d)
            y = self.head(self.out_norm(self.decoder(q, memory)))  # (B, k, 18)
        if self.config.residual:
            y = y + self.current_guess(x[:, -1])[:, None]
        return y

    def forward(self, x: torch.Tensor, target: torch.Tensor | None = None):
        """Training forward: ``(chunk, μ, log σ²)``; μ, log σ² are None without the CVAE."""
        if self.config.use_vae and target is not None:
            mu, logvar = self.encode_latent(x, target)
            eps = torch.randn_like(mu)
            z = mu + torch.exp(0.5 * logvar) * eps
            return self.predict_chunk(x, z), mu, logvar
        return self.predict_chunk(x), None, None
