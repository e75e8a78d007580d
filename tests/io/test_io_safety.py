"""Atomic folders and the ownership marker: nothing on disk is lost to a kill or an --overwrite."""

from __future__ import annotations

import os

import pytest

from bilateral_il import io
from bilateral_il.cli import main
from bilateral_il.errors import UserError


def _fill(folder, text):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "a.txt").write_text(text)


def test_atomic_dir_swaps_in_one_step_and_leaves_nothing_behind(tmp_path):
    target = tmp_path / "ck"
    _fill(target, "old")
    with io.atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("new")
        assert (target / "a.txt").read_text() == "old"  # readers see the old one until the swap
    assert (target / "a.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]


def test_a_kill_between_the_fallback_renames_is_recovered(tmp_path, monkeypatch):
    target = tmp_path / "ck"
    _fill(target, "old")
    monkeypatch.setattr(io, "_exchange", lambda a, b: False)  # no renameat2 on this system
    real_replace, calls = os.replace, {"n": 0}

    def dying_replace(a, b):
        calls["n"] += 1
        if calls["n"] == 2:  # the new folder never moves in: as if SIGKILLed here
            raise SystemExit("killed")
        real_replace(a, b)

    monkeypatch.setattr(io.os, "replace", dying_replace)
    with pytest.raises(SystemExit), io.atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("new")
    monkeypatch.setattr(io.os, "replace", real_replace)
    assert not target.exists() and (tmp_path / ".ck.old").is_dir()
    io.recover_dir(target)
    assert (target / "a.txt").read_text() == "old"


def test_marker_guards_replacement(tmp_path):
    mine, theirs = tmp_path / "mine", tmp_path / "theirs"
    with io.atomic_dir(mine, marker="run") as tmp:
        (tmp / "x").write_text("1")
    _fill(theirs, "precious")
    assert io.read_marker(mine)["kind"] == "run" and io.read_marker(theirs) is None
    io.check_replaceable(mine)
    io.check_replaceable(tmp_path / "missing")
    with pytest.raises(UserError, match="not made by bilateral-il"):
        io.check_replaceable(theirs)


def test_overwrite_refuses_a_folder_this_tool_did_not_make(tmp_path, capsys):
    theirs = tmp_path / "thesis"
    _fill(theirs, "precious")
    code = main(["teleop", "--duration-s", "0.05", "--out", str(theirs), "--overwrite"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "not made by bilateral-il" in err[0], err
    assert (theirs / "a.txt").read_text() == "precious"
    out = tmp_path / "run"
    assert main(["teleop", "--duration-s", "0.05", "--out", str(out)]) == 0
    assert main(["teleop", "--duration-s", "0.05", "--out", str(out), "--overwrite"]) == 0


def test_dataset_overwrite_needs_the_marker(tmp_path):
    from bilateral_il.datasets import DatasetWriter
    from bilateral_il.training.synthetic import synthetic_episodes

    root = tmp_path / "demos"
    (ep,) = synthetic_episodes(1, duration_s=0.2, seed=0)
    with DatasetWriter(root) as w:
        w.add_episode(ep.columns, ep.meta)
    assert io.read_marker(root)["kind"] == "dataset"
    (root / io.MARKER_FILE).unlink()  # e.g. a LeRobot dataset made by another tool
    with pytest.raises(UserError, match="not made by bilateral-il"):
        DatasetWriter(root, overwrite=True)
