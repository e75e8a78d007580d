"""The epoch loop every trainer shares: metrics, selection, early stop, resume, Ctrl-C, checkpoint.

A trainer (the LSTM models' :mod:`~bilateral_il.training.trainer`, ACT's
:mod:`~bilateral_il.training.act_trainer`) builds its data, model, optimizer and scheduler,
then hands :func:`run_epochs` two callables: ``train_epoch(epoch) -> loss`` and
``evaluate() -> (val, val_teacher_forced)``. The loop

- writes one ``metrics.jsonl`` row per epoch (``epoch``, ``train_loss``, ``lr``, ``time_s``;
  on evaluated epochs ``val_loss``, ``val_loss_teacher_forced`` and the trivial losses); over
  an existing checkpoint (``--overwrite``) into ``metrics.jsonl.new``, renamed when the new
  checkpoint is written, so a killed run leaves the old checkpoint with its own metrics;
- with ``cfg.ema_decay > 0`` keeps an exponential moving average of the weights
  (:mod:`~bilateral_il.training.averaging`), and validates, snapshots and saves that
  average instead of the last iterate;
- evaluates every ``eval_every`` epochs and at the last one, keeping the lowest-validation
  weights (``select="val"``) or the last evaluated ones (``select="last"``);
- stops after ``patience`` evaluated epochs without improvement, and with one line
  (:class:`UserError`) when the loss is not finite;
- saves the resume state (``OUT/resume/``) after every validation but the last, and with
  ``resume`` continues from it, ending with the weights an uninterrupted run would have;
- on Ctrl-C ends the loop and marks the run interrupted: :func:`finish` then writes the best
  weights so far as a complete checkpoint marked ``"interrupted": true`` and re-raises
  KeyboardInterrupt (none is written when nothing was evaluated yet).
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from bilateral_il.errors import UserError, require
from bilateral_il.io import check_replaceable, write_bytes_atomic, write_marker
from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR, save_checkpoint
from bilateral_il.training.averaging import WeightAverage, maybe_applied
from bilateral_il.training.resume import RESUME_DIR, TrainState, load_state, read_state_meta, save_state

METRICS_FILE = "metrics.jsonl"
#: Where a run over an existing checkpoint (``--overwrite``) writes its metrics until its own
#: checkpoint lands (:func:`finish` then renames it to ``metrics.jsonl``): killed before, it
#: leaves the old checkpoint with its own metrics; ``--resume`` goes on writing it.
PENDING_METRICS_FILE = "metrics.jsonl.new"
#: Folder of the per-epoch checkpoints written with a config's ``snapshot_every``.
SNAPSHOT_DIR = "snapshots"


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced (the numbers of the paper's Table I and more)."""

    #: Best validation loss (normalised MSE, autoregressive with the model's N).
    best_val_loss: float
    #: Loss of the trivial predictor on the same targets, matched to N: each prediction of a
    #: window of N steps is the window's first recorded state (N = 1: "next = current").
    trivial_val_loss: float
    #: Epochs actually run.
    epochs: int
    #: Wall time of the training loop in seconds.
    wall_time_s: float
    #: The checkpoint folder.
    checkpoint_path: Path
    #: Epoch of the best validation loss (the checkpoint's weights).
    best_epoch: int
    #: Teacher-forced validation loss at the best epoch.
    best_val_loss_teacher_forced: float
    #: The per-epoch metrics log.
    metrics_path: Path
    #: True if training stopped early (patience ran out).
    stopped_early: bool
    #: "next = current" on the same targets (compare with the teacher-forced loss).
    trivial_val_loss_one_step: float = float("nan")


