"""The one guard of every command's output folder (issue 26): never an input, never a user's
folder or another kind of output, never through a link, one writer at a time, and an
interrupted --overwrite leaves the old folder whole."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io as std_io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bilateral_il import io
from bilateral_il.cli import main
from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.training.synthetic import synthetic_episodes

SRC = str(Path(__file__).resolve().parents[2] / "src")
TINY_TRAIN = ["--epochs", "1", "--hidden-size", "4", "--layers", "1", "--device", "cpu", "--no-progress"]


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too) with its bytes: to show nothing changed."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A tiny dataset, a model trained on it, a teleop output and a user's own folder."""
    base = tmp_path_factory.mktemp("guard")
    data = base / "demos"
    with DatasetWriter(data) as w:
        for ep in synthetic_episodes(3, duration_s=1.0, seed=4):
            w.add_episode(ep.columns, ep.meta)
    model = base / "model"
    assert main(["train", "--data", str(data), "--out", str(model), "--model", "s2m", *TINY_TRAIN]) == 0
    teleop = base / "teleop"
    assert main(["teleop", "--duration-s", "0.05", "--out", str(teleop), "--no-progress"]) == 0
    mine = base / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    io.release_locks()
    return {"data": data, "model": model, "teleop": teleop, "mine": mine, "base": base}


def run_args(model, out, *extra):
    return ["run", "--model", str(model), "--out", str(out), "--duration-s", "0.05", "--no-progress", *extra]


@pytest.mark.parametrize("where", ["same", "inside", "parent"])
def test_run_never_writes_over_its_model(world, where, capsys):
    model = world["model"]
    before = snapshot(world["base"])
    out = {"same": model, "inside": model / "checkpoint" / "x", "parent": world["base"]}[where]
    assert main(run_args(model, out, "--overwrite")) == 2
    line = one_error_line(capsys)
    assert "input --model" in line
    assert snapshot(world["base"]) == before


def test_overwrite_replaces_only_the_same_kind_of_output(world, capsys):
    before = snapshot(world["data"])
    assert main(["teleop", "--duration-s", "0.05", "--out", str(world["data"]), "--overwrite"]) == 2
    assert "'dataset' folder, not a 'teleop' one" in one_error_line(capsys)
    assert snapshot(world["data"]) == before
    model_before = snapshot(world["model"])
    assert main(run_args(world["model"], world["teleop"], "--overwrite")) == 2  # a teleop folder
    assert "not a 'run' one" in one_error_line(capsys)
    assert snapshot(world["model"]) == model_before


@pytest.mark.parametrize("target", ["data", "mine", "teleop", "inside-data"])
def test_train_out_follows_the_marker_rule(world, target, capsys):
    out = world["data"] / "runs" if target == "inside-data" else world[target]
    before = snapshot(world["base"])
    code = main(["train", "--data", str(world["data"]), "--out", str(out), "--model", "s2m", *TINY_TRAIN])
    assert code == 2
    one_error_line(capsys)
    assert snapshot(world["base"]) == before


