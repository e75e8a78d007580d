"""End to end through the command line, at tiny settings: collect → train → run → reproduce."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bilateral_il.cli import main

pytestmark = pytest.mark.slow


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bilateral_il.cli", *args],
                          capture_output=True, text=True, timeout=600)  # fmt: skip


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("pipeline")
    data = root / "data"
    assert main(["collect", "--out", str(data), "--heights-mm", "45", "19",
                 "--trials-per-height", "1", "--duration-s", "2"]) == 0  # fmt: skip
    paths = {"data": data}
    for model in ("s2sm", "s2m"):
        out = root / model
        assert main(["train", "--data", str(data), "--model", model, "--autoregression",
                     "2" if model == "s2sm" else "1", "--epochs", "2", "--hidden-size", "8",
                     "--select-by", "val", "--out", str(out), "--no-progress"]) == 0  # fmt: skip
        paths[model] = out
    return paths


def test_train_selects_by_dev_by_default_only_with_ground_truth(tiny, tmp_path):
    from bilateral_il.commands.train import _has_ground_truth

    assert _has_ground_truth(str(tiny["data"]))  # simulated demonstrations: --select-by auto races
    assert not _has_ground_truth(str(tmp_path / "missing"))


def test_act_races_three_training_seeds_by_default(tiny, tmp_path, monkeypatch):
    """``train --model act`` with its defaults races seeds SEED..SEED+2 in two rounds
    (docs/training.md, "Selection with power"); S2SM from N = 10 five, the other LSTMs one;
    --candidates 1 is obeyed.
    The race itself with several seeds is tested in tests/training/test_candidates.py."""
    import bilateral_il.commands.train as train_cmd

    asked = []

    class Stop(Exception):
        pass

    def fake_train_selected(config, train_fn, out, selection, candidates=1, **kw):
        asked.append((config.model, candidates, selection.rounds))
        raise Stop

    monkeypatch.setattr("bilateral_il.experiments.selection.train_selected", fake_train_selected)
    base = ["train", "--data", str(tiny["data"]), "--no-progress", "--epochs", "1"]
    for i, extra in enumerate((["--model", "act"], ["--model", "s2sm", "--autoregression", "2"],
                               ["--model", "act", "--candidates", "1"],
                               ["--model", "s2sm", "--autoregression", "10"],
                               ["--model", "sm2sm", "--autoregression", "10"])):  # fmt: skip
        with pytest.raises(Stop):
            main([*base, "--out", str(tmp_path / f"r{i}"), *extra])
    assert asked == [("act", train_cmd.ACT_CANDIDATES, 2), ("s2sm", 1, 2), ("act", 1, 2), ("s2sm", 5, 2),
                     ("sm2sm", 1, 2)]  # fmt: skip
    assert train_cmd.ACT_CANDIDATES == 3 and train_cmd.S2SM_CANDIDATES == {1: 1, 10: 5}  # S2SM: from N = 10


def test_run_writes_record_summary_and_plots(tiny, tmp_path):
    out = tmp_path / "run"
    r = cli("run", "--model", str(tiny["s2sm"]), "--height-mm", "45", "--command", "fb",
            "--duration-s", "1", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert isinstance(summary["success"], bool) and summary["reason"]
    for name in ("record.npz", "meta.json", "theta1_tau1.png", "pen_trace.png"):
        assert (out / name).is_file()


def test_evaluate_scores_the_dev_protocol_strict_and_loose(tiny, tmp_path):
    out = tmp_path / "ev"
    r = cli("evaluate", "--model", str(tiny["s2sm"]), "--seeds", "1", "--duration-s", "1",
            "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    rows = res["rows"]
    # dev heights only (never a Table II height), dev seeds, both commands
    assert {x["height_mm"] for x in rows} == {62.0, 38.0, 25.0}
    assert {x["seed"] for x in rows} == {5000}
    assert sorted({x["command"] for x in rows}) == ["conv", "fb"]
    assert all(x["strict"] is not None and "success" in x["loose"] for x in rows)
    assert "strict" in r.stdout and "25 mm" in r.stdout
    # a checkpoint trained on a dataset: references were stored, and a synthetic one has none
    cfg = json.loads((tiny["s2sm"] / "checkpoint" / "config.json").read_text())
    assert set(cfg["references"]) == {"45", "19"}


def test_s2m_with_fb_is_refused_with_one_line(tiny, tmp_path):
    r = cli("run", "--model", str(tiny["s2m"]), "--command", "fb", "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "fb" in r.stderr
    assert not (tmp_path / "x").exists()


def test_nan_policy_ends_by_watchdog_and_the_batch_exits_zero(tiny, tmp_path):
    import torch
    from safetensors.torch import load_file, save_file

    bad = tmp_path / "nan-model"
    shutil.copytree(tiny["s2sm"], bad)
    weights = next(bad.rglob("model.safetensors"))
    tensors = load_file(str(weights))
    meta = {"format": "bilateral-il-policy", "kind": "s2sm"}
    # NaN in the weights is a damaged file: refused at load, one line (issue 26)
    save_file({k: torch.full_like(v, float("nan")) if "head" in k else v for k, v in tensors.items()},
              str(weights), metadata=meta)  # fmt: skip
    r = cli("run", "--model", str(bad), "--duration-s", "0.5", "--trials", "2", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "NaN or inf" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # finite weights whose predictions overflow: the run goes, the watchdog ends each env
    save_file({k: torch.full_like(v, 3e38) if k == "backbone.head.weight" else v for k, v in tensors.items()},
              str(weights), metadata=meta)  # fmt: skip
    out = tmp_path / "run"
    r = cli("run", "--model", str(bad), "--duration-s", "0.5", "--trials", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for seed in (0, 1):  # both episodes of the batch ran and were recorded as failures
        s = json.loads((out / f"seed-{seed}" / "summary.json").read_text())
        assert s["success"] is False and "non-finite" in s["reason"]


def test_reproduce_tiny_writes_the_report_and_reuses_finished_stages(tmp_path):
    out = tmp_path / "rep"
    r = cli("reproduce", "--preset", "tiny", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    md = (out / "report" / "report.md").read_text()
    for heading in ("Table I", "Table II", "Table III", "Agreement with the paper"):
        assert heading in md
    assert (out / "report" / "report.html").is_file()
    results = json.loads((out / "report" / "results.json").read_text())
    assert len(results["train_rows"]) == 4  # S2M, SM2SM N=5, S2SM N=5, ACT k=3
    assert {r["model"] for r in results["train_rows"]} == {"s2m", "sm2sm", "s2sm", "act"}
    # 7 (model, command) jobs x (2 test heights + 1 dev height) x 1 seed
    assert len(results["run_cells"]) == 7 * 3
    assert sum(c["protocol"] == "dev" for c in results["run_cells"]) == 7
    assert "ACT k=3 fb" in md
    assert {c["seed"] for c in results["run_cells"] if c["protocol"] == "test"} == {7000}
    assert all(c["metrics"]["strict"] is not None for c in results["run_cells"])
    # a clip per Table II row at 45 mm and per sudden-change row, linked from the tables
    clips = {c["path"]: c for c in results["clips"]}
    assert len(clips) == 7 + 7
    for path in clips:
        assert (out / "report" / path).stat().st_size > 1000
        assert f"]({path})" in md
    # the reruns in this process: the command line's own path was the first run's
    assert main(["reproduce", "--preset", "tiny", "--out", str(out)]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert timings["reused"] == {"collect": True, "train": True, "run": True, "clips": True}
    assert len(results["sudden_changes"]) == 7  # 7 (model, command) jobs x 1 schedule

    # Perturb one checkpoint: its runs (and only its) are redone, and its rows change.
    from safetensors.torch import load_file, save_file

    weights = out / "models" / "s2sm-n5-s0" / "checkpoint" / "model.safetensors"
    tensors = load_file(str(weights))
    key = next(k for k in tensors if "head" in k and "weight" in k)
    tensors[key] = tensors[key] * 3.0
    save_file(tensors, str(weights), metadata={"format": "bilateral-il-policy", "kind": "s2sm"})
    assert main(["reproduce", "--preset", "tiny", "--out", str(out)]) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert timings["reused"] == {"collect": True, "train": True, "run": False, "clips": False}
    after = json.loads((out / "report" / "results.json").read_text())

    def rows(res, model):
        return [(c["command"], c["height_mm"], c["metrics"]["variances"]) for c in res["run_cells"]
                if c["model"] == model]  # fmt: skip

    assert rows(after, "s2sm") != rows(results, "s2sm")  # the perturbed model's tables changed
    assert rows(after, "sm2sm") == rows(results, "sm2sm")  # the others were reused as they were
    assert rows(after, "s2m") == rows(results, "s2m")
