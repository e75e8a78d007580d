"""Checkpoint selection by the closed-loop dev score (robomimic's rule)."""

from __future__ import annotations

import json

import pytest
from safetensors.torch import load_file

from bilateral_il.errors import UserError
from bilateral_il.experiments.selection import Selection, train_selected
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop
from bilateral_il.training import TrainConfig, fit


class _Ep:
    def __init__(self, index, columns, meta):
        self.index, self.columns, self.meta = index, columns, meta


@pytest.fixture(scope="module")
def demos():
    heights = [70.0, 45.0, 19.0, 70.0, 45.0, 19.0]
    recs, metas = run_teleop([HeightSchedule.constant(h) for h in heights], list(range(6)),
                             TeleopSettings(duration_s=4.0))  # fmt: skip
    return [_Ep(i, r, m) for i, (r, m) in enumerate(zip(recs, metas, strict=True))]


def test_selection_keeps_the_best_scoring_candidate_and_its_weights(demos, tmp_path):
    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=4, hidden_size=8, eval_every=2, progress=False,
                      device="cpu")  # fmt: skip
    sel = Selection(snapshots=2, runs_per_height=1, heights_mm=(45.0,), duration_s=3.0)
    res = train_selected(cfg, lambda c, out: fit(c, demos, out), tmp_path / "run", sel, keep_snapshots=True)
    config = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    s = config["selection"]
    assert [c["candidate"] for c in s["candidates"]] == ["val", "epoch_0002", "epoch_0004"]
    best = max(s["candidates"], key=lambda c: c["score"])
    assert s["chosen"] == best["candidate"]
    for c in s["candidates"]:  # both commands at the one height, strict verdicts
        assert c["runs"] == 2 and set(c["per_command"]) == {"conv", "fb"}
    # the checkpoint holds the chosen candidate's weights, bit for bit, and keeps its references
    chosen = "checkpoint" if s["chosen"] == "val" else f"snapshots/{s['chosen']}"
    got = load_file(tmp_path / "run" / "checkpoint" / "model.safetensors")
    want = load_file(tmp_path / "run" / chosen / "model.safetensors")
    assert got.keys() == want.keys() and all((got[k] == want[k]).all() for k in got)
    assert config["references"] and res.wall_time_s > 0


def test_selection_settings_are_checked():
    with pytest.raises(UserError, match="snapshots"):
        Selection(snapshots=0)
    with pytest.raises(UserError, match="runs_per_height"):
        Selection(runs_per_height=0)


def test_candidates_of_several_seeds_race_and_the_winner_keeps_its_own_config(demos, tmp_path):
    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=2, hidden_size=8, eval_every=1, progress=False,
                      device="cpu", seed=3)  # fmt: skip
    sel = Selection(snapshots=1, runs_per_height=1, heights_mm=(45.0,), duration_s=3.0, rounds=2)
    train_selected(cfg, lambda c, out: fit(c, demos, out), tmp_path / "run", sel, candidates=2)
    config = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    s = config["selection"]
    labels = [c["candidate"] for c in s["candidates"]]
    assert labels == ["run/val", "run/epoch_0002", "seed_4/val", "seed_4/epoch_0002"]
    assert s["runs_scored"] == sum(c["runs"] for c in s["candidates"]) <= 4 * 2 + 2 * 2
    assert config["training"]["seed"] == (4 if s["chosen"].startswith("seed_4") else 3)
    assert not (tmp_path / "run" / "candidates").exists() and not (tmp_path / "run" / "snapshots").exists()


def test_act_is_selected_like_the_lstms(demos, tmp_path):
    from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act

    cfg = ACTTrainConfig(chunk_size=3, history=2, dim_model=16, n_heads=2, dim_feedforward=16,
                         n_encoder_layers=1, n_decoder_layers=1, epochs=2, steps_per_epoch=3, batch_size=16,
                         device="cpu", progress=False)  # fmt: skip
    sel = Selection(snapshots=2, runs_per_height=1, heights_mm=(45.0,), duration_s=3.0)
    train_selected(cfg, lambda c, out: fit_act(c, demos, out), tmp_path / "act", sel, keep_snapshots=True)
    config = json.loads((tmp_path / "act" / "checkpoint" / "config.json").read_text())
    assert [c["candidate"] for c in config["selection"]["candidates"]] == ["val", "epoch_0001", "epoch_0002"]
    from bilateral_il.policies.policy import load_policy

    assert load_policy(tmp_path / "act" / "snapshots" / "epoch_0001").kind == "act"
