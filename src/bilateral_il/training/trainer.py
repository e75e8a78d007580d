"""Training of the LSTM models: config, data, model, top to bottom (paper Sec. III-B, DESIGN.md §7).

The training episodes are cut into their 20 phase-shifted 20 ms sequences (T = 650 steps for
13 s). What one batch row is depends on the recipe (:func:`default_recipe`, chosen on the
dev protocol): S2SM with N >= 2 trains on whole sequences (B = 20 × episodes, the LSTM state
running on) with 100-step truncated BPTT and 60 epochs; every other configuration cuts the
sequences into 100-step segments, each its own row starting from a zero LSTM state, for
:data:`DEFAULT_EPOCHS`. An epoch is one Adam step per truncated-BPTT chunk of the whole
batch (one full-batch step without TBPTT). The loss is the MSE in normalised units over
every prediction of the autoregressive rollout (:meth:`BilateralModel.rollout`), each
channel weighted by 1 / variance of its one-step change (``loss_weighting="delta"``,
:func:`delta_weights`). Validation runs on held-out episodes (whole sequences) in the
model's own autoregressive mode (N) and, for reference, teacher-forced; the checkpoint keeps
the lowest-validation-loss epoch (``select="val"``), and training stops early after
``patience`` epochs without improvement. The epoch loop, resume, Ctrl-C and the checkpoint
are :mod:`bilateral_il.training.loop`'s, shared with ACT's trainer.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bilateral_il.errors import UserError, require
from bilateral_il.policies import BilateralModel, PolicyConfig, make_config, make_model
from bilateral_il.policies.normalization import STD_FLOOR
from bilateral_il.signals import STATE_DIM, TAU
from bilateral_il.training.augment import height_shift_directions, jitter_inputs, shift_windows, speed_changed
from bilateral_il.training.loop import (  # noqa: F401 (METRICS_FILE, SNAPSHOT_DIR, check_out_dir: re-exported)
    METRICS_FILE,
    SNAPSHOT_DIR,
    Run,
    TrainResult,
    check_out_dir,
    cosine_schedule,
    deterministic_algorithms,
    finish,
    load_for_training,
    prepare_run,
    resolve_device,
    results_block,
    run_epochs,
    save_snapshot,
)
from bilateral_il.training.normalization import compute_norm_stats
from bilateral_il.training.provenance import dataset_fingerprint, demonstration_references, task_block
from bilateral_il.training.sequences import (
    EpisodeLike,
    make_sequences,
    split_episodes,
    stack_sequences,
)

#: Default epochs per autoregression number N, chosen so every one of the paper's seven
#: configurations trains in under 3 minutes on a 2-core CPU (docs/training.md). The paper
#: trained 1000 / 3000 / 4000 epochs for N = 1 / 5 / 10 on an RTX 2080 (Table I).
DEFAULT_EPOCHS = {1: 400, 2: 300}

#: The recipe chosen on the closed-loop dev protocol for S2SM with N >= 2 (docs/training.md,
#: "Dev study"): whole sequences (the LSTM state runs on, DESIGN.md §7), 100-step truncated
#: BPTT, 60 epochs, keep the lowest-validation-loss epoch (under the linear command hold
#: this beat keeping the last epoch: 34/108 against 4/108 strict dev runs over 3 seeds, N = 5
#: and 10). Every other configuration keeps the recipe below (100-step zero-state
#: segments, lowest validation loss), where whole sequences were worse. The input noise
#: sets the closed loop's speed (docs/training.md, "Closed-loop speed"), and so does N:
#: at 0.05 S2SM N = 5 swung 1.15-1.30x too slowly on the dev protocol, at 0.1 0.87-1.06x
#: (strict 26/90 against 12/90 over 3 training seeds), while N = 10 already kept the speed
#: at 0.05 (6/18) and over-swung at 0.1 (0/18, amplitude 1.24-1.78x): see
#: :data:`S2SM_AR_NOISE`.
S2SM_AR_RECIPE: dict[str, Any] = {"segment_steps": None, "tbptt_steps": 100, "select": "val", "epochs": 60,
                                  "input_noise_std": 0.1}  # fmt: skip
#: Input noise of the S2SM recipe by N (the first N at or below the model's): 0.1 from N = 2,
#: 0.05 from N = 10 (chosen on the dev protocol; docs/training.md, "Closed-loop speed").
S2SM_AR_NOISE: dict[int, float] = {2: 0.1, 10: 0.05}
#: Noise on the τ2 input of the S2SM recipe by N, as :data:`S2SM_AR_NOISE`: 0.3 from N = 2 (it
#: ends the pressure's runaway; with ``train``'s race, strict on the dev protocol 56/120 against
#: 39/120 for N = 5 and 70/120 against 53/120 for N = 10: docs/training.md "The force channel's copy").
S2SM_AR_TAU_NOISE: dict[int, float] = {2: 0.3}
#: Recipe of every other configuration (the fields a TrainConfig left at "auto" take).
BASE_RECIPE: dict[str, Any] = {"segment_steps": 100, "tbptt_steps": None, "select": "val", "epochs": None,
                               "input_noise_std": 0.05, "tau_noise_std": 0.0}  # fmt: skip

#: Marks a field whose default depends on the model and N (resolved in ``__post_init__``).
AUTO = "auto"


def by_n(table: dict[int, Any], autoregression: int) -> Any:
    """A table's value for N: that of the largest tabulated N at or below it."""
    return table[max(k for k in table if k <= autoregression)]


