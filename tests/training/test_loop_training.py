"""Training that sees the loop (issue 24): the weight average and AR training through the slave."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from bilateral_il.errors import UserError
from bilateral_il.policies import make_config, make_model
from bilateral_il.training import trainer
from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act
from bilateral_il.training.averaging import WeightAverage
from bilateral_il.training.resume import RESUME_DIR
from bilateral_il.training.sequences import make_sequences
from bilateral_il.training.slave_model import ErrorFeedback, fit_slave_map, slave_feedback
from bilateral_il.training.trainer import TrainConfig, fit

TINY = dict(hidden_size=8, num_layers=1, eval_every=2, progress=False, device="cpu")


def _weights(path) -> dict[str, torch.Tensor]:
    return load_file(str(path / "checkpoint" / "model.safetensors"))


def test_weight_average_is_the_warmed_up_ema_of_the_iterates() -> None:
    lin = torch.nn.Linear(2, 1)
    opt = torch.optim.SGD(lin.parameters(), lr=0.1)
    avg = WeightAverage(lin, 0.9)
    handle = avg.attach(lin, opt)
    expect = lin.weight.detach().clone()
    for t in range(30):
        opt.zero_grad()
        (lin(torch.ones(1, 2)) - 3.0).pow(2).sum().backward()
        opt.step()
        d = min(0.9, (1 + t) / (10 + t))
        expect = d * expect + (1 - d) * lin.weight.detach()
    handle.remove()
    assert avg.updates == 30
    torch.testing.assert_close(avg.shadow["weight"], expect, rtol=1e-6, atol=1e-7)
    assert not torch.equal(avg.shadow["weight"], lin.weight.detach())  # lags the last iterate
    raw = lin.weight.detach().clone()
    with avg.applied(lin):
        assert torch.equal(lin.weight.detach(), avg.shadow["weight"])
    assert torch.equal(lin.weight.detach(), raw)  # the trained weights come back
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(lin, 1.0)


def test_ema_checkpoint_differs_and_keeps_the_normalisation(tiny_episodes, tmp_path) -> None:
    kw = dict(model="s2sm", autoregression=2, epochs=6, select="last", input_noise_std=0.0, **TINY)
    plain = fit(TrainConfig(**kw), tiny_episodes, tmp_path / "plain")
    ema = fit(TrainConfig(ema_decay=0.8, **kw), tiny_episodes, tmp_path / "ema")
    a, b = _weights(tmp_path / "plain"), _weights(tmp_path / "ema")
    assert not torch.equal(a["backbone.head.weight"], b["backbone.head.weight"])
    for k in ("s_mean", "s_std", "m_mean", "m_std"):  # constant buffers stay exact
        assert torch.equal(a[k], b[k])
    # the averaged weights are what was validated: the logged loss of the kept (last) epoch
    # is the loss of the checkpoint's weights, recomputed here
    rows = [json.loads(r) for r in ema.metrics_path.read_text().splitlines()]
    assert ema.best_val_loss == rows[-1]["val_loss"] != plain.best_val_loss


def _crash_at(epoch: int, monkeypatch, module, name: str) -> None:
    real, count = getattr(module, name), {"n": 0}

    def fake(*args, **kwargs):
        count["n"] += 1
        if count["n"] == epoch:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, fake)


def test_resume_with_ema_gives_the_uninterrupted_weights(tiny_episodes, tmp_path, monkeypatch) -> None:
    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=7, ema_decay=0.9, feedback="slave", **TINY)
    fit(cfg, tiny_episodes, tmp_path / "whole")
    with monkeypatch.context() as m:
        _crash_at(5, m, trainer, "_train_epoch")  # state saved after epoch 4
        with pytest.raises(RuntimeError, match="simulated crash"):
            fit(cfg, tiny_episodes, tmp_path / "cut")
    assert (tmp_path / "cut" / RESUME_DIR).is_dir()
    fit(cfg, tiny_episodes, tmp_path / "cut", resume=True)
    a, b = _weights(tmp_path / "whole"), _weights(tmp_path / "cut")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_act_trains_with_ema_and_equal_seeds_agree(tiny_episodes, tmp_path) -> None:
    kw = dict(chunk_size=3, history=2, dim_model=16, n_heads=2, dim_feedforward=16, n_encoder_layers=1,
              n_decoder_layers=1, epochs=2, steps_per_epoch=3, batch_size=16, ema_decay=0.9, device="cpu",
              progress=False)  # fmt: skip
    fit_act(ACTTrainConfig(**kw), tiny_episodes, tmp_path / "a")
    fit_act(ACTTrainConfig(**kw), tiny_episodes, tmp_path / "b")
    fit_act(ACTTrainConfig(**{**kw, "ema_decay": 0.0}), tiny_episodes, tmp_path / "c")
    a, b, c = _weights(tmp_path / "a"), _weights(tmp_path / "b"), _weights(tmp_path / "c")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a if a[k].is_floating_point())


def test_slave_map_recovers_the_demonstrations_slave(tiny_episodes) -> None:
    """Fitted on the demonstrations, the map explains the slave's 20 ms angle steps, and it
    recovers an exactly linear slave."""
    model = make_model(make_config("s2sm", hidden_size=8, autoregression=2))
    seqs = make_sequences(tiny_episodes, 20)
    fitted = fit_slave_map(model, seqs)
    assert fitted.r2_step[0] > 0.9, fitted.r2_step  # θ1, the swing
    # an exactly linear slave: s[t+1] = 0.5 s[t] + 0.5 m[t+1]
    rng = np.random.default_rng(0)
    m = rng.normal(size=(4, 50, 9))
    s = np.zeros_like(m)
    for t in range(49):
        s[:, t + 1] = 0.5 * s[:, t] + 0.5 * m[:, t + 1]
    fake = [type(seqs[0])(i, 0, s[i], m[i]) for i in range(4)]
    exact = fit_slave_map(model, fake)
    w = exact.weight.numpy()
    np.testing.assert_allclose(w[:9], 0.5 * np.eye(9), atol=2e-3)
    np.testing.assert_allclose(w[9:18], 0.5 * np.eye(9), atol=2e-3)


def test_rollout_through_the_slave_feeds_the_slaves_answer(tiny_episodes) -> None:
    model = make_model(
        make_config("s2sm", hidden_size=8, autoregression=3), generator=torch.Generator().manual_seed(1)
    )
    torch.nn.init.normal_(model.backbone.head.weight, std=0.1)
    slave = fit_slave_map(model, make_sequences(tiny_episodes, 20))
    fn = slave_feedback(model, slave)
    seen = []
    real_predict = model.predict

    def spy(x, state=None):
        seen.append(x.detach().clone())
        return real_predict(x, state)

    model.predict = spy  # type: ignore[method-assign]
    x = torch.randn(2, 6, 9)
    with torch.no_grad():
        y, _ = model.rollout(x, 3, feedback_fn=fn)
    for t in range(6):
        if t % 3 == 0:
            assert torch.equal(seen[t], x[:, t : t + 1])  # a window starts at the recorded state
        else:  # the slave's answer to the predicted master, from the input of the step before
            torch.testing.assert_close(seen[t], slave(seen[t - 1], y[:, t - 1 : t, 9:]))
    with pytest.raises(ValueError, match="through the slave"):
        slave_feedback(make_model(make_config("s2m")), slave)


def test_error_feedback_reads_the_record_moved_by_the_command_error(tiny_episodes, tmp_path) -> None:
    """feedback="error": with the recorded master as command the model reads the recorded slave
    (the map's own error never enters); a command deviation δm moves what it reads next by
    δm·W_m, and a state deviation carries on through W_s; a training run with it learns."""
    model = make_model(
        make_config("s2sm", hidden_size=8, autoregression=3), generator=torch.Generator().manual_seed(1)
    )
    slave = fit_slave_map(model, make_sequences(tiny_episodes, 20))
    fn = ErrorFeedback(model, slave)
    x, y = torch.randn(2, 6, 9), torch.randn(2, 6, 18)
    fn.bind(x, y)
    exact = torch.cat([torch.zeros(2, 1, 9), y[:, 2:3, 9:]], dim=-1)  # M̂[3] = the recorded M[3]
    torch.testing.assert_close(fn(x[:, 2:3], exact, 3), x[:, 3:4])
    dm, ds = 0.1 * torch.randn(2, 1, 9), 0.1 * torch.randn(2, 1, 9)
    off = fn(x[:, 2:3] + ds, exact + torch.cat([torch.zeros(2, 1, 9), dm], dim=-1), 3)
    torch.testing.assert_close(off, x[:, 3:4] + ds @ slave.weight[:9] + dm @ slave.weight[9:18])
    # inside the rollout: every step after a window start gets the recorded input of its step
    # when the prediction's master equals the record (a model that outputs the targets)
    seen = []

    def spy(x_t, state=None):
        seen.append(x_t.detach().clone())
        return y[:, len(seen) - 1 : len(seen)], state

    model.predict = spy  # type: ignore[method-assign]
    fn.bind(x, y)
    with torch.no_grad():
        model.rollout(x, 3, feedback_fn=fn)
    torch.testing.assert_close(torch.cat(seen, dim=1), x)
    with pytest.raises(ValueError, match="through the slave"):
        ErrorFeedback(make_model(make_config("s2m")), slave)
    res = fit(TrainConfig(model="s2sm", autoregression=3, epochs=6, feedback="error", **TINY), tiny_episodes,
              tmp_path / "err")  # fmt: skip
    rows = [json.loads(r) for r in (tmp_path / "err" / "metrics.jsonl").read_text().splitlines()]
    losses = [r["train_loss"] for r in rows if "train_loss" in r]
    assert losses[-1] < losses[0] and np.isfinite(res.best_val_loss)


def test_feedback_and_ema_options_are_validated() -> None:
    with pytest.raises(UserError, match="feedback"):
        TrainConfig(feedback="model")
    with pytest.raises(UserError, match="ema_decay"):
        TrainConfig(ema_decay=1.0)
    with pytest.raises(UserError, match="ema_decay"):
        ACTTrainConfig(ema_decay=-0.1)


def test_split_seed_takes_the_split_alone_from_another_seed(tiny_episodes, tmp_path) -> None:
    """``split_seed``: the weights' seed and the split's seed apart (the lottery study)."""

    def val_ids(**kw) -> list[int]:
        cfg = TrainConfig(model="s2sm", autoregression=1, epochs=1, val_fraction=0.3, **TINY, **kw)
        out = tmp_path / "_".join(f"{k}{v}" for k, v in kw.items())
        fit(cfg, tiny_episodes, out)
        return json.loads((out / "checkpoint" / "config.json").read_text())["dataset"]["val_episodes"]

    seeds = {s: val_ids(seed=s) for s in range(4)}
    a, b = next((x, y) for x in seeds for y in seeds if seeds[x] != seeds[y])  # two seeds, two splits
    assert val_ids(seed=a, split_seed=b) == seeds[b]
    with pytest.raises(UserError, match="split_seed"):
        TrainConfig(split_seed=-1)


def test_a_fresh_run_drops_an_earlier_runs_snapshots(tiny_episodes, tmp_path) -> None:
    """Over an earlier run (--overwrite), its snapshots go when the new run starts: else a race
    of the new run's snapshots (train --select-by dev) would also race the old run's weights.
    A resumed run keeps its own."""
    from bilateral_il.training.loop import SNAPSHOT_DIR

    out = tmp_path / "run"
    fit(TrainConfig(model="s2sm", autoregression=2, epochs=4, snapshot_every=1, **TINY), tiny_episodes, out)
    assert sorted(p.name for p in (out / SNAPSHOT_DIR).iterdir())[-1] == "epoch_0004"
    again = TrainConfig(model="s2sm", autoregression=2, epochs=2, snapshot_every=1, seed=3, **TINY)
    fit(again, tiny_episodes, out, overwrite=True)
    snaps = sorted(p.name for p in (out / SNAPSHOT_DIR).iterdir())
    assert snaps == ["epoch_0001", "epoch_0002"]
    meta = json.loads((out / SNAPSHOT_DIR / "epoch_0002" / "config.json").read_text())
    assert meta["training"]["seed"] == 3  # the new run's
