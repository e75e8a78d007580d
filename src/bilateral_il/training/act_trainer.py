"""Training of the action-chunking transformer (``--model act``; docs/training.md, "ACT").

The same data view as the LSTM models (:func:`make_sequences`: every phase of every
episode at the policy period, ``stride`` 1 ms frames per step; episodes split into training
and validation by :func:`split_episodes`; normalisation from the training split), cut into
windows instead of whole sequences: a sample is the ``history`` states up to step ``t``
(the first state repeated before an episode's start) and the ``chunk_size`` pairs
``[S, M]`` of steps ``t+1 … t+k`` (``pad_chunk``: also the windows whose chunk runs past the
episode's end, those steps masked). An epoch is ``steps_per_epoch`` Adam steps on random
mini-batches of ``batch_size`` windows (drawn from the run's own generator; ``window_order=
"shuffle"``: without replacement). Normalisation from the training split (``norm_episodes="all"``:
from every episode). The loss is
ACT's: L1 in normalised units over the chunk (each channel weighted by 1 / mean |one-step
change| with ``loss_weighting="delta"``), plus ``kl_weight`` × KL with the CVAE.
Validation: the L1 over the validation episodes' windows (z = 0, no dropout, no noise);
the checkpoint keeps the lowest-validation-loss epoch. ``metrics.jsonl``, the resume state
(``OUT/resume/``) and the atomic checkpoint follow :mod:`bilateral_il.training.trainer`.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bilateral_il.errors import UserError, require
from bilateral_il.policies.act.configuration_act import ALLOWED_PERIOD_STEPS, ACTConfig, ACTModelFields
from bilateral_il.policies.act.modeling_act import ACTModel
from bilateral_il.policies.normalization import STD_FLOOR
from bilateral_il.training.augment import height_shift_directions, shift_windows
from bilateral_il.training.loop import (
    Run,
    TrainResult,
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
from bilateral_il.training.sequences import EpisodeLike, make_sequences, split_episodes, stack_sequences

#: Most validation windows evaluated (evenly spaced over all of them), to keep validation cheap.
MAX_VAL_WINDOWS = 2048
#: The model fields of :class:`ACTConfig` that a training config carries under the same name.
_MODEL_FIELDS = tuple(f.name for f in fields(ACTModelFields))


@dataclass
class ACTTrainConfig(ACTModelFields):
    """Every ACT training hyperparameter, with the defaults of ``bilateral-il train --model act``.

    The model's fields (chunk size, history, widths, layers, dropout, CVAE, execution) and
    their defaults are :class:`ACTModelFields`'s; the training's follow.
    """

    #: Always "act" (the LSTM models train with :class:`~bilateral_il.training.trainer.TrainConfig`).
    model: str = "act"
    #: Weight of the KL term (ACT: 10).
    kl_weight: float = 10.0
    #: 1 ms frames per policy step: the checkpoint's policy period (20 or 10).
    stride: int = 20
    #: Maximum epochs.
    epochs: int = 60
    #: Adam steps per epoch.
    steps_per_epoch: int = 50
    #: Windows per mini-batch.
    batch_size: int = 128
    #: AdamW learning rate at the start of the cosine schedule.
    lr: float = 1e-3
    #: The cosine schedule ends at ``lr * lr_final_ratio``.
    lr_final_ratio: float = 0.05
    #: AdamW weight decay.
    weight_decay: float = 1e-4
    #: Clip the gradient's global norm to this (0 = no clipping).
    grad_clip: float = 1.0
    #: Std of Gaussian noise on the history inputs, normalised units (0 = off).
    input_noise_std: float = 0.05
    #: Height-shift augmentation (0 = off): every training window, history and targets
    #: alike, moved by a constant up to this fraction of the way to the neighbouring
    #: training height's mean state (:func:`~bilateral_il.training.augment.shift_windows`;
    #: needs demonstrations at two or more heights; docs/training.md, issue 24).
    height_shift: float = 0.0
    #: "delta" (channel weights 1 / mean |one-step change|) or "none".
    loss_weighting: str = "none"
    #: Stop after this many epochs without a better validation loss (0 = never).
    patience: int = 0
    #: Validate every this many epochs (and at the last).
    eval_every: int = 1
    #: Seed of the weights, the split, the mini-batches, the noise and the dropout.
    seed: int = 0
    #: Validation episodes per paper height (0 = none: every demonstration trains, and the
    #: "val-best" weights are those of the lowest loss on the training windows).
    val_per_height: int = 1
    #: Fraction of episodes for validation when the heights are not known.
    val_fraction: float = 0.2
    #: Floor on each channel's std for normalisation.
    std_floor: float = STD_FLOOR
    #: "val" (lowest validation loss) or "last".
    select: str = "val"
    #: How the mini-batches draw their windows: "replacement" (``torch.randint`` from the run's
    #: generator) or "shuffle" (without replacement: successive random permutations of all
    #: training windows, as LeRobot's shuffled sampler; docs/training.md, issue 24).
    window_order: str = "replacement"
    #: Also train on the windows whose chunk runs past an episode's end, their targets there
    #: padded with the last frame and left out of the L1 (LeRobot's ``action_is_pad``).
    pad_chunk: bool = False
    #: Episodes the normalisation is computed from: "train" (the training split) or "all"
    #: (every episode, validation included, as LeRobot's ``meta/stats.json``).
    norm_episodes: str = "train"
    #: Decay per AdamW step of an exponential moving average of the weights (0 = off);
    #: validation and the checkpoint then use the average (:mod:`bilateral_il.training.averaging`).
    ema_decay: float = 0.0
    #: Also write a complete checkpoint ``snapshots/epoch_NNNN/`` every this many epochs
    #: (0 = off), the candidates of closed-loop selection (:mod:`bilateral_il.experiments.selection`).
    snapshot_every: int = 0
    #: Always 1 (reports print N beside every model).
    autoregression: int = 1
    #: "auto", "cpu", "cuda", …
    device: str = "auto"
    #: Show a tqdm progress bar.
    progress: bool = True

    def __post_init__(self) -> None:
        require(self.model == "act", f"ACTTrainConfig.model must be 'act', got {self.model!r}")
        require(
            self.stride in ALLOWED_PERIOD_STEPS,
            f"the ACT policy period must be one of {ALLOWED_PERIOD_STEPS} ms, got {self.stride!r}",
        )
        for name in ("epochs", "steps_per_epoch", "batch_size", "eval_every", "val_per_height"):
            v, least = getattr(self, name), 0 if name == "val_per_height" else 1
            require(
                isinstance(v, int) and not isinstance(v, bool) and v >= least,
                f"{name} must be >= {least}, got {v!r}",
            )
        for name in ("lr", "std_floor"):
            v = getattr(self, name)
            require(
                isinstance(v, int | float) and math.isfinite(v) and v > 0, f"{name} must be > 0, got {v!r}"
            )
        for name in (
            "lr_final_ratio",
            "weight_decay",
            "grad_clip",
            "input_noise_std",
            "height_shift",
            "kl_weight",
            "patience",
            "snapshot_every",
        ):
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            require(ok, f"{name} must be >= 0, got {v!r}")
        require(0 < self.val_fraction < 1, f"val_fraction must be in (0, 1), got {self.val_fraction!r}")
        require(self.select in ("val", "last"), f"select must be 'val' or 'last', got {self.select!r}")
        require(
            self.window_order in ("replacement", "shuffle"),
            f"window_order must be 'replacement' or 'shuffle', got {self.window_order!r}",
        )
        require(isinstance(self.pad_chunk, bool), f"pad_chunk must be true or false, got {self.pad_chunk!r}")
        require(
            self.norm_episodes in ("train", "all"),
            f"norm_episodes must be 'train' or 'all', got {self.norm_episodes!r}",
        )
        require(
            isinstance(self.ema_decay, int | float) and not isinstance(self.ema_decay, bool)
            and 0 <= self.ema_decay < 1,
            f"ema_decay must lie in [0, 1), got {self.ema_decay!r}",
        )  # fmt: skip
        require(
            self.loss_weighting in ("delta", "none"),
            f"loss_weighting must be 'delta' or 'none', got {self.loss_weighting!r}",
        )
        self.policy_config()

    def policy_config(self) -> ACTConfig:
        """The model's config (UserError for a bad size or option)."""
        try:
            return ACTConfig(
                **{f: getattr(self, f) for f in _MODEL_FIELDS},
                period_steps=self.stride,
                autoregression=self.autoregression,
            )
        except ValueError as exc:
            raise UserError(str(exc)) from None

    @property
    def max_epochs(self) -> int:
        return self.epochs