def default_recipe(model: str, autoregression: int) -> dict[str, Any]:
    """The dev-chosen defaults of ``segment_steps, tbptt_steps, select, epochs, input_noise_std,
    tau_noise_std``."""
    if model == "s2sm" and autoregression >= 2:
        noise, tau = by_n(S2SM_AR_NOISE, autoregression), by_n(S2SM_AR_TAU_NOISE, autoregression)
        return dict(S2SM_AR_RECIPE, input_noise_std=noise, tau_noise_std=tau)
    return dict(BASE_RECIPE)


def default_epochs(autoregression: int) -> int:
    """Default epoch budget for N (the nearest tabulated N at or below it)."""
    return by_n(DEFAULT_EPOCHS, autoregression)


@dataclass
class TrainConfig:
    """Every training hyperparameter, with the defaults used by ``bilateral-il train``."""

    #: Model kind: "s2m", "sm2sm" or "s2sm".
    model: str = "s2sm"
    #: Autoregression number N (window length in 20 ms steps); 1 = teacher forcing.
    autoregression: int = 1
    #: LSTM hidden units per layer.
    hidden_size: int = 32
    #: Stacked LSTM layers.
    num_layers: int = 1
    #: The layer under the LSTM (:attr:`PolicyConfig.lower`): "linear" or "feedback".
    lower: str = "linear"
    #: Maximum epochs (full-batch steps); None = :data:`DEFAULT_EPOCHS` for N; "auto" =
    #: :func:`default_recipe` (60 for S2SM with N >= 2, else None).
    epochs: int | None | str = AUTO
    #: Adam learning rate at the start of the cosine schedule.
    lr: float = 1e-2
    #: The cosine schedule ends at ``lr * lr_final_ratio``.
    lr_final_ratio: float = 0.05
    #: Adam weight decay (L2).
    weight_decay: float = 0.0
    #: Clip the gradient's global norm to this (0 = no clipping).
    grad_clip: float = 1.0
    #: Std of Gaussian noise added to the recorded inputs, in normalised units (0 = off);
    #: "auto" = :func:`default_recipe` (S2SM with 2 <= N < 10: 0.1, else 0.05).
    input_noise_std: float | str = AUTO
    #: Std of more Gaussian noise on the τ inputs of the joints ``tau_noise_joints`` alone, on
    #: top of ``input_noise_std`` (normalised units; 0 = off): the force loop through the model
    #: is near an integrator when it copies the measured τ (docs/training.md, "The force
    #: channel's copy"); the noise makes it lean on its memory and the posture instead.
    #: "auto" = :func:`default_recipe` (S2SM with N >= 2: 0.3, else 0).
    tau_noise_std: float | str = AUTO
    #: The joints (1-3) whose τ inputs get ``tau_noise_std``: joint 2, the vertical axis of
    #: the pen's pressure (noise on τ1 as well loses the swing: docs/training.md).
    tau_noise_joints: list[int] = field(default_factory=lambda: [2])
    #: Stop after this many epochs without a better validation loss (0 = never).
    patience: int = 100
    #: Evaluate on the validation episodes every this many epochs (and at the last).
    eval_every: int = 5
    #: Seed of the weights, the split and the input noise.
    seed: int = 0
    #: Seed of the train/validation split alone (None = ``seed``): to tell the lottery of the
    #: initial weights from that of the split (docs/training.md, issue 24).
    split_seed: int | None = None
    #: 1 ms frames per model step (20 ms policy period).
    stride: int = 20
    #: Validation episodes per paper height (if every episode's meta has paper_height_mm);
    #: 0 = no validation: every demonstration trains, and the "val-best" weights are those of
    #: the lowest loss on the training sequences (docs/training.md, "Every demonstration").
    val_per_height: int = 1
    #: Fraction of episodes for validation when the heights are not known.
    val_fraction: float = 0.2
    #: Floor on each channel's std for normalisation, in the channel's unit.
    std_floor: float = STD_FLOOR
    #: Truncated BPTT chunk length in steps (rounded up to a multiple of N); None = full;
    #: "auto" = :func:`default_recipe`.
    tbptt_steps: int | None | str = AUTO
    #: Train on segments of this many steps (each from a zero LSTM state; rounded up to a
    #: multiple of N); None = whole sequences; "auto" = :func:`default_recipe`.
    #: Validation always runs whole sequences.
    segment_steps: int | None | str = AUTO
    #: Loss weights per channel: "delta" (1 / variance of the one-step change, see
    #: :func:`delta_weights`) or "none" (plain normalised MSE).
    loss_weighting: str = "delta"
    #: Detach the fed-back predictions (default False: gradients flow through them).
    detach_feedback: bool = False
    #: Std of Gaussian noise added to every fed-back prediction in training (normalised
    #: units; N > 1 only; 0 = off), so the model learns to pull its own errors back.
    feedback_noise_std: float = 0.0
    #: Also write a complete checkpoint ``snapshots/epoch_NNNN/`` every this many epochs
    #: (0 = off), to select among epochs by the closed-loop dev score (docs/training.md).
    snapshot_every: int = 0
    #: Shift every recorded input by a random whole number of 1 ms frames in
    #: ``[-J, +J]`` against its target (fresh each epoch; 0 = off), so the model sees a
    #: measured state that leads or lags the demonstration as it does in closed loop.
    input_jitter_ms: int = 0
    #: Replace every recorded input by the state δ ms earlier, δ drawn uniformly from
    #: ``[0, L]`` per row and step (fresh each epoch; 0 = off): the policy latency between
    #: measuring S_res and the command (RunSettings.policy_latency_ms), so the model learns
    #: to predict its 20 ms step ahead of a state that is up to L ms old.
    input_lag_ms: int = 0
    #: Also roll the model out freely in windows of this many steps (> N; 0 = off) and add
    #: that loss, weighted by ``rollout_weight``: the free-running rollout over a longer
    #: horizon, where a step that is a few per cent short shows as a growing phase lag
    #: (docs/training.md, "Closed-loop speed"). Needs a model that can feed back (S2SM, SM2SM).
    rollout_steps: int = 0
    #: Weight of the ``rollout_steps`` loss beside the loss of the model's own N.
    rollout_weight: float = 1.0
    #: Speed augmentation: every training episode is also replayed at each of these speeds
    #: (1.1 = 10 % faster: time resampled linearly, ω scaled by the factor, θ and τ kept),
    #: so the demonstrations show more than one stroke rate; [] = off.
    speed_factors: list[float] = field(default_factory=list)
    #: Height-shift augmentation (0 = off): every training row, inputs and targets alike,
    #: moved by a constant drawn each epoch, up to this fraction of the way to the
    #: neighbouring training height's mean state (:func:`~bilateral_il.training.augment.
    #: shift_windows`; needs demonstrations at two or more heights; docs/training.md, issue 24).
    height_shift: float = 0.0
    #: Decay per optimiser step of an exponential moving average of the weights (0 = off):
    #: validation, snapshots and the checkpoint then use the average
    #: (:mod:`bilateral_il.training.averaging`; docs/training.md, "Training that sees the loop").
    ema_decay: float = 0.0
    #: What the rollout feeds back inside a window (N > 1): "own" (the model's own
    #: prediction of the fed-back parts, DESIGN.md §7) or "slave" (the slave's answer to the
    #: predicted master as command, through a linear one-step model of the slave under 4ch
    #: control fitted on the training demonstrations: :mod:`bilateral_il.training.slave_model`)
    #: or "error" (the recorded slave state plus that linear slave's answer to the command's
    #: deviation from the recorded master: :class:`~bilateral_il.training.slave_model.ErrorFeedback`).
    feedback: str = "own"
    #: Weights the checkpoint keeps: "val" (lowest autoregressive validation loss) or
    #: "last" (the last evaluated epoch; that loss hardly tracks closed-loop behaviour);
    #: "auto" = :func:`default_recipe`.
    select: str = AUTO
    #: "auto" (CUDA when present, else CPU), "cpu", "cuda", "cuda:1", …
    device: str = "auto"
    #: Show a tqdm progress bar (train and validation loss) on stderr.
    progress: bool = True

    def __post_init__(self) -> None:
        n = self.autoregression if isinstance(self.autoregression, int) else 1
        recipe = default_recipe(self.model, n)
        for name in ("segment_steps", "tbptt_steps", "select", "epochs", "input_noise_std", "tau_noise_std"):
            if getattr(self, name) == AUTO:  # the dev-chosen default for this model and N
                setattr(self, name, recipe[name])
        for name in ("segment_steps", "tbptt_steps"):
            v = getattr(self, name)
            require(
                v is None or (isinstance(v, int) and not isinstance(v, bool)),
                f"{name} must be an integer, None or 'auto', got {v!r}",
            )

        def positive(name: str, allow_zero: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            require(
                ok and (v >= 0 if allow_zero else v > 0),
                f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {v!r}",
            )

        require(
            isinstance(self.autoregression, int) and self.autoregression >= 1,
            f"autoregression must be an integer >= 1, got {self.autoregression!r}",
        )
        for name in ("lr", "stride", "eval_every", "std_floor"):
            positive(name)
        positive("val_per_height", allow_zero=True)
        for name in (
            "weight_decay",
            "grad_clip",
            "input_noise_std",
            "tau_noise_std",
            "height_shift",
            "patience",
            "lr_final_ratio",
            "feedback_noise_std",
            "snapshot_every",
            "rollout_weight",
        ):
            positive(name, allow_zero=True)
        require(
            isinstance(self.tau_noise_joints, list | tuple)
            and len(self.tau_noise_joints) > 0
            and all(j in (1, 2, 3) and not isinstance(j, bool) for j in self.tau_noise_joints)
            and len(set(self.tau_noise_joints)) == len(self.tau_noise_joints),
            f"tau_noise_joints must be distinct joints among 1, 2, 3, got {self.tau_noise_joints!r}",
        )
        self.tau_noise_joints = list(self.tau_noise_joints)
        require(0 < self.val_fraction < 1, f"val_fraction must be in (0, 1), got {self.val_fraction!r}")
        require(
            self.split_seed is None
            or (
                isinstance(self.split_seed, int)
                and not isinstance(self.split_seed, bool)
                and self.split_seed >= 0
            ),
            f"split_seed must be None or an integer >= 0, got {self.split_seed!r}",
        )
        if self.epochs is not None:
            require(
                isinstance(self.epochs, int) and self.epochs >= 1,
                f"epochs must be >= 1, got {self.epochs!r}",
            )
        require(self.select in ("val", "last"), f"select must be 'val' or 'last', got {self.select!r}")
        require(
            isinstance(self.ema_decay, int | float) and not isinstance(self.ema_decay, bool)
            and 0 <= self.ema_decay < 1,
            f"ema_decay must lie in [0, 1), got {self.ema_decay!r}",
        )  # fmt: skip
        require(
            self.feedback in ("own", "slave", "error"),
            f"feedback must be 'own', 'slave' or 'error', got {self.feedback!r}",
        )
        require(
            self.loss_weighting in ("delta", "none"),
            f"loss_weighting must be 'delta' or 'none', got {self.loss_weighting!r}",
        )
        if self.segment_steps is not None:
            require(self.segment_steps >= 1, f"segment_steps must be >= 1, got {self.segment_steps!r}")
        require(
            isinstance(self.input_jitter_ms, int)
            and not isinstance(self.input_jitter_ms, bool)
            and 0 <= self.input_jitter_ms < self.stride,
            f"input_jitter_ms must be an integer in [0, stride), got {self.input_jitter_ms!r}",
        )
        require(
            isinstance(self.rollout_steps, int)
            and not isinstance(self.rollout_steps, bool)
            and (self.rollout_steps == 0 or self.rollout_steps > self.autoregression),
            f"rollout_steps must be 0 or an integer > autoregression, got {self.rollout_steps!r}",
        )
        self.speed_factors = [float(f) for f in self.speed_factors]
        require(
            all(0.5 <= f <= 2.0 for f in self.speed_factors),
            f"speed_factors must lie in [0.5, 2], got {self.speed_factors!r}",
        )
        require(
            isinstance(self.input_lag_ms, int)
            and not isinstance(self.input_lag_ms, bool)
            and 0 <= self.input_lag_ms < self.stride,
            f"input_lag_ms must be an integer in [0, stride), got {self.input_lag_ms!r}",
        )
        require(
            isinstance(self.snapshot_every, int) and not isinstance(self.snapshot_every, bool),
            f"snapshot_every must be an integer >= 0, got {self.snapshot_every!r}",
        )
        require(
            isinstance(self.detach_feedback, bool),
            f"detach_feedback must be a bool, got {self.detach_feedback!r}",
        )
        if self.tbptt_steps is not None:
            require(self.tbptt_steps >= 1, f"tbptt_steps must be >= 1, got {self.tbptt_steps!r}")
        self.policy_config()  # validates model, sizes and N

    def policy_config(self) -> PolicyConfig:
        """The model's config (UserError for an unknown model or a bad size or N)."""
        try:
            return make_config(
                self.model,
                hidden_size=self.hidden_size,
                num_layers=self.num_layers,
                autoregression=self.autoregression,
                lower=self.lower,
            )
        except ValueError as exc:
            raise UserError(str(exc)) from None

    @property
    def max_epochs(self) -> int:
        """``epochs``, or the default for N."""
        return self.epochs if self.epochs is not None else default_epochs(self.autoregression)


def _masked_mse(
    y: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean over real frames and channels of ``w_c (y − target)²``; mask ``(B, T)``."""
    sq = (y - target) ** 2  # (B, T, d_out)
    err = (sq * weight).mean(dim=-1) if weight is not None else sq.mean(dim=-1)  # (B, T)
    return (err * mask).sum() / mask.sum()


@dataclass
class _Batch:
    """Normalised inputs (steps 0..T-2), targets (1..T-1), current-state baseline, mask."""

    x: torch.Tensor  # (B, T-1, d_in)
    y: torch.Tensor  # (B, T-1, d_out)
    y_trivial: torch.Tensor  # (B, T-1, d_out): the current state as the prediction
    mask: torch.Tensor  # (B, T-1)
    weight: torch.Tensor | None = None  # (d_out,) loss weights per channel (None = equal)
    segment: int | None = None  # cut into segments of this many steps after jittering
    #: (up_x, down_x, up_y, down_y) per row, each (B, d): the height shift's directions
    shift: tuple[torch.Tensor, ...] | None = None

    def trivial_loss(self, autoregression: int = 1) -> float:
        """Loss of the trivial predictor matched to N: every prediction of a window of N
        steps is the state recorded at the window's start (N = 1: "next = current")."""
        t = self.y.shape[1]
        hold = (torch.arange(t, device=self.y.device) // autoregression) * autoregression
        return float(_masked_mse(self.y_trivial[:, hold], self.y, self.mask, self.weight))


def delta_weights(batch: _Batch) -> torch.Tensor:
    """Per-channel loss weights ``1 / var(y[t+1] − y[t])`` from a batch, mean 1 (``(d_out,)``).

    In state-normalised units a joint angle changes by a few hundredths per 20 ms step,
    while the noise-like channels (ω2, ω3, τ) change by about their whole spread; an
    unweighted MSE is then almost all noise and hardly sees the swing of θ1 that the
    task is about. Weighting each channel by the inverse variance of its one-step change
    measures every error against how much that channel moves per step (the trivial
    "next = current" predictor scores 1 on every channel).
    """
    d = (batch.y - batch.y_trivial) ** 2  # (B, T, d_out)
    m = batch.mask[..., None]
    var = (d * m).sum(dim=(0, 1)) / m.sum(dim=(0, 1)).clamp_min(1.0)
    w = 1.0 / var.clamp_min(1e-6)
    return w / w.mean()


def _segment(batch: _Batch, steps: int) -> _Batch:
    """Cut every sequence into consecutive segments of ``steps`` steps, each its own row.

    Each segment starts from a zero LSTM state, so the model cannot lean on an internal
    clock counted from the start of the episode: it has to read the phase of the motion
    from the measured state, which is what it gets during autonomous execution.
    """
    b, t, _ = batch.x.shape
    n = t // steps
    if n < 2:
        return batch
    cut = lambda z: z[:, : n * steps].reshape(b * n, steps, *z.shape[2:])  # noqa: E731
    shift = None if batch.shift is None else tuple(d.repeat_interleave(n, dim=0) for d in batch.shift)
    return _Batch(cut(batch.x), cut(batch.y), cut(batch.y_trivial), cut(batch.mask), batch.weight,
                  shift=shift)  # fmt: skip


def _height_shift_directions(batch: _Batch, heights: Sequence[float | None]) -> tuple[torch.Tensor, ...]:
    """``(up_x, down_x, up_y, down_y)`` per row: :func:`height_shift_directions` of each row's
    mean input and target (its valid steps), by its demonstration's paper height."""
    require(
        all(h is not None for h in heights),
        "the height shift needs paper_height_mm in every training episode's meta",
    )
    w = batch.mask[..., None]
    n = w.sum(dim=1).clamp_min(1.0)
    x_row, y_row = (batch.x * w).sum(dim=1) / n, (batch.y * w).sum(dim=1) / n
    return (*height_shift_directions(x_row.cpu(), heights), *height_shift_directions(y_row.cpu(), heights))


def _make_batch(model: BilateralModel, sequences: Sequence[Any], device: torch.device) -> _Batch:
    s_np, m_np, mask_np = stack_sequences(sequences)
    s = torch.as_tensor(s_np, dtype=torch.float32, device=device)  # (B, T, 9)
    m = torch.as_tensor(m_np, dtype=torch.float32, device=device)  # (B, T, 9)
    with torch.no_grad():
        return _Batch(
            x=model.normalize_inputs(s[:, :-1], m[:, :-1]),
            y=model.normalize_targets(s[:, 1:], m[:, 1:]),
            y_trivial=model.normalize_targets(s[:, :-1], m[:, :-1]),
            mask=torch.as_tensor(mask_np[:, 1:], dtype=torch.float32, device=device),
        )


def _bind(feedback_fn: Any, x: torch.Tensor, y: torch.Tensor) -> None:
    """Give a feedback that reads the record (``feedback="error"``) the rollout's inputs and targets."""
    if hasattr(feedback_fn, "bind"):
        feedback_fn.bind(x, y)


def _evaluate(model: BilateralModel, batch: _Batch, autoregression: int, feedback_fn=None) -> float:
    model.eval()
    _bind(feedback_fn, batch.x, batch.y)
    with torch.no_grad():
        y, _ = model.rollout(batch.x, autoregression, feedback_fn=feedback_fn)
    return float(_masked_mse(y, batch.y, batch.mask, batch.weight))


def add_input_noise(x: torch.Tensor, cfg: TrainConfig, generator: torch.Generator) -> torch.Tensor:
    """The recorded inputs ``(B, T, d_in)`` with an epoch's sensor-like noise (normalised units).

    ``input_noise_std`` on every channel, then ``tau_noise_std`` on the τ channels of the
    joints ``tau_noise_joints`` of every input part alone (a second draw from ``generator``,
    only when it is > 0, so a training without it draws exactly what it drew before).
    """
    if cfg.input_noise_std > 0:
        noise = torch.randn(x.shape, generator=generator, dtype=x.dtype)
        x = x + cfg.input_noise_std * noise.to(x.device)
    if cfg.tau_noise_std > 0:
        noise = torch.randn(x.shape, generator=generator, dtype=x.dtype).to(x.device)
        tau = torch.zeros(x.shape[-1], dtype=x.dtype, device=x.device)
        for part in range(x.shape[-1] // STATE_DIM):
            for j in cfg.tau_noise_joints:
                tau[part * STATE_DIM + TAU.start + j - 1] = 1.0
        x = x + cfg.tau_noise_std * noise * tau
    return x


def _train_epoch(
    model: BilateralModel,
    batch: _Batch,
    cfg: TrainConfig,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    feedback_fn=None,
) -> float:
    """One pass over the training batch; returns the mean loss of the epoch.

    ``feedback_fn``: what the rollout feeds back inside a window (``cfg.feedback``; None =
    the model's own prediction).
    """
    model.train()
    n = cfg.autoregression
    if batch.shift is not None:  # the height shift: one constant per row, drawn each epoch
        x, y = shift_windows(batch.x, batch.y, *batch.shift, cfg.height_shift, generator)
        batch = replace(batch, x=x, y=y)
    x = batch.x
    if cfg.input_jitter_ms > 0 or cfg.input_lag_ms > 0:
        x = jitter_inputs(x, cfg.stride, cfg.input_jitter_ms, generator, lag=cfg.input_lag_ms)
    if batch.segment is not None:  # cut (the jittered) rows into segments
        seg = _segment(_Batch(x, batch.y, batch.y_trivial, batch.mask, batch.weight), batch.segment)
        batch, x = seg, seg.x
    x = add_input_noise(x, cfg, generator)
    t_total = x.shape[1]
    chunk = t_total if cfg.tbptt_steps is None else n * math.ceil(cfg.tbptt_steps / n)
    state = None
    losses = []
    for t0 in range(0, t_total, chunk):
        sl = slice(t0, t0 + chunk)
        state_in = state
        _bind(feedback_fn, x[:, sl], batch.y[:, sl])
        y, state = model.rollout(
            x[:, sl],
            n,
            state,
            t0=t0,
            detach_feedback=cfg.detach_feedback,
            feedback_noise_std=cfg.feedback_noise_std,
            generator=generator,
            feedback_fn=feedback_fn,
        )
        loss = _masked_mse(y, batch.y[:, sl], batch.mask[:, sl], batch.weight)
        if cfg.rollout_steps:  # the longer free-running rollout, from the same state
            y_k, _ = model.rollout(x[:, sl], cfg.rollout_steps, state_in, generator=generator,
                                   feedback_fn=feedback_fn)  # fmt: skip
            loss = loss + cfg.rollout_weight * _masked_mse(
                y_k, batch.y[:, sl], batch.mask[:, sl], batch.weight
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        optimizer.step()
        state = (state[0].detach(), state[1].detach())  # truncated BPTT: cut the graph here
        losses.append(float(loss.detach()))
    return float(np.mean(losses))


def train(
    config: TrainConfig,
    dataset_root: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    resume: bool = False,
    dataset_label: str | None = None,
) -> TrainResult:
    """Train on the dataset at ``dataset_root``; write ``out_dir/checkpoint/`` and metrics.

    Raises :class:`~bilateral_il.errors.UserError` (before any work) for a missing dataset
    or an existing checkpoint without ``overwrite``. ``resume`` continues the run saved in
    ``out_dir/resume/`` (:mod:`bilateral_il.training.resume`) instead. ``dataset_label`` is
    the dataset path the checkpoint records (default ``dataset_root``; a Ray task reads a
    node-local copy but records the driver's path).
    """
    dataset, fingerprint = load_for_training(dataset_root, out_dir, resume, overwrite)
    return fit(config, dataset.episodes, out_dir, overwrite=overwrite, resume=resume, fingerprint=fingerprint,
               dataset_root=dataset_label or str(dataset_root))  # fmt: skip


def fit(
    config: TrainConfig,
    episodes: Sequence[EpisodeLike],
    out_dir: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    resume: bool = False,
    fingerprint: str | None = None,
    dataset_root: str | None = None,
    extra_train: Sequence[EpisodeLike] = (),
) -> TrainResult:
    """Train on in-memory episodes (objects with ``.index``, ``.columns``, ``.meta``).

    ``extra_train`` are further episodes for the training split only (never validation,
    never in the split's draw): closed-loop data such as DAgger's takeovers
    (:mod:`bilateral_il.teleop.dagger`). Their indices must differ from ``episodes``'.

    The training state is saved to ``out_dir/resume/`` after every validation; ``resume``
    continues from it (same settings and data, or UserError) and ends with the weights an
    uninterrupted run would have. A SIGKILL leaves the previous checkpoint intact (the new
    one replaces it atomically at the end). On Ctrl-C the best weights so far are written
    as a complete checkpoint marked ``"interrupted": true`` and the KeyboardInterrupt
    propagates (:mod:`bilateral_il.training.loop`).
    """
    out = Path(out_dir)
    prepare_run(out, resume, overwrite, len(episodes))
    device = resolve_device(config.device)
    ids = {int(e.index) for e in episodes}
    require(not ids & {int(e.index) for e in extra_train}, "extra_train episodes need indices of their own")
    with deterministic_algorithms(device):
        return _fit(config, episodes, out, device, resume, fingerprint, dataset_root, tuple(extra_train))


@dataclass
class _Data:
    """The training run's data: sequences of both splits, which episodes, normalisation."""

    train_seq: list
    val_seq: list
    train_ids: list[int]
    val_ids: list[int]
    norm: Any
    #: paper_height_mm of each training sequence's episode (None where its meta has none)
    train_heights: list[float | None] = field(default_factory=list)


def _training_data(cfg: TrainConfig, episodes: Sequence[EpisodeLike], extra_train: tuple) -> _Data:
    """Split, cut into sequences, add the closed-loop and speed-changed training data, normalise."""
    sequences = make_sequences(episodes, cfg.stride)
    train_ids, val_ids = split_episodes(
        episodes,
        seed=cfg.seed if cfg.split_seed is None else cfg.split_seed,
        val_per_height=cfg.val_per_height,
        val_fraction=cfg.val_fraction,
    )
    train_seq = [q for q in sequences if q.episode_index in set(train_ids)]
    if extra_train:
        train_seq += make_sequences(extra_train, cfg.stride)
    if cfg.speed_factors:
        by_index = {e.index: e for e in episodes}
        sped = [speed_changed(by_index[i], f, 10_000 * (k + 1) + int(i))
                for k, f in enumerate(cfg.speed_factors) for i in train_ids]  # fmt: skip
        train_seq += make_sequences(sped, cfg.stride)
    val_seq = [q for q in sequences if q.episode_index in set(val_ids)]
    height = {}
    for ep in [*episodes, *extra_train, *(sped if cfg.speed_factors else ())]:
        h = (getattr(ep, "meta", None) or {}).get("paper_height_mm")
        height[ep.index] = None if h is None else float(h)
    heights = [height.get(q.episode_index) for q in train_seq]
    return _Data(
        train_seq, val_seq, train_ids, val_ids, compute_norm_stats(train_seq, cfg.std_floor), heights
    )


def _batches(cfg: TrainConfig, model: BilateralModel, data: _Data, device: torch.device) -> tuple:
    """The training and validation batches (loss weights, segments or per-epoch segmenting)."""
    train_batch = _make_batch(model, data.train_seq, device)
    if cfg.height_shift > 0:
        train_batch.shift = _height_shift_directions(train_batch, data.train_heights)
    # Without validation episodes, select on the training sequences (documented).
    val_batch = _make_batch(model, data.val_seq, device) if data.val_seq else train_batch
    if cfg.loss_weighting == "delta":
        train_batch.weight = delta_weights(train_batch)
        val_batch.weight = train_batch.weight
    train_seq = data.train_seq
    if cfg.segment_steps is not None:
        steps = cfg.autoregression * math.ceil(cfg.segment_steps / cfg.autoregression)
        if cfg.input_jitter_ms > 0 or cfg.input_lag_ms > 0:
            n_ep = len(train_seq) // cfg.stride
            require(
                len(train_seq) == n_ep * cfg.stride
                and all(q.phase == i % cfg.stride for i, q in enumerate(train_seq)),
                "input_jitter_ms needs every phase of every training episode",
            )
            train_batch.segment = steps  # segmented each epoch, after jittering
        else:
            train_batch = _segment(train_batch, steps)
    elif cfg.input_jitter_ms > 0 or cfg.input_lag_ms > 0:
        require(
            len(train_seq) % cfg.stride == 0, "input_jitter_ms/input_lag_ms need every phase of every episode"
        )
    return train_batch, val_batch


@dataclass
class _Setup:
    """One run's data, model and batches, ready for the epoch loop (shared with
    :mod:`bilateral_il.training.candidates`, which steps several of them together)."""

    cfg: TrainConfig
    model: BilateralModel
    generator: torch.Generator
    data: _Data
    train_batch: _Batch
    val_batch: _Batch
    trivial: tuple[float, float]
    fingerprint: str
    slave: Any = None
    feedback_fn: Any = None


def _setup(cfg: TrainConfig, episodes: Sequence[EpisodeLike], device: torch.device, fingerprint: str | None,
           extra_train: tuple[EpisodeLike, ...] = ()) -> _Setup:  # fmt: skip
    """Data, model (drawn from the run's own generator), batches and trivial losses of one run."""
    fingerprint = fingerprint or dataset_fingerprint(episodes)
    if extra_train:  # the closed-loop data are part of what the checkpoint was trained on
        fingerprint = hashlib.sha256((fingerprint + dataset_fingerprint(extra_train)).encode()).hexdigest()
    data = _training_data(cfg, episodes, extra_train)
    # One generator per run (never the global seed): initial weights, then input noise
    # and jitter, in that order.
    generator = torch.Generator().manual_seed(cfg.seed)
    model = make_model(cfg.policy_config(), generator=generator)
    model.set_normalization({k: torch.as_tensor(v) for k, v in data.norm.to_dict().items()})
    model.to(device)
    train_batch, val_batch = _batches(cfg, model, data, device)
    slave = feedback_fn = None
    if cfg.feedback in ("slave", "error") and cfg.autoregression > 1:  # the slave's answer to M̂
        from bilateral_il.training.slave_model import ErrorFeedback, fit_slave_map, slave_feedback

        try:
            slave = fit_slave_map(model, data.train_seq)
            make = slave_feedback if cfg.feedback == "slave" else ErrorFeedback
            feedback_fn = make(model, slave)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    # compared with the AR val loss, and with the teacher-forced one
    trivial = (val_batch.trivial_loss(cfg.autoregression), val_batch.trivial_loss(1))
    return _Setup(cfg, model, generator, data, train_batch, val_batch, trivial, fingerprint, slave,
                  feedback_fn)  # fmt: skip


def _info(su: _Setup, device: torch.device, episodes: Sequence[EpisodeLike], n_extra: int,
          dataset_root: str | None, loop: Any) -> dict[str, Any]:  # fmt: skip
    """The checkpoint's config.json entries of a finished run."""
    info = {
        "training": asdict(su.cfg),
        "device": str(device),
        "dataset": {
            "fingerprint": su.fingerprint,
            "root": dataset_root,
            "n_episodes": len(episodes),
            "n_extra_train_episodes": n_extra,
            "train_episodes": su.data.train_ids,
            "val_episodes": su.data.val_ids,
            "n_train_sequences": len(su.data.train_seq),
            "steps_per_sequence": int(max(len(q) for q in su.data.train_seq)),
        },
        "results": results_block(loop, su.cfg.max_epochs),
        "references": demonstration_references(episodes),
        "task": task_block(episodes),
    }
    if su.slave is not None:  # how well the linear slave explains the demonstrations' 20 ms steps
        info["results"]["slave_map_r2_step"] = list(su.slave.r2_step)
    return info


def _fit(
    cfg: TrainConfig,
    episodes: Sequence[EpisodeLike],
    out: Path,
    device: torch.device,
    resume: bool,
    fingerprint: str | None,
    dataset_root: str | None,
    extra_train: tuple[EpisodeLike, ...] = (),
) -> TrainResult:
    """:func:`fit` after its checks, under :func:`deterministic_algorithms`."""
    su = _setup(cfg, episodes, device, fingerprint, extra_train)
    model, generator, feedback_fn = su.model, su.generator, su.feedback_fn
    train_batch, val_batch = su.train_batch, su.val_batch
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    run = Run(cfg, out, model, optimizer, cosine_schedule(optimizer, cfg.max_epochs, cfg.lr_final_ratio),
              generator, su.fingerprint, asdict(cfg), f"{cfg.model} N={cfg.autoregression}",
              su.trivial)  # fmt: skip

    def evaluate() -> tuple[float, float]:
        val = _evaluate(model, val_batch, cfg.autoregression, feedback_fn)
        return val, (val if cfg.autoregression == 1 else _evaluate(model, val_batch, 1))

    def snapshot(epoch: int, row: dict[str, Any]) -> None:
        if cfg.snapshot_every and epoch % cfg.snapshot_every == 0:
            save_snapshot(out, model, su.data.norm, {"training": asdict(cfg)}, epoch, row)

    def train_epoch(epoch: int) -> float:
        return _train_epoch(model, train_batch, cfg, optimizer, generator, feedback_fn)

    loop = run_epochs(run, train_epoch, evaluate, resume, after_epoch=snapshot)
    return finish(out, model, su.data.norm, _info(su, device, episodes, len(extra_train), dataset_root, loop),
                  loop)  # fmt: skip
