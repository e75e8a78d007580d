"""Choosing the checkpoint by the closed-loop dev score (robomimic's rule), not the validation loss.

The validation loss does not rank checkpoints by what they do in closed loop (docs/training.md,
"Closed-loop speed"): two epochs of one run, or two training seeds, with the same loss
can swing at 0.9× and 1.3× the demonstrated period. :func:`train_selected` trains one or
more training seeds with ``Selection.snapshots`` snapshots spread over the epochs, then races
(:func:`race`, successive halving with Wilson bounds) the lowest-validation-loss checkpoint
and every snapshot of every seed, autonomously on the **dev** protocol's heights with the
selection seeds (:data:`SELECT_SEED0` onwards: dev heights, seeds that neither the dev report
nor the test protocol uses), scores each with :func:`~bilateral_il.evaluation.scores.dev_score`
(strict successes first, fidelity as the tie-break) and keeps the best. Every family (S2M,
SM2SM, S2SM, ACT) gets the same selection, so they are compared after an equal search;
LeRobot's ACT too (``training/lerobot_act.py``'s ``fit_lerobot_act`` as ``train_fn``).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from bilateral_il.errors import require
from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
from bilateral_il.evaluation.scores import dev_score
from bilateral_il.training.loop import SNAPSHOT_DIR, TrainResult

#: First run seed of checkpoint selection (dev heights; the dev report uses 5000+, test 7000+).
SELECT_SEED0 = 5500
#: Folder of the other training seeds' runs while they race (removed after the race).
CANDIDATES_DIR = "candidates"


#: Selection seeds per height and command are ``SELECT_SEED0 … SELECT_SEED0 + MAX_SELECT_SEEDS - 1``:
#: below the test protocol's first seed and above the dev report's seeds as long as the
#: dev report uses at most ``SELECT_SEED0 - DEV_SEED0`` seeds (both enforced and tested).
MAX_SELECT_SEEDS = 500


@dataclass(frozen=True)
class Selection:
    """How checkpoints are chosen by the closed-loop dev score, by racing (successive halving).

    Round ``r`` runs every candidate still in the race at the selection heights with
    ``runs_per_height`` fresh seeds per height and command; after each round but the last,
    the lower-scoring half is dropped, and so is every candidate whose Wilson upper bound on
    the strict rate lies below the leader's lower bound. The winner has the best score over
    all its runs. Dev runs thus go to the contenders: with 7 candidates and 3 rounds of 1 run
    a height, 42 + 24 + 12 = 78 runs (conv + fb) give the two finalists 18 runs each, where
    scoring everyone equally with 2 runs a height costs 84 and gives each 12.
    """

    #: Snapshots spread over the training (every ``max_epochs // snapshots`` epochs); the
    #: candidates are these snapshots and the lowest-validation-loss weights (of every
    #: training run raced, :func:`select_among`).
    snapshots: int = 6
    #: Selection runs per dev height and command in each round.
    runs_per_height: int = 2
    #: Dev heights of the selection runs [mm].
    heights_mm: tuple[float, ...] = DEV_HEIGHTS_MM
    #: The run duration of a selection run [s].
    duration_s: float = 13.0
    #: Racing rounds (1 = every candidate scored once on the same runs, no elimination).
    rounds: int = 1
    #: The commands the selection runs use: None = every command the model serves (S2M:
    #: conv; the others: conv and fb); ("fb",) to choose for the command the policy will run
    #: with (``train --select-command fb``).
    commands: tuple[str, ...] | None = None
    #: The task (:mod:`bilateral_il.tasks`) whose world, start poses and judge the selection
    #: runs use; its dev heights are :attr:`heights_mm` where the caller passes them
    #: (``train`` does: :meth:`for_task`).
    task: str = "arcs"
    #: Surfaces of the selection runs (each at every height); None: the paper on the desk.
    surfaces: tuple[str | None, ...] | None = None
    #: How a candidate's runs are scored: ``"count"``, strict successes first and the mean
    #: fidelity closeness as the tie-break (:func:`~bilateral_il.evaluation.scores.dev_score`);
    #: ``"margin"``, the mean over its runs of how far inside the strict rule each drew
    #: (:meth:`~bilateral_il.tasks.base.Task.margin`, in [−1, 1]; a task without margins is
    #: scored by ``"count"``). See docs/training.md, "Selection by margin".
    rule: str = "count"

    @classmethod
    def for_task(cls, task: str, **fields: Any) -> Selection:
        """A selection at ``task``'s dev heights and surfaces (unless ``fields`` gives them)."""
        from bilateral_il.tasks import get_task

        t = get_task(task)
        fields.setdefault("heights_mm", t.heights_mm("dev"))
        if t.surfaces("dev") != (None,):
            fields.setdefault("surfaces", t.surfaces("dev"))
        return cls(task=task, **fields)

    def conditions(self) -> list:
        """A :class:`~bilateral_il.task.HeightSchedule` per selection height × surface."""
        from bilateral_il.task import HeightSchedule

        return [HeightSchedule.constant(h, sf) for h in self.heights_mm for sf in (self.surfaces or (None,))]

    def __post_init__(self) -> None:
        require(
            isinstance(self.snapshots, int) and self.snapshots >= 1,
            f"selection snapshots must be >= 1, got {self.snapshots!r}",
        )
        require(isinstance(self.runs_per_height, int) and self.runs_per_height >= 1,
                f"selection runs_per_height must be >= 1, got {self.runs_per_height!r}")  # fmt: skip
        require(isinstance(self.rounds, int) and self.rounds >= 1,
                f"selection rounds must be >= 1, got {self.rounds!r}")  # fmt: skip
        require(
            self.rounds * self.runs_per_height <= MAX_SELECT_SEEDS,
            f"selection rounds x runs per height must be <= {MAX_SELECT_SEEDS} (its seeds stay apart from "
            f"the dev report's and the test protocol's), got {self.rounds * self.runs_per_height}",
        )
        require(self.duration_s > 0, f"selection duration_s must be > 0, got {self.duration_s!r}")
        require(self.rule in RULES, f"selection rule must be one of {', '.join(RULES)}, got {self.rule!r}")
        if self.commands is not None:
            require(
                len(self.commands) >= 1 and set(self.commands) <= {"conv", "fb"},
                f"selection commands must be among conv, fb, got {self.commands!r}",
            )
            object.__setattr__(self, "commands", tuple(self.commands))

    def seeds(self, round_index: int) -> list[int]:
        """The run seeds of round ``round_index`` (each used at every height and command)."""
        k0 = SELECT_SEED0 + round_index * self.runs_per_height
        return list(range(k0, k0 + self.runs_per_height))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def closed_loop_rows(policy: Any, selection: Selection, references: Any, seeds: Sequence[int]) -> list[dict]:
    """``run_metrics`` rows of ``policy`` at the selection heights × ``seeds``, every command it serves."""
    return _rows_at(policy, selection, references, [(c, s) for c in selection.conditions() for s in seeds])


