"""``bilateral-il reproduce``: the paper's whole experiment, end to end, with a report.

Stages (each keyed by a content hash of what it depends on, and reused only when that
key is unchanged):

1. **collect** — demonstrations at 70, 45, 19 mm (``OUT/data``, LeRobot v3); key: heights,
   trials, duration, seed and every teleoperation setting (controller, simulator, operator).
2. **train** — S2M; SM2SM and S2SM with N = 1, 5, 10, each with several training seeds
   (``OUT/models/<config>-s<seed>/``); key: the dataset's bytes and the training config.
   The seeds of an autoregressive LSTM configuration (N >= 2) train together in one job, as
   one batched model (:mod:`bilateral_il.training.candidates`), each with its own selection.
3. **run** — every model with conv and fb (S2M conv only) on the *test* protocol (the
   paper's five heights, fresh seeds that no choice looked at) and the *dev* protocol (dev
   heights and seeds, where choices are made), ``OUT/runs/<config>-s<seed>-<command>/``;
   key: the checkpoint's bytes, the run settings, the environments and the metrics version.
   The runs under sudden height changes (the paper's motivation for S2SM) share these
   batches (``sudden-*`` folders inside them).
4. **clips** — a short video of one run per Table II row at 45 mm and per sudden-change
   row (``OUT/report/clips/``, :mod:`bilateral_il.render.report_clips`); key: the run's
   record, the clip settings and the renderer's version. Skipped with ``video=False``.
5. **robustness** (``--robustness`` only) — every model with conv and fb under each of
   :data:`ROBUSTNESS_CONDITIONS` (model error, link delay, softer and stiffer paper) at the
   test heights and seeds, ``OUT/robustness/<condition>/<config>-s<seed>-<command>/``; key
   as for the runs (the condition is part of the run settings).
6. **report** — Tables I–III beside the paper's, strict and loose success with Wilson
   intervals, fidelity per cell, the amplitude-difference figure, the robustness table and
   links to the clips (``OUT/report/``).

Jobs of a stage (one training, or one batch of runs) run on an executor
(:mod:`bilateral_il.scaling`): ``workers`` local processes, or Ray tasks on a local instance
or a cluster (docs/scaling.md), each with one torch thread, so the results do not depend on
where or in how many processes they ran. Each job's folder and result file are written
(atomically) as soon as it finishes: a killed ``reproduce`` resumes from the finished jobs,
whichever executor ran them. See docs/evaluation.md for the protocols.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from bilateral_il import __version__
from bilateral_il.errors import UserError
from bilateral_il.evaluation.metrics import amplitude_and_mean, first_touchdown_index
from bilateral_il.evaluation.protocols import SUDDEN_SEED0, TEST_SEED0
from bilateral_il.experiments.diagnostics import (
    replay_key,
    replay_path,
    replay_rows,
    stage_diagnostics,
    write_replay,
)
from bilateral_il.experiments.presets import (
    ACT_CONFIGS,
    CONFIGS,
    PRESETS,
    ROBUSTNESS_CONDITIONS,
    Preset,
    config_name,
    env_dir,
    model_name,
    run_jobs,
    run_settings,
)
from bilateral_il.experiments.provenance import provenance
from bilateral_il.experiments.report import write_report
from bilateral_il.experiments.results import (
    AmplitudeRow,
    ReproductionResults,
    RobustnessRow,
    RunCell,
    SuddenChangeRow,
    TrainRow,
    table_n,
)
from bilateral_il.experiments.tallies import table_iii
from bilateral_il.io import (
    atomic_dir,
    check_replaceable,
    content_key,
    tree_hash,
    write_json_atomic,
    write_marker,
)
from bilateral_il.scaling.executors import Executor, Job, LocalExecutor, Task
from bilateral_il.task import DrawingTask, HeightSchedule

# The presets and conditions live in experiments.presets; they are re-exported here.
__all__ = [
    "ACT_CONFIGS", "CONFIGS", "PRESETS", "ROBUSTNESS_CONDITIONS", "Preset", "StageTimes",
    "checkpoint_hash", "config_name", "default_workers", "model_name", "reproduce",
    "require_strict", "run_settings", "stage_collect",
]  # fmt: skip


@dataclass
class StageTimes:
    seconds: dict[str, float] = field(default_factory=dict)
    reused: dict[str, bool] = field(default_factory=dict)


# --------------------------------------------------------------------------- content keys


def _read_key(path: Path) -> tuple[str | None, Any]:
    """(key, payload) of a stage's result file, (None, None) if absent or unreadable."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, None
    return (d.get("key"), d) if isinstance(d, dict) else (None, None)


# --------------------------------------------------------------------------- job pool


def _map(
    fn: Callable[[dict], Any],
    jobs: list[Job],
    executor: Executor,
    desc: str,
    on_done: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """``[fn(job.args) for job in jobs]`` on ``executor``, in job order (see bilateral_il.scaling)."""
    return executor.map(fn, jobs, desc, on_done)


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)  # equal results whatever the number of workers


# --------------------------------------------------------------------------- collect


