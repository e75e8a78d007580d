"""The ACT family (issue 18): shapes, training, checkpoints, ensembling, determinism, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from bilateral_il.cli import main
from bilateral_il.policies import ACTConfig, ACTModel, load_policy
from bilateral_il.policies.act.policy_act import ACTPolicy, ensemble_weights
from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act
from bilateral_il.training.synthetic import synthetic_episodes

#: A tiny but real configuration: every part of the model is exercised.
TINY = dict(chunk_size=3, history=2, dim_model=16, n_heads=2, dim_feedforward=16, n_encoder_layers=1,
            n_decoder_layers=1, epochs=3, steps_per_epoch=4, batch_size=16, device="cpu",
            progress=False)  # fmt: skip


def _weights(result) -> dict[str, torch.Tensor]:
    """The saved tensors (the file's bytes differ by the order safetensors writes its metadata)."""
    from safetensors.torch import load_file

    return load_file(str(result.checkpoint_path / "model.safetensors"))


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes(4, duration_s=1.0, seed=3)


def test_forward_shapes_and_the_residual_start() -> None:
    for use_master, use_vae in ((False, False), (True, True)):
        cfg = ACTConfig(chunk_size=5, history=3, dim_model=16, n_heads=2, dim_feedforward=8,
                        use_master=use_master, use_vae=use_vae)  # fmt: skip
        model = ACTModel(cfg).eval()
        d_in = 18 if use_master else 9
        x = torch.randn(7, 3, d_in)
        y, mu, logvar = model(x, torch.randn(7, 5, 18))
        assert y.shape == (7, 5, 18)
        assert (mu is None) == (not use_vae) and (mu is None or mu.shape == (7, cfg.latent_dim))
        # a fresh residual model predicts "next = current" for every row of the chunk
        guess = model.current_guess(x[:, -1])
        assert torch.equal(model.predict_chunk(x), guess[:, None].expand(-1, 5, -1))
        if not use_master:  # the master guessed as [θ_s, ω_s, −τ_s] (4ch: τ_m ≈ −τ_s)
            assert torch.allclose(guess[:, 9:15], x[:, -1, :6]) and torch.allclose(
                guess[:, 15:], -x[:, -1, 6:]
            )


def test_the_run_times_query_prefix_gives_the_same_chunks_bit_for_bit() -> None:
    """The runner's ACT computes the first decoder layer's self-attention over the learned
    queries once per run (it reads no input); the chunks are those of the plain forward."""
    for layers, use_vae in ((1, False), (2, True)):
        cfg = ACTConfig(chunk_size=5, history=3, dim_model=16, n_heads=2, dim_feedforward=8,
                        n_decoder_layers=layers, use_vae=use_vae, residual=False)  # fmt: skip
        model = ACTModel(cfg).eval()
        model.init_weights(torch.Generator().manual_seed(layers))
        with torch.inference_mode():
            prefix = model.query_prefix()
            for b in (1, 3, 21):
                x = torch.randn(b, 3, 9, generator=torch.Generator().manual_seed(b))
                assert torch.equal(model.predict_chunk(x, prefix=prefix), model.predict_chunk(x))


def test_bad_configs_are_refused() -> None:
    with pytest.raises(ValueError, match="must divide"):
        ACTConfig(dim_model=10, n_heads=4)
    with pytest.raises(ValueError, match="period_steps"):
        ACTConfig(period_steps=15)
    with pytest.raises(ValueError, match="execution"):
        ACTConfig(execution="both")


def test_loss_falls_and_checkpoint_round_trips_bit_for_bit(episodes, tmp_path) -> None:
    cfg = ACTTrainConfig(**{**TINY, "epochs": 12, "steps_per_epoch": 8, "lr": 3e-3})
    res = fit_act(cfg, episodes, tmp_path / "run")
    rows = [json.loads(r) for r in res.metrics_path.read_text().splitlines()]
    assert len(rows) == 12
    assert rows[-1]["train_loss"] < 0.7 * rows[0]["train_loss"]  # it learns
    assert res.best_val_loss < res.trivial_val_loss  # and beats holding the current state
    saved = json.loads((res.checkpoint_path / "config.json").read_text())
    assert saved["model"]["kind"] == "act" and saved["policy_period_steps"] == 20
    assert saved["format"] == "bilateral-il-policy"
    assert not list(res.checkpoint_path.glob("*.pt")) and not list(res.checkpoint_path.glob("*.pkl"))
    a, b = load_policy(res.checkpoint_path), load_policy(tmp_path / "run")
    assert isinstance(a, ACTPolicy) and a.period_steps == 20 and a.kind == "act"
    for (k, va), (k2, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(va, vb)
    s = np.random.default_rng(0).normal(size=(5, 2, 9)) * 0.1
    a.reset(2)
    b.reset(2)
    for t in range(5):
        sa, ma = a.step(s[t])
        sb, mb = b.step(s[t])
        assert sa.shape == (2, 9) and ma.shape == (2, 9) and sa.dtype == np.float64
        assert np.array_equal(sa, sb) and np.array_equal(ma, mb)


def test_equal_seeds_give_equal_weights_other_seeds_do_not(episodes, tmp_path) -> None:
    cfg = ACTTrainConfig(**TINY, dropout=0.2, use_vae=True, seed=4)
    r1 = fit_act(cfg, episodes, tmp_path / "a")
    r2 = fit_act(cfg, episodes, tmp_path / "b")
    r3 = fit_act(ACTTrainConfig(**TINY, dropout=0.2, use_vae=True, seed=5), episodes, tmp_path / "c")
    w = [_weights(r) for r in (r1, r2, r3)]
    assert w[0].keys() == w[2].keys()
    assert all(torch.equal(w[0][k], w[1][k]) for k in w[0])
    assert not all(torch.equal(w[0][k], w[2][k]) for k in w[0])


def test_resume_ends_with_the_weights_of_an_uninterrupted_run(episodes, tmp_path, monkeypatch) -> None:
    import bilateral_il.training.act_trainer as at
    from bilateral_il.training.resume import RESUME_DIR

    full = fit_act(ACTTrainConfig(**TINY, seed=1), episodes, tmp_path / "full")
    real, calls = at._train_epoch, {"n": 0}

    def ctrl_c_in_epoch_3(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(at, "_train_epoch", ctrl_c_in_epoch_3)
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        fit_act(ACTTrainConfig(**TINY, seed=1), episodes, part)
    assert (part / RESUME_DIR).is_dir()
    assert json.loads((part / "checkpoint" / "config.json").read_text())["results"]["interrupted"]
    monkeypatch.setattr(at, "_train_epoch", real)
    resumed = fit_act(ACTTrainConfig(**TINY, seed=1), episodes, part, resume=True)
    a, b = _weights(resumed), _weights(full)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


class _FixedChunks(ACTModel):
    """An ACTModel whose chunk at query q is known: row j = 100·q + j in every channel."""

    def __init__(self, cfg: ACTConfig) -> None:
        super().__init__(cfg)
        self.q = 0

    def predict_chunk(self, x, z=None):
        rows = torch.arange(self.config.chunk_size, dtype=torch.float32)
        y = (100.0 * self.q + rows)[None, :, None].expand(x.shape[0], -1, 18)
        self.q += 1
        return y.clone()


@pytest.mark.parametrize("coeff", [0.01, 0.5, -0.2])
def test_temporal_ensembling_weights_are_exp_minus_m_i_oldest_first(coeff) -> None:
    k = 4
    model = _FixedChunks(ACTConfig(chunk_size=k, history=2, dim_model=8, n_heads=2, ensemble_coeff=coeff))
    policy = ACTPolicy(model)
    policy.reset(1)
    for t in range(7):
        _, m_hat = policy.step(np.zeros((1, 9)))
        # the instant t+1 is predicted by the chunks of queries t-j (j = 0..k-1) at row j
        preds = [100.0 * (t - j) + j for j in range(min(k, t + 1))][::-1]  # oldest first
        w = np.exp(-coeff * np.arange(len(preds)))
        expected = float(np.dot(w, preds) / w.sum())
        assert m_hat[0, 0] == pytest.approx(expected, rel=1e-12, abs=1e-9)
    assert ensemble_weights(3, coeff) == pytest.approx(
        np.exp(-coeff * np.arange(3)) / np.exp(-coeff * np.arange(3)).sum()
    )


def test_chunk_execution_queries_once_per_chunk_and_plays_it_out() -> None:
    k = 3
    model = _FixedChunks(ACTConfig(chunk_size=k, history=2, dim_model=8, n_heads=2, execution="chunk"))
    policy = ACTPolicy(model)
    policy.reset(2)
    got = [policy.step(np.zeros((2, 9)))[1][0, 0] for _ in range(7)]
    assert got == [0, 1, 2, 100, 101, 102, 200]
    assert model.q == 3


def test_cli_train_and_run_act_smoke(tmp_path, capsys) -> None:
    from bilateral_il.datasets import DatasetWriter

    data = tmp_path / "demos"
    with DatasetWriter(data) as writer:
        for ep in synthetic_episodes(3, duration_s=1.0, seed=2):
            writer.add_episode(ep.columns, ep.meta)
    out = tmp_path / "act"
    tiny = "--epochs 2 --steps-per-epoch 2 --batch-size 8 --chunk-size 3 --history 2 --dim-model 8 --heads 2"
    tiny = [*tiny.split(), "--feedforward", "8", "--device", "cpu", "--no-progress"]
    assert main(["train", "--data", str(data), "--out", str(out), "--model", "act", *tiny]) == 0
    assert "trained act" in capsys.readouterr().out
    cfg = json.loads((out / "checkpoint" / "config.json").read_text())
    assert cfg["model"]["chunk_size"] == 3 and cfg["training"]["steps_per_epoch"] == 2
    # an LSTM option with --model act, and an ACT option with an LSTM: one line, exit 2
    refused = ["train", "--data", str(data), "--out", str(tmp_path / "x")]
    assert main([*refused, "--model", "act", "--hidden-size", "8"]) == 2
    assert "LSTM models only" in capsys.readouterr().err
    assert main([*refused, "--chunk-size", "3"]) == 2
    assert "--model act only" in capsys.readouterr().err
    assert main([*refused, "--model", "act", "--period-ms", "15"]) == 2
    assert "10, 20" in capsys.readouterr().err
    run_out = tmp_path / "run"
    code = main(["run", "--model", str(out), "--height-mm", "45", "--command", "fb", "--duration-s", "0.3",
                 "--out", str(run_out)])  # fmt: skip
    assert code in (0, 1)  # a 2-epoch model may fail the task, but the run completes and is recorded
    assert (run_out / "record.npz").is_file() or list(run_out.glob("*/record.npz"))


def test_a_10_ms_act_trains_on_10_phases_and_the_runner_calls_it_every_10_ms(episodes, tmp_path) -> None:
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.task import HeightSchedule

    res = fit_act(ACTTrainConfig(**TINY, stride=10), episodes, tmp_path / "p10")
    cfg = json.loads((res.checkpoint_path / "config.json").read_text())
    assert cfg["policy_period_steps"] == 10 and cfg["model"]["period_steps"] == 10
    assert cfg["dataset"]["n_train_sequences"] == 10 * len(cfg["dataset"]["train_episodes"])  # 10 phases
    policy = load_policy(res.checkpoint_path)
    assert policy.period_steps == 10
    calls = {"n": 0}
    step = policy.step

    def counted(*a, **k):
        calls["n"] += 1
        return step(*a, **k)

    policy.step = counted
    r = run_autonomous(policy, [HeightSchedule.parse("45")], [5], RunSettings(duration_s=0.2, command="fb"))[
        0
    ]
    assert calls["n"] == 20 and r.meta["policy_period_steps"] == 10
    m = r.record["prediction.master"]
    changes = np.flatnonzero(np.any(np.diff(m[9:], axis=0) != 0, axis=1)) + 10
    assert len(changes) > 0 and set(changes) <= set(range(19, 200, 10))


def test_the_lstm_checkpoints_keep_their_20_ms_period(episodes, tmp_path) -> None:
    from bilateral_il.training.trainer import TrainConfig, fit

    res = fit(TrainConfig(model="s2sm", epochs=1, hidden_size=8, progress=False, device="cpu"), episodes,
              tmp_path / "s2sm")  # fmt: skip
    cfg = json.loads((res.checkpoint_path / "config.json").read_text())
    assert "policy_period_steps" not in cfg  # the LSTM checkpoint format is unchanged
    assert load_policy(res.checkpoint_path).period_steps == 20


def test_relative_yaw_makes_the_policy_equivariant_to_where_along_the_arc_it_starts(
    episodes, tmp_path
) -> None:
    """``relative_yaw``: the episode's first slave yaw is joint 1's origin, in training and at run time.

    The same run started 0.02 rad further along the arc gives the same predictions shifted by
    0.02 rad in θ1 (S and M) and unchanged elsewhere; a model of absolute yaw does not.
    """
    from bilateral_il.training.act_trainer import relative_yaw
    from bilateral_il.training.sequences import make_sequences

    seqs = relative_yaw(make_sequences(episodes, 20), episodes)
    s0 = {ep.index: ep.columns["observation.state"][0, 0] for ep in episodes}
    for q, raw in zip(seqs, make_sequences(episodes, 20), strict=True):
        np.testing.assert_array_equal(q.s[:, 0], raw.s[:, 0] - s0[q.episode_index])
        np.testing.assert_array_equal(q.m[:, 0], raw.m[:, 0] - s0[q.episode_index])
        np.testing.assert_array_equal(q.s[:, 1:], raw.s[:, 1:])
    trained = {}
    for rel in (True, False):
        res = fit_act(ACTTrainConfig(**TINY, relative_yaw=rel, seed=2), episodes, tmp_path / f"r{rel}")
        trained[rel] = load_policy(res.checkpoint_path)
    assert trained[True].model.config.relative_yaw and not trained[False].model.config.relative_yaw
    s = np.asarray(episodes[0].columns["observation.state"][::20][:6], dtype=np.float64)
    for rel, policy in trained.items():
        outs = []
        for shift in (0.0, 0.02):
            x = s.copy()
            x[:, 0] += shift
            policy.reset(1)
            outs.append([np.concatenate(policy.step(x[t : t + 1])) for t in range(len(x))])
        a, b = np.asarray(outs[0]), np.asarray(outs[1])  # (T, 2, 9): S then M
        if rel:
            np.testing.assert_allclose(b[:, :, 0], a[:, :, 0] + 0.02, atol=1e-6)
            np.testing.assert_allclose(b[:, :, 1:], a[:, :, 1:], atol=1e-6)
        else:
            assert np.abs(b[:, :, 1:] - a[:, :, 1:]).max() > 1e-4  # absolute yaw: it sees the shift
