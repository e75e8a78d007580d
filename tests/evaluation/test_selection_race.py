"""Checkpoint selection by racing (issue 24): the dev runs go to the contenders, seeds stay apart."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.evaluation.protocols import (
    DEV_SEED0,
    MAX_PROTOCOL_SEEDS,
    PROTOCOLS,
    SUDDEN_SEED0,
    TEST_SEED0,
)
from bilateral_il.experiments import selection as sel
from bilateral_il.experiments.selection import MAX_SELECT_SEEDS, SELECT_SEED0, Selection, race


def test_selection_seeds_never_meet_the_dev_report_or_test_seeds() -> None:
    dev = set(PROTOCOLS["dev"].seeds(MAX_PROTOCOL_SEEDS))
    test = set(PROTOCOLS["test"].seeds(MAX_PROTOCOL_SEEDS))
    widest = Selection(runs_per_height=MAX_SELECT_SEEDS // 5, rounds=5)
    chosen = {s for r in range(widest.rounds) for s in widest.seeds(r)}
    assert len(chosen) == MAX_SELECT_SEEDS
    assert not chosen & dev and not chosen & test and not dev & test
    assert max(chosen) < TEST_SEED0 and min(chosen) > max(dev) >= DEV_SEED0
    assert max(test) < SUDDEN_SEED0
    with pytest.raises(UserError, match="500"):
        Selection(runs_per_height=MAX_SELECT_SEEDS, rounds=2)
    with pytest.raises(UserError, match="--seeds"):
        PROTOCOLS["dev"].seeds(MAX_PROTOCOL_SEEDS + 1)
    s = Selection(runs_per_height=2, rounds=3)  # each round draws fresh seeds
    assert s.seeds(0) == [SELECT_SEED0, SELECT_SEED0 + 1] and s.seeds(2) == [
        SELECT_SEED0 + 4,
        SELECT_SEED0 + 5,
    ]


class _Fake:
    """A candidate that succeeds with probability ``p`` in each run (seeded by the run)."""

    kind = "s2sm"

    def __init__(self, p: float) -> None:
        self.p = p


def _rows(policy, selection, references, seeds):
    rows = []
    for c in ("conv", "fb"):
        for h in selection.heights_mm:
            for s in seeds:
                u = np.random.default_rng([s, int(h), int(policy.p * 1000), c == "fb"]).random()
                rows.append({"success": bool(u < policy.p), "command": c, "fidelity": None})
    return rows


def test_race_keeps_the_best_candidate_and_spends_its_runs_on_contenders(monkeypatch) -> None:
    monkeypatch.setattr(sel, "closed_loop_rows_many", lambda pols, *a: [_rows(p, *a) for p in pols])
    ps = [0.1, 0.3, 0.95, 0.2, 0.5, 0.0, 0.4]
    cands = [(f"c{i}", _Fake(p)) for i, p in enumerate(ps)]
    best, records = race(cands, Selection(runs_per_height=1, rounds=3), references=None)
    assert best == 2, records
    runs = [r["runs"] for r in records]
    assert sum(runs) <= 84  # no more than scoring everyone on 2 runs per height and command
    assert runs[2] == max(runs) == 18  # the winner ran in every round
    assert records[5]["dropped_in_round"] == 0  # the hopeless one went first
    assert records[2]["dropped_in_round"] is None
    # without racing every candidate gets the same runs
    _, rec1 = race(cands, Selection(runs_per_height=2, rounds=1), references=None)
    assert {r["runs"] for r in rec1} == {12} and all(r["dropped_in_round"] is None for r in rec1)


def test_selection_runs_only_the_command_it_is_told_and_refuses_one_the_model_cannot_run() -> None:
    """``train --select-command fb``: choose for the command the policy will run with."""
    import torch

    from bilateral_il.experiments.selection import closed_loop_rows
    from bilateral_il.policies import Policy, make_config, make_model

    one = dict(heights_mm=(38.0,), runs_per_height=1, duration_s=0.5)
    s2sm = Policy(make_model(make_config("s2sm", hidden_size=4), torch.Generator().manual_seed(0)))
    rows = closed_loop_rows(s2sm, Selection(**one, commands=("fb",)), {}, [SELECT_SEED0])
    assert [r["command"] for r in rows] == ["fb"]
    both = closed_loop_rows(s2sm, Selection(**one), {}, [SELECT_SEED0])
    assert [r["command"] for r in both] == ["conv", "fb"]
    s2m = Policy(make_model(make_config("s2m", hidden_size=4), torch.Generator().manual_seed(0)))
    with pytest.raises(UserError, match="s2m runs with conv only"):
        closed_loop_rows(s2m, Selection(**one, commands=("fb",)), {}, [SELECT_SEED0])
    with pytest.raises(UserError, match="among conv, fb"):
        Selection(commands=("replay",))