def resolve_device(name: str) -> torch.device:
    """``"auto"`` → CUDA when available, else CPU; other names are checked."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"unknown device {name!r}; use auto, cpu or cuda") from None
    require(
        device.type != "cuda" or torch.cuda.is_available(),
        f"device {name!r} requested but CUDA is not available; use --device cpu",
    )
    return device


@contextlib.contextmanager
def deterministic_algorithms(device: torch.device) -> Iterator[None]:
    """On CUDA, deterministic kernels only (restored afterwards); on the CPU nothing to do.

    cuDNN's autotuner is off and ``torch.use_deterministic_algorithms(True)``; cuBLAS needs
    ``CUBLAS_WORKSPACE_CONFIG=:4096:8``, set here unless already set (it takes effect only if
    this process has not used cuBLAS yet, so set it yourself before anything else runs on the GPU).
    """
    if device.type != "cuda":
        yield
        return
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    before = (torch.are_deterministic_algorithms_enabled(), torch.backends.cudnn.deterministic,
              torch.backends.cudnn.benchmark)  # fmt: skip
    torch.use_deterministic_algorithms(True)
    torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before[0])
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = before[1], before[2]


def check_out_dir(out: Path, overwrite: bool) -> None:
    """UserError when ``out`` holds a checkpoint and ``overwrite`` is off, or is not a run folder."""
    ckpt = out / RUN_CHECKPOINT_DIR
    require(
        overwrite or not ckpt.exists(),
        f"checkpoint {ckpt} already exists; pass --overwrite to replace it or choose another --out",
    )
    if ckpt.exists() or (out / METRICS_FILE).exists():
        check_replaceable(out, "training run folder")


def prepare_run(out: Path, resume: bool, overwrite: bool, n_episodes: int) -> None:
    """The checks before any work: something to resume (or a replaceable folder), episodes."""
    if resume:
        read_state_meta(out)  # UserError before any work when there is nothing to resume
    else:
        check_out_dir(out, overwrite)
    require(n_episodes > 0, "the dataset has no episodes")


def load_for_training(dataset_root, out_dir, resume: bool, overwrite: bool) -> tuple[Any, str]:
    """The dataset at ``dataset_root`` and its fingerprint, after the output folder's checks."""
    root = Path(dataset_root)
    require(root.is_dir(), f"dataset {root} not found; give the folder written by bilateral-il collect")
    if not resume:
        check_out_dir(Path(out_dir), overwrite)
    from bilateral_il.datasets import load_dataset
    from bilateral_il.datasets.rates import hold_to_control_rate
    from bilateral_il.training.provenance import dataset_fingerprint

    dataset = load_dataset(root)
    info_file = root / "meta" / "info.json"
    info_bytes = info_file.read_bytes() if info_file.is_file() else b""
    fingerprint = dataset_fingerprint(dataset.episodes, info_bytes)
    dataset.episodes = hold_to_control_rate(dataset.episodes, dataset.fps)  # a lerobot-record recording
    return dataset, fingerprint


def cosine_schedule(optimizer: torch.optim.Optimizer, max_epochs: int, final_ratio: float):
    """Learning rate × cosine from 1 to ``final_ratio`` over ``max_epochs`` (then flat)."""
    r = final_ratio
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda e: r + (1 - r) * 0.5 * (1 + math.cos(math.pi * min(e, max_epochs) / max_epochs))
    )


def _truncate_metrics(path: Path, epoch: int) -> None:
    """Keep the rows of ``metrics.jsonl`` up to ``epoch`` (a resumed run appends after them)."""
    rows = path.read_text().splitlines(keepends=True) if path.is_file() else []
    kept = [r for r in rows if r.strip() and json.loads(r)["epoch"] <= epoch]
    write_bytes_atomic(path, "".join(kept).encode())


def _fresh_metrics(out: Path) -> Path:
    """The metrics file of a new run: aside (:data:`PENDING_METRICS_FILE`) over a checkpoint."""
    pending = out / PENDING_METRICS_FILE
    if (out / RUN_CHECKPOINT_DIR).exists():
        return pending
    pending.unlink(missing_ok=True)  # a killed --overwrite's, over a checkpoint since removed
    return out / METRICS_FILE


def _resumed_metrics(out: Path, epoch: int, elapsed_s: float) -> Path:
    """The metrics file of the run the resume state belongs to: the pending one when it holds
    the state's own row (same epoch and time), else ``metrics.jsonl`` (the pending one then is
    an --overwrite killed before it saved a state: dropped)."""
    pending = out / PENDING_METRICS_FILE
    if pending.is_file():
        for line in pending.read_text(errors="replace").splitlines():
            with contextlib.suppress(ValueError):  # a line cut by the kill is not that row
                row = json.loads(line)
                if isinstance(row, dict) and row.get("epoch") == epoch and row.get("time_s") == elapsed_s:
                    return pending
        pending.unlink()
    return out / METRICS_FILE


