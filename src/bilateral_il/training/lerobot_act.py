"""Training of LeRobot 0.4.4's own ``ACTPolicy`` on our demonstrations (issue 18 baseline).

LeRobot's model, loss (L1 over the chunk + ``kl_weight`` × KL of its CVAE) and inference
(``select_action`` with its temporal ensembler) are used as they are; the features are state
only: ``observation.state`` = S[t] (9; also given as ``observation.environment_state``: LeRobot's
ACT refuses a state-only input without it, "You must provide at least one image or the
environment state among the inputs") and ``action`` = ``[S[t+1], M[t+1]]`` (18) at the policy
period, so a chunk is the next k (S, M) pairs exactly as for our ACT and both commands apply.
Data view, split, mean/std normalisation (LeRobot's ``MEAN_STD`` form, computed by us from the
training split), mini-batches and budget (steps, batch, lr) are ours, equal to our ACT's
(:class:`~bilateral_il.training.act_trainer.ACTTrainConfig`), so the two differ in the
model only. LeRobot's default size (512 wide, chunk 100) cannot train on 2 CPU cores in 5
minutes; the sizes here are our ACT's.

As our ACT (issue 24, item 3), optionally: Gaussian noise of std ``input_noise_std`` on the
normalised observation, drawn from the run's own generator (the one of the mini-batches);
``select="val"``: validate every epoch on the held-out episodes and keep the
lowest-validation-loss weights; ``snapshot_every``: a complete checkpoint
``snapshots/epoch_NNNN/`` (LeRobot's folder + ``bilateral_il.json``) every that many epochs,
the candidates :func:`~bilateral_il.experiments.selection.select_among` races.
``input_noise_std=0, select="last", snapshot_every=0`` is the loop as it was before (the
stored rows of the issue-18 baseline). The defaults are our ACT's (noise 0.05, val-best), and
``reproduce`` races the snapshots as for our families (its training job with a selection):
the recipe the issue 24 dev study found best (docs/training.md, "LeRobot ACT").
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bilateral_il.errors import require
from bilateral_il.io import atomic_dir, write_json_atomic, write_marker
from bilateral_il.policies.lerobot_act import ENV_STATE, FORMAT, LEROBOT_DIR, META_FILE, import_lerobot_act
from bilateral_il.signals import STATE_DIM, TAU
from bilateral_il.training.loop import SNAPSHOT_DIR, TrainResult
from bilateral_il.training.sequences import make_sequences, split_episodes, stack_sequences
from bilateral_il.training.trainer import dataset_fingerprint, demonstration_references, task_block


@dataclass
class LeRobotACTTrainConfig:
    """The LeRobot ACT baseline's settings (its model; our budget)."""

    chunk_size: int = 10
    temporal_ensemble_coeff: float | None = 0.01
    """LeRobot's temporal ensembling (n_action_steps 1); None = its action queue of chunk_size."""
    dim_model: int = 64
    n_heads: int = 4
    dim_feedforward: int = 128
    n_encoder_layers: int = 2
    n_decoder_layers: int = 1
    use_vae: bool = True
    latent_dim: int = 16
    n_vae_encoder_layers: int = 1
    dropout: float = 0.1
    kl_weight: float = 10.0
    epochs: int = 60
    steps_per_epoch: int = 50
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    """LeRobot's ACT preset clips at 10."""
    seed: int = 0
    stride: int = 20
    val_per_height: int = 1
    val_fraction: float = 0.2
    std_floor: float = 1e-3
    input_noise_std: float = 0.05
    """Std of Gaussian noise on the normalised observation in training (0 = off), our ACT's
    (issue 24 dev study, docs/training.md "LeRobot ACT"; before it: 0)."""
    select: str = "val"
    """"val" (validate every epoch, keep the lowest validation loss's weights, as our ACT) or
    "last" (the last step's weights; before the issue 24 dev study the only choice)."""
    snapshot_every: int = 0
    """Also write ``snapshots/epoch_NNNN/`` every this many epochs (0 = off): the candidates of
    closed-loop selection (:func:`~bilateral_il.experiments.selection.train_selected`)."""

    def __post_init__(self) -> None:
        require(self.select in ("val", "last"), f"select must be 'val' or 'last', got {self.select!r}")
        for name in ("input_noise_std", "snapshot_every"):
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            require(ok, f"{name} must be >= 0, got {v!r}")
        require(float(self.snapshot_every).is_integer(), f"snapshot_every must be an integer, "
                f"got {self.snapshot_every!r}")  # fmt: skip
        for name in ("epochs", "steps_per_epoch", "batch_size", "chunk_size"):
            v = getattr(self, name)
            require(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{name} must be >= 1, got {v!r}"
            )

    @property
    def max_epochs(self) -> int:
        """The epochs (what :func:`~bilateral_il.experiments.selection.train_selected` spreads
        the snapshots over)."""
        return self.epochs


