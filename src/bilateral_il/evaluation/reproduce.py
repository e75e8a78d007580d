"""``bilateral-il reproduce``: the paper's whole experiment, end to end, with a report.

Stages (each reused when its output already exists in ``--out``):

1. **collect** — demonstrations at 70, 45, 19 mm (``OUT/data``, LeRobot v3);
2. **train** — S2M; SM2SM and S2SM with N = 1, 5, 10 (``OUT/models/<name>/``);
3. **run** — every model at 70, 55, 45, 31, 19 mm with conv and fb (S2M conv only),
   several trial seeds per cell (``OUT/runs/<name>-<command>/``), and under sudden
   height changes (``OUT/runs-sudden/``);
4. **report** — Tables I–III beside the paper's, the amplitude-difference figure at 45 mm
   for N = 5 and trajectory plots (``OUT/report/report.md`` and ``report.html``).
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bilateral_il import __version__
from bilateral_il.commands.collect import collect
from bilateral_il.datasets import is_dataset, load_dataset
from bilateral_il.evaluation.metrics import amplitude_difference, variance_ratios
from bilateral_il.evaluation.report import (
    AmplitudeRow,
    ReproductionResults,
    RunCell,
    SuddenChangeRow,
    TrainRow,
    write_report,
)
from bilateral_il.execution.outputs import METRICS_VERSION, run_metrics, write_run_outputs
from bilateral_il.execution.runner import RunResult, RunSettings, run_autonomous
from bilateral_il.io import atomic_dir, write_json_atomic
from bilateral_il.policies.policy import load_policy
from bilateral_il.task import TEST_HEIGHTS_MM, TRAIN_HEIGHTS_MM, DrawingTask, HeightSchedule
from bilateral_il.training.trainer import TrainConfig, train

#: The paper's seven configurations (Table I): (model, N).
CONFIGS = (("s2m", 1), ("sm2sm", 1), ("sm2sm", 5), ("sm2sm", 10),
           ("s2sm", 1), ("s2sm", 5), ("s2sm", 10))  # fmt: skip


@dataclass(frozen=True)
class Preset:
    """Settings of one reproduction. ``epochs`` None = the trainer's defaults for N."""

    name: str
    train_heights_mm: tuple[float, ...] = TRAIN_HEIGHTS_MM
    trials_per_height: int = 5
    demo_duration_s: float = 13.0
    test_heights_mm: tuple[float, ...] = TEST_HEIGHTS_MM
    run_seeds: int = 3
    run_duration_s: float = 13.0
    epochs: dict[int, int] | None = None
    hidden_size: int | None = None
    configs: tuple[tuple[str, int], ...] = CONFIGS
    seed: int = 0
    plots_per_run: bool = False
    sudden_schedules: tuple[str, ...] = ("45,31@6", "70,45@6")
    """Height schedules of the sudden-change runs (all configurations, both commands)."""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["epochs"] = None if self.epochs is None else {str(k): v for k, v in self.epochs.items()}
        return d


PRESETS = {
    "paper": Preset("paper"),
    "quick": Preset(
        "quick",
        trials_per_height=2,
        run_seeds=1,
        epochs={1: 120, 5: 70, 10: 70},
        sudden_schedules=("45,31@6",),
    ),  # fmt: skip
    "tiny": Preset(
        "tiny",
        trials_per_height=1,
        demo_duration_s=3.0,
        test_heights_mm=(45.0, 19.0),
        run_seeds=1,
        run_duration_s=3.0,
        epochs={1: 3, 5: 2, 10: 2},
        hidden_size=16,
        configs=(("s2m", 1), ("sm2sm", 5), ("s2sm", 5)),
        sudden_schedules=("45,31@1.5",),
    ),  # fmt: skip
}


def config_name(model: str, n: int) -> str:
    return model if model == "s2m" else f"{model}-n{n}"


@dataclass
class StageTimes:
    seconds: dict[str, float] = field(default_factory=dict)
    reused: dict[str, bool] = field(default_factory=dict)


def _stage_collect(out: Path, p: Preset, times: StageTimes) -> Path:
    data = out / "data"
    marker = out / "data.json"
    wanted = {"heights_mm": list(p.train_heights_mm), "trials_per_height": p.trials_per_height,
              "duration_s": p.demo_duration_s, "seed": p.seed}  # fmt: skip
    if (
        marker.is_file()
        and json.loads(marker.read_text()) == json.loads(json.dumps(wanted))
        and is_dataset(data)
    ):
        times.reused["collect"] = True
        return data
    t0 = time.perf_counter()
    collect(str(data), list(p.train_heights_mm), p.trials_per_height, p.demo_duration_s, p.seed,
            overwrite=data.exists())  # fmt: skip
    write_json_atomic(marker, wanted)
    times.seconds["collect"] = time.perf_counter() - t0
    return data