def stage_collect(out: Path, p: Preset, times: StageTimes | None = None) -> tuple[Path, str]:
    """The collect stage (also the sweep's data): ``OUT/data``, reused while its key and files
    are unchanged; returns the dataset folder and the hash of its files."""
    times = StageTimes() if times is None else times
    from bilateral_il.datasets import is_dataset
    from bilateral_il.tasks import get_task
    from bilateral_il.teleop.collect import collect
    from bilateral_il.teleop.loop import TeleopSettings

    data = out / "data"
    marker = out / "data.json"
    task = get_task(p.task)
    settings = asdict(TeleopSettings.for_task(task, duration_s=p.demo_duration_s))
    what = {
        "heights_mm": list(p.train_heights_mm),
        "trials_per_height": p.trials_per_height,
        "duration_s": p.demo_duration_s,
        "seed": p.seed,
        "teleop": settings,
    }
    if task.name != "arcs":  # the arcs' key is the one from before tasks: their data is reused
        what["task"] = task.name
    if tuple(p.train_surfaces) != (None,):
        what["surfaces"] = list(p.train_surfaces)
    key = content_key(what)
    old_key, payload = _read_key(marker)
    if old_key == key and is_dataset(data) and payload.get("tree") == tree_hash(data):
        times.reused["collect"] = True
        return data, payload["tree"]
    t0 = time.perf_counter()
    collect(
        str(data),
        list(p.train_heights_mm),
        p.trials_per_height,
        p.demo_duration_s,
        p.seed,
        overwrite=data.exists(),
        quiet=False,
        task=task,
        surfaces=list(p.train_surfaces),
    )
    tree = tree_hash(data)
    write_json_atomic(marker, {"key": key, "tree": tree})
    times.seconds["collect"] = time.perf_counter() - t0
    times.reused["collect"] = False
    return data, tree


# --------------------------------------------------------------------------- train


def _train_config(p: Preset, model: str, n: int, train_seed: int):
    from bilateral_il.training.trainer import TrainConfig

    if model == "lerobot_act":  # n is the chunk size
        from bilateral_il.training.lerobot_act import LeRobotACTTrainConfig

        # the same training seeds as our ACT's row (issue 24, item 3: the same seeds and selection)
        lr = LeRobotACTTrainConfig(chunk_size=n, seed=train_seed * p.act_candidates)
        return lr if p.act_epochs is None else replace(lr, epochs=p.act_epochs)
    if model == "act":  # n is the chunk size
        from bilateral_il.training.act_trainer import ACTTrainConfig

        seed = train_seed * p.act_candidates  # the first of the row's raced seeds (disjoint pools)
        act = ACTTrainConfig(chunk_size=n, seed=seed, progress=False, device="cpu")
        return act if p.act_epochs is None else replace(act, epochs=p.act_epochs)

    cfg = TrainConfig(model=model, autoregression=n, seed=train_seed, progress=False, device="cpu")
    if p.epochs is not None:
        cfg = replace(cfg, epochs=p.epochs[n])
    if p.hidden_size is not None:
        cfg = replace(cfg, hidden_size=p.hidden_size)
    return cfg


def _selection(p: Preset, model: str) -> dict[str, Any] | None:
    """The closed-loop selection settings of a configuration's training (None: val-best).

    Every family (S2M, SM2SM, S2SM, ACT and LeRobot's ACT, whose loop writes the same
    snapshots: issue 24) gets the same selection.
    """
    if p.select_runs <= 0:
        return None
    out = {"snapshots": p.select_snapshots, "runs_per_height": p.select_runs, "duration_s": p.run_duration_s,
           "rounds": p.select_rounds}  # fmt: skip
    if p.task != "arcs":  # (the arcs' keys stay those from before tasks)
        out.update(task=p.task, heights_mm=list(p.dev_heights_mm))
        if tuple(p.dev_surfaces) != (None,):
            out["surfaces"] = list(p.dev_surfaces)
    return out


def _replay_job(job: dict) -> list[dict]:
    """The replay baseline of the diagnostics stage; runs in a worker process."""
    _one_thread()
    from bilateral_il.datasets import load_dataset

    settings = run_settings(job["duration_s"], "conv", task=job["task"])
    return replay_rows(load_dataset(job["data"]).episodes, settings, job["task"])


def _train_job(job: dict) -> dict:
    """Train one (configuration, seed); runs in a worker process."""
    _one_thread()
    if job["config"].get("model") == "lerobot_act":  # LeRobot's ACT, raced as our families are
        from bilateral_il.datasets import load_dataset
        from bilateral_il.training.lerobot_act import LeRobotACTTrainConfig, fit_lerobot_act

        cfg = LeRobotACTTrainConfig(**{k: v for k, v in job["config"].items() if k != "model"})
        episodes = load_dataset(job["data"]).episodes

        def train_fn(c, out):
            return fit_lerobot_act(c, episodes, out)

    elif "configs" in job:  # the seeds of one configuration in one batched training (training.candidates)
        return _train_seeds_job(job)
    else:
        from bilateral_il.training.act_trainer import make_train_config, train_any

        def train_fn(c, out):
            return train_any(c, job["data"], out, overwrite=True, dataset_label=job["data_label"])

        cfg = make_train_config(job["config"])
    if job.get("selection"):
        from bilateral_il.experiments.selection import Selection, train_selected

        res = train_selected(
            cfg, train_fn, job["run_dir"], Selection(**job["selection"]), candidates=job.get("candidates", 1)
        )
    else:
        res = train_fn(cfg, job["run_dir"])
    return _result_row(res)


