"""LeRobot 0.4.4's own ``LeRobotDataset`` opens what ``DatasetWriter`` writes.

lerobot is not a dependency of the package: its pins clash with ours. ``make test`` builds
``.venv-lerobot`` (tests/datasets/lerobot-requirements.txt: lerobot 0.4.4 and its reader's
dependencies on the CPU torch 2.13.0, torchvision replaced by a stand-in that raises on any
use) and the test runs this file there in a subprocess. In CI (``CI`` set) a missing venv is
a failure, elsewhere a skip. By hand::

    export PYTHONPATH=src:tests/datasets/lerobot_standins
    .venv-lerobot/bin/python tests/datasets/test_datasets_lerobot_compat.py
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.signals import COLUMNS, DEMO_COLUMNS

AUTONOMOUS = [c for c in DEMO_COLUMNS if c != "action"] + [
    "command.state",
    "prediction.slave",
    "prediction.master",
]


def _record(rng: np.random.Generator, columns: list[str], length: int) -> dict[str, np.ndarray]:
    rec = {c: rng.standard_normal((length, *COLUMNS[c].shape)) for c in columns}
    for c in ("prediction.slave", "prediction.master"):
        if c in rec:
            rec[c][:20] = np.nan  # no prediction before the first policy step
    return rec


def check_lerobot_reads(tmp: Path) -> list[str]:
    """Write two small datasets and read them back with LeRobot; return what was checked."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    done = []
    rng = np.random.default_rng(7)
    for name, columns in (("demo", list(DEMO_COLUMNS)), ("autonomous", AUTONOMOUS)):
        root = tmp / name
        records = [_record(rng, columns, n) for n in (50, 30, 40)]
        with DatasetWriter(root) as w:
            w.add_episode(records[0], {"paper_height_mm": 45.0, "seed": 0})
            w.add_episode(records[1], {"paper_height_mm": 19.0, "seed": 1}, task="other task")
        with DatasetWriter(root, append=True) as w:  # resume, as LeRobot resumes recording
            w.add_episode(records[2], {"paper_height_mm": 70.0, "seed": 2})

        meta = LeRobotDatasetMetadata(f"local/{name}", root=root)
        assert meta.total_episodes == 3 and meta.total_frames == 120 and meta.fps == 1000
        assert meta.stats is not None and meta.stats["observation.state"]["mean"].shape == (9,)
        assert meta.get_task_index("other task") == 1
        ds = LeRobotDataset(f"local/{name}", root=root)
        assert len(ds) == 120 and ds.num_episodes == 3
        starts = [0, 50, 80]
        for ep, rec in enumerate(records):
            for frame in (0, len(rec["observation.state"]) - 1):
                item = ds[starts[ep] + frame]
                assert item["episode_index"].item() == ep and item["frame_index"].item() == frame
                assert item["task"] == ("other task" if ep == 1 else "draw arcs through A and B")
                for c in columns:
                    # LeRobot's hf_transform_to_torch makes torch.tensor(list) = float32
                    want = torch.tensor(rec[c][frame].tolist(), dtype=torch.float32)
                    got = item[c].reshape(-1)
                    assert torch.equal(got, want) or (c.startswith("prediction") and frame < 20)
        # beneath the torch transform, LeRobot's Arrow table holds our float64 bits
        table = ds.hf_dataset.with_format("arrow")[:]
        for c in columns:
            got = table.column(c).combine_chunks()
            got = got.flatten() if hasattr(got, "flatten") else got
            want = np.concatenate([r[c] for r in records]).reshape(-1)
            assert got.to_numpy(zero_copy_only=False).tobytes() == want.tobytes(), (name, c)
        done.append(
            f"{name}: LeRobotDataset len={len(ds)} episodes={ds.num_episodes}; items equal "
            "(float32 by LeRobot's torch transform); Arrow columns float64 bit-exact"
        )

        # delta_timestamps use meta/episodes' dataset_from_index/dataset_to_index for padding
        ds = LeRobotDataset(f"local/{name}", root=root, delta_timestamps={"observation.state": [-0.001, 0.0]})
        item = ds[50]  # first frame of episode 1: the previous frame is padding
        assert item["observation.state_is_pad"].tolist() == [True, False]
        # the subset reader (episodes=[...]) filters by episode_index with predicate pushdown
        ds = LeRobotDataset(f"local/{name}", root=root, episodes=[2])
        assert len(ds) == 40 and ds[0]["episode_index"].item() == 2
        done.append(f"{name}: delta_timestamps padding and episodes=[2] subset ok")
        load_dataset(root)  # and our own reader still accepts it
    return done


REPO = Path(__file__).resolve().parents[2]
LEROBOT_PYTHON = REPO / ".venv-lerobot" / "bin" / "python"
STANDINS = Path(__file__).resolve().parent / "lerobot_standins"


def test_lerobot_dataset_reads_our_files(tmp_path: Path) -> None:
    import subprocess

    import pytest

    if not LEROBOT_PYTHON.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{LEROBOT_PYTHON} is missing: make test builds it")
        pytest.skip("LeRobot venv not built (make test builds .venv-lerobot)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO / "src"), str(STANDINS)]),
           "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp_path / "hf")}  # fmt: skip
    cmd = [str(LEROBOT_PYTHON), __file__]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and "lerobot check passed" in proc.stderr, proc.stdout + proc.stderr
    assert "LeRobotDataset len=120" in proc.stdout


if __name__ == "__main__":
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    with tempfile.TemporaryDirectory() as d:
        os.environ.setdefault("HF_HOME", str(Path(d) / "hf"))
        for line in check_lerobot_reads(Path(d)):
            print(line)
    print("lerobot check passed", file=sys.stderr)