def _stage_train(out: Path, data: Path, p: Preset, times: StageTimes) -> list[TrainRow]:
    rows = []
    t0 = time.perf_counter()
    all_reused = True
    for model, n in p.configs:
        run_dir = out / "models" / config_name(model, n)
        result_file = run_dir / "result.json"
        cfg = TrainConfig(model=model, autoregression=n, seed=p.seed, progress=True)
        if p.epochs is not None:
            cfg = replace(cfg, epochs=p.epochs[n])
        if p.hidden_size is not None:
            cfg = replace(cfg, hidden_size=p.hidden_size)
        wanted = json.loads(json.dumps({"train_config": asdict(cfg)}))
        if result_file.is_file() and json.loads(result_file.read_text()).get("wanted") == wanted:
            r = json.loads(result_file.read_text())["result"]
        else:
            all_reused = False
            tqdm.write(f"training {config_name(model, n)}")
            res = train(cfg, data, run_dir, overwrite=True)
            r = {"epochs": res.epochs, "wall_time_s": res.wall_time_s,
                 "best_val_loss": res.best_val_loss, "trivial_val_loss": res.trivial_val_loss,
                 "val_loss_teacher_forced": res.best_val_loss_teacher_forced,
                 "trivial_val_loss_one_step": res.trivial_val_loss_one_step}  # fmt: skip
            write_json_atomic(result_file, {"wanted": wanted, "result": r})
        rows.append(
            TrainRow(model, None if model == "s2m" else n, r["epochs"], r["wall_time_s"],
                     r["best_val_loss"], r["trivial_val_loss"], r.get("val_loss_teacher_forced"),
                     r.get("trivial_val_loss_one_step"))
        )  # fmt: skip
    times.reused["train"] = all_reused
    times.seconds["train"] = time.perf_counter() - t0
    return rows


def _run_jobs(p: Preset) -> list[tuple[str, int, str]]:
    jobs = []
    for model, n in p.configs:
        for command in ("conv",) if model == "s2m" else ("conv", "fb"):
            jobs.append((model, n, command))
    return jobs


def _stage_run(out: Path, p: Preset, times: StageTimes) -> list[RunCell]:
    cells: list[RunCell] = []
    t0 = time.perf_counter()
    task = DrawingTask()
    all_reused = True
    jobs = _run_jobs(p)
    seeds = [1000 + k for k in range(p.run_seeds)]
    envs = [(h, s) for h in p.test_heights_mm for s in seeds]
    steps = int(round(p.run_duration_s * 1000))
    for model, n, command in jobs:
        name = f"{config_name(model, n)}-{command}"
        folder = out / "runs" / name
        results_file = folder / "results.json"
        if results_file.is_file():
            rows = json.loads(results_file.read_text())
            if not all(r.get("metrics_version") == METRICS_VERSION for r in rows):
                rows = _recompute_metrics(folder, rows, task)
                write_json_atomic(results_file, rows)
        else:
            all_reused = False
            policy = load_policy(out / "models" / config_name(model, n))
            settings = RunSettings(duration_s=p.run_duration_s, command=command)
            with tqdm(total=steps, unit="ms", desc=f"run {name} ({len(envs)} envs)", leave=False) as bar:
                results = run_autonomous(policy, [HeightSchedule.constant(h) for h, _ in envs],
                                         [s for _, s in envs], settings, bar.update)  # fmt: skip
            rows = []
            with atomic_dir(folder) as tmp:
                for (h, s), res in zip(envs, results, strict=False):
                    m = run_metrics(res, task)
                    label = f"{name} {h:g} mm seed {s}"
                    write_run_outputs(res, m, tmp / f"h{h:g}-seed{s}", label, task, p.plots_per_run)
                    rows.append({"height_mm": h, "seed": s, "metrics_version": METRICS_VERSION, **m})
                write_json_atomic(tmp / "results.json", rows)
            n_ok = sum(r["success"] for r in rows)
            tqdm.write(f"  {name}: {n_ok}/{len(rows)} runs succeeded")
        for r in rows:
            skip = ("height_mm", "seed", "success", "reason", "metrics_version")
            metrics = {k: v for k, v in r.items() if k not in skip}
            cells.append(RunCell(model, None if model == "s2m" else n, command, r["height_mm"],
                                 r["seed"], r["success"], r["reason"], metrics))  # fmt: skip
    times.reused["run"] = all_reused
    times.seconds["run"] = time.perf_counter() - t0
    return cells