def test_train_out_a_file_is_one_line(world, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    code = main(["train", "--data", str(world["data"]), "--out", str(afile), "--model", "s2m", *TINY_TRAIN])
    assert code == 2 and "not a folder" in one_error_line(capsys)
    assert afile.read_text() == "x"


def test_reproduce_into_a_dataset_is_refused_and_leaves_nothing(world, capsys):
    before = snapshot(world["data"])
    assert main(["reproduce", "--preset", "tiny", "--out", str(world["data"]), "--no-video"]) == 2
    one_error_line(capsys)
    assert snapshot(world["data"]) == before  # no preset.json


def test_plot_follows_the_marker_rule_and_replaces_its_own_folder(world, tmp_path, capsys):
    before = snapshot(world["base"])
    for out in (world["data"], world["mine"], world["data"] / "figs"):
        assert main(["plot", str(world["data"]), "--out", str(out)]) == 2
        one_error_line(capsys)
    assert snapshot(world["base"]) == before
    figs = tmp_path / "figs"
    assert main(["plot", str(world["data"]), "--out", str(figs), "--episodes", "0"]) == 0
    assert main(["plot", str(world["data"]), "--out", str(figs), "--episodes", "0"]) == 2  # no --overwrite
    assert "--overwrite" in one_error_line(capsys)
    assert main(["plot", str(world["data"]), "--out", str(figs), "--episodes", "1", "--overwrite"]) == 0
    assert io.read_marker(figs)["kind"] == "plot"


def test_an_out_symlink_is_refused_and_no_temporary_link_is_left(world, tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(world["teleop"])
    before = snapshot(world["teleop"])
    assert main(["teleop", "--duration-s", "0.05", "--out", str(link), "--overwrite"]) == 2
    assert "symbolic link" in one_error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link"]
    assert link.is_symlink() and snapshot(world["teleop"]) == before


@pytest.mark.parametrize("out", ["", "/proc/x"])
def test_an_unwritable_or_empty_out_is_one_line(out, capsys):
    assert main(["teleop", "--duration-s", "0.05", "--out", out, "--no-progress"]) == 2
    one_error_line(capsys)


def test_a_second_writer_on_the_same_out_is_refused(tmp_path, capsys):
    out = tmp_path / "t"
    fd = os.open(io.lock_path(out), os.O_RDWR | os.O_CREAT)  # another process's teleop holds it
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert main(["teleop", "--duration-s", "0.05", "--out", str(out), "--no-progress"]) == 2
        assert "another writer" in one_error_line(capsys)
        assert not out.exists()
    finally:
        os.close(fd)
    assert main(["teleop", "--duration-s", "0.05", "--out", str(out), "--no-progress"]) == 0


def test_a_second_run_on_the_same_out_is_refused(world, tmp_path, capsys):
    """``run`` takes the same per-folder lock as ``teleop`` (issue 26 probe 9: two at once on
    one --out both exited 0, the second replacing the first)."""
    out = tmp_path / "r"
    fd = os.open(io.lock_path(out), os.O_RDWR | os.O_CREAT)  # another process's run holds it
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert main(run_args(world["model"], out)) == 2
        assert "another writer" in one_error_line(capsys)
        assert not out.exists()
        assert main(run_args(world["model"], out, "--overwrite")) == 2  # --overwrite does not break it
        assert "another writer" in one_error_line(capsys)
    finally:
        os.close(fd)
    assert main(run_args(world["model"], out)) == 0
    io.release_locks()


def _locked(folder: Path) -> bool:
    """Whether some process holds ``folder``'s writer lock."""
    try:
        fd = os.open(io.lock_path(folder), os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def test_two_teleops_at_once_on_one_out_the_second_is_refused(tmp_path):
    """Two real teleops on one --out: the second (with --overwrite, even) is refused in one
    line while the first runs, and the first writes its output whole."""
    out = tmp_path / "t"
    base = [sys.executable, "-m", "bilateral_il.cli", "teleop", "--out", str(out), "--no-progress"]
    first = subprocess.Popen([*base, "--device", "sim-realtime", "--duration-s", "30"], env=_child_env(),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and first.poll() is None and not _locked(out):
            time.sleep(0.05)
        assert _locked(out), first.stderr.read() if first.poll() is not None else "no lock taken"
        second = subprocess.run([*base, "--duration-s", "0.05", "--overwrite"], env=_child_env(),
                                capture_output=True, text=True, timeout=60)  # fmt: skip
        first.send_signal(signal.SIGTERM)  # ends the first one's ticks; it writes what it ran
        _, first_err = first.communicate(timeout=40)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert second.returncode == 2, second.stderr
    err = second.stderr.strip().splitlines()
    assert len(err) == 1 and "another writer" in err[0], err
    assert first.returncode == 143, first_err
    assert json.loads((out / "summary.json").read_text())["ended_by"] == "SIGTERM"  # the first one's


def test_ray_options_need_the_ray_executor(tmp_path, capsys):
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r"), "--ray-shared-fs"]) == 2
    assert "--executor ray" in one_error_line(capsys)
    assert not (tmp_path / "r").exists()


def test_collect_append_refuses_a_link_out_of_the_dataset(tmp_path, capsys):
    data = tmp_path / "demos"
    with DatasetWriter(data) as w:
        for ep in synthetic_episodes(1, duration_s=0.5, seed=4):
            w.add_episode(ep.columns, ep.meta)
    outside = tmp_path / "outside"
    (data / "meta" / "episodes").rename(outside)
    (data / "meta" / "episodes").symlink_to(outside)
    before = snapshot(outside)
    args = ["collect", "--out", str(data), "--append", "--heights-mm", "45", "--trials-per-height", "1",
            "--duration-s", "0.05", "--no-progress"]  # fmt: skip
    assert main(args) == 2
    assert "outside the dataset" in one_error_line(capsys)
    assert snapshot(outside) == before
    assert main(["info", str(data)]) == 2  # readers refuse it too
    one_error_line(capsys)


def _child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
            "OMP_NUM_THREADS": "1"}  # fmt: skip


def test_a_killed_collect_overwrite_leaves_the_old_dataset_whole(tmp_path):
    data = tmp_path / "demos"
    base = ["collect", "--out", str(data), "--heights-mm", "45", "--duration-s", "0.2", "--batch-size", "1",
            "--no-progress"]  # fmt: skip
    assert main([*base, "--trials-per-height", "2"]) == 0
    before = snapshot(data)
    cmd = [sys.executable, "-m", "bilateral_il.cli", *base, "--trials-per-height", "400", "--overwrite"]
    child = subprocess.Popen(cmd, env=_child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    staged = []
    while time.monotonic() < deadline and child.poll() is None and len(staged) < 2:
        staged = list(tmp_path.glob(".demos.staging-*/meta/episodes/chunk-*/file-*.parquet"))
        time.sleep(0.02)
    assert child.poll() is None and len(staged) >= 2, child.stderr.read().decode()
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=30)
    assert snapshot(data) == before  # the old dataset, whole; the new episodes were aside
    assert len(load_dataset(data).episodes) == 2
    assert main([*base, "--trials-per-height", "1", "--overwrite"]) == 0  # the next writer tidies up
    assert len(load_dataset(data).episodes) == 1
    assert not list(tmp_path.glob(".demos.staging-*"))


def _metrics_rows(path: Path) -> list[dict]:
    return [json.loads(r) for r in path.read_text().splitlines() if r.strip()]


def _coherent(run: Path) -> None:
    """The run folder's checkpoint and metrics.jsonl describe the same run."""
    results = json.loads((run / "checkpoint" / "config.json").read_text())["results"]
    rows = _metrics_rows(run / "metrics.jsonl")
    assert [r["epoch"] for r in rows] == list(range(1, results["epochs"] + 1))
    vals = {r["epoch"]: r["val_loss"] for r in rows if "val_loss" in r}
    assert vals[results["best_epoch"]] == results["best_val_loss"] == min(vals.values())


def test_a_killed_train_overwrite_keeps_the_old_checkpoint_with_its_own_metrics(world, tmp_path):
    """Issue 26 probe 3: the new run's metrics go aside (metrics.jsonl.new) until its checkpoint
    lands, so a SIGKILL leaves the old checkpoint and the old metrics, matching."""
    run = tmp_path / "run"
    base = ["train", "--data", str(world["data"]), "--out", str(run), "--model", "s2m", "--hidden-size", "4",
            "--layers", "1", "--device", "cpu", "--no-progress", "--select-by", "val"]  # fmt: skip
    assert main([*base, "--epochs", "6"]) == 0
    io.release_locks()
    _coherent(run)
    before = snapshot(run)
    cmd = [sys.executable, "-m", "bilateral_il.cli", *base, "--epochs", "100000", "--overwrite"]
    child = subprocess.Popen(cmd, env=_child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline, seen = time.monotonic() + 60, []
    try:
        while time.monotonic() < deadline and child.poll() is None and len(seen) < 7:
            for name in ("metrics.jsonl.new", "metrics.jsonl"):  # where the new run writes its rows
                with contextlib.suppress(OSError, ValueError):
                    rows = _metrics_rows(run / name)
                    if name == "metrics.jsonl.new" or (run / name).read_bytes() != before["metrics.jsonl"]:
                        seen = rows
                        break
            time.sleep(0.01)
        assert child.poll() is None and len(seen) >= 7, child.stderr.read().decode()  # past epoch 5's state
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    after = snapshot(run)
    for name, data in before.items():
        assert after.get(name) == data, name  # the old checkpoint and the old metrics, byte for byte
    _coherent(run)


class _Killed(BaseException):
    """Stands for a SIGKILL in this process: nothing after it runs (no finish, no checkpoint)."""


def test_a_killed_train_overwrite_resumes_into_its_own_metrics(world, tmp_path, monkeypatch):
    """The killed --overwrite's rows stay aside with its resume state; --resume goes on there and
    lands them with the new checkpoint (no row of the old run among them)."""
    from bilateral_il.training import loop, trainer

    run = tmp_path / "run"
    base = ["train", "--data", str(world["data"]), "--out", str(run), "--model", "s2m", "--hidden-size", "4",
            "--layers", "1", "--device", "cpu", "--no-progress", "--select-by", "val"]  # fmt: skip
    assert main([*base, "--epochs", "6", "--seed", "1"]) == 0
    io.release_locks()
    before = snapshot(run)
    real, calls = trainer._train_epoch, []

    def dies_at_epoch_7(*args, **kwargs):
        calls.append(1)
        if len(calls) == 7:
            raise _Killed
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer, "_train_epoch", dies_at_epoch_7)
    with pytest.raises(_Killed):
        main([*base, "--epochs", "8", "--overwrite"])
    io.release_locks()
    monkeypatch.setattr(trainer, "_train_epoch", real)
    assert all(snapshot(run).get(k) == v for k, v in before.items())  # the old run, whole
    assert [r["epoch"] for r in _metrics_rows(run / loop.PENDING_METRICS_FILE)] == list(range(1, 7))
    assert main([*base, "--epochs", "8", "--resume"]) == 0
    io.release_locks()
    assert not (run / loop.PENDING_METRICS_FILE).exists()
    _coherent(run)
    assert json.loads((run / "checkpoint" / "config.json").read_text())["results"]["epochs"] == 8
    # a pending file without the resume state's own row (an --overwrite killed before its first
    # state, over an interrupted run's state) is not that run's: dropped, metrics.jsonl goes on
    (run / loop.PENDING_METRICS_FILE).write_text('{"epoch": 1, "time_s": 0.5}\n{"epoch": 2, "ti')
    assert loop._resumed_metrics(run, 5, 1.25) == run / "metrics.jsonl"
    assert not (run / loop.PENDING_METRICS_FILE).exists()
    (run / loop.PENDING_METRICS_FILE).write_text('{"epoch": 5, "time_s": 1.25}\n')
    assert loop._resumed_metrics(run, 5, 1.25) == run / loop.PENDING_METRICS_FILE


def test_disk_full_is_one_line_and_keeps_the_old_output(world, tmp_path, monkeypatch, capsys):
    out = tmp_path / "t"
    assert main(["teleop", "--duration-s", "0.05", "--out", str(out), "--no-progress"]) == 0
    before = snapshot(out)
    capsys.readouterr()

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(out))

    monkeypatch.setattr(np, "savez_compressed", full)
    assert main(["teleop", "--duration-s", "0.05", "--out", str(out), "--overwrite", "--no-progress"]) == 2
    assert "no space left" in one_error_line(capsys)
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")) == ["t"]


def test_closed_stdin_on_a_prompting_collect_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdin", std_io.StringIO(""))
    args = ["collect", "--device", "touch", "--master", "m", "--slave", "s", "--out", str(tmp_path / "d"),
            "--heights-mm", "45", "--trials-per-height", "1"]  # fmt: skip
    assert main(args) == 2
    assert "standard input is closed" in one_error_line(capsys)


def test_a_broken_pipe_is_one_line(world):
    cmd = [sys.executable, "-m", "bilateral_il.cli", "info", str(world["data"])]
    child = subprocess.Popen(cmd, env=_child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    child.stdout.close()  # `info ds | head -0`
    err = child.stderr.read().decode().strip().splitlines()
    assert child.wait(timeout=60) == 2
    assert len(err) == 1 and "broken pipe" in err[0], err


@pytest.mark.parametrize(
    "option",
    ["--operator-option=modulation_frac=abc", "--sim-option=contact_solref=[0.1]",
     "--sim-option=encoder_counts_per_rev=1.5", "--operator-option=period_s=[1,2,3]"],
)  # fmt: skip
def test_a_typed_option_of_the_wrong_type_is_one_line(option, tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["collect", "--out", str(out), "--duration-s", "0.05", option]) == 2
    assert "expected" in one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize(
    "args",
    [["evaluate", "--seeds", "100000000"], ["run", "--trials", "1000000"], ["teleop", "--duration-s", "1e7"],
     ["train", "--data", "d", "--hidden-size", "100000000"]],
)  # fmt: skip
def test_sizes_beyond_their_bound_are_one_line(args, tmp_path, capsys):
    if args[0] in ("run", "evaluate"):
        args = [*args, "--model", "m"]
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    assert "must be" in one_error_line(capsys)


def test_a_size_beyond_free_memory_is_one_line_before_work(world, tmp_path, monkeypatch, capsys):
    from bilateral_il.commands import _common

    monkeypatch.setattr(_common, "available_memory", lambda: 2**20)  # 1 MiB free
    out = tmp_path / "o"
    assert main(run_args(world["model"], out, "--trials", "100")) == 2
    assert "GiB of memory" in one_error_line(capsys)
    assert not out.exists()
