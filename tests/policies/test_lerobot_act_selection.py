"""LeRobot's ACT trained as our ACT is (issue 24, item 3): input noise from the run's own
generator, the lowest-validation-loss weights, snapshots that the closed-loop race of
``experiments.selection`` races like ours. Runs in ``.venv-lerobot-act`` (``make
lerobot-act``); without it the test skips with one line, and fails under CI."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STANDINS = ROOT / "tests" / "policies" / "lerobot_act_standins"
VENV_PY = ROOT / ".venv-lerobot-act" / "bin" / "python"


def _require_venv() -> None:
    if not VENV_PY.is_file():  # make test builds it: under CI a missing venv fails (issue 27)
        if os.environ.get("CI"):
            pytest.fail(f"{VENV_PY} is missing: make test builds it (make lerobot-act)")
        pytest.skip("no .venv-lerobot-act (make lerobot-act; make test builds it)")


def test_lerobot_act_val_best_snapshots_race_and_equal_seeds(tmp_path) -> None:
    _require_venv()
    env = dict(os.environ, PYTHONPATH=f"{ROOT / 'src'}{os.pathsep}{STANDINS}", OMP_NUM_THREADS="1")
    code = f"""
import json, hashlib
from pathlib import Path
import numpy as np, torch, torchvision
torch.set_num_threads(1)
from dataclasses import replace
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop
from bilateral_il.training.lerobot_act import LeRobotACTTrainConfig, fit_lerobot_act, train_lerobot_act
from bilateral_il.experiments.selection import Selection, train_selected
from bilateral_il.policies.policy import load_policy

class Ep:
    def __init__(self, index, columns, meta):
        self.index, self.columns, self.meta = index, columns, meta

heights = [70.0, 45.0, 19.0, 70.0, 45.0, 19.0]
recs, metas = run_teleop([HeightSchedule.constant(h) for h in heights], list(range(6)),
                         TeleopSettings(duration_s=4.0))
eps = [Ep(i, r, m) for i, (r, m) in enumerate(zip(recs, metas))]
tmp = Path({str(tmp_path)!r})
blob = lambda d: (d / "lerobot" / "model.safetensors").read_bytes()
weights = lambda d: hashlib.sha256(blob(d / "checkpoint")).hexdigest()
base = LeRobotACTTrainConfig(chunk_size=3, dim_model=16, n_heads=2, dim_feedforward=16, latent_dim=4,
                             epochs=4, steps_per_epoch=3, batch_size=16, input_noise_std=0.05, select="val")
# val-best: the checkpoint's validation loss is the least of the recorded ones, at its epoch
rec = train_lerobot_act(base, eps, tmp / "a")
vals = rec["val_per_epoch"]
assert len(vals) == 4 and all(v is not None for v in vals), vals
assert abs(rec["val_loss"] - min(vals)) < 1e-12, (rec["val_loss"], vals)
assert rec["best_epoch"] == 1 + int(np.argmin(vals))
meta = json.loads((tmp / "a" / "checkpoint" / "bilateral_il.json").read_text())
assert meta["results"]["best_epoch"] == rec["best_epoch"] and meta["training"]["select"] == "val"
# equal seeds, equal weights; snapshots and validation do not change them; the noise does
train_lerobot_act(base, eps, tmp / "b")
train_lerobot_act(replace(base, snapshot_every=2), eps, tmp / "c")
train_lerobot_act(replace(base, input_noise_std=0.0), eps, tmp / "d")
train_lerobot_act(replace(base, seed=1), eps, tmp / "e")
assert weights(tmp / "a") == weights(tmp / "b") == weights(tmp / "c")
assert weights(tmp / "d") != weights(tmp / "a") and weights(tmp / "e") != weights(tmp / "a")
assert sorted(p.name for p in (tmp / "c" / "snapshots").iterdir()) == ["epoch_0002", "epoch_0004"]
# the race: val-best weights and the snapshots, the winner in LeRobot's layout, loadable
sel = Selection(snapshots=2, runs_per_height=1, heights_mm=(45.0,), duration_s=3.0)
res = train_selected(base, lambda c, o: fit_lerobot_act(c, eps, o), tmp / "r", sel, keep_snapshots=True)
ck = tmp / "r" / "checkpoint"
meta = json.loads((ck / "bilateral_il.json").read_text())
s = meta["selection"]
assert [c["candidate"] for c in s["candidates"]] == ["val", "epoch_0002", "epoch_0004"], s
assert s["chosen"] == max(s["candidates"], key=lambda c: c["score"])["candidate"]
assert all(c["runs"] == 2 and set(c["per_command"]) == {{"conv", "fb"}} for c in s["candidates"])
assert sorted(p.name for p in ck.iterdir()) == ["bilateral_il.json", "lerobot"]
chosen = ck if s["chosen"] == "val" else tmp / "r" / "snapshots" / s["chosen"]
src = json.loads((tmp / "r" / "snapshots" / "epoch_0002" / "bilateral_il.json").read_text())
assert src["references"] == meta["references"] and src["results"]["snapshot"]
if s["chosen"] != "val":
    assert blob(ck) == blob(chosen)
    assert meta["results"]["selected_epoch"] == int(s["chosen"].split("_")[1])
