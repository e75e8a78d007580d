"""Whole-CLI cases of the fuzz suite (issue 26): ``python -m bilateral_il.cli`` in a process of
its own, on a damaged copy of the tiny dataset or checkpoint. Each must exit 2 with exactly
one line on stderr (no traceback, no warning) and leave its input folder byte for byte as the
damage left it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fuzz_helpers import CASES, snapshot

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip_tail(p: Path) -> None:  # the parquet footer
    data = bytearray(p.read_bytes())
    for i in range(1, 9):
        data[-i] ^= 0x5A
    p.write_bytes(bytes(data))


def _short_norm(p: Path) -> None:
    cfg = json.loads(p.read_text())
    cfg["normalization"]["s_std"] = cfg["normalization"]["s_std"][:5]
    p.write_text(json.dumps(cfg))


def _data_file(root: Path) -> Path:
    return sorted((root / "data").glob("chunk-*/file-*.parquet"))[0]


def _episodes_file(root: Path) -> Path:
    return sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))[0]


# (input, damage, command line: DS/CK for the damaged copy, OUT for an output folder)
CASES_CLI = {
    "info, data file truncated": ("ds", lambda r: _truncate(_data_file(r)), ["info", "DS"]),
    "train, episodes footer flipped": (
        "ds", lambda r: _flip_tail(_episodes_file(r)),
        ["train", "--data", "DS", "--out", "OUT", "--epochs", "1", "--hidden-size", "4", "--device", "cpu"],
    ),
    "plot, stats.json garbage": ("ds", lambda r: (r / "meta" / "stats.json").write_bytes(b"\x00{"),
                                 ["plot", "DS", "--out", "OUT"]),
    "run, weights truncated": ("ck", lambda r: _truncate(r / "model.safetensors"),
                               ["run", "--model", "CK", "--out", "OUT", "--duration-s", "0.05"]),
    "evaluate, normalisation shortened": ("ck", lambda r: _short_norm(r / "config.json"),
                                          ["evaluate", "--model", "CK", "--out", "OUT"]),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES_CLI))
def test_cli_on_damaged_input_exits_2_with_one_line(case, tiny_dataset, tiny_checkpoint, tmp_path):
    CASES["cli (subprocess)"] += 1
    kind, damage, argv = CASES_CLI[case]
    (tmp_path / "a" / "b").mkdir(parents=True)
    root = tmp_path / "a" / "b" / ("demos" if kind == "ds" else "ck")
    shutil.copytree(tiny_dataset if kind == "ds" else tiny_checkpoint, root, symlinks=True)
    damage(root)
    before = snapshot(root)
    out = tmp_path / "out"
    argv = [{"DS": str(root), "CK": str(root), "OUT": str(out)}.get(a, a) for a in argv]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-m", "bilateral_il.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)  # fmt: skip
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1 and f"bilateral-il {argv[0]}: error: " in lines[0], lines
    assert "usage:" not in proc.stderr and "unrecognized arguments" not in lines[0], lines
    assert snapshot(root) == before, f"{case}: the input was changed"