def _stage_sudden(out: Path, p: Preset, times: StageTimes) -> list[SuddenChangeRow]:
    """Every configuration and command under each sudden height change, ``run_seeds`` seeds."""
    rows: list[SuddenChangeRow] = []
    if not p.sudden_schedules:
        return rows
    t0 = time.perf_counter()
    task = DrawingTask()
    all_reused = True
    seeds = [2000 + k for k in range(p.run_seeds)]
    envs = [(sc, s) for sc in p.sudden_schedules for s in seeds]
    steps = int(round(p.run_duration_s * 1000))
    for model, n, command in _run_jobs(p):
        name = f"{config_name(model, n)}-{command}"
        results_file = out / "runs-sudden" / name / "results.json"
        res_rows = json.loads(results_file.read_text()) if results_file.is_file() else []
        if sorted({r["schedule"] for r in res_rows}) != sorted(p.sudden_schedules) or len(res_rows) != len(
            envs
        ):
            all_reused = False
            policy = load_policy(out / "models" / config_name(model, n))
            settings = RunSettings(duration_s=p.run_duration_s, command=command)
            scheds = [HeightSchedule.parse(sc) for sc, _ in envs]
            with tqdm(total=steps, unit="ms", desc=f"sudden {name}", leave=False) as bar:
                results = run_autonomous(policy, scheds, [s for _, s in envs], settings, bar.update)
            res_rows = []
            for (sc, s), res in zip(envs, results, strict=True):
                m = run_metrics(res, task)
                res_rows.append({"schedule": sc, "seed": s, "success": m["success"], "reason": m["reason"]})
            write_json_atomic(results_file, res_rows)
        for sc in p.sudden_schedules:
            mine = [r for r in res_rows if r["schedule"] == sc]
            rows.append(SuddenChangeRow(
                model, None if model == "s2m" else n, command, sc, sum(r["success"] for r in mine),
                len(mine), tuple(r["reason"] for r in mine if not r["success"])))  # fmt: skip
    times.reused["sudden"] = all_reused
    times.seconds["sudden"] = time.perf_counter() - t0
    return rows


def _recompute_metrics(folder: Path, rows: list[dict], task: DrawingTask) -> list[dict]:
    """Recompute run metrics from the saved records (after a change of the metrics)."""
    out = []
    for r in rows:
        run_dir = folder / f"h{r['height_mm']:g}-seed{r['seed']}"
        meta = json.loads((run_dir / "meta.json").read_text())
        res = RunResult(_load_record(run_dir / "record.npz"), meta, meta.get("stop_reason") or "")
        m = run_metrics(res, task)
        write_json_atomic(run_dir / "summary.json", {"label": f"{folder.name} {r['height_mm']:g} mm", **m})
        out.append({"height_mm": r["height_mm"], "seed": r["seed"], "metrics_version": METRICS_VERSION, **m})
    return out


def _variance_table(cells: list[RunCell]) -> dict:
    """S2SM conv/fb variance ratios per (N, height), from the mean variances over seeds."""
    table = {}
    keys = {(c.n, c.height_mm) for c in cells if c.model == "s2sm"}
    for n, h in sorted(keys):
        v = {}
        for command in ("conv", "fb"):
            vs = [c.metrics.get("variances") for c in cells
                  if (c.model, c.n, c.height_mm, c.command) == ("s2sm", n, h, command)]  # fmt: skip
            vs = [x for x in vs if x is not None]
            v[command] = np.mean(np.asarray(vs), axis=0) if vs else None
        if v["conv"] is not None and v["fb"] is not None:
            table[(n, h)] = variance_ratios(v["conv"], v["fb"])
    return table


