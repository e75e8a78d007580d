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
- on a fresh (not resumed) run, drops the snapshots an earlier run left in the folder, so that a
  race of this run's snapshots (``train --select-by dev``) races none of another run's;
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
    results: list[LoopResult] = []
    run_epochs_many(
        [run],
        lambda epoch, active: [train_epoch(epoch)],
        lambda active: [evaluate()],
        resume,
        after_epoch=None if after_epoch is None else (lambda k, epoch, row: after_epoch(epoch, row)),
        done=lambda k, loop: results.append(loop),
    )
    return results[0]  # interrupted before any validation, run_epochs_many raised KeyboardInterrupt


class _Tracker:
    """One run's side of the epoch loop: its metrics file, selection, patience and resume state."""

    def __init__(self, run: Run, resume: bool) -> None:
        cfg, out, model = run.cfg, run.out, run.model
        self.run = run
        out.mkdir(parents=True, exist_ok=True)
        write_marker(out, "train")
        self.metrics_path = out / METRICS_FILE if resume else _fresh_metrics(out)
        if not resume:  # snapshots of an earlier run in this folder would race as this run's
            shutil.rmtree(out / SNAPSHOT_DIR, ignore_errors=True)
        self.best: dict[str, float] = {"val": math.inf, "val_tf": math.inf, "epoch": 0}
        self.best_state = copy.deepcopy(model.state_dict())
        self.latest, self.latest_state = self.best, self.best_state
        self.epochs_done, self.last_val, elapsed_before = 0, "-", 0.0
        decay = float(getattr(cfg, "ema_decay", 0.0) or 0.0)
        self.average = WeightAverage(model, decay) if decay > 0 else None
        self.hook = self.average.attach(model, run.optimizer) if self.average is not None else None
        self.parts = {"optimizer": run.optimizer, "scheduler": run.scheduler, "generator": run.generator,
                      "average": self.average}  # fmt: skip
        if resume:
            st = load_state(out, model=model, training=run.training, fingerprint=run.fingerprint,
                            **self.parts)  # fmt: skip
            self.best, self.best_state = st.best, st.best_state
            self.latest, self.latest_state = st.latest, st.latest_state
            self.epochs_done, self.last_val, elapsed_before = st.epoch, st.last_val, st.elapsed_s
            self.metrics_path = _resumed_metrics(out, st.epoch, st.elapsed_s)
            _truncate_metrics(self.metrics_path, st.epoch)
        self.t_start = time.perf_counter() - elapsed_before
        self.stopped_early = False
        self.log = open(self.metrics_path, "a" if resume else "w")  # noqa: SIM115 (closed by close())

    def observe(self, epoch: int, row: dict[str, Any], evaluated: tuple[float, float] | None,
                after_epoch: Callable[[dict[str, Any]], None] | None) -> None:  # fmt: skip
        """The epoch's validation ``evaluated`` (if any) and ``after_epoch``, with the weight
        average applied to the model (when there is one)."""
        cfg, model = self.run.cfg, self.run.model
        if evaluated is not None:
            val, val_tf = evaluated
            trivial, trivial_one = self.run.trivial
            row |= {"val_loss": val, "val_loss_teacher_forced": val_tf}
            row |= {"trivial_val_loss": trivial, "trivial_val_loss_one_step": trivial_one}
            if val < self.best["val"]:
                self.best = {"val": val, "val_tf": val_tf, "epoch": epoch}
                self.best_state = copy.deepcopy(model.state_dict())
            if cfg.select == "last":
                self.latest = {"val": val, "val_tf": val_tf, "epoch": epoch}
                self.latest_state = copy.deepcopy(model.state_dict())
            self.last_val = f"{val:.4f}"
        if after_epoch is not None:
            after_epoch(row)

    def commit(self, epoch: int, row: dict[str, Any]) -> bool:
        """Log the epoch and save the resume state (the trained weights); True when the run stops here."""
        cfg, model = self.run.cfg, self.run.model
        max_epochs = cfg.max_epochs
        self.epochs_done = epoch
        row["time_s"] = time.perf_counter() - self.t_start
        self.log.write(json.dumps(row) + "\n")
        self.log.flush()
        if not math.isfinite(row["train_loss"]):
            raise UserError(f"training diverged at epoch {epoch} (loss {row['train_loss']}); lower --lr")
        if "val_loss" in row and cfg.patience and epoch - self.best["epoch"] >= cfg.patience:
            self.stopped_early = True
            return True
        if "val_loss" in row and epoch < max_epochs:
            state = TrainState(epoch, row["time_s"], self.best, self.best_state, self.latest,
                               self.latest_state, self.last_val)  # fmt: skip
            save_state(self.run.out, model=model, state=state, training=self.run.training,
                       fingerprint=self.run.fingerprint, **self.parts)  # fmt: skip
        return False

    def close(self, interrupted: bool) -> LoopResult:
        """End the run: the selected weights into the model; what :func:`finish` needs."""
        self.log.close()
        if self.hook is not None:
            self.hook.remove()
        wall_time_s = time.perf_counter() - self.t_start
        best, best_state = self.best, self.best_state
        if self.run.cfg.select == "last":  # the last evaluated epoch instead of the lowest validation loss
            best, best_state = self.latest, self.latest_state
        self.run.model.load_state_dict(best_state)
        return LoopResult(best, self.epochs_done, wall_time_s, self.stopped_early, interrupted,
                          self.metrics_path, self.run.trivial)  # fmt: skip


