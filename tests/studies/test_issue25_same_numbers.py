"""studies/issue25_same_numbers.py (quoted by docs/tasks.md) still runs and tells a change apart."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _folder(root: Path, success: bool, variance: float) -> Path:
    (root / "report").mkdir(parents=True)
    (root / "data" / "meta").mkdir(parents=True)
    (root / "data" / "meta" / "info.json").write_text(json.dumps({"task": root.name}))  # ignored
    (root / "data" / "episode.parquet").write_bytes(b"same bytes")
    cell = {"model": "s2sm", "n": 5, "command": "fb", "height_mm": 45.0, "seed": 7000, "protocol": "test",
            "success": success, "reason": "r", "metrics": {"variances": [variance]}}  # fmt: skip
    train = {"model": "s2sm", "n": 5, "epochs": 2, "best_val_loss": 0.1, "trivial_val_loss": 0.2}
    res = {"run_cells": [cell], "train_rows": [train], "settings": {"provenance": {"commit": root.name}}}
    (root / "report" / "results.json").write_text(json.dumps(res))
    return root


def test_same_numbers_compares_cells_rows_and_data(tmp_path):
    a = _folder(tmp_path / "a", True, 0.5)
    b = _folder(tmp_path / "b", True, 0.5)
    c = _folder(tmp_path / "c", True, 0.5000001)  # one metric moved in the 7th digit
    script = ROOT / "studies" / "issue25_same_numbers.py"
    for other, equal in ((b, True), (c, False)):
        out = tmp_path / f"{other.name}.json"
        cmd = [sys.executable, str(script), str(a), str(other), str(out)]
        subprocess.run(cmd, check=True, capture_output=True)
        row = json.loads(out.read_text())
        assert row["run_cells_equal"] is equal and row["differing_cells"] == (0 if equal else 1)
        assert row["train_rows_equal"] and row["dataset_files_equal"]
        assert row["provenance"]["command"]


def test_tables_count_strict_and_loose_runs_per_command(tmp_path):
    model = tmp_path / "model"
    (model / "checkpoint").mkdir(parents=True)
    config = {"model": {"kind": "act", "autoregression": 1}}
    (model / "checkpoint" / "config.json").write_text(json.dumps(config))

    def row(command, ok, surface):
        return {"command": command, "height_mm": 45.0, "surface": surface, "success": ok,
                "loose": {"success": True}, "strict": {"failed": [] if ok else ["force"]}}  # fmt: skip

    rows = [row("fb", True, "board"), row("fb", False, "foam"), row("conv", False, "board")]
    res = {"model": str(model), "task": "wipe", "protocol": "test", "rows": rows,
           "provenance": {"commit": "x"}}  # fmt: skip
    (tmp_path / "results.json").write_text(json.dumps(res))
    out = tmp_path / "tables"
    script = ROOT / "studies" / "issue25_tables.py"
    cmd = [sys.executable, str(script), str(out), str(tmp_path / "results.json")]
    subprocess.run(cmd, check=True, capture_output=True)
    summary = json.loads((out / "summary.json").read_text())
    fb = next(r for r in summary["rows"] if r["command"] == "fb")
    assert (fb["strict"], fb["loose"], fb["runs"], fb["failed"]) == (1, 2, 2, {"force": 1})
    assert fb["conditions"] == {"45/board": [1, 1], "45/foam": [0, 1]} and fb["provenance"] == {"commit": "x"}
    assert "| wipe | ACT | test | fb | 1/2 [" in (out / "summary.md").read_text()
