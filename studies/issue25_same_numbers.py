"""Issue 25: the arcs give the same numbers before and after the task interface.

Compares two ``reproduce`` folders of the same preset, one made at a commit before the
interface and one after: every run cell (model, N, command, height, seed, protocol, verdict,
reason and every metric), the training rows, and every dataset file but ``meta/info.json``
(which gains the task's name). Usage::

    git worktree add /tmp/wt-old ac0762e
    PYTHONPATH=/tmp/wt-old/src python -m bilateral_il.cli reproduce --preset tiny --out /tmp/rep-old \
        --no-video
    python -m bilateral_il.cli reproduce --preset tiny --out /tmp/rep-new --no-video
    python studies/issue25_same_numbers.py /tmp/rep-old /tmp/rep-new \
        docs/results/tasks-2026-12-21/arcs-unchanged.json
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from bilateral_il.experiments.provenance import provenance
from bilateral_il.io import write_json_atomic


def _cells(res: dict) -> list[tuple]:
    return [(c["model"], c["n"], c["command"], c["height_mm"], c["seed"], c["protocol"], c["success"],
             c["reason"], json.dumps(c["metrics"], sort_keys=True)) for c in res["run_cells"]]  # fmt: skip


def _train(res: dict) -> list[tuple]:
    keys = ("model", "n", "epochs", "best_val_loss", "trivial_val_loss")
    return [tuple(t[k] for k in keys) for t in res["train_rows"]]


def _files(root: Path) -> dict[str, str]:
    return {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(root.rglob("*")) if f.is_file() and f.name != "info.json"}  # fmt: skip


def compare(old: Path, new: Path) -> dict:
    a = json.loads((old / "report" / "results.json").read_text())
    b = json.loads((new / "report" / "results.json").read_text())
    ca, cb = _cells(a), _cells(b)
    fa, fb = _files(old / "data"), _files(new / "data")
    return {
        "old": str(old), "new": str(new),
        "old_commit": a["settings"]["provenance"]["commit"],
        "new_commit": b["settings"]["provenance"]["commit"],
        "run_cells": len(ca), "run_cells_equal": ca == cb,
        "differing_cells": sum(x != y for x, y in zip(ca, cb, strict=False)) + abs(len(ca) - len(cb)),
        "train_rows": len(_train(a)), "train_rows_equal": _train(a) == _train(b),
        "dataset_files": len(fa), "dataset_files_equal": fa == fb,
    }  # fmt: skip


if __name__ == "__main__":
    old, new, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    row = compare(old, new) | {"provenance": provenance()}
    write_json_atomic(out, row)
    print(json.dumps({k: v for k, v in row.items() if k != "provenance"}))
