"""Our LSTM models as LeRobot's ``bilateral`` policy, and its checkpoints read back (issue 27).

The LeRobot side (``lerobot_plugins/lerobot_policy_bilateral``, docs/lerobot.md) is a thin
shell: its ``BilateralPolicy`` holds one of our :class:`~bilateral_il.policies.base.BilateralModel`
as ``self.model`` and trains it with :func:`window_loss`. Everything it needs from us is here,
without importing lerobot, so that a checkpoint ``lerobot-train`` wrote
(``pretrained_model/``: LeRobot's ``config.json`` with ``"type": "bilateral"`` and
``model.safetensors``, keys ``model.<our keys>``) loads in ``bilateral-il run`` and
``evaluate`` as our :class:`~bilateral_il.policies.policy.Policy` (:func:`load_lerobot_bilateral`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bilateral_il.errors import UserError, require

KINDS = ("s2m", "sm2sm", "s2sm")
LEROBOT_TYPE = "bilateral"
PREFIX = "model."


def check_lerobot_fields(kind: str, n: int, sequence_steps: int, period_ms: int, fps: int) -> None:
    """The config's fields that bind each other; ValueError naming the field (LeRobot's way)."""
    if kind not in KINDS:
        raise ValueError(f"model must be one of {KINDS}, got {kind!r}")
    if kind == "s2m" and n != 1:
        raise ValueError(f"autoregression must be 1 for s2m (it cannot feed back its outputs), got {n}")
    if not (isinstance(sequence_steps, int) and sequence_steps >= 2 and sequence_steps % n == 0):
        raise ValueError(
            f"sequence_steps must be an integer >= 2 and a multiple of N={n}, got {sequence_steps}"
        )
    if not (isinstance(fps, int) and 1 <= fps <= 1000 and (period_ms * fps) % 1000 == 0):
        raise ValueError(f"dataset_fps={fps} gives no whole number of frames per {period_ms} ms policy step")


def build_model(kind: str, hidden_size: int, num_layers: int, autoregression: int, lower: str = "linear"):
    """Our model of ``kind`` (its registry), identity normalisation until set."""
    from bilateral_il.policies import make_config, make_model

    return make_model(make_config(kind, hidden_size=hidden_size, num_layers=num_layers,
                                  autoregression=autoregression, lower=lower))  # fmt: skip


def norm_from_lerobot_stats(stats: dict[str, dict[str, Any]]) -> dict[str, torch.Tensor]:
    """``s_mean, s_std, m_mean, m_std`` from LeRobot's dataset stats (``meta/stats.json``:
    ``observation.state`` = S, ``action`` = M), the std floored as our trainer floors it."""
    from bilateral_il.policies.normalization import STD_FLOOR

    out = {}
    for part, key in (("s", "observation.state"), ("m", "action")):
        mean = np.asarray(torch.as_tensor(stats[key]["mean"]).double(), dtype=np.float64).reshape(9)
        std = np.asarray(torch.as_tensor(stats[key]["std"]).double(), dtype=np.float64).reshape(9)
        out[f"{part}_mean"] = torch.as_tensor(mean, dtype=torch.float32)
        out[f"{part}_std"] = torch.as_tensor(np.maximum(std, STD_FLOOR), dtype=torch.float32)
    return out


def window_loss(
    model, s: torch.Tensor, m: torch.Tensor, autoregression: int, pad: torch.Tensor | None = None
):
    """The autoregressive loss of DESIGN.md §7 on windows of L + 1 states 20 ms apart.

    ``s``, ``m`` ``(B, L+1, 9)`` physical; inputs are steps 0..L−1, targets 1..L; windows of
    N steps start from the recorded state, later inputs are the model's own predictions
    (:meth:`~bilateral_il.policies.base.BilateralModel.rollout`). ``pad`` ``(B, L+1)``: frames
    past the episode's end (LeRobot's ``action_is_pad``), left out of the mean.
    """
    s, m = s.to(torch.float32), m.to(torch.float32)
    x = model.normalize_inputs(s[:, :-1], m[:, :-1])  # (B, L, d_in)
    target = model.normalize_targets(s[:, 1:], m[:, 1:])  # (B, L, d_out)
    y, _ = model.rollout(x, autoregression)  # (B, L, d_out)
    err = ((y - target) ** 2).mean(dim=-1)  # (B, L)
    if pad is None:
        return err.mean()
    keep = ~pad[:, 1:].to(torch.bool)  # (B, L)
    return (err * keep).sum() / keep.sum().clamp(min=1)


def references_json(dataset: str) -> str:
    """The demonstration references of one of our datasets with ground truth, as JSON."""
    from bilateral_il.datasets import load_dataset
    from bilateral_il.training.provenance import demonstration_references

    refs = demonstration_references(load_dataset(dataset).episodes)
    require(refs is not None, f"{dataset}: no episode has ground truth (truth.*) and a paper height")
    return json.dumps(refs)


def _lerobot_config(path: str | os.PathLike[str]) -> tuple[Path, dict] | None:
    p = Path(path)
    for d in (p, p / "pretrained_model"):
        f = d / "config.json"
        if f.is_file():
            try:
                cfg = json.loads(f.read_text())
            except (OSError, ValueError):
                return None
            return (d, cfg) if isinstance(cfg, dict) and cfg.get("type") == LEROBOT_TYPE else None
    return None


def is_lerobot_bilateral_checkpoint(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` (or its ``pretrained_model/``) holds a checkpoint of LeRobot's ``bilateral``."""
    return _lerobot_config(path) is not None


def load_lerobot_bilateral(path: str | os.PathLike[str]):
    """A checkpoint of ``lerobot-train --policy.type=bilateral`` as our runtime Policy (no pickle)."""
    from safetensors.torch import load_file

    from bilateral_il.policies.normalization import NormStats
    from bilateral_il.policies.policy import Policy

    found = _lerobot_config(path)
    require(found is not None, f"no LeRobot bilateral checkpoint at {path}")
    folder, cfg = found
    try:
        kind, n = str(cfg["model"]), int(cfg["autoregression"])
        model = build_model(
            kind, int(cfg["hidden_size"]), int(cfg["num_layers"]), n, str(cfg.get("lower", "linear"))
        )
        period_ms = int(cfg["policy_period_ms"])
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{folder / 'config.json'}: not a bilateral policy config ({exc})") from None
    weights = folder / "model.safetensors"
    try:
        tensors = load_file(str(weights))
    except Exception as exc:  # safetensors raises its own types for a damaged file
        raise UserError(f"{weights} is missing or not a valid safetensors file ({str(exc)[:120]})") from None
    ours = {k[len(PREFIX) :]: v for k, v in tensors.items() if k.startswith(PREFIX)}
    try:
        model.load_state_dict(ours)
    except RuntimeError as exc:
        raise UserError(f"{weights} does not match the model of its config.json ({str(exc)[:120]})") from None
    norm = NormStats(*(getattr(model, k).double().numpy() for k in ("s_mean", "s_std", "m_mean", "m_std")))
    refs = json.loads(cfg["references_json"]) if cfg.get("references_json") else None
    config = {"format": "lerobot-bilateral", "model": model.config.to_dict(), "normalization": norm.to_dict(),
              "policy_period_steps": period_ms, "references": refs, "lerobot_config": cfg}  # fmt: skip
    return Policy(model.eval(), config)
