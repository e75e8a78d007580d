"""Checkpoint folders: ``config.json`` + ``model.safetensors``; no pickle (DESIGN.md §7).

``config.json`` holds the format version, the model config (kind, sizes, N), the
normalisation statistics, the training settings and results (wall time, epochs, best and
trivial validation loss), the dataset fingerprint and the package version. The folder is
written with :func:`bilateral_il.io.atomic_dir`: a reader (or a Ctrl-C) sees either no
checkpoint or a complete one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file

from bilateral_il import __version__
from bilateral_il.errors import UserError, is_finite_number, require
from bilateral_il.io import atomic_dir, check_inside, recover_dir, safetensors_bytes, write_json_atomic
from bilateral_il.policies.base import BilateralModel, make_config, make_model
from bilateral_il.policies.normalization import NormStats

FORMAT = "bilateral-il-policy"
FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
#: Name of the checkpoint folder inside a training run folder.
RUN_CHECKPOINT_DIR = "checkpoint"


def save_checkpoint(
    path: str | os.PathLike[str], model: BilateralModel, norm: NormStats, info: dict[str, Any]
) -> Path:
    """Write ``model`` (weights and normalisation buffers) and its config to folder ``path``.

    ``info`` (training settings and results, dataset fingerprint) is merged into
    ``config.json``; it must be JSON-able.
    """
    path = Path(path)
    config = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "model": model.config.to_dict(),
        "normalization": norm.to_dict(),
        **info,
    }
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    with atomic_dir(path) as tmp:
        write_json_atomic(tmp / CONFIG_FILE, config)
        (tmp / WEIGHTS_FILE).write_bytes(safetensors_bytes(tensors, {"format": FORMAT, "kind": model.kind}))
    return path


def checkpoint_dir(path: str | os.PathLike[str]) -> Path:
    """The checkpoint folder for ``path``: the folder itself or ``path/checkpoint``."""
    path = Path(path)
    for d in (path, path / RUN_CHECKPOINT_DIR):
        recover_dir(d)
        if (d / CONFIG_FILE).is_file():
            check_inside(d, "checkpoint")
            return d
    raise UserError(f"no checkpoint at {path} (expected {CONFIG_FILE} there or in {RUN_CHECKPOINT_DIR}/)")


def read_checkpoint_config(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check ``config.json`` of the checkpoint at ``path`` (UserError if unusable)."""
    file = checkpoint_dir(path) / CONFIG_FILE
    try:
        config = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{file} is not a readable JSON file ({exc}); retrain or restore it") from None
    require(
        isinstance(config, dict) and config.get("format") == FORMAT,
        f"{file} is not a bilateral-il policy checkpoint",
    )
    version = config.get("format_version")
    require(
        version == FORMAT_VERSION,
        f"{file} has checkpoint format version {version!r}; this bilateral-il "
        f"({__version__}) reads version {FORMAT_VERSION}; retrain with this version",
    )
    return config


def load_checkpoint(path: str | os.PathLike[str]) -> tuple[BilateralModel, dict[str, Any]]:
    """Load a checkpoint folder (or a run folder holding ``checkpoint/``) without unpickling.

    Returns
    -------
    model : BilateralModel
        In eval mode, on the CPU.
    config : dict
        The contents of ``config.json``.
    """
    folder = checkpoint_dir(path)
    config = read_checkpoint_config(folder)
    section = config.get("model")
    require(isinstance(section, dict), f"{folder / CONFIG_FILE}: field 'model' must be an object")
    fields = dict(section)
    kind = fields.pop("kind", None)
    try:  # on the meta device first: sizes from a crafted config.json allocate nothing
        with torch.device("meta"):
            shapes = {
                k: tuple(v.shape)
                for k, v in make_model(make_config(str(kind), **fields)).state_dict().items()
            }
    except (TypeError, ValueError, OverflowError, RuntimeError) as exc:
        raise UserError(f"{folder / CONFIG_FILE}: bad model section ({_short(exc)})") from None
    weights = folder / WEIGHTS_FILE
    try:
        with safe_open(str(weights), framework="pt") as f:  # the header only
            stored = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except Exception as exc:  # safetensors raises its own error types for a damaged header
        raise UserError(f"{weights} is missing or not a valid safetensors file ({_short(exc)})") from None
    require(
        stored == shapes,
        f"{weights} does not match the model in {CONFIG_FILE} (kind {str(kind)[:40]!r}, its sizes)",
    )
    model = make_model(make_config(str(kind), **fields))  # as large as the weights file says
    try:
        tensors = load_file(str(weights))
    except Exception as exc:  # a header that is whole over data that is not
        raise UserError(f"{weights} is not a valid safetensors file ({_short(exc)})") from None
    bad = next((k for k, t in tensors.items() if t.is_floating_point() and not torch.isfinite(t).all()), None)
    require(
        bad is None,
        f"{weights}: tensor {str(bad)[:60]!r} holds NaN or inf; the file is damaged, retrain or restore it",
    )
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:  # a dtype torch cannot copy from (a crafted header)
        raise UserError(f"{weights} does not match the model in {CONFIG_FILE} ({_short(exc)})") from None
    norm = NormStats.from_dict(check_normalization(config.get("normalization"), folder / CONFIG_FILE))
    check_references(config.get("references"), folder / CONFIG_FILE, config)
    check_period(config, folder / CONFIG_FILE)
    for name in ("s_mean", "s_std", "m_mean", "m_std"):
        buf = getattr(model, name).to(torch.float64).numpy()
        require(
            np.allclose(buf, getattr(norm, name), rtol=1e-6, atol=1e-6),
            f"{folder}: normalisation in {CONFIG_FILE} and {WEIGHTS_FILE} disagree ({name}); "
            "the two files come from different runs",
        )
    return model.eval(), config


