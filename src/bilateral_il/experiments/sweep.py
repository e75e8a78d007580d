"""``bilateral-il sweep``: a search over training choices, scored in closed loop on the dev protocol.

Each trial trains one model of the chosen family (``--model``, ``--autoregression``) with
one set of training choices (hidden size, layers, learning rate, epochs, segment length,
input noise, …; any :class:`~bilateral_il.training.trainer.TrainConfig` field), then runs
it on the dev protocol (dev heights, dev seeds: never the paper's test heights or seeds)
and scores it with :func:`dev_score`: the strict success rate, ties broken by the fidelity
to the demonstrations. The trials are drawn up front from the search space with a seeded
generator, so equal seeds give the same trials whichever executor runs them:

- ``--executor ray``: a Ray Tune experiment (one trial per drawn configuration, one CPU
  each) whose state lives in ``DIR/tune/``; a killed sweep resumes from it
  (``Tuner.restore``): finished trials are kept, unfinished ones run again;
- ``--executor local``: the same trials in local worker processes, each trial's result in
  ``DIR/trials/<i>.json`` as soon as it finishes; a killed sweep resumes from those.

Outputs: ``DIR/trials.csv`` (one row per trial: parameters, score, parts of the score,
times), ``DIR/best.json`` (``{"config": …, "score": …}``, the training config to pass to
``bilateral-il train``) and ``DIR/score_vs_params.png``. See docs/scaling.md.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM, DEV_SEED0
from bilateral_il.evaluation.scores import dev_score
from bilateral_il.io import check_replaceable, write_bytes_atomic, write_json_atomic, write_marker

#: Distributions a search-space entry may name, with their arguments.
DISTRIBUTIONS = {"choice": "a list of values", "uniform": "[low, high]", "loguniform": "[low, high]",
                 "randint": "[low, high] (both included)"}  # fmt: skip


@dataclass(frozen=True)
class SweepPreset:
    """Data, dev protocol, trials and search space of a sweep."""

    name: str
    data_preset: str
    """The ``reproduce`` preset whose demonstrations the trials train on (collected once)."""
    dev_heights_mm: tuple[float, ...] = DEV_HEIGHTS_MM
    dev_seeds: int = 2
    run_duration_s: float = 13.0
    samples: int = 16
    seed: int = 0
    """Seed of the drawing of the trials and of every trial's training."""
    base: dict[str, Any] = field(default_factory=dict)
    """TrainConfig fields every trial shares (the space's entries override them)."""
    space: dict[str, Any] = field(default_factory=dict)


PRESETS = {
    "tiny": SweepPreset(
        "tiny",
        data_preset="tiny",
        dev_heights_mm=(38.0,),
        dev_seeds=1,
        run_duration_s=2.0,
        samples=4,
        base={"epochs": 2, "hidden_size": 16, "eval_every": 1},
        space={
            "hidden_size": {"choice": [8, 16]},
            "lr": {"loguniform": [3e-3, 3e-2]},
            "epochs": {"choice": [1, 2]},
            "input_noise_std": {"uniform": [0.0, 0.1]},
        },
    ),
    "dev": SweepPreset(
        "dev",
        data_preset="paper",
        samples=16,
        space={
            "hidden_size": {"choice": [32, 64, 128]},
            "num_layers": {"choice": [1, 2]},
            "lr": {"loguniform": [1e-3, 3e-2]},
            "epochs": {"choice": [60, 120, 200]},
            "segment_steps": {"choice": [25, 50, 100]},
            "input_noise_std": {"uniform": [0.0, 0.1]},
        },
    ),
}


#: ACT's own base and search space per preset (``sweep --model act``): chunk size, ensembling
#: coefficient, layers, width, learning rate (docs/training.md, "ACT").
ACT_SPACES: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "tiny": (
        {"epochs": 2, "steps_per_epoch": 3, "batch_size": 16, "dim_model": 16, "n_heads": 2,
         "dim_feedforward": 16, "history": 2},
        {"chunk_size": {"choice": [3, 5]}, "ensemble_coeff": {"uniform": [0.0, 0.1]},
         "lr": {"loguniform": [3e-4, 3e-3]}},
    ),
    "dev": (
        {},
        {"chunk_size": {"choice": [5, 10, 20]}, "ensemble_coeff": {"choice": [-0.05, 0.0, 0.01, 0.1]},
         "n_encoder_layers": {"choice": [1, 2]}, "dim_model": {"choice": [32, 64]},
         "lr": {"loguniform": [3e-4, 3e-3]}},
    ),
}  # fmt: skip