def _land_metrics(out: Path, path: Path) -> Path:
    """Once the run's checkpoint is written: its pending metrics become ``metrics.jsonl``."""
    if path.name == PENDING_METRICS_FILE:
        os.replace(path, out / METRICS_FILE)
    return out / METRICS_FILE


@dataclass
class LoopResult:
    """What :func:`run_epochs` leaves: the selected weights are loaded into the model."""

    best: dict[str, float]
    """``val``, ``val_tf`` and ``epoch`` of the selected weights."""
    epochs: int
    wall_time_s: float
    stopped_early: bool
    interrupted: bool
    metrics_path: Path
    trivial: tuple[float, float]


@dataclass
class Run:
    """One training run's moving parts, as :func:`run_epochs` drives them."""

    cfg: Any
    """The training config: ``max_epochs``, ``eval_every``, ``patience``, ``select``, ``progress``."""
    out: Path
    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: Any
    generator: torch.Generator
    fingerprint: str
    training: dict[str, Any]
    """``asdict(cfg)``: what the resume state must match."""
    desc: str
    trivial: tuple[float, float]
    """Trivial validation losses: autoregressive (or chunk) and one step."""


def run_epochs(
    run: Run,
    train_epoch: Callable[[int], float],
    evaluate: Callable[[], tuple[float, float]],
    resume: bool,
    after_epoch: Callable[[int, dict[str, Any]], None] | None = None,
) -> LoopResult:
    """Run epochs ``1 … max_epochs`` (from the resume state's next one with ``resume``).

    ``after_epoch(epoch, row)`` runs after each epoch's metrics are known, before its row is
    written (the LSTM trainer's snapshots). See the module docstring for everything else.
    """
    cfg, out, model = run.cfg, run.out, run.model
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, "train")
    metrics_path = out / METRICS_FILE if resume else _fresh_metrics(out)
    best = {"val": math.inf, "val_tf": math.inf, "epoch": 0}
    best_state = copy.deepcopy(model.state_dict())
    latest, latest_state = best, best_state
    epochs_done, last_val, elapsed_before = 0, "-", 0.0
    decay = float(getattr(cfg, "ema_decay", 0.0) or 0.0)
    average = WeightAverage(model, decay) if decay > 0 else None
    hook = average.attach(model, run.optimizer) if average is not None else None
    parts = {"optimizer": run.optimizer, "scheduler": run.scheduler, "generator": run.generator,
             "average": average}  # fmt: skip
    if resume:
        st = load_state(out, model=model, training=run.training, fingerprint=run.fingerprint, **parts)
        best, best_state, latest, latest_state = st.best, st.best_state, st.latest, st.latest_state
        epochs_done, last_val, elapsed_before = st.epoch, st.last_val, st.elapsed_s
        metrics_path = _resumed_metrics(out, st.epoch, st.elapsed_s)
        _truncate_metrics(metrics_path, st.epoch)
    max_epochs = cfg.max_epochs
    trivial, trivial_one = run.trivial
    stopped_early = interrupted = False
    t_start = time.perf_counter() - elapsed_before
    bar = tqdm(range(epochs_done + 1, max_epochs + 1), desc=run.desc, disable=not cfg.progress, leave=False,
               initial=epochs_done, total=max_epochs)  # fmt: skip
    try:
        with open(metrics_path, "a" if resume else "w") as log:
            for epoch in bar:
                train_loss = train_epoch(epoch)
                run.scheduler.step()
                lr = run.scheduler.get_last_lr()[0]
                row: dict[str, Any] = {"epoch": epoch, "train_loss": train_loss, "lr": lr}
                with maybe_applied(average, model):  # validate and snapshot the averaged weights
                    if epoch % cfg.eval_every == 0 or epoch == max_epochs:
                        val, val_tf = evaluate()
                        row |= {"val_loss": val, "val_loss_teacher_forced": val_tf}
                        row |= {"trivial_val_loss": trivial, "trivial_val_loss_one_step": trivial_one}
                        if val < best["val"]:
                            best = {"val": val, "val_tf": val_tf, "epoch": epoch}
                            best_state = copy.deepcopy(model.state_dict())
                        if cfg.select == "last":
                            latest = {"val": val, "val_tf": val_tf, "epoch": epoch}
                            latest_state = copy.deepcopy(model.state_dict())
                        last_val = f"{val:.4f}"
                    if after_epoch is not None:
                        after_epoch(epoch, row)
                bar.set_postfix(train=f"{train_loss:.4f}", val=last_val, best=f"{best['val']:.4f}")
                epochs_done = epoch
                row["time_s"] = time.perf_counter() - t_start
                log.write(json.dumps(row) + "\n")
                log.flush()
                if not math.isfinite(train_loss):
                    raise UserError(f"training diverged at epoch {epoch} (loss {train_loss}); lower --lr")
                if "val_loss" in row and cfg.patience and epoch - best["epoch"] >= cfg.patience:
                    stopped_early = True
                    break
                if "val_loss" in row and epoch < max_epochs:
                    state = TrainState(epoch, row["time_s"], best, best_state, latest, latest_state, last_val)
                    save_state(out, model=model, state=state, training=run.training,
                               fingerprint=run.fingerprint, **parts)  # fmt: skip
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        if hook is not None:
            hook.remove()
    wall_time_s = time.perf_counter() - t_start
    if interrupted and best["epoch"] == 0:
        raise KeyboardInterrupt  # nothing evaluated yet: leave no checkpoint
    if cfg.select == "last":  # the last evaluated epoch instead of the lowest validation loss
        best, best_state = latest, latest_state
    model.load_state_dict(best_state)
    return LoopResult(best, epochs_done, wall_time_s, stopped_early, interrupted, metrics_path, run.trivial)