def _short(exc: BaseException, limit: int = 160) -> str:
    """The first line of ``exc``'s message, at most ``limit`` characters."""
    lines = str(exc).strip().splitlines()
    line = lines[0] if lines else type(exc).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


def check_normalization(d: Any, where: Path) -> dict[str, list[float]]:
    """The ``normalization`` block of ``config.json``: four lists of 9 finite numbers, the
    standard deviations > 0; anything else is one line (UserError)."""
    from bilateral_il.signals import STATE_DIM

    require(isinstance(d, dict), f"{where}: field 'normalization' must be an object")
    out = {}
    for name in ("s_mean", "s_std", "m_mean", "m_std"):
        values = d.get(name)
        ok = isinstance(values, list) and len(values) == STATE_DIM and all(map(is_finite_number, values))
        require(ok, f"{where}: normalization.{name} must be a list of {STATE_DIM} finite numbers")
        if name.endswith("std"):
            require(all(v > 0 for v in values), f"{where}: normalization.{name} must be > 0")
        out[name] = values
    return out


def check_references(raw: Any, where: Path, config: dict[str, Any] | None = None) -> None:
    """The ``references`` block of ``config.json``: null, or paper height (mm, a number in
    the task's range) -> a demonstration reference of the checkpoint's task (its
    :meth:`~bilateral_il.tasks.Task.reference_from_dict`); anything else is one line (UserError)."""
    from bilateral_il.tasks import get_task, task_of_checkpoint

    if raw is None:
        return
    require(isinstance(raw, dict), f"{where}: field 'references' must be an object or null")
    task = get_task(task_of_checkpoint(config or {}, where))
    for key, value in raw.items():
        try:
            height = float(key)
        except (TypeError, ValueError):
            height = float("nan")
        require(np.isfinite(height) and 0 < height < 1000,
                f"{where}: references key {str(key)[:40]!r} is not a paper height in mm")  # fmt: skip
        try:
            task.reference_from_dict(value)
        except (UserError, TypeError, ValueError, KeyError, AttributeError, OverflowError):
            shown = str(key)[:40]
            raise UserError(f"{where}: references[{shown!r}] is not a demonstration reference") from None


def check_period(config: dict[str, Any], where: Path) -> None:
    """The policy period that :attr:`Policy.period_steps <bilateral_il.policies.policy.Policy.period_steps>`
    reads (``policy_period_steps``, else ``training.stride``): absent, or a whole number of ms
    in 1..1000; anything else is one line (UserError)."""
    from bilateral_il.signals import MAX_PERIOD_STEPS

    training = config.get("training")
    require(training is None or isinstance(training, dict), f"{where}: field 'training' must be an object")
    steps = config.get("policy_period_steps") or (training or {}).get("stride")
    whole = isinstance(steps, int) and not isinstance(steps, bool)
    require(not steps or (whole and 1 <= steps <= MAX_PERIOD_STEPS),
            f"{where}: the policy period (policy_period_steps, else training.stride) must be a whole "
            f"number of ms in 1..{MAX_PERIOD_STEPS}, got {str(steps)[:40]!r}")  # fmt: skip