def _train_seeds_job(job: dict) -> list[dict]:
    """Train a configuration's seeds at once into ``group_dir/<name>``, each with its own selection."""
    from bilateral_il.training.act_trainer import make_train_config
    from bilateral_il.training.candidates import train_any_many

    cfgs = [make_train_config(c) for c in job["configs"]]
    outs = [Path(job["group_dir"]) / name for name in job["names"]]

    def train_many_fn(configs, dirs):
        return train_any_many(configs, job["data"], dirs, overwrite=True, dataset_label=job["data_label"])

    if job.get("selection"):
        from bilateral_il.experiments.selection import Selection, train_selected_each

        results = train_selected_each(cfgs, train_many_fn, outs, Selection(**job["selection"]))
    else:
        results = train_many_fn(cfgs, outs)
    return [_result_row(r) for r in results]


def _result_row(res) -> dict:
    """What a training job returns (the Table I row's numbers)."""
    return {
        "epochs": res.epochs,
        "wall_time_s": res.wall_time_s,
        "best_val_loss": res.best_val_loss,
        "trivial_val_loss": res.trivial_val_loss,
        "val_loss_teacher_forced": res.best_val_loss_teacher_forced,
        "trivial_val_loss_one_step": res.trivial_val_loss_one_step,
    }


def _seeds_together(jobs: list[Job], models: Path) -> list[Job]:
    """The training jobs with the seeds of each batchable LSTM configuration in one job
    (:func:`~bilateral_il.training.candidates.fit_many`: K seeds cost little more than one);
    the others (N = 1, ACT, LeRobot's ACT) stay one job per seed, spread over the workers."""
    from bilateral_il.training.act_trainer import make_train_config
    from bilateral_il.training.stacked import supported

    groups: dict[tuple, list[Job]] = {}
    out: list[Job] = []
    for job in jobs:
        cfg = job.args["config"]
        if cfg["model"] in ("act", "lerobot_act") or supported(make_train_config(cfg)) is not None:
            out.append(job)
            continue
        groups.setdefault((cfg["model"], cfg["autoregression"]), []).append(job)
    for (model, n), members in groups.items():
        if len(members) == 1:
            out += members
            continue
        first = members[0].args
        out.append(Job({"config": first["config"], "configs": [j.args["config"] for j in members],
                        "data": first["data"], "data_label": first["data_label"],
                        "group_dir": str(models / f".seeds-{config_name(model, n)}"),
                        "names": [j.args["name"] for j in members],
                        "run_dirs": [j.args["run_dir"] for j in members],
                        "keys": [j.args["key"] for j in members], "selection": first["selection"]},
                       inputs=("data",), output="group_dir"))  # fmt: skip
    return out


def checkpoint_hash(run_dir: Path) -> str:
    """sha256 of a trained model's checkpoint folder (config.json and weights)."""
    return tree_hash(run_dir / "checkpoint")


