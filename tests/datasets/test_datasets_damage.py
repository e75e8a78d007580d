"""Damaged datasets are refused with one line naming the file and field (exit code 2);
an interrupted or killed writer leaves a readable dataset of its finished episodes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bilateral_il import cli
from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.datasets import writer as writer_mod
from bilateral_il.signals import COLUMNS, DEMO_COLUMNS

DATA0 = "data/chunk-000/file-000.parquet"


def record(seed: int, length: int = 500) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {c: rng.standard_normal((length, *COLUMNS[c].shape)) for c in DEMO_COLUMNS}


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    root = tmp_path / "demos"
    with DatasetWriter(root) as w:
        for s in (1, 2):
            w.add_episode(record(s), {"paper_height_mm": 45.0, "seed": s})
    return root


def cli_error(root: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``bilateral-il info root``; expect exit 2 and return the one error line."""
    assert cli.main(["info", str(root)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("bilateral-il info: error: ")
    return lines[0].removeprefix("bilateral-il info: error: ")


def rewrite_data(root: Path, name: str, values: pa.Array) -> None:
    path = root / DATA0
    table = pq.read_table(path)
    i = table.column_names.index(name)
    table = table.set_column(i, pa.field(name, values.type), values)
    pq.write_table(table, path)


def test_truncated_parquet_is_refused(dataset: Path, capsys) -> None:
    path = dataset / "data/chunk-000/file-001.parquet"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    msg = cli_error(dataset, capsys)
    assert msg.startswith("data/chunk-000/file-001.parquet: cannot read parquet")
    assert "truncated or corrupt" in msg


def test_wrong_shape_is_refused(dataset: Path, capsys) -> None:
    flat = pa.array(np.zeros(500 * 8))
    rewrite_data(dataset, "action", pa.FixedSizeListArray.from_arrays(flat, 8))
    msg = cli_error(dataset, capsys)
    assert msg == f"{DATA0}: column 'action' has shape (8,), expected (9,)"


def test_nan_is_refused(dataset: Path, capsys) -> None:
    values = record(1)["observation.state"].copy()
    values[12, 6] = np.nan  # τ1 of the slave at frame 12
    flat = pa.array(values.reshape(-1))
    rewrite_data(dataset, "observation.state", pa.FixedSizeListArray.from_arrays(flat, 9))
    msg = cli_error(dataset, capsys)
    assert msg == (
        f"{DATA0}: column 'observation.state' has a non-finite value (nan) at frame 12, channel 'tau1_nm'"
    )


def test_missing_column_and_file_are_refused(dataset: Path, capsys) -> None:
    table = pq.read_table(dataset / DATA0).drop_columns(["truth.pen_tip_m"])
    pq.write_table(table, dataset / DATA0)
    assert cli_error(dataset, capsys) == f"{DATA0}: column 'truth.pen_tip_m' is missing"
    (dataset / DATA0).unlink()
    assert cli_error(dataset, capsys) == f"{DATA0}: file is missing"


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda i: i.update(fps=30), "meta/info.json: field 'fps' is 30, expected 1000"),
        (
            lambda i: i["features"].update(extra={"dtype": "float64", "shape": [1], "names": None}),
            "meta/info.json: unknown feature 'extra' (not in bilateral_il.signals.COLUMNS)",
        ),
        (
            lambda i: i["features"]["action"].update(names=["a"] * 9),
            "meta/info.json: feature 'action' has names",
        ),
    ],
)
def test_bad_info_is_refused(dataset: Path, capsys, edit, expected: str) -> None:
    path = dataset / "meta/info.json"
    info = json.loads(path.read_text())
    edit(info)
    path.write_text(json.dumps(info))
    assert cli_error(dataset, capsys).startswith(expected)