def _rows_at(policy: Any, selection: Selection, references: Any, envs: list[tuple[float, int]]) -> list[dict]:
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.tasks import get_task

    task = get_task(selection.task)

    served = ("conv",) if policy.kind == "s2m" else ("conv", "fb")
    commands = served if selection.commands is None else selection.commands
    require(set(commands) <= set(served), f"{policy.kind} runs with {', '.join(served)} only, not {commands}")
    rows = []
    for c in commands:
        st = RunSettings.for_task(task, duration_s=selection.duration_s, command=c)
        res = run_autonomous(policy, [c for c, _ in envs], [s for _, s in envs], st)
        rows += [{**task.judge(r, references), "command": c} for r in res]
    return rows


#: Envs per simulated batch when candidates are scored together (records of 13 s runs take
#: a few MB each; 96 keeps a batch well under a GB).
MAX_GROUP_ENVS = 96


def closed_loop_rows_many(
    policies: Sequence[Any], selection: Selection, references: Any, seeds: Sequence[int]
) -> list[list[dict]]:
    """:func:`closed_loop_rows` of every policy, candidates of one kind run as one batch.

    The candidates go through the runner together (:class:`~bilateral_il.execution.group.
    PolicyGroup`, at most :data:`MAX_GROUP_ENVS` envs a batch), so K candidates cost one
    simulated batch per command instead of K; each run is the same as the candidate's alone.
    """
    from bilateral_il.execution.group import PolicyGroup
    from bilateral_il.execution.kernel import policy_period_steps

    out: list[list[dict] | None] = [None] * len(policies)
    envs = [(c, s) for c in selection.conditions() for s in seeds]
    n_envs = len(envs)
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(policies):
        groups.setdefault((p.kind, policy_period_steps(p)), []).append(i)
    per_batch = max(1, MAX_GROUP_ENVS // max(1, n_envs))
    for members in groups.values():
        for k in range(0, len(members), per_batch):
            chunk = members[k : k + per_batch]
            if len(chunk) == 1:
                for i in chunk:
                    out[i] = closed_loop_rows(policies[i], selection, references, seeds)
                continue
            group = PolicyGroup([policies[i] for i in chunk], [n_envs] * len(chunk))
            rows = _rows_at(group, selection, references, envs * len(chunk))  # member-major
            # rows: per command, the chunk's envs in order (member j's block of n_envs)
            by_command: dict[str, list[dict]] = {}
            for r in rows:
                by_command.setdefault(r["command"], []).append(r)
            for j, i in enumerate(chunk):
                out[i] = [r for c_rows in by_command.values() for r in c_rows[j * n_envs : (j + 1) * n_envs]]
    assert all(rows is not None for rows in out)
    return out  # type: ignore[return-value]


def closed_loop_score(policy: Any, selection: Selection, references: Any = None) -> dict[str, Any]:
    """Run ``policy`` at the selection heights and the first round's seeds; its score."""
    refs = references if references is not None else policy.references
    rows = closed_loop_rows(policy, selection, refs, selection.seeds(0))
    return _summary(rows, selection)


#: The scoring rules of :attr:`Selection.rule`.
RULES = ("count", "margin")


def mean_margin(rows: list[dict], task: str = "arcs") -> float | None:
    """The mean :meth:`~bilateral_il.tasks.base.Task.margin` of ``rows`` (None: the task has none)."""
    from bilateral_il.tasks import get_task

    t = get_task(task)
    margins = [t.margin(r) for r in rows]
    if not rows or any(m is None for m in margins):
        return None
    return float(sum(margins) / len(margins))  # type: ignore[arg-type]


def _summary(rows: list[dict], selection: Selection | None = None) -> dict[str, Any]:
    per_command: dict[str, int] = {}
    for r in rows:
        per_command[r["command"]] = per_command.get(r["command"], 0) + int(bool(r["success"]))
    out = {**dev_score(rows), "per_command": per_command}
    margin = mean_margin(rows, selection.task if selection else "arcs")
    out["margin"] = margin
    if selection is not None and selection.rule == "margin" and margin is not None:
        out["score"] = margin  # what the race ranks by
    return out


def race(
    candidates: Sequence[tuple[str, Any]], selection: Selection, references: Any
) -> tuple[int, list[dict]]:
    """Successive halving over ``(label, policy)`` candidates (see :class:`Selection`).

    Returns the winner's index and one record per candidate: its score over all its runs
    and the round it was dropped in (None for those still in at the end).
    """
    from bilateral_il.evaluation.stats import wilson_interval

    rows: list[list[dict]] = [[] for _ in candidates]
    dropped: list[int | None] = [None] * len(candidates)
    alive = list(range(len(candidates)))
    for r in range(selection.rounds):
        scored = closed_loop_rows_many([candidates[i][1] for i in alive], selection, references,
                                       selection.seeds(r))  # fmt: skip
        for i, new in zip(alive, scored, strict=True):
            rows[i] += new
        if r == selection.rounds - 1 or len(alive) == 1:
            break
        score = {i: _summary(rows[i], selection) for i in alive}
        order = sorted(alive, key=lambda i: (-score[i]["score"], i))
        keep = set(order[: math.ceil(len(order) / 2)])
        if selection.rule == "count" or score[order[0]]["margin"] is None:
            # the Wilson cut reads strict counts: it agrees with the count rule's order only
            lead = score[order[0]]
            lead_lo = wilson_interval(lead["strict_successes"], lead["runs"])[0]
            for i in alive:
                if wilson_interval(score[i]["strict_successes"], score[i]["runs"])[1] < lead_lo:
                    keep.discard(i)
        for i in alive:
            if i not in keep:
                dropped[i] = r
        alive = [i for i in alive if i in keep]
    records = [{"candidate": label, **_summary(rows[i], selection), "dropped_in_round": dropped[i]}
               for i, (label, _) in enumerate(candidates)]  # fmt: skip
    best = max(alive, key=lambda i: (records[i]["score"], -i))
    return best, records


def _candidates(run_dir: Path, prefix: str = "") -> list[tuple[str, Path, Any]]:
    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR
    from bilateral_il.policies.policy import load_policy

    cands: list[tuple[str, Path, Any]] = [
        (f"{prefix}val", run_dir / RUN_CHECKPOINT_DIR, load_policy(run_dir))
    ]
    for snap in sorted((run_dir / SNAPSHOT_DIR).glob("epoch_*")):
        cands.append((f"{prefix}{snap.name}", snap, load_policy(snap)))
    return cands


def select_among(run_dirs: Sequence[str | Path], out_dir: str | Path, selection: Selection) -> dict[str, Any]:
    """Race the checkpoints and snapshots of every run in ``run_dirs``; the winner becomes
    ``out_dir/checkpoint`` (``out_dir`` is one of ``run_dirs``).

    The winning run's checkpoint config (dataset, references, normalisation, training seed)
    goes with the chosen weights; ``config.json`` gains ``"selection"``: the settings, every
    candidate's score and the chosen one. Ties go to the earlier candidate (a run's val-best
    weights first, the first run first). A LeRobot ACT run (``training/lerobot_act.py``) races
    the same way; its winner is copied in its own layout (``lerobot/`` + ``bilateral_il.json``,
    which gains the ``"selection"``).
    """
    from bilateral_il.io import atomic_dir, write_json_atomic
    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR, WEIGHTS_FILE
    from bilateral_il.policies.lerobot_act import LEROBOT_DIR
    from bilateral_il.policies.lerobot_act import META_FILE as LEROBOT_META

    dirs = [Path(d) for d in run_dirs]
    out_dir = Path(out_dir)
    require(out_dir in dirs, f"{out_dir} must be one of the raced runs")
    many = len(dirs) > 1
    cands: list[tuple[str, Path, Any]] = []
    owner: list[Path] = []
    for d in dirs:
        mine = _candidates(d, f"{d.name}/" if many else "")
        cands += mine
        owner += [d] * len(mine)
    refs = next(pol for (_, _, pol), o in zip(cands, owner, strict=True) if o == out_dir).references
    require(bool(refs), f"{out_dir} has no demonstration references: closed-loop selection needs them")
    best, scored = race([(label, pol) for label, _, pol in cands], selection, refs)
    label, path, _ = cands[best]
    win_dir = owner[best]
    # LeRobot's ACT (policies/lerobot_act.py): LeRobot's own folder + our META_FILE instead of
    # model.safetensors + config.json; the same record, copied in its own layout
    lerobot = (win_dir / RUN_CHECKPOINT_DIR / LEROBOT_META).is_file()
    config = json.loads(
        (win_dir / RUN_CHECKPOINT_DIR / (LEROBOT_META if lerobot else "config.json")).read_text()
    )
    config["selection"] = {
        "rule": "closed-loop dev score, successive halving",
        "settings": selection.to_dict(),
        "seed0": SELECT_SEED0,
        "candidates": scored,
        "chosen": label,
        "runs_scored": int(sum(c["runs"] for c in scored)),
    }
    epoch_label = label.rsplit("/", 1)[-1]
    if epoch_label != "val":
        config["results"]["selected_epoch"] = int(epoch_label.split("_")[1])
    ckpt = out_dir / RUN_CHECKPOINT_DIR
    with atomic_dir(ckpt) as tmp:
        if lerobot:
            shutil.copytree(path / LEROBOT_DIR, tmp / LEROBOT_DIR)
            write_json_atomic(tmp / LEROBOT_META, config)
        else:
            shutil.copyfile(path / WEIGHTS_FILE, tmp / WEIGHTS_FILE)
            write_json_atomic(tmp / "config.json", config)
    return config["selection"]


def select_checkpoint(run_dir: str | Path, selection: Selection) -> dict[str, Any]:
    """Race the run's checkpoint and snapshots; put the best weights in ``run_dir/checkpoint``."""
    return select_among([run_dir], run_dir, selection)


def train_selected(
    config: Any,
    train_fn: Any,
    out_dir: str | Path,
    selection: Selection,
    keep_snapshots: bool = False,
    candidates: int = 1,
    train_many_fn: Any = None,
) -> TrainResult:
    """``train_fn(config_with_snapshots, out)`` for ``candidates`` training seeds, then the race.

    ``train_fn`` is the training itself (``train(cfg, data, out)`` or ``fit(cfg, episodes,
    out)``, bound to its data). With ``candidates > 1`` the seeds ``seed … seed + K − 1``
    train into ``out_dir`` (the first) and ``out_dir/candidates/seed_N`` (the others, removed
    after the race), and every snapshot of every seed races. ``train_many_fn(configs, outs)``,
    when given, trains the K seeds at once (:func:`~bilateral_il.training.candidates.
    train_any_many`: one batched model) instead of ``train_fn`` one after the other. The
    result's ``wall_time_s`` counts every training and the selection runs.
    """
    require(isinstance(candidates, int) and candidates >= 1, f"candidates must be >= 1, got {candidates!r}")
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    cfg = replace(config, snapshot_every=max(1, config.max_epochs // selection.snapshots))
    dirs = [out_dir] + [out_dir / CANDIDATES_DIR / f"seed_{config.seed + k}" for k in range(1, candidates)]
    cfgs = [replace(cfg, seed=config.seed + k) for k in range(candidates)]
    if candidates > 1 and train_many_fn is not None:
        res = train_many_fn(cfgs, dirs)[0]
    else:
        res = train_fn(cfgs[0], out_dir)
        for c, d in zip(cfgs[1:], dirs[1:], strict=True):
            train_fn(c, d)
    sel = select_among(dirs, out_dir, selection)
    if not keep_snapshots:
        shutil.rmtree(out_dir / SNAPSHOT_DIR, ignore_errors=True)
        shutil.rmtree(out_dir / CANDIDATES_DIR, ignore_errors=True)
    epoch_label = sel["chosen"].rsplit("/", 1)[-1]
    best_epoch = res.best_epoch if epoch_label == "val" else int(epoch_label.split("_")[1])
    return replace(res, wall_time_s=time.perf_counter() - t0, best_epoch=best_epoch)


def train_selected_each(
    configs: Sequence[Any], train_many_fn: Any, out_dirs: Sequence[str | Path], selection: Selection
) -> list[TrainResult]:
    """:func:`train_selected` of each config into its own folder (no race between them), the
    trainings at once: ``train_many_fn(configs_with_snapshots, out_dirs)`` (one batched model,
    :func:`~bilateral_il.training.candidates.train_any_many`), then each run's own race. A
    result's ``wall_time_s`` is the shared training's plus its own selection runs."""
    cfgs = [replace(c, snapshot_every=max(1, c.max_epochs // selection.snapshots)) for c in configs]
    results = []
    for res, d in zip(train_many_fn(cfgs, [Path(d) for d in out_dirs]), out_dirs, strict=True):
        t0 = time.perf_counter()
        sel = select_checkpoint(d, selection)
        shutil.rmtree(Path(d) / SNAPSHOT_DIR, ignore_errors=True)
        epoch_label = sel["chosen"].rsplit("/", 1)[-1]
        best_epoch = res.best_epoch if epoch_label == "val" else int(epoch_label.split("_")[1])
        wall_time_s = res.wall_time_s + time.perf_counter() - t0
        results.append(replace(res, wall_time_s=wall_time_s, best_epoch=best_epoch))
    return results


__all__: Sequence[str] = (
    "MAX_SELECT_SEEDS",
    "SELECT_SEED0",
    "Selection",
    "closed_loop_score",
    "race",
    "select_among",
    "select_checkpoint",
    "train_selected",
    "train_selected_each",
)