def _stage_train(
    out: Path, data: Path, data_hash: str, p: Preset, times: StageTimes, executor: Executor,
    then: Callable[[list[str]], list[Task]] | None = None, extra: Sequence[Task] = (),
) -> tuple[list[TrainRow], dict[str, str]]:  # fmt: skip
    """Train every (configuration, seed); returns Table I rows and checkpoint hashes by name.

    With ``then``, the trainings go through :meth:`~bilateral_il.scaling.executors.Executor.
    stream`: ``then(names)`` gives the tasks that need those models (their run batches), for
    the models already trained at once and for the others as each training ends, so they
    run beside the trainings still going, and the ``extra`` tasks beside them (the replay
    baseline); ``times`` gets ``"train"`` until the last training ended and ``"after_train"``
    for what ran after it.
    """
    t0 = time.perf_counter()
    plan, jobs = [], []
    for model, n in p.configs:
        for s in range(p.train_seeds):
            name = model_name(model, n, s)
            run_dir = out / "models" / name
            cfg = _train_config(p, model, n, s)
            cfg_dict = asdict(cfg) | ({"model": model} if model == "lerobot_act" else {})
            what = {
                "dataset": data_hash,
                "train_config": {k: v for k, v in cfg_dict.items() if k != "progress"},
            }
            selection = _selection(p, model)
            if selection is not None:  # part of the recipe: a selected checkpoint is another checkpoint
                what["selection"] = selection
            chunked = model in ("act", "lerobot_act")  # LeRobot's ACT races our ACT's seeds (issue 24)
            candidates = p.act_candidates if chunked and selection is not None else 1
            if candidates > 1:  # (one candidate keeps the key it had before candidates)
                what["candidates"] = candidates
            key = content_key(what)
            old_key, payload = _read_key(run_dir / "result.json")
            weights = ("lerobot/model.safetensors",) if model == "lerobot_act" else ("model.safetensors",)
            ok = old_key == key and all((run_dir / "checkpoint" / w).is_file() for w in weights)
            plan.append((model, n, s, name, run_dir, key, payload if ok else None))
            if not ok:
                jobs.append(Job({"config": cfg_dict, "data": str(data), "data_label": str(data),
                                 "run_dir": str(run_dir), "name": name, "key": key, "selection": selection,
                                 "candidates": candidates},
                                inputs=("data",), output="run_dir"))  # fmt: skip

    jobs = _seeds_together(jobs, out / "models")

    # the longest trainings first (ACT, then SM2SM: it rolls out both states), so the workers finish together
    def longest_first(job: Job) -> tuple:
        cfg = job.args["config"]
        chunked = cfg["model"] in ("act", "lerobot_act")
        return (not chunked and cfg["model"] != "sm2sm", not chunked, -cfg.get("autoregression", 1))

    jobs.sort(key=longest_first)

    def finished(i: int, r: dict | list[dict]) -> None:  # as each training ends: a killed run keeps it
        args = jobs[i].args
        if "configs" not in args:
            write_json_atomic(Path(args["run_dir"]) / "result.json", {"key": args["key"], "result": r})
            return
        group = Path(args["group_dir"])
        for name, run_dir, key, row in zip(args["names"], args["run_dirs"], args["keys"], r, strict=True):
            shutil.rmtree(run_dir, ignore_errors=True)  # the stale run this one replaces
            os.replace(group / name, run_dir)
            write_json_atomic(Path(run_dir) / "result.json", {"key": key, "result": row})
        shutil.rmtree(group, ignore_errors=True)

    def names_of(job: Job) -> list[str]:
        return job.args["names"] if "configs" in job.args else [job.args["name"]]

    done: dict[str, dict] = {}

    def keep(job: Job, r: dict | list[dict]) -> None:
        nonlocal t_trained
        done.update(zip(names_of(job), r if "configs" in job.args else [r], strict=True))
        if len(done) == sum(len(names_of(j)) for j in jobs):
            t_trained = time.perf_counter()

    t_trained = t0
    if then is None:
        for job, r in zip(jobs, _map(_train_job, jobs, executor, "train", finished), strict=True):
            keep(job, r)
    else:

        def after(i: int, r: dict | list[dict]) -> list[Task]:
            finished(i, r)
            keep(jobs[i], r)
            return then(names_of(jobs[i]))

        trained = {name for job in jobs for name in names_of(job)}
        tasks = [Task(_train_job, job, then=lambda r, i=i: after(i, r)) for i, job in enumerate(jobs)]
        tasks += list(extra)
        tasks += then([name for _m, _n, _s, name, *_ in plan if name not in trained])
        executor.stream(tasks, "train + run")
        times.seconds["after_train"] = time.perf_counter() - t_trained
    rows, hashes = [], {}
    for model, n, s, name, run_dir, _key, payload in plan:
        if payload is None:
            r = done[name]
        else:
            r = payload["result"]
        hashes[name] = checkpoint_hash(run_dir)
        rows.append(
            TrainRow(
                model,
                table_n(model, n),
                r["epochs"],
                r["wall_time_s"],
                r["best_val_loss"],
                r["trivial_val_loss"],
                r.get("val_loss_teacher_forced"),
                r.get("trivial_val_loss_one_step"),
                train_seed=s,
            )
        )
    times.reused["train"] = not jobs
    if jobs:
        times.seconds["train"] = (t_trained if then is not None else time.perf_counter()) - t0
    return rows, hashes


# --------------------------------------------------------------------------- runs


def _run_job(job: dict) -> list[dict]:
    """Run one batch of environments with one policy and command; runs in a worker process."""
    _one_thread()
    from bilateral_il.execution.outputs import write_run_outputs
    from bilateral_il.execution.runner import run_autonomous
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.task import HeightSchedule
    from bilateral_il.tasks import get_task

    task = get_task(job.get("task"))
    policy = load_policy(job["model_dir"])
    settings = run_settings(job["duration_s"], job["command"], job.get("condition"), task=task.name)
    envs = job["envs"]
    results = run_autonomous(  # one thread: the workers are already one process per core
        policy,
        [HeightSchedule.parse(e["schedule"]) for e in envs],
        [e["seed"] for e in envs],
        settings,
        threads=1,
    )
    refs = policy.references
    rows = []
    first_seen: set[tuple[str, str]] = set()
    with atomic_dir(Path(job["folder"])) as tmp:
        for env, res in zip(envs, results, strict=True):
            m = task.judge(res, refs)
            group = (env["protocol"], env["schedule"])
            if job["keep_records"] == "all" or group not in first_seen:
                label = f"{job['name']} {env['schedule']} mm seed {env['seed']} ({env['protocol']})"
                write_run_outputs(res, m, tmp / env_dir(env), label, task.geometry(), plots=False)
            first_seen.add(group)
            rows.append({**env, "stop_reason": res.stop_reason, **m})
        write_json_atomic(tmp / "results.json", {"key": job["key"], "rows": rows})
    return rows


