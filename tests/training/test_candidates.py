"""K training seeds as one batched training: each candidate's weights are those of its seed alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from bilateral_il.errors import UserError
from bilateral_il.policies import make_model
from bilateral_il.training import candidates
from bilateral_il.training.candidates import fit_many, seed_configs
from bilateral_il.training.resume import RESUME_DIR
from bilateral_il.training.stacked import StackedLSTM
from bilateral_il.training.trainer import TrainConfig, fit

TINY = dict(hidden_size=8, num_layers=1, eval_every=2, progress=False, device="cpu")
#: Largest weight difference allowed between a candidate trained batched and its seed alone
#: after these tiny trainings (float32; the batched cell is not oneDNN's LSTM kernel). The
#: full default S2SM N = 5 training's figure is in docs/training.md.
TOL = 1e-5


def _weights(path: Path, sub: str = "checkpoint") -> dict[str, torch.Tensor]:
    return load_file(str(path / sub / "model.safetensors"))


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a)


@pytest.mark.parametrize(
    "model,n,size",
    [("s2sm", 3, {}), ("sm2sm", 2, {"num_layers": 2}), ("s2sm", 2, {"lower": "feedback"}), ("s2m", 1, {})],
)
def test_stacked_rollout_equals_each_model_alone(model, n, size) -> None:
    cfg = TrainConfig(model=model, autoregression=n, **{**TINY, **size})
    models = [make_model(cfg.policy_config(), generator=torch.Generator().manual_seed(s)) for s in range(3)]
    with torch.no_grad():
        for m in models:  # a head that is not zero, and statistics of their own
            for p in m.parameters():
                p.add_(0.1 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
            m.s_std.uniform_(0.5, 2.0)
            m.m_mean.uniform_(-1.0, 1.0)
    stack = StackedLSTM(models)
    d_in = 9 * len(models[0].input_parts)
    x = torch.randn(3, 5, 12, d_in, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y, (h, c) = stack.rollout(x, n)
    for k, m in enumerate(models):
        with torch.no_grad():
            y_k, (h_k, c_k) = m.rollout(x[k], n)
        assert float((y[k] - y_k).abs().max()) < 1e-5
        assert float((h[:, k] - h_k).abs().max()) < 1e-5 and float((c[:, k] - c_k).abs().max()) < 1e-5
    assert not torch.allclose(y[0], y[1])  # the candidates are different models
    for k, m in enumerate(models):  # and each candidate's weights come back in its model's layout
        assert all(torch.equal(v, m.state_dict()[name]) for name, v in stack.candidate_state(k).items())


CASES = [
    dict(model="s2sm", autoregression=2, input_noise_std=0.05, tbptt_steps=20, segment_steps=None),
    dict(model="sm2sm", autoregression=2, segment_steps=40, input_jitter_ms=3, rollout_steps=4),
    dict(model="s2sm", autoregression=3, lower="feedback", feedback_noise_std=0.02, grad_clip=0.05),
]


@pytest.mark.parametrize("kw", CASES)
def test_batched_candidates_equal_their_seeds_trained_alone(tiny_episodes, tmp_path, kw) -> None:
    cfgs = seed_configs(TrainConfig(epochs=6, snapshot_every=3, **TINY, **kw), 3)
    alone = [fit(c, tiny_episodes, tmp_path / f"alone{k}") for k, c in enumerate(cfgs)]
    together = fit_many(cfgs, tiny_episodes, [tmp_path / f"many{k}" for k in range(3)])
    for k in range(3):
        a, b = tmp_path / f"alone{k}", tmp_path / f"many{k}"
        assert _max_diff(_weights(a), _weights(b)) < TOL
        for snap in ("snapshots/epoch_0003", "snapshots/epoch_0006"):
            assert _max_diff(_weights(a, snap), _weights(b, snap)) < TOL
        assert together[k].best_epoch == alone[k].best_epoch and together[k].epochs == alone[k].epochs
        assert together[k].best_val_loss == pytest.approx(alone[k].best_val_loss, rel=1e-4)
        rows_a = [json.loads(r) for r in (a / "metrics.jsonl").read_text().splitlines()]
        rows_b = [json.loads(r) for r in (b / "metrics.jsonl").read_text().splitlines()]
        assert [r["epoch"] for r in rows_b] == [r["epoch"] for r in rows_a]
        assert [r["train_loss"] for r in rows_b] == pytest.approx([r["train_loss"] for r in rows_a], rel=1e-4)
        meta = json.loads((b / "checkpoint" / "config.json").read_text())
        assert meta["stacked"] == {"candidates": 3, "seeds": [0, 1, 2]}
        assert meta["training"]["seed"] == k and meta["dataset"] == json.loads(
            (a / "checkpoint" / "config.json").read_text())["dataset"]  # fmt: skip
    # the candidates are three trainings, not one: other splits and weights
    w = [_weights(tmp_path / f"many{k}") for k in range(3)]
    assert _max_diff(w[0], w[1]) > 1e-3
    assert rows_b[-1]["train_loss"] < rows_b[0]["train_loss"]  # and they learn


def test_early_stopping_is_each_candidates_own(tiny_episodes, tmp_path) -> None:
    base = TrainConfig(model="s2sm", autoregression=2, epochs=12, lr=0.3, **{**TINY, "eval_every": 1},
                       patience=1)  # fmt: skip
    cfgs = seed_configs(base, 4)
    alone = [fit(c, tiny_episodes, tmp_path / f"alone{k}") for k, c in enumerate(cfgs)]
    together = fit_many(cfgs, tiny_episodes, [tmp_path / f"many{k}" for k in range(4)])
    assert len({r.epochs for r in alone}) > 1  # the seeds stop at different epochs ...
    for k in range(4):  # ... and each candidate where its seed alone stops, with its weights
        assert (together[k].epochs, together[k].stopped_early) == (alone[k].epochs, alone[k].stopped_early)
        assert _max_diff(_weights(tmp_path / f"alone{k}"), _weights(tmp_path / f"many{k}")) < TOL
        assert not (tmp_path / f"many{k}" / RESUME_DIR).exists()


def _crash_at(call: int, monkeypatch, exc: BaseException) -> None:
    real, count = candidates._train_epoch_k, {"n": 0}

    def fake(*args, **kwargs):
        count["n"] += 1
        if count["n"] == call:
            raise exc
        return real(*args, **kwargs)

    monkeypatch.setattr(candidates, "_train_epoch_k", fake)


def test_resumed_batched_training_ends_bit_identical(tiny_episodes, tmp_path, monkeypatch) -> None:
    cfgs = seed_configs(TrainConfig(model="s2sm", autoregression=2, epochs=9, input_noise_std=0.05,
                                    snapshot_every=3, **TINY), 3)  # fmt: skip
    whole = fit_many(cfgs, tiny_episodes, [tmp_path / f"whole{k}" for k in range(3)])
    cut = [tmp_path / f"cut{k}" for k in range(3)]
    with monkeypatch.context() as m:
        _crash_at(6, m, RuntimeError("simulated crash"))  # states saved after epoch 4
        with pytest.raises(RuntimeError, match="simulated crash"):
            fit_many(cfgs, tiny_episodes, cut)
    for d in cut:  # every candidate's own state, in the layout of a training alone
        assert json.loads((d / RESUME_DIR / "state.json").read_text())["epoch"] == 4
    resumed = fit_many(cfgs, tiny_episodes, cut, resume=True)
    for k in range(3):
        a, b = _weights(tmp_path / f"whole{k}"), _weights(cut[k])
        assert all(torch.equal(a[n], b[n]) for n in a)
        assert resumed[k].best_val_loss == whole[k].best_val_loss
        rows = [json.loads(r) for r in (cut[k] / "metrics.jsonl").read_text().splitlines()]
        assert [r["epoch"] for r in rows] == list(range(1, 10))


def test_resume_after_some_candidates_stopped_early(tiny_episodes, tmp_path, monkeypatch) -> None:
    base = TrainConfig(model="s2sm", autoregression=2, epochs=12, lr=0.3, **{**TINY, "eval_every": 1},
                       patience=1, tau_noise_std=0.0)  # fmt: skip
    cfgs = seed_configs(base, 4)  # alone they stop after 12, 4, 2 and 3 epochs (without the τ2 noise)
    whole = fit_many(cfgs, tiny_episodes, [tmp_path / f"whole{k}" for k in range(4)])
    cut = [tmp_path / f"cut{k}" for k in range(4)]
    with monkeypatch.context() as m:
        _crash_at(6, m, RuntimeError("simulated crash"))
        with pytest.raises(RuntimeError, match="simulated crash"):
            fit_many(cfgs, tiny_episodes, cut)
    finished = [k for k in range(4) if not (cut[k] / RESUME_DIR).exists()]
    assert finished == [1, 2, 3]  # those that stopped wrote their checkpoints at once
    resumed = fit_many(cfgs, tiny_episodes, cut, resume=True)
    for k in range(4):
        a, b = _weights(tmp_path / f"whole{k}"), _weights(cut[k])
        assert all(torch.equal(a[n], b[n]) for n in a)
        assert (resumed[k].epochs, resumed[k].best_epoch, resumed[k].stopped_early) == (
            whole[k].epochs, whole[k].best_epoch, whole[k].stopped_early)  # fmt: skip
        assert resumed[k].best_val_loss == whole[k].best_val_loss


def test_ctrl_c_leaves_each_candidate_an_interrupted_checkpoint(tiny_episodes, tmp_path, monkeypatch) -> None:
    cfgs = seed_configs(TrainConfig(model="s2sm", autoregression=2, epochs=9, **TINY), 2)
    outs = [tmp_path / "a", tmp_path / "b"]
    _crash_at(4, monkeypatch, KeyboardInterrupt())  # after the validation of epoch 2
    with pytest.raises(KeyboardInterrupt):
        fit_many(cfgs, tiny_episodes, outs)
    for d in outs:
        meta = json.loads((d / "checkpoint" / "config.json").read_text())
        assert meta["results"]["interrupted"] is True and meta["results"]["best_epoch"] == 2


def test_n1_trains_one_by_one_exactly_as_alone(tiny_episodes, tmp_path) -> None:
    cfgs = seed_configs(TrainConfig(model="s2m", epochs=3, **TINY), 2)
    fit_many(cfgs, tiny_episodes, [tmp_path / "m0", tmp_path / "m1"])
    fit(cfgs[1], tiny_episodes, tmp_path / "alone")
    a, b = _weights(tmp_path / "alone"), _weights(tmp_path / "m1")
    assert all(torch.equal(a[n], b[n]) for n in a)


def test_candidates_differ_in_their_seeds_only(tiny_episodes, tmp_path) -> None:
    cfgs = [TrainConfig(model="s2sm", autoregression=2, epochs=2, **TINY),
            TrainConfig(model="s2sm", autoregression=2, epochs=2, lr=0.1, seed=1, **TINY)]  # fmt: skip
    with pytest.raises(UserError, match="differ only in their seeds, not in lr"):
        fit_many(cfgs, tiny_episodes, [tmp_path / "a", tmp_path / "b"])
    with pytest.raises(UserError, match="run folders of their own"):
        fit_many(seed_configs(cfgs[0], 2), tiny_episodes, [tmp_path / "a", tmp_path / "a"])


class _Ep:
    def __init__(self, index, columns, meta):
        self.index, self.columns, self.meta = index, columns, meta


@pytest.fixture(scope="module")
def demos():
    """Six 4 s simulated demonstrations with ground truth (what closed-loop selection needs)."""
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.loop import TeleopSettings, run_teleop

    heights = [70.0, 45.0, 19.0, 70.0, 45.0, 19.0]
    recs, metas = run_teleop([HeightSchedule.constant(h) for h in heights], list(range(6)),
                             TeleopSettings(duration_s=4.0))  # fmt: skip
    return [_Ep(i, r, m) for i, (r, m) in enumerate(zip(recs, metas, strict=True))]


def test_train_candidates_race_the_seeds_trained_together(demos, tmp_path) -> None:
    from bilateral_il.experiments.selection import Selection, train_selected

    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=2, hidden_size=8, eval_every=1, progress=False,
                      device="cpu", seed=3)  # fmt: skip
    sel = Selection(snapshots=1, runs_per_height=1, heights_mm=(45.0,), duration_s=2.0)
    calls = []

    def many(cfgs, outs):
        calls.append([c.seed for c in cfgs])
        return fit_many(cfgs, demos, outs, overwrite=True)

    train_selected(
        cfg, lambda c, out: fit(c, demos, out), tmp_path / "run", sel, candidates=2, train_many_fn=many
    )
    assert calls == [[3, 4]]  # one training of both seeds, not two
    config = json.loads((tmp_path / "run" / "checkpoint" / "config.json").read_text())
    labels = [c["candidate"] for c in config["selection"]["candidates"]]
    assert labels == ["run/val", "run/epoch_0002", "seed_4/val", "seed_4/epoch_0002"]
    assert config["stacked"] == {"candidates": 2, "seeds": [3, 4]}
    assert config["training"]["seed"] == (4 if config["selection"]["chosen"].startswith("seed_4") else 3)


def test_reproduce_trains_a_configurations_seeds_together(tiny_episodes, tmp_path) -> None:
    from bilateral_il.datasets import DatasetWriter
    from bilateral_il.experiments import reproduce
    from bilateral_il.experiments.presets import Preset
    from bilateral_il.scaling.executors import LocalExecutor

    data = tmp_path / "data"
    with DatasetWriter(data) as writer:
        for ep in tiny_episodes:
            writer.add_episode(ep.columns, ep.meta)
    p = Preset("t", train_seeds=2, configs=(("s2sm", 2), ("s2m", 1)), epochs={1: 2, 2: 2}, hidden_size=8)
    out = tmp_path / "out"
    times = reproduce.StageTimes()
    rows, hashes = reproduce._stage_train(out, data, "h", p, times, LocalExecutor(1))
    assert len(rows) == 4 and not times.reused["train"]
    assert sorted(d.name for d in (out / "models").iterdir()) == [
        "s2m-s0",
        "s2m-s1",
        "s2sm-n2-s0",
        "s2sm-n2-s1",
    ]
    for s in (0, 1):  # the S2SM seeds in one batched training, S2M's (N = 1) one by one
        meta = json.loads((out / "models" / f"s2sm-n2-s{s}" / "checkpoint" / "config.json").read_text())
        assert meta["stacked"]["seeds"] == [0, 1] and meta["training"]["seed"] == s
        assert "stacked" not in json.loads(
            (out / "models" / f"s2m-s{s}" / "checkpoint" / "config.json").read_text()
        )
        assert (out / "models" / f"s2sm-n2-s{s}" / "result.json").is_file()
    alone = fit(reproduce._train_config(p, "s2sm", 2, 1), tiny_episodes, tmp_path / "alone")
    assert _max_diff(_weights(tmp_path / "alone"), _weights(out / "models" / "s2sm-n2-s1")) < TOL
    assert alone.epochs == rows[1].epochs
    again = reproduce.StageTimes()
    assert reproduce._stage_train(out, data, "h", p, again, LocalExecutor(1))[1] == hashes
    assert again.reused["train"]  # every seed's result is reused


def test_cli_train_candidates_trains_the_seeds_as_one_batched_model(tmp_path, capsys) -> None:
    from bilateral_il.cli import main

    data, out = tmp_path / "data", tmp_path / "run"
    assert main(["collect", "--out", str(data), "--heights-mm", "45", "19", "--trials-per-height", "2",
                 "--duration-s", "2", "--no-progress"]) == 0  # fmt: skip
    assert main(["train", "--data", str(data), "--out", str(out), "--model", "s2sm", "--autoregression", "2",
                 "--epochs", "2", "--hidden-size", "8", "--candidates", "2", "--select-snapshots", "1",
                 "--select-runs", "1", "--no-progress"]) == 0  # fmt: skip
    config = json.loads((out / "checkpoint" / "config.json").read_text())
    assert config["stacked"] == {"candidates": 2, "seeds": [0, 1]}  # both seeds in one training
    assert [c["candidate"] for c in config["selection"]["candidates"]] == [
        "run/val", "run/epoch_0002", "seed_1/val", "seed_1/epoch_0002"]  # fmt: skip
    assert not (out / "candidates").exists()
    assert "raced 4 candidates" in capsys.readouterr().out


def test_reproduce_seeds_trained_together_are_each_selected_on_their_own(demos, tmp_path) -> None:
    from bilateral_il.experiments.selection import Selection, train_selected_each

    cfgs = seed_configs(TrainConfig(model="s2sm", autoregression=2, epochs=2, hidden_size=8, eval_every=1,
                                    progress=False, device="cpu"), 2)  # fmt: skip
    sel = Selection(snapshots=1, runs_per_height=1, heights_mm=(45.0,), duration_s=2.0)
    outs = [tmp_path / "s0", tmp_path / "s1"]
    results = train_selected_each(cfgs, lambda c, o: fit_many(c, demos, o, overwrite=True), outs, sel)
    for k, d in enumerate(outs):
        config = json.loads((d / "checkpoint" / "config.json").read_text())
        assert [c["candidate"] for c in config["selection"]["candidates"]] == ["val", "epoch_0002"]
        assert config["training"]["seed"] == k and config["stacked"]["seeds"] == [0, 1]
        assert not (d / "snapshots").exists()
        chosen = config["selection"]["chosen"]
        assert results[k].best_epoch == (2 if chosen == "epoch_0002" else config["results"]["best_epoch"])


def test_reproduce_act_rows_race_disjoint_seed_pools(demos, tmp_path) -> None:
    """``act_candidates = K``: ACT row s is ``train --model act --seed s*K`` (seeds s*K … s*K+K−1
    raced), so no training seed is in two rows' pools; one candidate keeps the former key."""
    from bilateral_il.datasets import DatasetWriter
    from bilateral_il.experiments import reproduce
    from bilateral_il.experiments.presets import Preset
    from bilateral_il.scaling.executors import LocalExecutor

    data = tmp_path / "data"
    with DatasetWriter(data) as writer:
        for ep in demos:
            writer.add_episode(ep.columns, ep.meta)
    kw = dict(train_seeds=2, configs=(("act", 3),), act_epochs=2, select_runs=1, select_snapshots=1,
              dev_heights_mm=(45.0,), run_duration_s=2.0)  # fmt: skip
    p = Preset("t", act_candidates=2, **kw)
    out = tmp_path / "out"
    reproduce._stage_train(out, data, "h", p, reproduce.StageTimes(), LocalExecutor(1))
    pools = []
    for s in (0, 1):
        config = json.loads((out / "models" / f"act-k3-s{s}" / "checkpoint" / "config.json").read_text())
        labels = [c["candidate"] for c in config["selection"]["candidates"]]
        seeds = {2 * s} | {int(lab.split("/")[0][5:]) for lab in labels if lab.startswith("seed_")}
        pools.append(seeds)
        assert config["training"]["seed"] in seeds and len(labels) == 4  # 2 seeds x (val + 1 snapshot)
        assert not (out / "models" / f"act-k3-s{s}" / "candidates").exists()
    assert pools == [{0, 1}, {2, 3}]
    with pytest.raises(ValueError, match="select_runs"):
        Preset("t", act_candidates=2, train_seeds=1)
    one = reproduce._train_config(Preset("t", **kw), "act", 3, 1)
    assert one.seed == 1  # one candidate: row s trains seed s, as before
    # LeRobot's ACT row races the same seeds as ours (issue 24, item 3)
    assert reproduce._train_config(p, "lerobot_act", 3, 1).seed == 2
    assert reproduce._train_config(Preset("t", **kw), "lerobot_act", 3, 1).seed == 1