def _load_record(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _amplitudes(out: Path, data: Path, p: Preset) -> list[AmplitudeRow]:
    """|amplitude difference| of θ1 and τ1 at 45 mm, N = 5, against the 45 mm demonstrations."""
    ds = load_dataset(data)
    train45 = [e.columns for e in ds.episodes if abs(e.meta.get("paper_height_mm", -1) - 45) < 1e-6]
    if not train45 or 45.0 not in p.test_heights_mm:
        return []
    rows = []
    for model, n, command in _run_jobs(p):
        if n != 5 and model != "s2m":
            continue
        name = f"{config_name(model, n)}-{command}"
        d_theta, d_tau = [], []
        for run_dir in sorted((out / "runs" / name).glob("h45-seed*")):
            rec = _load_record(run_dir / "record.npz")
            d_theta.append(amplitude_difference(train45, rec, "theta1").amplitude_abs_diff)
            d_tau.append(amplitude_difference(train45, rec, "tau1").amplitude_abs_diff)
        if d_theta:
            rows.append(AmplitudeRow(model, command, float(np.mean(d_theta)), float(np.mean(d_tau))))
    return rows


def _figures(out: Path, data: Path, p: Preset) -> dict[str, Path]:
    """θ1/τ1 and pen traces at 45 mm: a demonstration beside S2SM and SM2SM (N = 5) runs."""
    from bilateral_il.plots import plot_pen_trace, plot_theta1_tau1

    figs: dict[str, Path] = {}
    fig_dir = (out / "report" / "figures").resolve()  # absolute: the report links relative to itself
    ds = load_dataset(data)
    demo = next((e.columns for e in ds.episodes if abs(e.meta.get("paper_height_mm", -1) - 45) < 1e-6), None)
    for h in p.test_heights_mm:
        recs, labels = [], []
        if demo is not None and h == 45.0:
            recs.append(demo)
            labels.append("demonstration 45 mm")
        for model, n, command in _run_jobs(p):
            if n != 5:
                continue
            name = f"{config_name(model, n)}-{command}"
            f = out / "runs" / name / f"h{h:g}-seed1000" / "record.npz"
            if f.is_file():
                recs.append(_load_record(f))
                labels.append(name)
        if not recs:
            continue
        figs[f"θ1 and τ1 at {h:g} mm (N = 5, seed 1000)"] = plot_theta1_tau1(
            recs, labels, fig_dir / f"theta1_tau1_h{h:g}.png", title=f"{h:g} mm"
        )
        figs[f"Pen traces at {h:g} mm (N = 5, seed 1000)"] = plot_pen_trace(
            recs, labels, fig_dir / f"pen_h{h:g}.png", task=DrawingTask(), title=f"{h:g} mm"
        )
    return figs


def reproduce(out_dir: str, preset: Preset) -> tuple[Path, Path, StageTimes]:
    """Run every stage into ``out_dir``; returns (report.md, report.html, stage times)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    times = StageTimes()
    settings_file = out / "preset.json"
    wanted = json.loads(json.dumps(preset.to_dict()))  # as it reads back from JSON

    def runs_part(d: dict) -> dict:  # the settings the Table II runs depend on
        return {k: v for k, v in d.items() if k not in ("sudden_schedules", "plots_per_run")}

    if settings_file.is_file() and runs_part(json.loads(settings_file.read_text())) != runs_part(wanted):
        # another preset was run here before: its run results no longer match
        for stale in (out / "runs").glob("*/results.json"):
            stale.unlink()
    write_json_atomic(settings_file, preset.to_dict())
    data = _stage_collect(out, preset, times)
    rows = _stage_train(out, data, preset, times)
    cells = _stage_run(out, preset, times)
    sudden = _stage_sudden(out, preset, times)
    # seconds of each stage when it last really ran (a reused stage keeps its earlier time)
    timings_file = out / "timings.json"
    computed = json.loads(timings_file.read_text()).get("computed", {}) if timings_file.is_file() else {}
    computed.update({k: v for k, v in times.seconds.items() if not times.reused.get(k)})
    t0 = time.perf_counter()
    results = ReproductionResults(
        train_rows=rows,
        run_cells=cells,
        variance_ratios=_variance_table(cells),
        amplitude_differences=_amplitudes(out, data, preset),
        figure_paths=_figures(out, data, preset),
        sudden_changes=sudden,
        settings={
            "preset": preset.to_dict(),
            "package_version": __version__,
            "machine": f"{platform.processor() or platform.machine()}, "
            f"{__import__('os').cpu_count()} CPU cores, {platform.system()}",
            "stage_seconds_when_run": computed,
            "stage_reused": times.reused,
        },  # fmt: skip
    )
    md, html_path = write_report(out / "report", results)
    write_json_atomic(out / "report" / "results.json", results.to_dict())
    times.seconds["report"] = time.perf_counter() - t0
    computed["report"] = times.seconds["report"]
    write_json_atomic(timings_file, {"seconds": times.seconds, "reused": times.reused, "computed": computed})
    return md, html_path, times