def _run_stage(
    out: Path,
    p: Preset,
    hashes: dict[str, str],
    times: StageTimes,
    stage: str,
    executor: Executor,
    groups: list[tuple[str, list[dict], dict[str, Any] | None]],
) -> list[list[tuple[str, int, int, str, list[dict]]]]:
    """Every (configuration, seed, command) over each group's environments, all in one pool.

    A group is ``(sub, envs, condition)``: the folder below ``out``, the environments, and
    the change to the run settings (None, or a robustness condition, :func:`run_settings`).
    Returns, per group, the rows per batch.
    """
    t0 = time.perf_counter()
    plans, jobs = _plan_runs(out, p, hashes, groups)
    done = dict(zip([j.args["id"] for j in jobs], _map(_run_job, jobs, executor, stage), strict=True))
    out_groups = []
    for plan in plans:
        batches = []
        for model, n, s, command, job_id, rows in plan:
            rows = done[job_id] if rows is None else rows
            require_strict(rows, job_id)
            batches.append((model, n, s, command, rows))
            if job_id in done:
                _announce(stage, job_id, rows)
        out_groups.append(batches)
    times.reused[stage] = not jobs
    if jobs:
        times.seconds[stage] = time.perf_counter() - t0
    return out_groups


def _announce(stage: str, job_id: str, rows: list[dict]) -> None:
    n_ok = sum(r["success"] for r in rows)
    tqdm.write(f"  {stage} {job_id}: {n_ok}/{len(rows)} strictly successful")


def _plan_runs(
    out: Path, p: Preset, hashes: dict[str, str],
    groups: list[tuple[str, list[dict], dict[str, Any] | None]], names: set[str] | None = None,
) -> tuple[list[list[tuple]], list[Job]]:  # fmt: skip
    """Per group, ``(model, n, seed, command, job id, rows or None)`` of every batch (rows: a
    finished batch's, read from its folder), and the jobs of the batches not finished; only
    the models in ``names`` when given (their checkpoints' hashes in ``hashes``)."""
    from bilateral_il.execution.outputs import METRICS_VERSION

    plans, jobs = [], []
    for sub, envs, condition in groups:
        plan = []
        for model, n, command in run_jobs(p):
            for s in range(p.train_seeds):
                name = model_name(model, n, s)
                if names is not None and name not in names:
                    continue
                folder = out / sub / f"{name}-{command}"
                settings = asdict(run_settings(p.run_duration_s, command, condition, task=p.task))
                if settings["policy_latency_ms"] == 0:  # records at 0 are those made before the field
                    del settings["policy_latency_ms"]  # existed: keep finished runs' keys valid
                key = content_key(
                    {
                        "checkpoint": hashes[name],
                        "settings": settings,
                        "envs": envs,
                        "metrics_version": METRICS_VERSION,
                        "keep_records": p.keep_records,
                    }
                )
                old_key, payload = _read_key(folder / "results.json")
                ok = old_key == key
                job_id = f"{sub}/{name}-{command}"
                plan.append((model, n, s, command, job_id, payload["rows"] if ok else None))
                if not ok:
                    args = {
                        "name": f"{name}-{command}",
                        "id": job_id,
                        "model_dir": str(out / "models" / name),
                        "command": command,
                        "duration_s": p.run_duration_s,
                        "envs": envs,
                        "folder": str(folder),
                        "key": key,
                        "keep_records": p.keep_records,
                        "condition": condition,
                        "task": p.task,
                    }
                    jobs.append(Job(args, inputs=("model_dir",), output="folder"))
        plans.append(plan)
    return plans, jobs


def require_strict(rows: list[dict], job_id: str) -> None:
    """Refuse runs judged by the loose rule: the report would show their verdict as strict.

    A run has a strict verdict when its policy's checkpoint holds the demonstrations'
    references (:func:`~bilateral_il.training.trainer.demonstration_references`); a
    checkpoint trained before that was required may lack them.
    """
    loose = [r for r in rows if r.get("strict") is None]
    if loose:
        raise UserError(
            f"{job_id}: {len(loose)} of {len(rows)} runs have no strict verdict (the checkpoint holds "
            "no demonstration references); delete its models/ folder so that reproduce retrains it"
        )


def _run_envs(p: Preset) -> list[dict]:
    """The environments of every run batch: test, dev and sudden-change runs."""
    proto = p.protocol()

    def cond(h: float, sf: str | None) -> str:  # "45", or "45/sponge" on a surface
        return f"{h:g}" + (f"/{sf}" if sf else "")

    envs = [{"protocol": "test", "schedule": cond(h, sf), "seed": s}
            for h in p.test_heights_mm for sf in p.test_surfaces for s in proto["test_seeds"]]  # fmt: skip
    envs += [{"protocol": "dev", "schedule": cond(h, sf), "seed": s}
             for h in p.dev_heights_mm for sf in p.dev_surfaces for s in proto["dev_seeds"]]  # fmt: skip
    envs += [{"protocol": "sudden", "schedule": sc, "seed": s}
             for sc in p.sudden_schedules for s in proto["sudden_seeds"]]  # fmt: skip
    return envs


