"""Configuration of the action-chunking transformer (Bi-ACT style, DESIGN.md §7).

A small transformer reads the last ``history`` slave states (optionally also the master's)
at the policy period and predicts a chunk of the next ``chunk_size`` (S, M) pairs. At run
time the overlapping chunks are combined by temporal ensembling (weights
``exp(−m·i)``, ``i = 0`` the oldest prediction, as LeRobot's ``ACTTemporalEnsembler``) or
executed chunk by chunk. The CVAE latent of ACT is an option (``use_vae``; z = 0 at run
time). Defaults were chosen on the dev protocol (docs/training.md, "ACT").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

#: Policy periods the runner and the compiled loops support, in 1 ms frames.
ALLOWED_PERIOD_STEPS = (10, 20)
#: Run-time execution modes of a chunk.
EXECUTIONS = ("ensemble", "chunk")


@dataclass
class ACTModelFields:
    """The ACT model's sizes and options, with their defaults: the fields :class:`ACTConfig`
    (a checkpoint's model) and the ACT training config share, written once."""

    #: k: future (S, M) pairs predicted per policy step (at the policy period).
    chunk_size: int = 10
    #: Recent slave states the encoder reads (the current one included).
    history: int = 4
    #: Also read the master's recent states (own previous M̂ at run time, recorded M in training).
    use_master: bool = False
    #: Transformer width (d_model).
    dim_model: int = 64
    #: Attention heads (must divide dim_model).
    n_heads: int = 4
    #: Feed-forward width of every transformer layer.
    dim_feedforward: int = 128
    #: Encoder layers over the history tokens.
    n_encoder_layers: int = 2
    #: Decoder layers (chunk queries attending to the encoder).
    n_decoder_layers: int = 1
    #: Dropout in the transformer layers (training only).
    dropout: float = 0.1
    #: Predict the chunk as a change from the "next = current" guess (zero-initialised head).
    residual: bool = True
    #: The CVAE latent of ACT (an encoder over the target chunk in training; z = 0 at run time).
    use_vae: bool = False
    #: Size of the CVAE latent z.
    latent_dim: int = 16
    #: Run time: "ensemble" (temporal ensembling of overlapping chunks, a query every
    #: policy step) or "chunk" (one query per chunk, executed open-loop).
    execution: str = "ensemble"
    #: m of the ensembling weights exp(−m·i), i = 0 the oldest prediction of an instant.
    ensemble_coeff: float = 0.01
    #: Read and predict joint 1's angle (the yaw, about the vertical axis) relative to the
    #: episode's first slave yaw, the pose it started from (docs/tasks.md, "letter"): the
    #: pair's dynamics do not depend on the yaw (gravity acts along that axis), so a task done
    #: wherever the pen starts along the arc (the letter) is the same task at every start.
    relative_yaw: bool = False


@dataclass
class ACTConfig(ACTModelFields):
    """Sizes of the ACT model, its chunk, its execution and its policy period."""

    kind: ClassVar[str] = "act"
    #: Policy period in 1 ms frames (20 = the paper's 20 ms; 10 = Bi-ACT's 100 Hz).
    period_steps: int = 20
    #: Kept for the LSTM models' interface (reports print it): ACT has no autoregression.
    autoregression: int = 1

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in ("chunk_size", "history", "dim_model", "n_heads", "dim_feedforward",
                  "n_encoder_layers", "n_decoder_layers", "latent_dim", "autoregression"):  # fmt: skip
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}.{f} must be an integer >= 1, got {v!r}")
        if self.autoregression != 1:
            raise ValueError(f"{name}.autoregression must be 1 (ACT predicts chunks, not feedback)")
        if self.dim_model % self.n_heads:
            raise ValueError(f"{name}.n_heads ({self.n_heads}) must divide dim_model ({self.dim_model})")
        for f in ("use_master", "residual", "use_vae", "relative_yaw"):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f"{name}.{f} must be a bool, got {getattr(self, f)!r}")
        if not (isinstance(self.dropout, int | float) and 0 <= self.dropout < 1):
            raise ValueError(f"{name}.dropout must be in [0, 1), got {self.dropout!r}")
        if self.execution not in EXECUTIONS:
            raise ValueError(f"{name}.execution must be one of {EXECUTIONS}, got {self.execution!r}")
        c = self.ensemble_coeff
        if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
            raise ValueError(f"{name}.ensemble_coeff must be a finite number, got {c!r}")
        if self.period_steps not in ALLOWED_PERIOD_STEPS:
            raise ValueError(
                f"{name}.period_steps must be one of {ALLOWED_PERIOD_STEPS} (ms), got {self.period_steps!r}"
            )

    @property
    def input_parts(self) -> tuple[str, ...]:
        return ("s", "m") if self.use_master else ("s",)

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON-able dict, with its ``kind``."""
        return {"kind": self.kind, **asdict(self)}
