"""``bilateral-il train`` end to end on a tiny dataset; bad input is one line and exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bilateral_il.cli import main
from bilateral_il.training.synthetic import synthetic_episodes


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from bilateral_il.datasets import DatasetWriter

    root = tmp_path_factory.mktemp("data") / "demos"
    with DatasetWriter(root) as writer:
        for ep in synthetic_episodes(6, duration_s=1.0, seed=2):
            writer.add_episode(ep.columns, ep.meta)
    return root


def train_args(data, out, *extra: str) -> list[str]:
    tiny = ["--epochs", "2", "--hidden-size", "8", "--layers", "1", "--device", "cpu"]
    return ["train", "--data", str(data), "--out", str(out), *tiny, "--no-progress", *extra]


def test_train_writes_a_checkpoint_and_refuses_to_overwrite(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "run"
    assert main(train_args(dataset, out, "--model", "s2sm", "--autoregression", "2")) == 0
    config = json.loads((out / "checkpoint" / "config.json").read_text())
    assert config["model"] == {
        "kind": "s2sm",
        "hidden_size": 8,
        "num_layers": 1,
        "autoregression": 2,
        "residual": True,
        "lower": "linear",
    }
    assert config["results"]["epochs"] == 2 and config["dataset"]["root"] == str(dataset)
    assert (out / "metrics.jsonl").read_text().count("\n") == 2
    capsys.readouterr()
    assert main(train_args(dataset, out, "--model", "s2sm")) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--overwrite" in err and err.count("\n") == 1
    assert main(train_args(dataset, out, "--model", "s2m", "--overwrite")) == 0
    config = json.loads((out / "checkpoint" / "config.json").read_text())
    assert config["model"]["kind"] == "s2m"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--model", "nope"], "unknown policy model 'nope'"),
        (["--autoregression", "0"], "autoregression"),
        (["--model", "s2m", "--autoregression", "5"], "S2M has no autoregression"),
        (["--epochs", "0"], "epochs"),
    ],
)
def test_bad_flags_exit_2_with_one_line(dataset, tmp_path, capsys, extra, message) -> None:
    assert main(train_args(dataset, tmp_path / "run", *extra)) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "run" / "checkpoint").exists()


def test_missing_dataset_exits_2_in_a_subprocess(tmp_path) -> None:
    cmd = [sys.executable, "-m", "bilateral_il.cli", *train_args(tmp_path / "none", tmp_path / "o")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "not found" in proc.stderr and proc.stderr.count("\n") == 1


def test_closed_loop_recipes_refuse_what_they_cannot_do_in_one_line(dataset, tmp_path, capsys) -> None:
    # synthetic demonstrations have no ground truth: no references, so no closed-loop score
    out = tmp_path / "sel"
    code = main(train_args(dataset, out, "--model", "s2sm", "--autoregression", "2", "--select-by", "dev"))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "references" in err[0]
    code = main(train_args(dataset, tmp_path / "act", "--model", "act", "--dagger-rounds", "1"))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "LSTM model" in err[0]


def test_default_selection_falls_back_to_val_without_ground_truth(dataset, tmp_path, capsys) -> None:
    from bilateral_il.commands.train import _has_ground_truth

    assert not _has_ground_truth(str(dataset))
    assert main(train_args(dataset, tmp_path / "run", "--model", "s2sm", "--autoregression", "2")) == 0
    out = capsys.readouterr().out
    assert "no ground truth" in out and "--select-by val" in out
    config = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    assert "selection" not in config
    code = main(train_args(dataset, tmp_path / "c", "--candidates", "2", "--select-by", "val"))
    assert code == 2 and "--select-by dev" in capsys.readouterr().err
    # the racing rounds' default (2) is no request; asking for rounds without the race is
    code = main(train_args(dataset, tmp_path / "r", "--select-rounds", "2", "--select-by", "val"))
    assert code == 2 and "--select-by dev" in capsys.readouterr().err


def test_a_poor_draw_is_named_after_the_race(tmp_path) -> None:
    """The race's own runs say when a training seed will not draw like the demonstrations."""
    import json

    from bilateral_il.commands.train import _selection_summary

    def summary(k: int):
        ck = tmp_path / f"k{k}" / "checkpoint"
        ck.mkdir(parents=True)
        cands = [{"candidate": "val", "strict_successes": k, "runs": 12}, {"candidate": "epoch_0010",
                  "strict_successes": 0, "runs": 12}]  # fmt: skip
        sel = {"chosen": "val", "candidates": cands, "runs_scored": 24}
        (ck / "config.json").write_text(json.dumps({"selection": sel}))
        return _selection_summary(tmp_path / f"k{k}")

    line, warning = summary(1)
    assert "kept val (1/12 strict" in line
    assert warning.startswith("warning: the kept checkpoint drew 1/12") and "--candidates 3" in warning
    assert summary(6)[1]  # Wilson upper bound 0.75 < 0.8
    assert summary(7)[1] == "" and summary(12)[1] == ""  # 7/12: the upper bound reaches 0.81
    # after a race of 3 training seeds the advice is more of them, not the 3 already raced
    ck = tmp_path / "raced" / "checkpoint"
    ck.mkdir(parents=True)
    raced = ("out", "seed_1", "seed_2")
    cands = [{"candidate": f"{d}/val", "strict_successes": 1, "runs": 12} for d in raced]
    (ck / "config.json").write_text(json.dumps({"selection": {"chosen": "out/val", "candidates": cands,
                                                              "runs_scored": 36}}))  # fmt: skip
    assert "race more training seeds (--candidates 7)" in _selection_summary(tmp_path / "raced")[1]
