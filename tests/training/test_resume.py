"""A training run survives a crash or a SIGKILL: the old checkpoint stays, --resume ends bit-identical."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from bilateral_il.cli import main
from bilateral_il.errors import UserError
from bilateral_il.training import trainer
from bilateral_il.training.resume import RESUME_DIR, STATE_FILE
from bilateral_il.training.synthetic import synthetic_episodes
from bilateral_il.training.trainer import TrainConfig, fit

TINY = dict(hidden_size=8, num_layers=1, eval_every=2, progress=False, device="cpu")


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_file(str(path / "checkpoint" / "model.safetensors"))


def _crash_at(epoch: int, monkeypatch) -> None:
    real, count = trainer._train_epoch, {"n": 0}

    def fake(*args, **kwargs):
        count["n"] += 1
        if count["n"] == epoch:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer, "_train_epoch", fake)


@pytest.mark.parametrize("kw", [dict(model="s2sm", autoregression=2, input_noise_std=0.05),
                                dict(model="sm2sm", autoregression=1, select="last")])  # fmt: skip
def test_resume_after_a_crash_gives_the_uninterrupted_weights(tiny_episodes, tmp_path, monkeypatch, kw):
    cfg = TrainConfig(epochs=9, **TINY, **kw)
    whole = fit(cfg, tiny_episodes, tmp_path / "whole")
    assert not (tmp_path / "whole" / RESUME_DIR).exists()  # a finished run keeps no state
    with monkeypatch.context() as m:
        _crash_at(6, m)  # state saved after epoch 4 (eval_every=2); epoch 5 ran and is lost
        with pytest.raises(RuntimeError, match="simulated crash"):
            fit(cfg, tiny_episodes, tmp_path / "cut")
    assert json.loads((tmp_path / "cut" / RESUME_DIR / STATE_FILE).read_text())["epoch"] == 4
    resumed = fit(cfg, tiny_episodes, tmp_path / "cut", resume=True)
    a, b = _weights(tmp_path / "whole"), _weights(tmp_path / "cut")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert resumed.best_epoch == whole.best_epoch and resumed.best_val_loss == whole.best_val_loss
    rows = [json.loads(r) for r in (tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == list(range(1, 10))
    whole_rows = [json.loads(r) for r in (tmp_path / "whole" / "metrics.jsonl").read_text().splitlines()]
    assert [r["train_loss"] for r in rows] == [r["train_loss"] for r in whole_rows]


def test_resume_refuses_other_settings_or_nothing_to_resume(tiny_episodes, tmp_path, monkeypatch):
    cfg = TrainConfig(model="s2sm", epochs=6, **TINY)
    with pytest.raises(UserError, match="nothing to resume"):
        fit(cfg, tiny_episodes, tmp_path / "none", resume=True)
    with monkeypatch.context() as m:
        _crash_at(4, m)
        with pytest.raises(RuntimeError):
            fit(cfg, tiny_episodes, tmp_path / "cut")
    other = TrainConfig(model="s2sm", epochs=6, lr=0.02, **TINY)
    with pytest.raises(UserError, match="lr"):
        fit(other, tiny_episodes, tmp_path / "cut", resume=True)


def test_the_global_torch_seed_does_not_change_a_run(tiny_episodes, tmp_path):
    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=2, input_noise_std=0.05, **TINY)
    torch.manual_seed(1)
    fit(cfg, tiny_episodes, tmp_path / "a")
    torch.manual_seed(12345)
    torch.rand(7)
    fit(cfg, tiny_episodes, tmp_path / "b")
    a, b = _weights(tmp_path / "a"), _weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)
    other = _weights(
        fit(TrainConfig(**{**cfg.__dict__, "seed": 1}), tiny_episodes, tmp_path / "c").checkpoint_path.parent
    )
    assert any(not torch.equal(a[k], other[k]) for k in a)  # the seed does


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def _child_env() -> dict[str, str]:
    src = str(Path(__file__).resolve().parents[2] / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_sigkill_keeps_the_previous_checkpoint_and_resume_finishes(tmp_path):
    from bilateral_il.datasets import DatasetWriter

    data = tmp_path / "demos"
    with DatasetWriter(data) as writer:
        for ep in synthetic_episodes(4, duration_s=1.0, seed=3):
            writer.add_episode(ep.columns, ep.meta)
    out = tmp_path / "run"
    base = ["train", "--data", str(data), "--out", str(out), "--hidden-size", "8", "--device", "cpu",
            "--no-progress", "--model", "s2sm"]  # fmt: skip
    assert main([*base, "--epochs", "2"]) == 0
    before = _digest(out / "checkpoint")
    cmd = [sys.executable, "-m", "bilateral_il.cli", *base, "--epochs", "100", "--overwrite"]
    child = subprocess.Popen(cmd, env=_child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    state = out / RESUME_DIR / STATE_FILE
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and child.poll() is None:
        if state.is_file() and json.loads(state.read_text())["epoch"] >= 10:
            break
        time.sleep(0.05)
    assert child.poll() is None, child.stderr.read().decode()
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=30)
    assert _digest(out / "checkpoint") == before  # the old checkpoint is untouched
    saved_epoch = json.loads(state.read_text())["epoch"]
    assert main([*base, "--resume", "--lr", "0.02"]) == 2  # differs from the saved run
    assert main([*base, "--resume", "--epochs", "100", "--no-progress"]) == 0
    config = json.loads((out / "checkpoint" / "config.json").read_text())
    assert config["results"]["epochs"] == 100 and not config["results"]["interrupted"]
    rows = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["epoch"] for r in rows] == list(range(1, 101)), saved_epoch