# --------------------------------------------------------------------------- windows


@dataclass
class Windows:
    """Normalised sequences and the valid window starts: ``x (B, T, d_in)``, ``y (B, T, 18)``."""

    x: torch.Tensor
    y: torch.Tensor
    rows: torch.Tensor  # (W,) sequence of each window
    t: torch.Tensor  # (W,) its current step t
    history: int
    chunk: int
    #: ``(B,)`` real steps of each sequence, when windows may run past its end (``pad_chunk``).
    lengths: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def gather(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Histories ``(n, h, d_in)``, target chunks ``(n, k, 18)``, current rows ``(n, 18)``."""
        b, t = self.rows[idx], self.t[idx]
        hist = (t[:, None] + torch.arange(-self.history + 1, 1)).clamp_min(0)  # first state repeated
        tgt = t[:, None] + torch.arange(1, self.chunk + 1)
        if self.lengths is not None:  # past the end: the last frame (masked by keep())
            tgt = torch.minimum(tgt, self.lengths[b][:, None] - 1)
        return self.x[b[:, None], hist], self.y[b[:, None], tgt], self.y[b, t]

    def keep(self, idx: torch.Tensor) -> torch.Tensor | None:
        """``(n, k)`` True where a target step lies inside its episode (None: all do)."""
        if self.lengths is None:
            return None
        b, t = self.rows[idx], self.t[idx]
        return (t[:, None] + torch.arange(1, self.chunk + 1)) < self.lengths[b][:, None]


def relative_yaw(sequences: Sequence[Any], episodes: Sequence[EpisodeLike]) -> list[Any]:
    """The sequences with joint 1's angle (S and M) relative to its episode's first slave yaw.

    The origin is frame 0's measured slave θ1, what :class:`~bilateral_il.policies.act.
    policy_act.ACTPolicy` reads at its first call (``ACTModelFields.relative_yaw``); every
    phase of an episode shares it.
    """
    from dataclasses import replace as _replace

    from bilateral_il.training.sequences import S_COLUMN

    yaw0 = {int(ep.index): float(np.asarray(ep.columns[S_COLUMN])[0, 0]) for ep in episodes}
    out = []
    for q in sequences:
        s, m = q.s.copy(), q.m.copy()
        s[:, 0] -= yaw0[q.episode_index]
        m[:, 0] -= yaw0[q.episode_index]
        out.append(_replace(q, s=s, m=m))
    return out


def make_windows(model: ACTModel, sequences: Sequence[Any], device: torch.device,
                 pad_chunk: bool = False) -> Windows:  # fmt: skip
    """Every window of every sequence whose whole chunk lies inside it (``pad_chunk``: every
    step of every sequence, the chunk's steps past its end padded; :meth:`Windows.keep`)."""
    s_np, m_np, mask_np = stack_sequences(sequences)
    with torch.no_grad():
        s = model.normalize(torch.as_tensor(s_np, dtype=torch.float32), "s")
        m = model.normalize(torch.as_tensor(m_np, dtype=torch.float32), "m")
    x = torch.cat([s, m], dim=-1) if model.config.use_master else s
    y = torch.cat([s, m], dim=-1)
    k = model.config.chunk_size
    lengths = mask_np.sum(axis=1)
    starts = lengths if pad_chunk else np.maximum(lengths - k, 0)
    rows = np.concatenate([np.full(n, i) for i, n in enumerate(starts)]).astype(np.int64)
    ts = np.concatenate([np.arange(n) for n in starts]).astype(np.int64)
    require(len(rows) > 0, f"the episodes are too short for chunk_size {k} at this policy period")
    return Windows(x.to(device), y.to(device), torch.as_tensor(rows), torch.as_tensor(ts),
                   model.config.history, k, torch.as_tensor(lengths) if pad_chunk else None)  # fmt: skip


def delta_weights(w: Windows) -> torch.Tensor:
    """Channel weights ``1 / mean |y[t+1] − y[t]|`` over the windows, mean 1 (``(18,)``)."""
    rows, t = w.rows, w.t
    if w.lengths is not None:  # the padded windows' last steps have no next one
        inside = t + 1 < w.lengths[rows]
        rows, t = rows[inside], t[inside]
    d = (w.y[rows, t + 1] - w.y[rows, t]).abs().mean(dim=0)
    inv = 1.0 / d.clamp_min(1e-4)
    return inv / inv.mean()


def _height_shift_directions(w: Windows, train_seq: Sequence[Any],
                             episodes: Sequence[EpisodeLike]) -> tuple[torch.Tensor, ...]:  # fmt: skip
    """``(up_x, down_x, up_y, down_y)`` per training window (:func:`height_shift_directions`
    of its current step's input and target rows, by its demonstration's paper height)."""
    height = {}
    for ep in episodes:
        h = (getattr(ep, "meta", None) or {}).get("paper_height_mm")
        require(
            h is not None,
            f"the height shift needs paper_height_mm in every episode's meta (episode {ep.index})",
        )
        height[ep.index] = float(h)
    hs = [height[train_seq[int(r)].episode_index] for r in w.rows]
    up_x, down_x = height_shift_directions(w.x[w.rows, w.t].cpu(), hs)
    up_y, down_y = height_shift_directions(w.y[w.rows, w.t].cpu(), hs)
    return up_x, down_x, up_y, down_y


def _l1(y: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None,
        keep: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
    """Mean (weighted) |y − target|; ``keep`` ``(n, k)``: only those chunk steps (LeRobot's mean
    over the unpadded steps of the batch)."""
    err = (y - target).abs()
    if weight is not None:
        err = err * weight
    if keep is None:
        return err.mean()
    return (err.mean(dim=-1) * keep).sum() / keep.sum().clamp(min=1)


@functools.lru_cache(maxsize=2)
def _permutation(n: int, seed: int, cycle: int) -> torch.Tensor:
    """The ``cycle``-th pass's order of ``n`` windows (drawn once per pass, not once per step)."""
    return torch.randperm(n, generator=torch.Generator().manual_seed(seed * 1_000_003 + 7919 * cycle + 1))


def _window_index(w: Windows, cfg: ACTTrainConfig, generator: torch.Generator, step: int) -> torch.Tensor:
    """The mini-batch of global Adam step ``step``: ``torch.randint`` from the run's generator
    ("replacement"), or the next ``batch_size`` windows of a random permutation of all of them
    ("shuffle"; the c-th permutation from its own generator seeded by ``(seed, c)``, so a
    resumed run draws what an uninterrupted one does)."""
    n, b = len(w), cfg.batch_size
    if cfg.window_order == "replacement":
        return torch.randint(n, (b,), generator=generator)
    first = step * b
    parts, pos = [], first
    while pos < first + b:
        cycle, off = divmod(pos, n)
        perm = _permutation(n, cfg.seed, cycle)
        take = min(n - off, first + b - pos)
        parts.append(perm[off : off + take])
        pos += take
    return torch.cat(parts)


def _val_index(w: Windows) -> torch.Tensor:
    n = len(w)
    if n <= MAX_VAL_WINDOWS:
        return torch.arange(n)
    return torch.linspace(0, n - 1, MAX_VAL_WINDOWS).round().long()


def _evaluate(
    model: ACTModel, w: Windows, idx: torch.Tensor, weight: torch.Tensor | None
) -> tuple[float, float]:
    """(L1 over the chunk, L1 of its first row: the next step) on windows ``idx``, z = 0."""
    model.eval()
    total, first, n = 0.0, 0.0, 0
    with torch.no_grad():
        for part in idx.split(1024):
            x, y, _ = w.gather(part)
            y_hat = model.predict_chunk(x)
            total += float(_l1(y_hat, y, weight)) * len(part)
            first += float(_l1(y_hat[:, :1], y[:, :1], weight)) * len(part)
            n += len(part)
    return total / n, first / n


def _trivial(
    model: ACTModel, w: Windows, idx: torch.Tensor, weight: torch.Tensor | None
) -> tuple[float, float]:
    """The "next = current" guess held over the chunk, on the same windows and loss."""
    with torch.no_grad():
        x, y, _ = w.gather(idx)
        guess = model.current_guess(x[:, -1])[:, None].expand_as(y)
        return float(_l1(guess, y, weight)), float(_l1(guess[:, :1], y[:, :1], weight))


def _train_epoch(model: ACTModel, w: Windows, cfg: ACTTrainConfig, optimizer: torch.optim.Optimizer,
                 generator: torch.Generator, weight: torch.Tensor | None,
                 shift: tuple[torch.Tensor, ...] | None = None, epoch: int = 1) -> float:  # fmt: skip
    model.train()
    losses = []
    for i in range(cfg.steps_per_epoch):
        idx = _window_index(w, cfg, generator, (epoch - 1) * cfg.steps_per_epoch + i)
        x, y, _ = w.gather(idx)
        keep = w.keep(idx)
        if keep is not None:
            keep = keep.to(y.device)
        if shift is not None:  # the height-shift augmentation (cfg.height_shift)
            x, y = shift_windows(x, y, *(d[idx] for d in shift), cfg.height_shift, generator)
        if cfg.input_noise_std > 0:
            x = x + cfg.input_noise_std * torch.randn(x.shape, generator=generator).to(x.device)
        y_hat, mu, logvar = model(x, y)
        loss = _l1(y_hat, y, weight, keep)
        if mu is not None and cfg.kl_weight > 0:
            kld = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
            loss = loss + cfg.kl_weight * kld
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        optimizer.step()
        losses.append(float(loss.detach()))
    return float(np.mean(losses))


# --------------------------------------------------------------------------- entry points


def train_act(
    config: ACTTrainConfig,
    dataset_root: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    resume: bool = False,
    dataset_label: str | None = None,
) -> TrainResult:
    """:func:`bilateral_il.training.trainer.train` for ACT (same checks, files and result)."""
    dataset, fingerprint = load_for_training(dataset_root, out_dir, resume, overwrite)
    return fit_act(config, dataset.episodes, out_dir, overwrite=overwrite, resume=resume,
                   fingerprint=fingerprint, dataset_root=dataset_label or str(dataset_root))  # fmt: skip


def fit_act(
    config: ACTTrainConfig,
    episodes: Sequence[EpisodeLike],
    out_dir: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    resume: bool = False,
    fingerprint: str | None = None,
    dataset_root: str | None = None,
) -> TrainResult:
    """Train ACT on in-memory episodes; see :func:`bilateral_il.training.trainer.fit`.

    The global torch RNG (dropout, the CVAE's ε) is seeded from ``(seed, epoch)`` at every
    epoch inside :func:`torch.random.fork_rng`, so equal seeds give equal weights, a resumed
    run ends as an uninterrupted one, and the caller's RNG is left as it was.
    """
    out = Path(out_dir)
    prepare_run(out, resume, overwrite, len(episodes))
    device = resolve_device(config.device)
    with deterministic_algorithms(device), torch.random.fork_rng(devices=[]):
        return _fit(config, episodes, out, device, resume, fingerprint, dataset_root)


def _fit(cfg: ACTTrainConfig, episodes: Sequence[EpisodeLike], out: Path, device: torch.device,
         resume: bool, fingerprint: str | None, dataset_root: str | None) -> TrainResult:  # fmt: skip
    fingerprint = fingerprint or dataset_fingerprint(episodes)
    sequences = make_sequences(episodes, cfg.stride)
    if cfg.relative_yaw:
        sequences = relative_yaw(sequences, episodes)
    train_ids, val_ids = split_episodes(
        episodes, seed=cfg.seed, val_per_height=cfg.val_per_height, val_fraction=cfg.val_fraction
    )
    train_seq = [q for q in sequences if q.episode_index in set(train_ids)]
    val_seq = [q for q in sequences if q.episode_index in set(val_ids)]
    norm = compute_norm_stats(train_seq if cfg.norm_episodes == "train" else sequences, cfg.std_floor)

    generator = torch.Generator().manual_seed(cfg.seed)
    model = ACTModel(cfg.policy_config())
    model.init_weights(generator)
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    model.to(device)
    train_w = make_windows(model, train_seq, device, pad_chunk=cfg.pad_chunk)
    val_w = make_windows(model, val_seq, device) if val_seq else train_w
    weight = delta_weights(train_w).to(device) if cfg.loss_weighting == "delta" else None
    val_idx = _val_index(val_w)
    shift = _height_shift_directions(train_w, train_seq, episodes) if cfg.height_shift > 0 else None
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    run = Run(cfg, out, model, optimizer, cosine_schedule(optimizer, cfg.max_epochs, cfg.lr_final_ratio),
              generator, fingerprint, asdict(cfg), f"act k={cfg.chunk_size}",
              _trivial(model, val_w, val_idx, weight))  # fmt: skip

    def train_epoch(epoch: int) -> float:
        torch.manual_seed(cfg.seed * 1_000_003 + epoch)  # dropout and ε of this epoch
        return _train_epoch(model, train_w, cfg, optimizer, generator, weight, shift, epoch)

    def snapshot(epoch: int, row: dict[str, Any]) -> None:
        if cfg.snapshot_every and epoch % cfg.snapshot_every == 0:
            save_snapshot(
                out, model, norm, {"training": asdict(cfg), "policy_period_steps": cfg.stride}, epoch, row
            )

    loop = run_epochs(run, train_epoch, lambda: _evaluate(model, val_w, val_idx, weight), resume,
                      after_epoch=snapshot)  # fmt: skip
    info = {
        "training": run.training,
        "policy_period_steps": cfg.stride,
        "device": str(device),
        "dataset": {
            "fingerprint": fingerprint,
            "root": dataset_root,
            "n_episodes": len(episodes),
            "train_episodes": train_ids,
            "val_episodes": val_ids,
            "n_train_sequences": len(train_seq),
            "steps_per_sequence": int(max(len(q) for q in train_seq)),
            "n_train_windows": len(train_w),
        },
        "results": {
            **results_block(loop, cfg.max_epochs),
            "loss": "weighted L1, normalised units" if weight is not None else "L1, normalised units",
        },
        "references": demonstration_references(episodes),
        "task": task_block(episodes),
    }
    return finish(out, model, norm, info, loop)


def make_train_config(fields: dict[str, Any]):
    """``TrainConfig`` or ``ACTTrainConfig`` from a saved ``asdict`` (by its ``model``)."""
    if fields.get("model") == "act":
        return ACTTrainConfig(**fields)
    from bilateral_il.training.trainer import TrainConfig

    return TrainConfig(**legacy_lstm_fields(fields))


def legacy_lstm_fields(fields: dict[str, Any]) -> dict[str, Any]:
    """A saved LSTM ``TrainConfig`` as it trained: one saved before ``tau_noise_std`` existed
    had no τ noise (its "auto" would now resolve to the recipe's)."""
    return fields if "tau_noise_std" in fields else {**fields, "tau_noise_std": 0.0}


def train_any(config, dataset_root, out_dir, **kw) -> TrainResult:
    """:func:`train_act` for an :class:`ACTTrainConfig`, else the LSTM trainer's ``train``."""
    if isinstance(config, ACTTrainConfig):
        return train_act(config, dataset_root, out_dir, **kw)
    from bilateral_il.training.trainer import train

    return train(config, dataset_root, out_dir, **kw)
