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