def save_snapshot(out: Path, model: torch.nn.Module, norm: Any, info: dict[str, Any], epoch: int,
                  row: dict[str, Any]) -> Path:  # fmt: skip
    """Write the current weights as a complete checkpoint ``out/snapshots/epoch_NNNN/``.

    Called from the loop's ``after_epoch`` (with the weight average applied, when there is one),
    so a snapshot holds what a checkpoint of that epoch would hold.
    """
    snap = copy.deepcopy(model).to("cpu")
    meta = {**info, "results": {"epochs": epoch, "snapshot": True, **row}}
    return save_checkpoint(out / SNAPSHOT_DIR / f"epoch_{epoch:04d}", snap, norm, meta)  # type: ignore[arg-type]


def results_block(loop: LoopResult, max_epochs: int) -> dict[str, Any]:
    """The checkpoint's ``results`` entries every trainer writes."""
    best = loop.best
    return {
        "epochs": loop.epochs,
        "max_epochs": max_epochs,
        "train_time_s": loop.wall_time_s,
        "best_epoch": best["epoch"],
        "best_val_loss": best["val"] if math.isfinite(best["val"]) else None,
        "best_val_loss_teacher_forced": best["val_tf"] if math.isfinite(best["val_tf"]) else None,
        "trivial_val_loss": loop.trivial[0],
        "trivial_val_loss_one_step": loop.trivial[1],
        "stopped_early": loop.stopped_early,
        "interrupted": loop.interrupted,
    }


def finish(out: Path, model: torch.nn.Module, norm: Any, info: dict[str, Any], loop: LoopResult):
    """Write the checkpoint (atomically), re-raise a Ctrl-C, drop the resume state, return the result."""
    ckpt = save_checkpoint(out / RUN_CHECKPOINT_DIR, model.to("cpu"), norm, info)  # type: ignore[arg-type]
    loop.metrics_path = _land_metrics(out, loop.metrics_path)  # with the checkpoint they describe
    if loop.interrupted:
        raise KeyboardInterrupt
    shutil.rmtree(out / RESUME_DIR, ignore_errors=True)  # complete: nothing left to resume
    best = loop.best
    return TrainResult(
        best_val_loss=best["val"],
        trivial_val_loss=loop.trivial[0],
        trivial_val_loss_one_step=loop.trivial[1],
        epochs=loop.epochs,
        wall_time_s=loop.wall_time_s,
        checkpoint_path=ckpt,
        best_epoch=best["epoch"],
        best_val_loss_teacher_forced=best["val_tf"],
        metrics_path=loop.metrics_path,
        stopped_early=loop.stopped_early,
    )