def _run_tasks(out: Path, p: Preset) -> Callable[[list[str]], list[Task]]:
    """``then`` of :func:`_stage_train`: the unfinished run batches of the models named."""

    def then(names: list[str]) -> list[Task]:
        if not names:
            return []
        hashes = {name: checkpoint_hash(out / "models" / name) for name in names}
        _, jobs = _plan_runs(out, p, hashes, [("runs", _run_envs(p), None)], set(names))
        return [Task(_run_job, job, then=lambda rows, job=job: _announce("run", job.args["id"], rows))
                for job in jobs]  # fmt: skip

    return then


def _stage_run(
    out: Path, p: Preset, hashes: dict[str, str], times: StageTimes, executor: Executor
) -> tuple[list[RunCell], list[SuddenChangeRow]]:
    """Test, dev and sudden-change runs of every (configuration, seed, command).

    All three protocols of one policy and command share one simulated batch (a batch of
    B environments costs little more than one: the 1 kHz loop's Python overhead dominates),
    so one content key covers them; ``OUT/runs/<config>-s<seed>-<command>/``.
    """
    cells: list[RunCell] = []
    grouped: dict[tuple[str, int, str, str], list[dict]] = {}
    (batches,) = _run_stage(out, p, hashes, times, "run", executor, [("runs", _run_envs(p), None)])
    for model, n, s, command, rows in batches:
        for r in rows:
            if r["protocol"] == "sudden":
                grouped.setdefault((model, n, command, r["schedule"]), []).append(r)
                continue
            skip = ("protocol", "schedule", "seed", "success", "reason")
            cond = HeightSchedule.parse(r["schedule"])
            metrics = {k: v for k, v in r.items() if k not in skip}
            if cond.surface:
                metrics["surface"] = cond.surface
            cells.append(RunCell(
                model, table_n(model, n), command, cond.initial_mm, r["seed"], bool(r["success"]),
                r["reason"], metrics, train_seed=s, protocol=r["protocol"],
                loose=bool(r["loose"]["success"])))  # fmt: skip
    sudden = [
        SuddenChangeRow(model, table_n(model, n), command, sc,
                        sum(bool(r["success"]) for r in rows), len(rows),
                        tuple(r["reason"] for r in rows if not r["success"]),
                        loose_successes=sum(bool(r["loose"]["success"]) for r in rows))
        for (model, n, command, sc), rows in grouped.items()
    ]  # fmt: skip
    return cells, sudden


def _stage_robustness(
    out: Path, p: Preset, hashes: dict[str, str], times: StageTimes, executor: Executor
) -> list[RobustnessRow]:
    """Every (configuration, seed, command) under each robustness condition (test heights
    and the first test seeds); one row per (configuration, command, condition)."""
    seeds = [TEST_SEED0 + k for k in range(p.robustness_seeds)]
    envs = [{"protocol": "robustness", "schedule": f"{h:g}", "seed": s}
            for h in p.robustness_heights_mm for s in seeds]  # fmt: skip
    names = list(p.robustness_conditions)
    groups = [(f"robustness/{name}", envs, ROBUSTNESS_CONDITIONS[name][1]) for name in names]
    rows = []
    per_group = _run_stage(out, p, hashes, times, "robustness", executor, groups)
    for name, batches in zip(names, per_group, strict=True):
        label = ROBUSTNESS_CONDITIONS[name][0]
        grouped: dict[tuple[str, int, str], list[dict]] = {}
        for model, n, _, command, batch in batches:
            grouped.setdefault((model, n, command), []).extend(batch)
        for (model, n, command), runs in grouped.items():
            fid = [r.get("fidelity") or {} for r in runs]

            def median(key: str, fid: list[dict] = fid) -> float | None:
                vals = [f[key] for f in fid if isinstance(f.get(key), (int, float)) and np.isfinite(f[key])]
                return float(np.median(vals)) if vals else None

            rows.append(RobustnessRow(
                model, table_n(model, n), command, name, label,
                successes=sum(bool(r["success"]) for r in runs), runs=len(runs),
                loose_successes=sum(bool(r["loose"]["success"]) for r in runs),
                amplitude_ratio=median("theta1_amplitude_ratio"), period_ratio=median("theta1_period_ratio"),
                cycle_rms_rad=median("cycle_rms_rad")))  # fmt: skip
    return rows


# --------------------------------------------------------------------------- clips


def _stage_clips(out: Path, p: Preset, times: StageTimes, workers: int) -> list:
    """A clip of training seed 0's first run per Table II row at 45 mm and per sudden-change row."""
    from bilateral_il.render.report_clips import ClipRequest, render_report_clips

    requests = []
    for model, n, command in run_jobs(p):
        name = f"{model_name(model, n, 0)}-{command}"
        envs = [{"protocol": "test", "schedule": "45", "seed": TEST_SEED0}]
        envs = envs if 45.0 in p.test_heights_mm else []
        envs += [{"protocol": "sudden", "schedule": sc, "seed": SUDDEN_SEED0} for sc in p.sudden_schedules]
        for env in envs:
            run_dir = out / "runs" / name / env_dir(env)
            requests.append(ClipRequest(model, table_n(model, n), command, env["schedule"],
                                        env["protocol"], run_dir, f"{name}-{env_dir(env)}"))  # fmt: skip

    def local_map(fn, jobs, k, desc):  # rendering needs this machine's GL: always local processes
        return _map(fn, [Job(args) for args in jobs], LocalExecutor(k), desc)

    rows, reused, seconds = render_report_clips(
        out, out / "report", requests, p.run_duration_s, p.clip_size, workers, local_map
    )
    times.reused["clips"] = reused
    if not reused:
        times.seconds["clips"] = seconds
    return rows