def act_preset(preset: SweepPreset) -> SweepPreset:
    """``preset`` with ACT's base and search space (:data:`ACT_SPACES`)."""
    base, space = ACT_SPACES[preset.name]
    return replace(preset, base=dict(base), space=dict(space))


# --------------------------------------------------------------------------- search space


def _train_fields() -> set[str]:
    from bilateral_il.training.act_trainer import ACTTrainConfig
    from bilateral_il.training.trainer import TrainConfig

    every = {f.name for f in fields(TrainConfig)} | {f.name for f in fields(ACTTrainConfig)}
    return every - {"model", "autoregression", "seed", "device", "progress"}


def check_space(space: Any, where: str = "search space") -> dict[str, Any]:
    """Validate a space: ``{field: value | {dist: args}}`` over TrainConfig fields."""
    if not isinstance(space, dict) or not space:
        raise UserError(f"{where} must be a JSON object of TrainConfig fields, got {type(space).__name__}")
    known = _train_fields()
    for name, spec in space.items():
        if name not in known:
            raise UserError(
                f"{where}: {name!r} is not a training choice; use one of {', '.join(sorted(known))}"
            )
        if isinstance(spec, dict):
            if len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
                raise UserError(f"{where}: {name} must be a value or one of {{{', '.join(DISTRIBUTIONS)}}}")
            (dist, args), = spec.items()  # fmt: skip
            ok = isinstance(args, list) and len(args) >= 1
            if dist != "choice":
                ok = (
                    ok
                    and len(args) == 2
                    and all(isinstance(a, int | float) for a in args)
                    and args[0] <= args[1]
                )
                ok = ok and (dist != "loguniform" or args[0] > 0)
                ok = ok and (dist != "randint" or all(isinstance(a, int) for a in args))
            if not ok:
                raise UserError(f"{where}: {name}: {dist} takes {DISTRIBUTIONS[dist]}, got {args!r}")
    return space


