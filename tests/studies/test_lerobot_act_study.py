"""studies/issue24_lerobot_act.py (quoted by docs/training.md, "LeRobot ACT") still runs: a
smoke test in tiny settings, in the style of ``test_study_scripts.py``. The script needs LeRobot,
so it runs in ``.venv-lerobot-act`` (``make lerobot-act``); without that venv the test skips with
one line, and fails under CI. ``BILATERAL_IL_STUDY_ROOT`` moves its demonstrations, checkpoints
and rows into a temporary folder, so the stored rows under studies/ are never touched."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VENV_PY = ROOT / ".venv-lerobot-act" / "bin" / "python"
STANDINS = ROOT / "tests" / "policies" / "lerobot_act_standins"
TINY = ["epochs=2", "steps_per_epoch=3", "batch_size=16", "dim_model=16", "n_heads=2", "dim_feedforward=16",
        "latent_dim=4", "seeds=0", "runs=1"]  # fmt: skip


def _digest() -> str:
    h = hashlib.sha256()
    for p in sorted([*(ROOT / "studies").glob("*.jsonl"), *(ROOT / "docs" / "results").glob("*.jsonl")]):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def test_the_lerobot_act_study_runs_in_tiny_settings(tmp_path) -> None:
    if not VENV_PY.is_file():  # make test builds it: under CI a missing venv fails (issue 27)
        if os.environ.get("CI"):
            pytest.fail(f"{VENV_PY} is missing: make test builds it (make lerobot-act)")
        pytest.skip("no .venv-lerobot-act (make lerobot-act; make test builds it)")
    before = _digest()
    subprocess.run(
        [sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(tmp_path / "data"),
         "--no-progress", "--heights-mm", "19", "45", "70", "--trials-per-height", "2", "--duration-s", "6"],
        check=True, capture_output=True,
    )  # fmt: skip
    env = dict(os.environ, BILATERAL_IL_STUDY_ROOT=str(tmp_path), BILATERAL_IL_STUDY_RUN_S="4",
               PYTHONPATH=f"{ROOT / 'src'}{os.pathsep}{STANDINS}", OMP_NUM_THREADS="1")  # fmt: skip

    def study(*args: str) -> str:
        r = subprocess.run([str(VENV_PY), str(ROOT / "studies" / "issue24_lerobot_act.py"), *args], cwd=ROOT,
                           env=env, capture_output=True, text=True, timeout=900)  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
        return r.stdout

    study("asis", *TINY, "input_noise_std=0", "select=last")  # the loop before issue 24
    study("sel", *TINY, "input_noise_std=0.05", "select=val", "selectby=dev", "snapshots=2", "select_runs=1",
          "valname=val", "lastname=last", "exec=m0.1,chunk")  # fmt: skip
    rows = [json.loads(line) for line in (tmp_path / "issue24_lerobot_act.jsonl").read_text().splitlines()]
    names = ["asis", "val", "val@m0.1", "val@chunk", "last", "last@m0.1", "last@chunk", "sel", "sel@m0.1",
             "sel@chunk"]  # fmt: skip
    assert [r["name"] for r in rows] == names
    modes = ["ensemble m=0.01", "ensemble m=0.1", "queue n_action_steps=10"]
    assert [r["execution"] for r in rows[1:4]] == modes
    for r in rows:
        for command in ("conv", "fb"):
            d = r["dev"][command]
            assert d["n"] == 3 and 0 <= d["strict"] <= d["loose"] <= d["n"]  # 3 dev heights x 1 seed
        assert {"commit", "dirty", "command", "machine", "load_average_start"} <= set(r["provenance"])
    assert rows[0]["training"]["select"] == "last" and rows[0]["training"]["input_noise_std"] == 0
    assert rows[4]["training"]["select"] == "last" and rows[4]["scored_from"] == "snapshots/epoch_0002"
    race = rows[7]["race"]
    assert [c["candidate"] for c in race["candidates"]] == ["val", "epoch_0001", "epoch_0002"]
    assert race["runs_scored"] == 3 * 6 and rows[7]["selection"]["snapshots"] == 2  # 3 candidates x 3 x 2
    table = study("--table")
    assert "| asis |" in table and "| sel@chunk |" in table and "race=dev" in table
    assert _digest() == before  # the stored rows are untouched