# --------------------------------------------------------------------------- tables and figures


def _load_record(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _demos_at(episodes: Sequence[Any], height_mm: float) -> list[dict[str, np.ndarray]]:
    return [e.columns for e in episodes if abs(e.meta.get("paper_height_mm", -1) - height_mm) < 1e-6]


def _geometry(p: Preset) -> DrawingTask:
    """The drawing geometry (points, contact threshold) of the preset's task."""
    from bilateral_il.tasks import get_task

    return get_task(p.task).geometry()


def _amplitudes(cells: list[RunCell], episodes: Sequence[Any], p: Preset) -> list[AmplitudeRow]:
    """|amplitude difference| of θ1 and τ1 at 45 mm, N = 5, against the 45 mm demonstrations.

    The slave's ``observation.state`` from the first touchdown, as the paper's figure
    ``fig:integ``; every test run at 45 mm (all seeds) against the mean of the demonstrations'.
    """
    train45 = _demos_at(episodes, 45.0)
    if not train45 or 45.0 not in p.test_heights_mm:
        return []
    task = _geometry(p)
    train = {}
    for name, col in (("theta1", 0), ("tau1", 6)):
        vals = [
            amplitude_and_mean(r["observation.state"][first_touchdown_index(r, task) or 0 :, col])[0]
            for r in train45
        ]
        train[name] = float(np.mean(vals))
    rows = []
    for model, n, command in run_jobs(p):
        if (n != 5 and model != "s2m") or model in ("act", "lerobot_act"):  # the paper's figure: N = 5
            continue
        mine = [
            c
            for c in cells
            if (c.model, c.command, c.protocol, c.height_mm) == (model, command, "test", 45.0)
            and (model == "s2m" or c.n == 5)
        ]
        d = {
            k: [
                abs(c.metrics[f"{k}_amplitude_drawing"] - train[k])
                for c in mine
                if c.metrics.get(f"{k}_amplitude_drawing") is not None
            ]
            for k in train
        }
        if d["theta1"]:
            rows.append(AmplitudeRow(model, command, float(np.mean(d["theta1"])), float(np.mean(d["tau1"]))))
    return rows


def _figures(out: Path, episodes: Sequence[Any], p: Preset) -> dict[str, Path]:
    """θ1/τ1, pen traces and cycles at each test height: a demonstration beside N = 5 runs."""
    from bilateral_il import plots
    from bilateral_il.evaluation.fidelity import references_by_height

    figs: dict[str, Path] = {}
    fig_dir = (out / "report" / "figures").resolve()  # absolute: the report links relative to itself
    seed0 = TEST_SEED0
    demos = {h: _demos_at(episodes, h) for h in p.train_heights_mm}
    refs = references_by_height([r for h in demos for r in demos[h]], [h for h in demos for _ in demos[h]])
    for h in p.test_heights_mm:
        href = min(p.train_heights_mm, key=lambda t: (abs(t - h), t))
        recs, labels = [], []
        if demos.get(h):
            recs.append(demos[h][0])
            labels.append(f"demonstration {h:g} mm")
        for model, n, command in run_jobs(p):
            if n != 5 and model != "act":  # N = 5 and ACT beside the demonstration
                continue
            name = f"{model_name(model, n, 0)}-{command}"
            f = (
                out
                / "runs"
                / name
                / env_dir({"protocol": "test", "schedule": f"{h:g}", "seed": seed0})
                / "record.npz"
            )
            if f.is_file():
                recs.append(_load_record(f))
                labels.append(f"{config_name(model, n)} {command}")
        if not recs:
            continue
        tag = f"{h:g} mm (N = 5, training seed 0, run seed {seed0})"
        figs[f"θ1 and τ1 at {tag}"] = plots.plot_theta1_tau1(
            recs, labels, fig_dir / f"theta1_tau1_h{h:g}.png", title=f"{h:g} mm"
        )
        figs[f"Pen traces at {tag}"] = plots.plot_pen_trace(
            recs, labels, fig_dir / f"pen_h{h:g}.png", task=_geometry(p), title=f"{h:g} mm"
        )
        runs = [(r, lab) for r, lab in zip(recs, labels, strict=True) if not lab.startswith("demonstration")]
        if runs and hasattr(plots, "plot_cycles") and demos.get(href):
            figs[f"Cycles at {tag} over the {href:g} mm demonstrations"] = plots.plot_cycles(
                [r for r, _ in runs],
                [lab for _, lab in runs],
                refs[href].cycle_array,
                demos[href],
                fig_dir / f"cycles_h{h:g}.png",
                title=f"{h:g} mm against the {href:g} mm demonstrations",
            )
    return figs


# --------------------------------------------------------------------------- driver


def default_workers() -> int:
    """Worker processes: one per CPU core, at most 2 unless asked (memory of run batches)."""
    return max(1, min(2, os.cpu_count() or 1))


def reproduce(
    out_dir: str,
    preset: Preset,
    workers: int | None = None,
    robustness: bool = False,
    executor: Executor | None = None,
    video: bool = True,
    overlap: bool = True,
) -> tuple[Path, Path, StageTimes]:
    """Run every stage into ``out_dir``; returns (report.md, report.html, stage times).

    ``robustness`` adds the robustness stage and its table to the report. ``executor`` runs
    the training and run jobs (default: a :class:`LocalExecutor` with ``workers`` processes,
    default :func:`default_workers`); the caller closes it. ``video`` renders the report's
    clips (needs PyAV and OpenGL; docs/videos.md). ``overlap`` (default) starts each model's
    run batches as its training ends and the replay baseline beside the trainings; False runs
    the stages one after the other (the same results; ``benchmarks/reproduce_time.py``'s baseline).
    """
    out = Path(out_dir)
    check_replaceable(out, "reproduce folder", kind="reproduce")
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, "reproduce")
    workers = default_workers() if workers is None else max(1, int(workers))
    executor = executor or LocalExecutor(workers)
    times = StageTimes()
    write_json_atomic(out / "preset.json", preset.to_dict())
    data, data_hash = stage_collect(out, preset, times)
    # each model's run batches start as its training ends, beside the trainings still going
    ran, runs_for = StageTimes(), _run_tasks(out, preset)
    run_batches = 0

    def then(names: list[str]) -> list[Task]:
        nonlocal run_batches
        tasks = runs_for(names)
        run_batches += len(tasks)
        return tasks

    # the replay baseline of the diagnostics (needs only the data) runs in the pool beside them
    diag_settings = run_settings(preset.run_duration_s, "conv", task=preset.task)
    replay_key_ = replay_key(data_hash, diag_settings)
    extra = []
    if _read_key(replay_path(out))[0] != replay_key_:
        job = Job({"data": str(data), "duration_s": preset.run_duration_s, "task": preset.task},
                  inputs=("data",))  # fmt: skip
        extra.append(Task(_replay_job, job, then=lambda rows: write_replay(out, replay_key_, rows) or []))
    if overlap:
        rows, hashes = _stage_train(out, data, data_hash, preset, ran, executor, then=then, extra=extra)
        cells, sudden = _stage_run(out, preset, hashes, StageTimes(), executor)  # (finished: read back)
        times.seconds.update({k: v for k, v in ran.seconds.items() if k != "after_train"})
        times.reused["train"] = ran.reused["train"]
        times.reused["run"] = not run_batches
        if run_batches:  # the run batches that ended after the last training (the rest ran beside it)
            times.seconds["run"] = ran.seconds["after_train"]
    else:
        rows, hashes = _stage_train(out, data, data_hash, preset, times, executor)
        cells, sudden = _stage_run(out, preset, hashes, times, executor)
    robust = _stage_robustness(out, preset, hashes, times, executor) if robustness else []
    clips = _stage_clips(out, preset, times, workers) if video else []
    from bilateral_il.datasets import load_dataset

    episodes = load_dataset(data).episodes  # read once: the diagnostics, the amplitudes, the figures
    diagnostics = stage_diagnostics(out, data, data_hash, diag_settings, sorted(hashes), task=preset.task,
                                    episodes=episodes)  # fmt: skip
    # seconds of each stage when it last really ran (a reused stage keeps its earlier time)
    timings_file = out / "timings.json"
    try:
        computed = json.loads(timings_file.read_text()).get("computed", {})
    except (OSError, ValueError):
        computed = {}
    computed.update({k: v for k, v in times.seconds.items() if not times.reused.get(k)})
    t0 = time.perf_counter()
    results = ReproductionResults(
        train_rows=rows,
        run_cells=cells,
        variance_ratios=table_iii(cells),
        amplitude_differences=_amplitudes(cells, episodes, preset),
        figure_paths=_figures(out, episodes, preset),
        sudden_changes=sudden,
        robustness=robust,
        clips=clips,
        diagnostics=diagnostics,
        settings={
            "preset": preset.to_dict(),
            "protocol": preset.protocol(),
            "package_version": __version__,
            "machine": f"{platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} CPU cores, {platform.system()}",
            "executor": executor.name,
            "workers": workers if executor.name == "local" else None,
            "stage_seconds_when_run": computed,
            "stage_reused": times.reused,
            "provenance": provenance(stages_s=times.seconds),
        },
    )
    md, html_path = write_report(out / "report", results)
    write_json_atomic(out / "report" / "results.json", results.to_dict())
    times.seconds["report"] = time.perf_counter() - t0
    computed["report"] = times.seconds["report"]
    write_json_atomic(timings_file, {"seconds": times.seconds, "reused": times.reused, "computed": computed})
    return md, html_path, times
