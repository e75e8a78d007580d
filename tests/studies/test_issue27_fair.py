"""studies/issue27_equivalence.py's fair recipe without its trainings (those take ~20 min a seed):
our options turn off what LeRobot's loop has not, and ``--summary`` pools the fair rows as the test
written in docs/lerobot.md says (each trainer's pooled rate inside the other's 95 % interval)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def study(monkeypatch):
    monkeypatch.setattr(sys, "path", [str(ROOT / "studies"), *sys.path])
    sys.modules.pop("issue27_equivalence", None)
    import issue27_equivalence

    yield issue27_equivalence
    sys.modules.pop("issue27_equivalence", None)


def test_the_fair_options_give_lerobots_recipe(study) -> None:
    from bilateral_il import cli
    from bilateral_il.commands._train_act import act_config_from_args

    args = cli.build_parser().parse_args(["train", "--data", "d", "--out", "o", "--model", "act",
                                          *study.FAIR_OURS, "--epochs", "20"])  # fmt: skip
    cfg = act_config_from_args(args)
    assert (cfg.select, cfg.lr_final_ratio, cfg.input_noise_std) == ("last", 1.0, 0.0)
    assert (cfg.lr, cfg.weight_decay, cfg.grad_clip, cfg.batch_size) == (1e-3, 1e-4, 1.0, 128)
    assert cfg.epochs * cfg.steps_per_epoch == 1000


def _row(seed: int, ours: tuple[int, int], lerobot: tuple[int, int], recipe: str | None = "fair") -> dict:
    def part(k: int) -> dict:
        return {"strict": k, "runs": 30, "loose": k}

    d = {"ours": {"conv": part(ours[0]), "fb": part(ours[1])},
         "lerobot": {"conv": part(lerobot[0]), "fb": part(lerobot[1])}}  # fmt: skip
    return {"seed": seed, "strict_dev": d, **({"recipe": recipe} if recipe else {})}


def test_summary_pools_the_latest_fair_row_per_seed(study) -> None:
    rows = [_row(0, (30, 30), (0, 0), recipe=None),  # a row of the trainers as they are: left out
            _row(0, (1, 1), (1, 1)), _row(0, (20, 25), (18, 24)),  # seed 0 again: the latest counts
            _row(1, (10, 12), (14, 10)), _row(2, (25, 28), (20, 26))]  # fmt: skip
    out = study.summary(rows)
    assert out["seeds"] == [0, 1, 2] and out["per_seed"][0]["conv"] == {"ours": "20/30", "lerobot": "18/30"}
    conv = out["pooled"]["conv"]
    assert (conv["ours"]["strict"], conv["lerobot"]["strict"], conv["ours"]["runs"]) == (55, 52, 90)
    assert out["met"] == {"conv": True, "fb": True} and out["goal_met"]
    far = study.summary([_row(0, (30, 27), (5, 28))])
    assert far["met"] == {"conv": False, "fb": True} and not far["goal_met"]
    assert far["pooled"]["conv"]["fisher_p"] < 1e-6 and far["pooled"]["fb"]["fisher_p"] > 0.4


def test_fishers_exact_test() -> None:
    sys.path.insert(0, str(ROOT / "studies"))
    from issue27_equivalence import two_proportion_p

    assert two_proportion_p(1, 10, 11, 14) == pytest.approx(0.002759, abs=2e-6)  # [[1, 9], [11, 3]]
    assert two_proportion_p(5, 10, 5, 10) == pytest.approx(1.0)


def test_the_seed_level_permutation_test(study) -> None:
    # three seeds, LeRobot's loop ahead in all: the most extreme of C(6, 3) = 20 labellings
    out = study.seed_level({0: {"ours": 1, "lerobot": 40}, 1: {"ours": 2, "lerobot": 50},
                            2: {"ours": 3, "lerobot": 60}})  # fmt: skip
    assert out["lerobot_ahead"] == 3 and out["ours_ahead"] == 0
    assert out["permutation_p_lerobot_higher"] == pytest.approx(1 / 20)
    assert out["permutation_p_two_sided"] == pytest.approx(2 / 20)
    same = study.seed_level({0: {"ours": 10, "lerobot": 10}, 1: {"ours": 30, "lerobot": 30}})
    assert same["permutation_p_two_sided"] == 1.0 and same["lerobot_ahead"] == same["ours_ahead"] == 0
    rows = [_row(0, (20, 25), (18, 24)), _row(1, (10, 12), (14, 10))]
    assert study.summary(rows)["seed_level"]["pairs_lerobot_ours"] == [[42, 45], [24, 22]]


def test_the_raced_rows_race_the_same_steps_and_pool_apart(study) -> None:
    """--raced: both loops' candidates sit at the same optimiser steps (ours: snapshots and the
    last step; LeRobot's: --save_freq and its last), 7 each for 1000 steps as `train` races
    (6 snapshots + one); --summary --raced pools the raced rows only."""
    steps = study.candidate_steps(1000)
    assert steps["ours"] == steps["lerobot"] == [150, 300, 450, 600, 750, 900, 1000]
    assert study.race_schedule(1000) == (20, 3)
    rows = [_row(0, (30, 30), (0, 0)), _row(0, (30, 30), (26, 28), recipe="raced"),
            _row(1, (20, 19), (20, 23), recipe="raced")]  # fmt: skip
    out = study.summary(rows, "raced")
    assert out["seeds"] == [0, 1] and out["pooled"]["conv"]["lerobot"]["strict"] == 46
    assert study.summary(rows)["seeds"] == [0]  # the fair rows alone