p = load_policy(tmp / "r")
assert p.kind == "lerobot_act" and p.references and res.wall_time_s > 0
assert load_policy(tmp / "r" / "snapshots" / "epoch_0002").kind == "lerobot_act"
# run-time knobs on the same weights: the action queue of the whole chunk
p.set_execution(None, 3)
from bilateral_il.execution.runner import RunSettings, run_autonomous
r = run_autonomous(p, [HeightSchedule.constant(45.0)], [1], RunSettings(duration_s=0.3, command="fb"))
assert np.isfinite(r[0].record["prediction.master"][19:]).all()
# reproduce's training job races LeRobot's ACT as it races our families (the race lives in the
# experiments layer: training must not import experiments.selection)
import subprocess, sys
from dataclasses import asdict
from bilateral_il.experiments.reproduce import _train_job
subprocess.run([sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(tmp / "data"),
                "--no-progress", "--heights-mm", "19", "45", "70", "--trials-per-height", "2",
                "--duration-s", "4"], check=True, capture_output=True)
job = {{"config": asdict(base) | {{"model": "lerobot_act"}}, "data": str(tmp / "data"),
       "data_label": str(tmp / "data"), "run_dir": str(tmp / "job"), "selection": sel.to_dict()}}
row = _train_job(job)
assert row["epochs"] == 4 and row["wall_time_s"] > 0 and row["best_val_loss"] > 0, row
s = json.loads((tmp / "job" / "checkpoint" / "bilateral_il.json").read_text())["selection"]
assert s["runs_scored"] == 6 and load_policy(tmp / "job").kind == "lerobot_act", s
# with our ACT's candidates (reproduce's act_candidates): both seeds' checkpoints race, the
# winner in LeRobot's layout, the other seed's folder gone
row = _train_job(job | {{"run_dir": str(tmp / "job2"), "candidates": 2}})
meta = json.loads((tmp / "job2" / "checkpoint" / "bilateral_il.json").read_text())
labels = [c["candidate"] for c in meta["selection"]["candidates"]]
assert len(labels) == 6 and sum(lab.startswith("seed_1/") for lab in labels) == 3, labels
assert meta["training"]["seed"] == (1 if meta["selection"]["chosen"].startswith("seed_1/") else 0), meta
assert not (tmp / "job2" / "candidates").exists() and load_policy(tmp / "job2").kind == "lerobot_act"
print("ok uses", len(torchvision.USES))
"""
    r = subprocess.run([str(VENV_PY), "-c", code], capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-4000:]
    assert "ok uses 0" in r.stdout