def test_cli_subprocess_exit_code_and_one_line(dataset: Path) -> None:
    (dataset / "meta/stats.json").write_text("{not json")
    proc = subprocess.run(
        [sys.executable, "-m", "bilateral_il.cli", "info", str(dataset)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert proc.stderr.startswith("bilateral-il info: error: meta/stats.json: not valid JSON")


def test_interrupt_during_commit_keeps_finished_episodes(tmp_path: Path, monkeypatch) -> None:
    root = tmp_path / "demos"
    real = writer_mod._write_parquet_atomic

    def interrupted(path: Path, table: pa.Table) -> None:
        if "episodes" in str(path) and path.name == "file-002.parquet":
            raise KeyboardInterrupt  # Ctrl-C just before the 3rd episode's commit
        real(path, table)

    monkeypatch.setattr(writer_mod, "_write_parquet_atomic", interrupted)
    with pytest.raises(KeyboardInterrupt), DatasetWriter(root) as w:
        for s in range(5):
            w.add_episode(record(s, 100), {"seed": s})
    ds = load_dataset(root)
    assert [e.meta["seed"] for e in ds.episodes] == [0, 1]
    assert not list(root.rglob(".*.tmp"))
    monkeypatch.undo()
    with DatasetWriter(root, append=True) as w:  # the orphan data file of ep 2 is tidied away
        assert w.add_episode(record(7, 100), {"seed": 7}) == 2
    ds = load_dataset(root)
    assert [e.meta["seed"] for e in ds.episodes] == [0, 1, 7]
    assert ds.episodes[2].columns["action"].tobytes() == record(7, 100)["action"].tobytes()


def test_leftovers_of_a_killed_writer_are_ignored_then_tidied(dataset: Path) -> None:
    # as if killed after writing episode 2's data file but before its commit,
    # while an atomic write was half done, and before info.json was updated
    data = dataset / "data/chunk-000"
    (data / "file-002.parquet").write_bytes((data / "file-001.parquet").read_bytes())
    (data / ".file-003.parquet.abc.tmp").write_bytes(b"PAR1 half")
    info = json.loads((dataset / "meta/info.json").read_text())
    info["total_episodes"] = 1
    (dataset / "meta/info.json").write_text(json.dumps(info))
    assert len(load_dataset(dataset).episodes) == 2
    with DatasetWriter(dataset, append=True):
        pass
    assert sorted(p.name for p in data.iterdir()) == ["file-000.parquet", "file-001.parquet"]
    assert json.loads((dataset / "meta/info.json").read_text())["total_episodes"] == 2


KILLED_WRITER = textwrap.dedent(
    """
    import sys, numpy as np
    from bilateral_il.datasets import DatasetWriter
    from bilateral_il.signals import COLUMNS, DEMO_COLUMNS
    with DatasetWriter(sys.argv[1]) as w:
        for s in range(1000):
            rng = np.random.default_rng(s)
            rec = {c: rng.standard_normal((2000,) + COLUMNS[c].shape) for c in DEMO_COLUMNS}
            i = w.add_episode(rec, {"seed": s})
            print(f"committed {i}", flush=True)
    """
)


def test_sigkilled_writer_leaves_readable_dataset(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(root)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        deadline = time.monotonic() + 60
        for line in proc.stdout:
            if line.strip() == "committed 1" or time.monotonic() > deadline:
                break
        proc.send_signal(signal.SIGKILL)  # in the middle of episode 2 (or just after it)
    finally:
        proc.kill()
        proc.wait(timeout=30)
        proc.stdout.close()
    ds = load_dataset(root)
    assert len(ds.episodes) >= 2
    for ep in ds.episodes:
        rng = np.random.default_rng(ep.meta["seed"])
        want = {c: rng.standard_normal((2000, *COLUMNS[c].shape)) for c in DEMO_COLUMNS}
        assert all(ep.columns[c].tobytes() == want[c].tobytes() for c in DEMO_COLUMNS)
    with DatasetWriter(root, append=True) as w:  # the lock died with the process
        assert w.add_episode(record(0, 10), {"seed": 0}) == len(ds.episodes)
    assert len(load_dataset(root).episodes) == len(ds.episodes) + 1
