"""reproduce and sweep on a task other than the arcs, at tiny settings: the wipe (heights × surfaces)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bilateral_il.cli", *args],
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def test_reproduce_tiny_on_the_wipe(tmp_path):
    out = tmp_path / "rep"
    r = cli("reproduce", "--task", "wipe", "--preset", "tiny", "--out", str(out), "--no-video",
            "--workers", "1")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    info = json.loads((out / "data" / "meta" / "info.json").read_text())
    assert info["bilateral_il"]["task"] == "wipe"
    md = (out / "report" / "report.md").read_text()
    assert md.startswith("# bilateral-il on the wipe task") and "paper ✓" not in md
    results = json.loads((out / "report" / "results.json").read_text())
    preset = results["settings"]["preset"]
    assert preset["task"] == "wipe" and preset["test_surfaces"] == ["board", "foam", "sponge"]
    # the tiny preset's 2 test heights, each on the task's 3 test surfaces, 1 seed; the dev height on 2
    test = [c for c in results["run_cells"] if c["protocol"] == "test"]
    assert len(test) == 7 * 2 * 3 and all(c["metrics"]["strict"] is not None for c in test)
    assert {c["metrics"].get("surface") for c in test} == {"board", "foam", "sponge"}
    assert all("coverage" in c["metrics"]["fidelity"] for c in test)
    models = json.loads((out / "models" / "s2sm-n5-s0" / "checkpoint" / "config.json").read_text())
    assert models["task"]["name"] == "wipe"
