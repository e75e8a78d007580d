"""A user's own task from an outside package (docs/tasks.md): installed with pip, found by name.

``short_arcs_pkg`` is a package of its own (pyproject.toml, an entry point in the group
``bilateral_il.tasks``); pip installs it into a temporary folder. ``collect`` runs the
installed ``bilateral-il`` in a fresh interpreter that has that folder on its path, as a
user's environment would have the package installed (entry point found by name); train, run
and evaluate on ``--task short-arcs`` then run in this process with the folder on
``sys.path`` (the same entry-point lookup; the task registry is restored afterwards), in tiny
settings. Without the package, the installed command does not know the task.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).parent / "short_arcs_pkg"
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The outside package, pip-installed (no index, no build isolation) into a folder."""
    root = tmp_path_factory.mktemp("plugin")
    src = root / "src"
    shutil.copytree(PKG, src)  # the build writes beside the sources; keep the repository clean
    target = root / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), str(src)], check=True)  # fmt: skip
    return target


def cli(site: Path, *argv: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(site), BILATERAL_IL_NO_PROGRESS="1")
    return subprocess.run([str(BIN / "bilateral-il"), *argv], env=env, capture_output=True, text=True,
                          timeout=300)  # fmt: skip


@pytest.fixture
def installed(site: Path, monkeypatch):
    """The package on this process's path, as installed; the task registry as it was afterwards."""
    from bilateral_il import progress
    from bilateral_il.tasks import TASKS

    items, loaded = dict(TASKS._items), TASKS._loaded
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", str(site))  # for any worker process a command starts
    monkeypatch.setenv(progress.ENV, "1")
    TASKS._loaded = False  # look up the entry points again, now with the package on the path
    yield site
    TASKS._items.clear()
    TASKS._items.update(items)
    TASKS._loaded = loaded
    for name in [m for m in sys.modules if m.split(".")[0] == "bilateral_short_arcs"]:
        del sys.modules[name]


def test_outside_task_through_collect_train_run_evaluate(installed: Path, tmp_path: Path, capsys) -> None:
    from bilateral_il.cli import main
    from bilateral_il.datasets import load_dataset

    data, model = tmp_path / "data", tmp_path / "model"
    r = cli(installed, "collect", "--task", "short-arcs", "--out", str(data), "--trials-per-height", "2",
            "--duration-s", "10", "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr
    # the task's own training heights, its operator and its judge: every demonstration passes
    # through C and D (yaw ±0.2 rad), which the arcs' judge (A and B at ±0.3 rad) would not see
    assert "4/4 meet every 4ch goal and pass A and B" in r.stdout, r.stdout
    info = json.loads((data / "meta" / "info.json").read_text())
    assert info["bilateral_il"]["task"] == "short-arcs"
    heights = sorted({e.meta["paper_height_mm"] for e in load_dataset(data).episodes})
    assert heights == [30.0, 60.0]

    code = main(["train", "--data", str(data), "--out", str(model), "--model", "s2sm",
                 "--autoregression", "2", "--epochs", "2", "--select-by", "val",
                 "--no-progress"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    config = json.loads((model / "checkpoint" / "config.json").read_text())
    assert config["task"] == {"name": "short-arcs", "description": "draw short arcs through C and D"}
    assert sorted(config["references"]) == ["30", "60"]

    code = main(["run", "--model", str(model), "--out", str(tmp_path / "run"), "--height-mm", "50",
                 "--duration-s", "2", "--no-progress"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()
    code = main(["run", "--model", str(model), "--task", "arcs", "--out", str(tmp_path / "run2"),
                 "--duration-s", "2"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "learned task 'short-arcs'" in err, err
    assert not (tmp_path / "run2").exists()

    code = main(["evaluate", "--model", str(model), "--out", str(tmp_path / "eval"), "--seeds", "1",
                 "--duration-s", "2", "--no-diagnostics", "--no-progress"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    res = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert res["task"] == "short-arcs"
    assert {row["height_mm"] for row in res["rows"]} == {50.0}  # the task's dev heights


def test_outside_task_is_not_found_without_the_package(tmp_path: Path) -> None:
    r = cli(tmp_path, "collect", "--task", "short-arcs", "--out", str(tmp_path / "d"))
    assert r.returncode == 2
    want = "bilateral-il collect: error: unknown task 'short-arcs'; choose one of arcs, letter, wipe"
    assert r.stderr.strip() == want
    assert not (tmp_path / "d").exists()