def _val_data(
    cfg: LeRobotACTTrainConfig, episodes, ids, stats
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """The validation windows (at most 2048, evenly spaced): normalised observations, target
    chunks and the "hold the current state" guess, in LeRobot's normalised action units."""
    obs_mean, obs_std, act_mean, act_std = stats
    seqs = [q for q in make_sequences(episodes, cfg.stride) if q.episode_index in set(ids)]
    s, m, mask = stack_sequences(seqs)
    k = cfg.chunk_size
    lengths = mask.sum(1)
    rows = np.concatenate([np.full(max(0, n - k), i) for i, n in enumerate(lengths)])
    ts = np.concatenate([np.arange(max(0, n - k)) for n in lengths])
    pick = np.linspace(0, len(rows) - 1, min(len(rows), 2048)).round().astype(int)
    rows, ts = rows[pick], ts[pick]
    y = (np.concatenate([s, m], axis=-1) - act_mean) / act_std
    target = y[rows[:, None], ts[:, None] + np.arange(1, k + 1)]  # (W, k, 18)
    mirror = np.ones(STATE_DIM)
    mirror[TAU] = -1.0
    cur = s[rows, ts]
    hold = (np.concatenate([cur, cur * mirror], axis=-1) - act_mean) / act_std
    obs = torch.as_tensor((cur - obs_mean) / obs_std, dtype=torch.float32)
    return obs, target, hold


def _val_losses(policy, data: tuple[torch.Tensor, np.ndarray, np.ndarray]) -> dict[str, float]:
    """L1 over the chunk and its first step on the validation windows (z = 0, no dropout), and
    the same for holding the current state (S, and M = [θ, ω, −τ]_s). Draws no random numbers."""
    obs, target, hold = data
    was_training = policy.training
    policy.eval()
    with torch.no_grad():
        pred = policy.model({"observation.state": obs, ENV_STATE: obs})[0].numpy()  # (W, k, 18), z = 0
    policy.train(was_training)
    l1 = lambda a: float(np.abs(a - target).mean())  # noqa: E731
    l1_first = lambda a: float(np.abs(a[:, :1] - target[:, :1]).mean())  # noqa: E731
    hold_k = np.broadcast_to(hold[:, None], target.shape)
    return {"val_loss": l1(pred), "val_loss_one_step": l1_first(pred), "trivial_val_loss": l1(hold_k),
            "trivial_val_loss_one_step": l1_first(hold_k)}  # fmt: skip


def _save(policy, meta: dict[str, Any], folder: Path) -> None:
    """LeRobot's ``save_pretrained`` folder and our ``bilateral_il.json``, atomically."""
    with atomic_dir(folder) as tmp:
        policy.save_pretrained(str(tmp / LEROBOT_DIR))
        write_json_atomic(tmp / META_FILE, meta)


def train_lerobot_act(cfg: LeRobotACTTrainConfig, episodes: Sequence[Any], out_dir: str | os.PathLike[str],
                      progress: bool = False) -> dict[str, Any]:  # fmt: skip
    """Train and write ``out_dir/checkpoint/`` (atomically); returns the training record.

    With ``select="val"`` the checkpoint holds the lowest-validation-loss epoch's weights
    (``record["best_epoch"]``; ``record["val_per_epoch"]`` has every epoch's validation loss);
    with ``snapshot_every`` the snapshots go to ``out_dir/snapshots/epoch_NNNN/``, each a
    complete checkpoint (``load_policy`` opens it). Neither validation nor snapshots draw
    random numbers, so they leave the weights as they are.
    """
    ACTConfig, ACTPolicy, PolicyFeature, FeatureType = import_lerobot_act()  # noqa: N806
    out = Path(out_dir)
    seqs = make_sequences(episodes, cfg.stride)
    train_ids, val_ids = split_episodes(episodes, seed=cfg.seed, val_per_height=cfg.val_per_height,
                                        val_fraction=cfg.val_fraction)  # fmt: skip
    train_seq = [q for q in seqs if q.episode_index in set(train_ids)]
    s, m, mask = stack_sequences(train_seq)
    y = np.concatenate([s, m], axis=-1)  # (B, T, 18)
    real = mask.astype(bool)
    obs_mean, obs_std = s[real].mean(0), np.maximum(s[real].std(0), cfg.std_floor)
    act_mean, act_std = y[real].mean(0), np.maximum(y[real].std(0), cfg.std_floor)
    k = cfg.chunk_size
    lengths = real.sum(1)
    rows = np.concatenate([np.full(max(0, n - k), i) for i, n in enumerate(lengths)])
    ts = np.concatenate([np.arange(max(0, n - k)) for n in lengths])
    require(len(rows) > 0, f"episodes too short for chunk_size {k}")
    s_n = torch.as_tensor((s - obs_mean) / obs_std, dtype=torch.float32)
    y_n = torch.as_tensor((y - act_mean) / act_std, dtype=torch.float32)
    rows_t, ts_t = torch.as_tensor(rows), torch.as_tensor(ts)
    val_data = _val_data(cfg, episodes, val_ids or train_ids, (obs_mean, obs_std, act_mean, act_std))
    meta = {
        "format": FORMAT,
        "policy_period_steps": cfg.stride,
        "training": asdict(cfg),
        "normalization": {
            "obs_mean": obs_mean.tolist(),
            "obs_std": obs_std.tolist(),
            "action_mean": act_mean.tolist(),
            "action_std": act_std.tolist(),
        },  # fmt: skip
        "dataset": {
            "fingerprint": dataset_fingerprint(episodes),
            "train_episodes": train_ids,
            "val_episodes": val_ids,
        },  # fmt: skip
        "references": demonstration_references(episodes),
        "task": task_block(episodes),
        "lerobot_version": __import__("lerobot").__version__
        if hasattr(__import__("lerobot"), "__version__")
        else None,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, "train")
    shutil.rmtree(out / SNAPSHOT_DIR, ignore_errors=True)  # an earlier run's would race as this one's
    n = cfg.steps_per_epoch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)  # LeRobot initialises from the global RNG
        lcfg = ACTConfig(
            input_features={"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(9,)),
                            ENV_STATE: PolicyFeature(type=FeatureType.ENV, shape=(9,))},
            output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(18,))},
            chunk_size=k, n_action_steps=1 if cfg.temporal_ensemble_coeff is not None else k,
            temporal_ensemble_coeff=cfg.temporal_ensemble_coeff, dim_model=cfg.dim_model,
            n_heads=cfg.n_heads, dim_feedforward=cfg.dim_feedforward, n_encoder_layers=cfg.n_encoder_layers,
            n_decoder_layers=cfg.n_decoder_layers, use_vae=cfg.use_vae, latent_dim=cfg.latent_dim,
            n_vae_encoder_layers=cfg.n_vae_encoder_layers, dropout=cfg.dropout, kl_weight=cfg.kl_weight,
            pretrained_backbone_weights=None, device="cpu", push_to_hub=False,
        )  # fmt: skip
        policy = ACTPolicy(lcfg)
        opt = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        total = cfg.epochs * cfg.steps_per_epoch
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda i: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * i / total))
        )
        g = torch.Generator().manual_seed(cfg.seed)
        t0 = time.perf_counter()
        losses: list[float] = []
        val_per_epoch: list[float | None] = []
        best: tuple[float, int, dict[str, torch.Tensor] | None] = (math.inf, 0, None)
        policy.train()
        for step in range(total):
            idx = torch.randint(len(rows_t), (cfg.batch_size,), generator=g)
            b, t = rows_t[idx], ts_t[idx]
            obs = s_n[b, t]
            if cfg.input_noise_std > 0:  # our ACT's input noise, from the run's own generator
                obs = obs + cfg.input_noise_std * torch.randn(obs.shape, generator=g)
            batch = {
                "observation.state": obs,
                ENV_STATE: obs,
                "action": y_n[b[:, None], t[:, None] + torch.arange(1, k + 1)],
                "action_is_pad": torch.zeros(cfg.batch_size, k, dtype=torch.bool),
            }
            loss, _ = policy.forward(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
            opt.step()
            sched.step()
            losses.append(float(loss.detach()))
            if (step + 1) % n:
                continue
            epoch = (step + 1) // n
            snap = bool(cfg.snapshot_every) and epoch % int(cfg.snapshot_every) == 0
            ev = _val_losses(policy, val_data) if cfg.select == "val" or snap else None
            val_per_epoch.append(None if ev is None else ev["val_loss"])
            if cfg.select == "val" and ev is not None and ev["val_loss"] < best[0]:
                best = (ev["val_loss"], epoch, copy.deepcopy(policy.state_dict()))
            if snap and ev is not None:
                row = {"epochs": epoch, "snapshot": True, **ev, "train_loss": float(np.mean(losses[-n:]))}
                _save(policy, {**meta, "results": row}, out / SNAPSHOT_DIR / f"epoch_{epoch:04d}")
            if progress:
                vl = "" if ev is None else f", val {ev['val_loss']:.4f}"
                print(f"epoch {epoch}: loss {np.mean(losses[-n:]):.4f}{vl}", flush=True)
        wall = time.perf_counter() - t0
        best_epoch = cfg.epochs
        if cfg.select == "val" and best[2] is not None:
            policy.load_state_dict(best[2])
            best_epoch = best[1]
        val = _val_losses(policy, val_data)
    record = {**val, "train_time_s": wall, "steps": total, "final_loss": float(np.mean(losses[-n:])),
              "first_loss": float(np.mean(losses[:n])), "best_epoch": best_epoch, "select": cfg.select,
              "loss_per_epoch": [float(np.mean(losses[i : i + n])) for i in range(0, total, n)]}  # fmt: skip
    if cfg.select == "val" or cfg.snapshot_every:
        record["val_per_epoch"] = val_per_epoch
    meta["results"] = record
    _save(policy, meta, out / "checkpoint")
    return record


def fit_lerobot_act(cfg: LeRobotACTTrainConfig, episodes: Sequence[Any], out_dir: str | os.PathLike[str],
                    **_: Any) -> TrainResult:  # fmt: skip
    """:func:`train_lerobot_act` with our trainers' result (what :func:`~bilateral_il.experiments.
    selection.train_selected` races and ``reproduce`` reports)."""
    out = Path(out_dir)
    rec = train_lerobot_act(cfg, episodes, out)
    return TrainResult(best_val_loss=rec["val_loss"], trivial_val_loss=rec["trivial_val_loss"],
                       epochs=cfg.epochs, wall_time_s=rec["train_time_s"], checkpoint_path=out / "checkpoint",
                       best_epoch=rec["best_epoch"], best_val_loss_teacher_forced=rec["val_loss_one_step"],
                       metrics_path=out / "checkpoint" / META_FILE, stopped_early=False,
                       trivial_val_loss_one_step=rec["trivial_val_loss_one_step"])  # fmt: skip