def run_epochs_many(
    runs: list[Run],
    train_epoch: Callable[[int, list[int]], list[float]],
    evaluate: Callable[[list[int]], list[tuple[float, float]]],
    resume: bool,
    *,
    after_epoch: Callable[[int, int, dict[str, Any]], None] | None = None,
    done: Callable[[int, LoopResult], None],
    sync_out: Callable[[int], None] | None = None,
    sync_in: Callable[[int], None] | None = None,
) -> None:
    """:func:`run_epochs` of several runs stepped together (K candidates in one training).

    The runs share the epoch count (``runs[0].cfg.max_epochs``; resumed, every run from the
    same saved epoch); each keeps its own metrics file, selection, patience, resume state and
    checkpoint. ``train_epoch(epoch, active)`` trains the runs still going (their indices)
    and returns their losses; ``evaluate(active)`` their ``(val, val_tf)``;
    ``after_epoch(k, epoch, row)`` runs per run as in :func:`run_epochs`. A batched trainer
    whose weights live outside the runs' models gives ``sync_out(k)`` (copy candidate k into
    run k's model; called before the loop reads it) and ``sync_in(k)`` (the other way, after
    a resume state was loaded into run k's model). ``done(k, loop)`` is called as soon as run k ends:
    stopped early (the others go on), at the last epoch, or interrupted by Ctrl-C (then every
    run still going ends, and KeyboardInterrupt propagates after the last ``done``).
    """
    trackers = [_Tracker(r, resume) for r in runs]
    if sync_in is not None and resume:
        for k in range(len(runs)):
            sync_in(k)  # the resumed weights: from the run's model into the trainer's
    starts = {t.epochs_done for t in trackers}
    require(len(starts) == 1, f"runs stepped together must resume from one epoch, got {sorted(starts)}")
    epochs_done = starts.pop()
    cfg = runs[0].cfg
    max_epochs = cfg.max_epochs
    active = list(range(len(runs)))
    interrupted = False
    desc = runs[0].desc if len(runs) == 1 else f"{runs[0].desc} x{len(runs)}"
    bar = tqdm(range(epochs_done + 1, max_epochs + 1), desc=desc, disable=not cfg.progress, leave=False,
               initial=epochs_done, total=max_epochs)  # fmt: skip
    try:
        for epoch in bar:
            losses = train_epoch(epoch, active)
            for sched in {id(runs[k].scheduler): runs[k].scheduler for k in active}.values():
                sched.step()
            rows = {k: {"epoch": epoch, "train_loss": loss, "lr": runs[k].scheduler.get_last_lr()[0]}
                    for k, loss in zip(active, losses, strict=True)}  # fmt: skip
            due = epoch % cfg.eval_every == 0 or epoch == max_epochs
            with contextlib.ExitStack() as applied:  # validate and snapshot the averaged weights
                for k in active:
                    applied.enter_context(maybe_applied(trackers[k].average, runs[k].model))
                if sync_out is not None:
                    for k in active:
                        sync_out(k)
                vals = dict(zip(active, evaluate(active), strict=True)) if due else {}
                for k in active:
                    hook = None if after_epoch is None else (lambda row, k=k, e=epoch: after_epoch(k, e, row))
                    trackers[k].observe(epoch, rows[k], vals.get(k), hook)
            ended = [k for k in active if trackers[k].commit(epoch, rows[k])]
            t0 = trackers[active[0]]
            bar.set_postfix(train=f"{losses[0]:.4f}", val=t0.last_val, best=f"{t0.best['val']:.4f}")
            for k in ended:  # stopped early: its checkpoint now, the others go on
                active.remove(k)
                done(k, trackers[k].close(False))
            if not active:
                break
    except KeyboardInterrupt:
        interrupted = True
    except BaseException:
        for k in active:  # a crash: the resume states stay as saved; release the logs and hooks
            trackers[k].log.close()
            if trackers[k].hook is not None:
                trackers[k].hook.remove()
        raise
    finally:
        bar.close()
    if sync_out is not None:
        for k in active:
            sync_out(k)
    pending_interrupt = False
    for k in active:
        loop = trackers[k].close(interrupted)
        if interrupted and loop.best["epoch"] == 0:
            pending_interrupt = True  # nothing evaluated yet: leave no checkpoint
            continue
        try:
            done(k, loop)
        except KeyboardInterrupt:
            pending_interrupt = True
    if pending_interrupt or (interrupted and len(runs) > 1):
        raise KeyboardInterrupt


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
