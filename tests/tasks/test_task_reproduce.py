"""reproduce and sweep on a task other than the arcs, at tiny settings: the wipe (heights × surfaces).

The command runs in this process (``bilateral_il.cli.main``); tests/e2e/test_pipeline_cli.py
runs ``reproduce`` through the interpreter's command line."""

from __future__ import annotations

import json

import pytest

from bilateral_il.cli import main

pytestmark = pytest.mark.slow


def test_reproduce_tiny_on_the_wipe(tmp_path, capsys):
    out = tmp_path / "rep"
    code = main(["reproduce", "--task", "wipe", "--preset", "tiny", "--out", str(out), "--no-video",
                 "--workers", "1"])  # fmt: skip
    assert code == 0, capsys.readouterr().err[-2000:]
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
