"""Our LSTM models as LeRobot's ``bilateral`` policy, and its checkpoints read back (issue 27).

The LeRobot side (``lerobot_plugins/lerobot_policy_bilateral``, docs/lerobot.md) is a thin
shell: its ``BilateralPolicy`` holds one of our :class:`~bilateral_il.policies.base.BilateralModel`
as ``self.model`` and trains it with :func:`window_loss`. Everything it needs from us is here,
without importing lerobot, so that a checkpoint ``lerobot-train`` wrote
(``pretrained_model/``: LeRobot's ``config.json`` with ``"type": "bilateral"`` and
``model.safetensors``, keys ``model.<our keys>``) loads in ``bilateral-il run`` and
``evaluate`` as one of our checkpoints (:func:`load_lerobot_bilateral`, through ``load_policy``).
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
#: Our ACT as LeRobot's policy type ``bilateral_act`` (its own config class, as LeRobot's naming asks).
LEROBOT_ACT_TYPE = "bilateral_act"
PREFIX = "model."


def check_rate(period_ms: int, fps: int) -> int:
    """Dataset frames per policy step; ValueError naming the field when they are not whole."""
    if not (isinstance(period_ms, int) and period_ms >= 1):
        raise ValueError(f"policy_period_ms must be an integer >= 1, got {period_ms!r}")
    if not (isinstance(fps, int) and 1 <= fps <= 1000 and (period_ms * fps) % 1000 == 0):
        raise ValueError(f"dataset_fps={fps} gives no whole number of frames per {period_ms} ms policy step")
    return period_ms * fps // 1000


def check_lerobot_fields(kind: str, n: int, sequence_steps: int, period_ms: int, fps: int) -> None:
    """The LSTM config's fields that bind each other; ValueError naming the field (LeRobot's way)."""
    if kind not in KINDS:
        raise ValueError(f"model must be one of {KINDS}, got {kind!r}")
    if kind == "s2m" and n != 1:
        raise ValueError(f"autoregression must be 1 for s2m (it cannot feed back its outputs), got {n}")
    if not (isinstance(sequence_steps, int) and sequence_steps >= 2 and sequence_steps % n == 0):
        raise ValueError(
            f"sequence_steps must be an integer >= 2 and a multiple of N={n}, got {sequence_steps}"
        )
    check_rate(period_ms, fps)


def build_model(kind: str, hidden_size: int, num_layers: int, autoregression: int, lower: str = "linear"):
    """Our model of ``kind`` (its registry), identity normalisation until set."""
    from bilateral_il.policies.base import make_config, make_model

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


def act_model(fields: dict[str, Any], period_ms: int):
    """Our ACT model from the ACT fields of a LeRobot ``bilateral_act`` config."""
    from dataclasses import fields as dc_fields

    from bilateral_il.policies.act.configuration_act import ACTConfig, ACTModelFields
    from bilateral_il.policies.base import make_model

    names = [f.name for f in dc_fields(ACTModelFields)]
    return make_model(ACTConfig(**{k: fields[k] for k in names if k in fields}, period_steps=period_ms))


def act_chunk_loss(model, s: torch.Tensor, m: torch.Tensor, pad: torch.Tensor | None, kl_weight: float):
    """ACT's loss (our trainer's: L1 in normalised units over the chunk, + KL with the CVAE) on
    windows of ``history + chunk_size`` states one policy step apart, ``s``, ``m`` ``(B, h+k, 9)``:
    the first ``h`` are the history (the current state last), the next ``k`` the target chunk.
    ``pad`` ``(B, h+k)``: target frames past the episode's end, left out (history frames before
    its start are LeRobot's copies of the first frame, as our trainer pads the history)."""
    h = model.config.history
    s, m = s.to(torch.float32), m.to(torch.float32)
    sn, mn = model.normalize(s, "s"), model.normalize(m, "m")
    x = torch.cat([sn[:, :h], mn[:, :h]], dim=-1) if model.config.use_master else sn[:, :h]  # (B, h, d_in)
    y = torch.cat([sn[:, h:], mn[:, h:]], dim=-1)  # (B, k, 18)
    y_hat, mu, logvar = model(x, y)
    err = (y_hat - y).abs().mean(dim=-1)  # (B, k)
    if pad is None:
        loss = err.mean()
    else:
        keep = ~pad[:, h:].to(torch.bool)
        loss = (err * keep).sum() / keep.sum().clamp(min=1)
    if mu is not None and kl_weight > 0:
        loss = loss + kl_weight * (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
    return loss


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


def _lerobot_config(path: str | os.PathLike[str]) -> tuple[Path, dict] | None:
    p = Path(path)
    for d in (p, p / "pretrained_model"):
        f = d / "config.json"
        if f.is_file():
            try:
                cfg = json.loads(f.read_text())
            except (OSError, ValueError):
                return None
            ok = isinstance(cfg, dict) and cfg.get("type") in (LEROBOT_TYPE, LEROBOT_ACT_TYPE)
            return (d, cfg) if ok else None
    return None


def is_lerobot_bilateral_checkpoint(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` (or its ``pretrained_model/``) holds a checkpoint of LeRobot's
    ``bilateral`` or ``bilateral_act`` policy."""
    return _lerobot_config(path) is not None


def model_from_config(cfg: dict[str, Any]):
    """The (untrained) model a LeRobot ``bilateral``/``bilateral_act`` config describes."""
    period_ms = int(cfg["policy_period_ms"])
    if cfg["type"] == LEROBOT_ACT_TYPE:
        return act_model(cfg, period_ms)
    return build_model(str(cfg["model"]), int(cfg["hidden_size"]), int(cfg["num_layers"]),
                       int(cfg["autoregression"]), str(cfg.get("lower", "linear")))  # fmt: skip


def runtime_config(model, cfg: dict[str, Any]) -> dict[str, Any]:
    """What our runtime Policy reads of a checkpoint's config, from a LeRobot config."""
    from bilateral_il.policies.normalization import NormStats

    norm = NormStats(
        *(getattr(model, k).detach().double().cpu().numpy() for k in ("s_mean", "s_std", "m_mean", "m_std"))
    )
    refs = json.loads(cfg["references_json"]) if cfg.get("references_json") else None
    return {"format": "lerobot-" + str(cfg["type"]), "model": model.config.to_dict(),
            "normalization": norm.to_dict(), "policy_period_steps": int(cfg["policy_period_ms"]),
            "references": refs, "lerobot_config": cfg}  # fmt: skip


def load_lerobot_bilateral(path: str | os.PathLike[str]) -> tuple[Any, dict[str, Any]]:
    """A checkpoint of ``lerobot-train --policy.type=bilateral`` (or ``bilateral_act``) as
    ``(model, config)`` of ours, as :func:`~bilateral_il.policies.checkpoint.load_checkpoint`
    gives them (no pickle)."""
    from safetensors.torch import load_file

    found = _lerobot_config(path)
    require(found is not None, f"no LeRobot bilateral checkpoint at {path}")
    folder, cfg = found
    try:
        model = model_from_config(cfg)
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
    return model.eval(), runtime_config(model, cfg)


#: LeRobot's pre/post-processor files of the ``bilateral`` policy (processor_bilateral.py): batch
#: and device steps only, the normalisation being inside the model.
_PREPROCESSOR = {"name": "policy_preprocessor", "steps": [
    {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
    {"registry_name": "to_batch_processor", "config": {}},
    {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}]}  # fmt: skip
_POSTPROCESSOR = {"name": "policy_postprocessor", "steps": [
    {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}]}  # fmt: skip


def export_to_lerobot(checkpoint: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> Path:
    """Write one of our LSTM checkpoints as LeRobot's ``bilateral`` policy folder (what
    ``lerobot-train`` writes in ``pretrained_model/``), for ``BilateralPolicy.from_pretrained``
    or ``lerobot-record --policy.path``: the same weights and normalisation buffers."""
    from safetensors.torch import save_file

    from bilateral_il.io import atomic_dir, write_json_atomic
    from bilateral_il.policies.checkpoint import load_checkpoint

    model, config = load_checkpoint(checkpoint)
    require(model.kind in KINDS, f"{checkpoint}: a {model.kind} checkpoint; LeRobot's bilateral policy "
                                 f"holds {', '.join(KINDS)}")  # fmt: skip
    mc = model.config
    require(
        mc.residual, f"{checkpoint}: a non-residual model; LeRobot's bilateral policy builds residual ones"
    )
    period = int(config.get("policy_period_steps") or (config.get("training") or {}).get("stride") or 20)
    refs = config.get("references")
    lr = float((config.get("training") or {}).get("lr", 1e-3))
    n = mc.autoregression
    cfg = {
        "type": LEROBOT_TYPE, "n_obs_steps": 1,
        "input_features": {"observation.state": {"type": "STATE", "shape": [9]}},
        "output_features": {"action": {"type": "ACTION", "shape": [9]}},
        "device": "cpu", "use_amp": False, "use_peft": False, "push_to_hub": False, "repo_id": None,
        "private": None, "tags": None, "license": None, "pretrained_path": None,
        "model": model.kind, "autoregression": n, "hidden_size": mc.hidden_size, "num_layers": mc.num_layers,
        "lower": mc.lower, "sequence_steps": n * max(2, 50 // n), "policy_period_ms": period,
        "dataset_fps": 1000, "optimizer_lr": lr, "references_from": None,
        "references_json": json.dumps(refs) if refs else None,
        "normalization_mapping": {"STATE": "IDENTITY", "ACTION": "IDENTITY"},
    }  # fmt: skip
    tensors = {PREFIX + k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    out = Path(out_dir)
    with atomic_dir(out, marker="lerobot-export") as tmp:
        write_json_atomic(tmp / "config.json", cfg)
        save_file(tensors, str(tmp / "model.safetensors"))
        write_json_atomic(tmp / "policy_preprocessor.json", _PREPROCESSOR)
        write_json_atomic(tmp / "policy_postprocessor.json", _POSTPROCESSOR)
    return out
