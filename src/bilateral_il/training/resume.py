"""The saved state of a training run, so ``train --resume`` continues where it stopped.

``OUT/resume/`` holds ``state.safetensors`` (the current weights, the best weights so far,
the optimiser's moments and the random generator's state) and ``state.json`` (the epoch,
the best and last validation losses, the learning-rate schedule, the optimiser's settings,
the training settings and the dataset fingerprint). It is written atomically
(:func:`bilateral_il.io.atomic_dir`) after every validation, so a run killed at any moment,
SIGKILL included, leaves the last complete state, and the previous checkpoint, intact.
No pickle: tensors go through safetensors, everything else through JSON.

Resuming restores every piece of state the loop reads, so a resumed run ends with the
same weights, bit for bit, as one that was never stopped (tested).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file

from bilateral_il.errors import UserError
from bilateral_il.io import atomic_dir, safetensors_bytes, write_json_atomic

RESUME_DIR = "resume"
STATE_FILE = "state.json"
TENSORS_FILE = "state.safetensors"
FORMAT = "bilateral-il-train-state"
FORMAT_VERSION = 1
#: Training settings that may differ on resume (they do not change what is computed).
FREE_FIELDS = ("progress", "device")


@dataclass
class TrainState:
    """What the training loop needs to go on after ``epoch``."""

    epoch: int
    elapsed_s: float
    best: dict[str, float]
    best_state: dict[str, torch.Tensor]
    latest: dict[str, float]
    latest_state: dict[str, torch.Tensor]
    last_val: str


def _finite(d: dict[str, float]) -> dict[str, float | None]:
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in d.items()}


def _unfinite(d: dict[str, Any]) -> dict[str, float]:
    return {k: (math.inf if v is None else v) for k, v in d.items()}


def _cpu(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu").contiguous().clone() for k, v in state.items()}


def save_state(
    out: Path,
    *,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    generator: torch.Generator,
    state: TrainState,
    training: dict[str, Any],
    fingerprint: str,
    average: Any = None,
) -> None:
    """Write ``out/resume/`` atomically (the previous state stays until this one is complete)."""
    tensors = {f"model.{k}": v for k, v in _cpu(model.state_dict()).items()}
    tensors |= {f"best.{k}": v for k, v in _cpu(state.best_state).items()}
    tensors |= {f"latest.{k}": v for k, v in _cpu(state.latest_state).items()}
    opt = optimizer.state_dict()
    for idx, entry in opt["state"].items():
        for key, value in entry.items():
            tensors[f"optim.{idx}.{key}"] = torch.as_tensor(value).detach().to("cpu").contiguous().clone()
    tensors["rng.generator"] = generator.get_state()
    if average is not None:  # the weight average (training.averaging) goes on where it was
        tensors |= {f"ema.{k}": v for k, v in _cpu(average.shadow).items()}
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "epoch": state.epoch,
        "elapsed_s": state.elapsed_s,
        "best": _finite(state.best),
        "latest": _finite(state.latest),
        "last_val": state.last_val,
        "scheduler": scheduler.state_dict(),
        "param_groups": opt["param_groups"],
        "training": training,
        "fingerprint": fingerprint,
        "ema_updates": average.updates if average is not None else None,
    }
    with atomic_dir(out / RESUME_DIR) as tmp:
        (tmp / TENSORS_FILE).write_bytes(safetensors_bytes(tensors, {"format": FORMAT}))
        write_json_atomic(tmp / STATE_FILE, meta)


def read_state_meta(out: Path) -> dict[str, Any]:
    """``state.json`` of ``out/resume/`` (UserError naming the folder if there is none)."""
    file = Path(out) / RESUME_DIR / STATE_FILE
    if not file.is_file():
        raise UserError(f"nothing to resume in {out}: no {RESUME_DIR}/{STATE_FILE} (start without --resume)")
    try:
        meta = json.loads(file.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{file} is unreadable ({exc}); start without --resume") from None
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise UserError(f"{file} is not a training state of this version; start without --resume")
    return meta


def load_state(
    out: Path,
    *,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    generator: torch.Generator,
    training: dict[str, Any],
    fingerprint: str,
    average: Any = None,
) -> TrainState:
    """Restore the saved state into ``model``, ``optimizer``, ``scheduler`` and ``generator``.

    Refuses (UserError) a state saved with other training settings or another dataset.
    """
    meta = read_state_meta(out)
    saved = meta["training"]
    diff = [k for k in training if k not in FREE_FIELDS and saved.get(k) != training[k]]
    if diff:
        pairs = ", ".join(f"{k} {training[k]!r} (saved {saved.get(k)!r})" for k in diff)
        raise UserError(f"cannot resume {out}: training settings differ from the saved run: {pairs}")
    if meta["fingerprint"] != fingerprint:
        raise UserError(f"cannot resume {out}: it was trained on another dataset (fingerprint differs)")
    try:
        tensors = load_file(str(Path(out) / RESUME_DIR / TENSORS_FILE))
    except Exception as exc:  # safetensors raises several types for a damaged file
        file = Path(out) / RESUME_DIR / TENSORS_FILE
        raise UserError(f"{file} is damaged ({exc}); start without --resume") from None
    device = next(model.parameters()).device

    def part(prefix: str) -> dict[str, torch.Tensor]:
        n = len(prefix) + 1
        return {k[n:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}

    model.load_state_dict({k: v.to(device) for k, v in part("model").items()})
    opt_state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in part("optim").items():
        idx, name = key.split(".", 1)
        opt_state.setdefault(int(idx), {})[name] = value if name == "step" else value.to(device)
    optimizer.load_state_dict({"state": opt_state, "param_groups": meta["param_groups"]})
    scheduler.load_state_dict(meta["scheduler"])
    generator.set_state(tensors["rng.generator"])
    if average is not None:
        ema = part("ema")
        if not ema or meta.get("ema_updates") is None:
            raise UserError(
                f"cannot resume {out}: its saved state has no weight average; start without --resume"
            )
        average.shadow = {k: v.to(device) for k, v in ema.items()}
        average.updates = int(meta["ema_updates"])
    return TrainState(
        epoch=int(meta["epoch"]),
        elapsed_s=float(meta["elapsed_s"]),
        best=_unfinite(meta["best"]),
        best_state={k: v.to(device) for k, v in part("best").items()},
        latest=_unfinite(meta["latest"]),
        latest_state={k: v.to(device) for k, v in part("latest").items()},
        last_val=str(meta["last_val"]),
    )
