"""studies/issue27_batches.py (quoted by docs/lerobot.md) still runs: LeRobot's data path and our
trainer's windows compared on a tiny recording. Every unpadded frame of every sample must be equal
(the script's own verdict is what the doc quotes), the chunk's pad flags must match our episode
ends, and the stored rows are never touched. Runs in ``.venv-lerobot-act`` (``make lerobot-act``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from lerobot_helpers import ROOT, VENV_BIN, lerobot_env, require_lerobot_venv

pytestmark = pytest.mark.no_realtime


def test_lerobots_batches_are_our_windows(tmp_path) -> None:
    require_lerobot_venv()
    data = tmp_path / "data"
    subprocess.run(
        [sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(data), "--no-progress",
         "--heights-mm", "19", "45", "70", "--trials-per-height", "1", "--duration-s", "4"],
        check=True, capture_output=True,
    )  # fmt: skip
    stored = (ROOT / "docs" / "results" / "issue27-batches.jsonl").read_bytes()
    out = tmp_path / "rows.jsonl"
    env = lerobot_env(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "lerobot_plugins" / "lerobot_policy_bilateral"),
                                         env["PYTHONPATH"]])  # fmt: skip
    script = ROOT / "studies" / "issue27_batches.py"
    r = subprocess.run([str(VENV_BIN / "python"), str(script), str(data), "[0,2]", "3", "0", str(out)],
                       env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["samples"] == 3 * 128 and row["lerobot_episodes"] == 2 and row["lerobot_frames"] == 2 * 4000
    assert row["samples_with_an_inner_difference"] == 0 and row["inner_frames_max_abs_diff"] < 1e-5
    assert row["chunk_pad_flag_mismatches"] == 0
    # 4 s episodes: a chunk of 10 steps of 20 ms runs past the end from 3.8 s on (5 % of the frames)
    assert 0 < row["samples_with_a_padded_chunk_step"] < 0.2 * row["samples"]
    assert {"commit", "dirty", "command", "machine"} <= set(row["provenance"])
    assert (ROOT / "docs" / "results" / "issue27-batches.jsonl").read_bytes() == stored
