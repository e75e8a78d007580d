"""Choosing the checkpoint by the closed-loop dev score (robomimic's rule), not the validation loss.

The validation loss does not rank checkpoints by what they do in closed loop (docs/training.md,
"Closed-loop speed"): two epochs of one run, or two training seeds, with the same loss
can swing at 0.9× and 1.3× the demonstrated period. :func:`train_selected` trains once with
``Selection.snapshots`` snapshots spread over the epochs, runs the lowest-validation-loss checkpoint and
every snapshot autonomously on the **dev** protocol's heights with the selection seeds
(:data:`SELECT_SEED0` onwards: dev heights, seeds that neither the dev report nor the test
protocol uses), scores each with :func:`~bilateral_il.evaluation.scores.dev_score` (strict
successes first, fidelity as the tie-break) and keeps the best. Only simulated runs are
added to the training's cost (no extra training), and every configuration gets the same
selection, so S2M, SM2SM and S2SM are compared after an equal search.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from bilateral_il.errors import require
from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
from bilateral_il.evaluation.scores import dev_score
from bilateral_il.training.trainer import SNAPSHOT_DIR, TrainConfig, TrainResult

#: First run seed of checkpoint selection (dev heights; the dev report uses 5000+, test 7000+).
SELECT_SEED0 = 5500


@dataclass(frozen=True)
class Selection:
    """How checkpoints are chosen by the closed-loop dev score."""

    #: Snapshots spread over the training (every ``max_epochs // snapshots`` epochs); the
    #: candidates are these snapshots and the lowest-validation-loss weights.
    snapshots: int = 6
    #: Selection runs per dev height and command.
    runs_per_height: int = 2
    #: Dev heights of the selection runs [mm].
    heights_mm: tuple[float, ...] = DEV_HEIGHTS_MM
    #: The run duration of a selection run [s].
    duration_s: float = 13.0

    def __post_init__(self) -> None:
        require(
            isinstance(self.snapshots, int) and self.snapshots >= 1,
            f"selection snapshots must be >= 1, got {self.snapshots!r}",
        )
        require(isinstance(self.runs_per_height, int) and self.runs_per_height >= 1,
                f"selection runs_per_height must be >= 1, got {self.runs_per_height!r}")  # fmt: skip
        require(self.duration_s > 0, f"selection duration_s must be > 0, got {self.duration_s!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def closed_loop_score(policy: Any, selection: Selection, references: Any = None) -> dict[str, Any]:
    """Run ``policy`` at the selection heights and seeds with every command it serves; its score."""
    from bilateral_il.execution.outputs import run_metrics
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.task import HeightSchedule

    refs = references if references is not None else policy.references
    envs = [(h, SELECT_SEED0 + k) for h in selection.heights_mm for k in range(selection.runs_per_height)]
    commands = ("conv",) if policy.kind == "s2m" else ("conv", "fb")
    rows = []
    per_command = {}
    for c in commands:
        st = RunSettings(duration_s=selection.duration_s, command=c)
        res = run_autonomous(policy, [HeightSchedule.constant(h) for h, _ in envs], [s for _, s in envs], st)
        mine = [run_metrics(r, st.task, refs) for r in res]
        per_command[c] = int(sum(bool(r["success"]) for r in mine))
        rows += mine
    return {**dev_score(rows), "per_command": per_command}


def select_checkpoint(run_dir: str | Path, selection: Selection) -> dict[str, Any]:
    """Score the run's checkpoint and snapshots; put the best weights in ``run_dir/checkpoint``.

    The checkpoint keeps its config (dataset, references, normalisation) with the chosen
    weights; ``config.json`` gains ``"selection"``: the settings, every candidate's score and
    the chosen one. Ties go to the earlier candidate (the val-best checkpoint first).
    """
    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR, WEIGHTS_FILE
    from bilateral_il.policies.policy import load_policy

    run_dir = Path(run_dir)
    main = load_policy(run_dir)
    refs = main.references
    require(bool(refs), f"{run_dir} has no demonstration references: closed-loop selection needs them")
    cands: list[tuple[str, Path, Any]] = [("val", run_dir / RUN_CHECKPOINT_DIR, main)]
    for snap in sorted((run_dir / SNAPSHOT_DIR).glob("epoch_*")):
        cands.append((snap.name, snap, load_policy(snap)))
    scored = []
    for label, _path, pol in cands:
        s = closed_loop_score(pol, selection, refs)
        scored.append({"candidate": label, **s})
    best = max(range(len(scored)), key=lambda i: (scored[i]["score"], -i))
    label, path, _ = cands[best]
    ckpt = run_dir / RUN_CHECKPOINT_DIR
    config = json.loads((ckpt / "config.json").read_text())
    config["selection"] = {"rule": "closed-loop dev score", "settings": selection.to_dict(),
                           "seed0": SELECT_SEED0, "candidates": scored, "chosen": label}  # fmt: skip
    if label != "val":
        config["results"]["selected_epoch"] = int(label.split("_")[1])
    from bilateral_il.io import atomic_dir, write_json_atomic

    with atomic_dir(ckpt) as tmp:
        shutil.copyfile(path / WEIGHTS_FILE, tmp / WEIGHTS_FILE)
        write_json_atomic(tmp / "config.json", config)
    return config["selection"]


def train_selected(
    config: TrainConfig,
    train_fn: Any,
    out_dir: str | Path,
    selection: Selection,
    keep_snapshots: bool = False,
) -> TrainResult:
    """``train_fn(config_with_snapshots, out_dir)`` then :func:`select_checkpoint`.

    ``train_fn`` is the training itself (``train(cfg, data, out)`` or ``fit(cfg, episodes,
    out)``, bound to its data). The result's ``wall_time_s`` counts the selection runs too.
    """
    t0 = time.perf_counter()
    cfg = replace(config, snapshot_every=max(1, config.max_epochs // selection.snapshots))
    res = train_fn(cfg, out_dir)
    sel = select_checkpoint(out_dir, selection)
    if not keep_snapshots:
        shutil.rmtree(Path(out_dir) / SNAPSHOT_DIR, ignore_errors=True)
    best_epoch = res.best_epoch if sel["chosen"] == "val" else int(sel["chosen"].split("_")[1])
    return replace(res, wall_time_s=time.perf_counter() - t0, best_epoch=best_epoch)


__all__: Sequence[str] = (
    "SELECT_SEED0",
    "Selection",
    "closed_loop_score",
    "select_checkpoint",
    "train_selected",
)