def load_space(path: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """A search-space file: ``{"space": {...}, "samples": K, "seed": S, "base": {...}}``
    (or the space alone); returns (space, the other settings found)."""
    try:
        d = json.loads(Path(path).read_text())
    except OSError as exc:
        raise UserError(f"cannot read --space {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise UserError(f"--space {path} is not valid JSON: {exc}") from None
    if isinstance(d, dict) and "space" in d:
        extra = {k: d[k] for k in ("samples", "seed", "base") if k in d}
        unknown = set(d) - {"space", "samples", "seed", "base"}
        if unknown:
            raise UserError(f"--space {path}: unknown keys {sorted(unknown)}; use space, samples, seed, base")
        if "samples" in extra and not (isinstance(extra["samples"], int) and extra["samples"] >= 1):
            raise UserError(f"--space {path}: samples must be a whole number >= 1, got {extra['samples']!r}")
        if "base" in extra:
            check_space(extra["base"], f"--space {path} base")
        return check_space(d["space"], f"--space {path}"), extra
    return check_space(d, f"--space {path}"), {}


def sample_trials(space: dict[str, Any], samples: int, seed: int) -> list[dict[str, Any]]:
    """``samples`` configurations drawn from ``space`` with ``numpy.random.default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    trials = []
    for _ in range(samples):
        params = {}
        for name in sorted(space):
            spec = space[name]
            if not isinstance(spec, dict):
                params[name] = spec
                continue
            (dist, args), = spec.items()  # fmt: skip
            if dist == "choice":
                params[name] = args[int(rng.integers(len(args)))]
            elif dist == "uniform":
                params[name] = float(rng.uniform(args[0], args[1]))
            elif dist == "loguniform":
                params[name] = float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
            else:
                params[name] = int(rng.integers(args[0], args[1] + 1))
        trials.append(params)
    return trials


# --------------------------------------------------------------------------- one trial


def trial_job(job: dict) -> dict:
    """Train one configuration and score it on the dev protocol; runs in a worker."""
    import torch

    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.experiments.reproduce import require_strict
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.task import HeightSchedule
    from bilateral_il.tasks import get_task
    from bilateral_il.training.act_trainer import make_train_config, train_any

    torch.set_num_threads(1)  # equal results whatever runs the trial
    t0 = time.perf_counter()
    cfg = make_train_config({**job["base"], **job["params"], "progress": False, "device": "cpu"})
    with tempfile.TemporaryDirectory(prefix="bilateral-il-trial-") as tmp:
        res = train_any(cfg, job["data"], tmp, overwrite=True, dataset_label=job.get("data_label"))
        t_train = time.perf_counter() - t0
        policy = load_policy(tmp)
    surfaces = job.get("dev_surfaces") or [None]
    envs = [(HeightSchedule.constant(h, sf), job["dev_seed0"] + k)
            for h in job["dev_heights_mm"] for sf in surfaces for k in range(job["dev_seeds"])]  # fmt: skip
    task = get_task(job.get("task"))
    settings = RunSettings.for_task(task, duration_s=job["run_duration_s"], command=job["command"])
    results = run_autonomous(policy, [c for c, _ in envs], [s for _, s in envs], settings)
    rows = [task.judge(r, policy.references) for r in results]
    require_strict(rows, f"sweep trial {job['params']}")  # the score counts strict successes
    out = dev_score(rows)
    out |= {
        "best_val_loss": res.best_val_loss if math.isfinite(res.best_val_loss) else None,
        "epochs_run": res.epochs,
        "train_time_s": t_train,
        "run_time_s": time.perf_counter() - t0 - t_train,
        "time_s": time.perf_counter() - t0,
        "reasons": sorted({r["reason"] for r in rows if not r["success"]}),
    }
    return out


# --------------------------------------------------------------------------- the sweep


@dataclass
class SweepResult:
    """What a sweep wrote and found."""

    trials_csv: Path
    best_json: Path
    plot: Path
    best: dict
    rows: list[dict]
    resumed: int
    """Trials that were already finished when this sweep started (0 for a fresh one)."""


def _collect_data(out: Path, data_preset: str, task: str = "arcs") -> tuple[Path, str]:
    from bilateral_il.experiments.presets import PRESETS as REPRODUCE_PRESETS
    from bilateral_il.experiments.reproduce import stage_collect

    return stage_collect(out, REPRODUCE_PRESETS[data_preset].for_task(task))


def sweep(
    out_dir: str,
    preset: SweepPreset,
    model: str = "s2sm",
    autoregression: int = 5,
    command: str | None = None,
    executor: str = "local",
    workers: int = 1,
    address: str | None = None,
    task: str = "arcs",
) -> SweepResult:
    """Run (or resume) the sweep into ``out_dir``; see the module docstring.

    ``task`` (:mod:`bilateral_il.tasks`): the demonstrations are the task's (the data
    preset at its training heights) and the trials are scored at its dev heights.
    """
    from bilateral_il.execution.command import check_compatible
    from bilateral_il.io import content_key
    from bilateral_il.tasks import get_task
    from bilateral_il.training.act_trainer import make_train_config

    command = command or ("conv" if model == "s2m" else "fb")
    check_compatible(command, model)
    base = {**preset.base, "model": model, "autoregression": autoregression, "seed": preset.seed}
    check_space(preset.space)
    try:  # a bad value (or combination) is refused before any work
        for params in sample_trials(preset.space, preset.samples, preset.seed):
            make_train_config({**base, **params})
    except (TypeError, ValueError) as exc:
        raise UserError(f"search space gives an invalid training config: {exc}") from None
    trials = sample_trials(preset.space, preset.samples, preset.seed)
    out = Path(out_dir)
    check_replaceable(out, "sweep folder", kind="sweep")
    out.mkdir(parents=True, exist_ok=True)
    write_marker(out, "sweep")
    spec = {"preset": asdict(preset), "base": base, "command": command, "trials": trials}
    task_obj = get_task(task)
    dev_heights = preset.dev_heights_mm
    if task_obj.name != "arcs":  # (an arcs sweep keeps the key it had before tasks: it resumes)
        spec["task"] = task_obj.name
        dev_heights = task_obj.heights_mm("dev")
    key = content_key(spec)
    spec_file = out / "sweep.json"
    if spec_file.is_file():
        try:
            old = json.loads(spec_file.read_text()).get("key")
        except ValueError:
            old = None
        if old != key:
            raise UserError(
                f"{out} holds a different sweep (other preset, space, model or seed); choose another --out"
            )
    write_json_atomic(spec_file, {"key": key, **spec})
    data, data_hash = _collect_data(out, preset.data_preset, task_obj.name)
    job = {
        "base": base,
        "data": str(data),
        "data_label": str(data),
        "dev_heights_mm": list(dev_heights),
        "dev_seeds": preset.dev_seeds,
        "dev_seed0": DEV_SEED0,
        "run_duration_s": preset.run_duration_s,
        "command": command,
        "task": task_obj.name,
    }
    if task_obj.surfaces("dev") != (None,):
        job["dev_surfaces"] = list(task_obj.surfaces("dev"))
    if executor == "ray":
        results, resumed = _run_tune(out, job, trials, address)
    else:
        results, resumed = _run_local(out, job, trials, workers, data_hash)
    return _write_outputs(out, base, trials, results, resumed)


def _run_local(out: Path, job: dict, trials: list[dict], workers: int, data_hash: str) -> tuple[list, int]:
    from bilateral_il.io import content_key
    from bilateral_il.scaling.executors import Job, LocalExecutor

    folder = out / "trials"
    results: list[dict | None] = [None] * len(trials)
    todo, keys = [], {}
    for i, params in enumerate(trials):
        keys[i] = content_key({"job": {**job, "data": data_hash, "data_label": None}, "params": params})
        try:
            d = json.loads((folder / f"{i:04d}.json").read_text())
        except (OSError, ValueError):
            d = {}
        if d.get("key") == keys[i]:
            results[i] = d["result"]
        else:
            todo.append(i)
    resumed = len(trials) - len(todo)

    def finished(j: int, r: dict) -> None:
        write_json_atomic(folder / f"{todo[j]:04d}.json", {"key": keys[todo[j]], "result": r})

    done = LocalExecutor(workers).map(
        trial_job, [Job({**job, "params": trials[i]}) for i in todo], "sweep", finished
    )
    for i, r in zip(todo, done, strict=True):
        results[i] = r
    return results, resumed


def _tune_trial(config: dict, ctx: dict) -> None:
    """A Ray Tune trial: stage the dataset on this node, train, score, report."""
    from ray import tune

    from bilateral_il.scaling.executors import _node_cache

    digest, files = ctx["data"]
    t = config["t"]  # {"trial": i, "params": {...}}
    job = {**ctx["job"], "params": t["params"], "data": str(_node_cache(digest, files))}
    tune.report(trial_job(job) | {"trial": t["trial"]})


def _run_tune(out: Path, job: dict, trials: list[dict], address: str | None = None) -> tuple[list, int]:
    from bilateral_il.io import files_hash
    from bilateral_il.scaling.executors import init_ray, pack_dir, require_ray

    ray = require_ray()
    started = init_ray(address)
    try:
        from ray import tune

        files = pack_dir(job["data"])
        ctx = {"job": job, "data": (files_hash(files), files)}
        trainable = tune.with_resources(tune.with_parameters(_tune_trial, ctx=ctx), {"cpu": 1})
        storage = (out / "tune").resolve()
        path = storage / "sweep"
        resumed = 0
        if tune.Tuner.can_restore(str(path)):  # Tune's own state: finished trials are kept
            resumed = sum('"score"' in f.read_text() for f in path.glob("*/result.json"))
            tuner = tune.Tuner.restore(str(path), trainable, resume_unfinished=True, restart_errored=True)
        else:
            grid = [{"trial": i, "params": p} for i, p in enumerate(trials)]
            tuner = tune.Tuner(
                trainable,
                param_space={"t": tune.grid_search(grid)},
                tune_config=tune.TuneConfig(metric="score", mode="max"),
                run_config=tune.RunConfig(name="sweep", storage_path=str(storage), verbose=0),
            )
        grid_results = tuner.fit()
        results: list[dict | None] = [None] * len(trials)
        for r in grid_results:
            t = r.config["t"]["trial"]
            if r.error is None and r.metrics.get("score") is not None:
                results[t] = dict(r.metrics)
            else:
                lines = str(r.error or "no score reported").strip().splitlines()
                results[t] = {"error": lines[-1] if lines else type(r.error).__name__}
        return results, resumed
    finally:
        if started:
            ray.shutdown()


def _write_outputs(out: Path, base: dict, trials: list[dict], results: list, resumed: int) -> SweepResult:
    names = sorted({k for p in trials for k in p})
    metric_cols = ["score", "strict_successes", "runs", "closeness", "best_val_loss", "epochs_run",
                   "train_time_s", "run_time_s", "time_s"]  # fmt: skip
    rows = []
    for i, (params, r) in enumerate(zip(trials, results, strict=True)):
        row = {"trial": i, **{k: params.get(k) for k in names}}
        row |= {k: (r or {}).get(k) for k in metric_cols}
        row["status"] = "ok" if r and "error" not in r else "error"
        row["reasons"] = (r or {}).get("error") or "; ".join((r or {}).get("reasons", []))
        rows.append(row)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_bytes_atomic(out / "trials.csv", buf.getvalue().encode())
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        first = rows[0]["reasons"] if rows else ""
        raise UserError(f"every trial of the sweep failed (trial 0: {first}); see {out / 'trials.csv'}")
    best_row = max(ok, key=lambda r: (r["score"], -r["trial"]))  # ties: the first drawn
    best = {
        "config": {**base, **trials[best_row["trial"]]},
        "score": best_row["score"],
        "trial": best_row["trial"],
        "strict_successes": best_row["strict_successes"],
        "runs": best_row["runs"],
        "closeness": best_row["closeness"],
    }
    write_json_atomic(out / "best.json", best)
    plot = plot_scores(rows, names, out / "score_vs_params.png")
    return SweepResult(out / "trials.csv", out / "best.json", plot, best, rows, resumed)


def plot_scores(rows: list[dict], names: list[str], path: Path) -> Path:
    """Score against each parameter, one panel per parameter (numbers on a line, else categories)."""
    from matplotlib.figure import Figure

    from bilateral_il.plots import _save

    ok = [r for r in rows if r["status"] == "ok"]
    fig = Figure(figsize=(3.2 * max(1, len(names)), 3.0), layout="constrained")
    axes = fig.subplots(1, max(1, len(names)), squeeze=False)[0]
    best = max(r["score"] for r in ok)
    for ax, name in zip(axes, names, strict=False):
        xs = [r[name] for r in ok]
        numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in xs)
        if numeric:
            pos = np.asarray(xs, dtype=float)
            if name == "lr" or (pos.min() > 0 and pos.max() / pos.min() > 20):
                from matplotlib.ticker import NullFormatter

                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(NullFormatter())  # minor labels overlap
        else:
            cats = sorted({str(x) for x in xs})
            pos = np.asarray([cats.index(str(x)) for x in xs], dtype=float)
            ax.set_xticks(range(len(cats)), cats)
        ys = np.asarray([r["score"] for r in ok])
        ax.scatter(pos, ys, c=["C3" if y == best else "C0" for y in ys], s=24)
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("dev score (strict rate + fidelity)")
    fig.suptitle(f"{len(ok)} trials; red = best")
    return _save(fig, path)


def preset_with(preset: SweepPreset, space_file: str | None, samples: int | None) -> SweepPreset:
    """``preset`` with a space file's space (and samples, seed, base) and ``--samples``."""
    if space_file:
        space, extra = load_space(space_file)
        preset = replace(preset, space=space, **{k: v for k, v in extra.items() if k != "base"})
        if "base" in extra:
            preset = replace(preset, base={**preset.base, **extra["base"]})
    if samples is not None:
        preset = replace(preset, samples=samples)
    return preset
