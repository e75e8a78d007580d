"""The training loop: learning, determinism, artefacts, overwrite and Ctrl-C behaviour."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from bilateral_il.errors import UserError
from bilateral_il.io import MARKER_FILE
from bilateral_il.policies import load_policy, make_model
from bilateral_il.training import trainer
from bilateral_il.training.trainer import TrainConfig, fit

TINY = dict(hidden_size=16, num_layers=1, eval_every=1, progress=False, device="cpu")


def test_loss_falls_and_beats_the_trivial_predictor(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(model="s2sm", autoregression=1, epochs=60, lr=1e-2, **TINY)
    result = fit(cfg, tiny_episodes, tmp_path / "run")
    rows = [json.loads(line) for line in result.metrics_path.read_text().splitlines()]
    assert len(rows) == result.epochs
    assert rows[-1]["train_loss"] < 0.5 * rows[0]["train_loss"]
    assert result.best_val_loss < 0.8 * result.trivial_val_loss, result
    assert result.best_val_loss == min(r["val_loss"] for r in rows)


def test_autoregressive_training_beats_trivial_in_free_running_mode(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(model="sm2sm", autoregression=3, epochs=40, lr=1e-2, **TINY)
    result = fit(cfg, tiny_episodes, tmp_path / "run")
    assert result.best_val_loss < result.trivial_val_loss, result
    assert result.best_val_loss_teacher_forced < result.trivial_val_loss


def test_checkpoint_records_what_table_i_needs(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(model="s2m", epochs=3, **TINY)
    result = fit(cfg, tiny_episodes, tmp_path / "run")
    config = json.loads((result.checkpoint_path / "config.json").read_text())
    res = config["results"]
    assert res["epochs"] == 3 and res["train_time_s"] == pytest.approx(result.wall_time_s)
    assert res["best_val_loss"] == pytest.approx(result.best_val_loss)
    assert res["trivial_val_loss"] == pytest.approx(result.trivial_val_loss)
    assert config["training"]["seed"] == 0 and config["model"]["kind"] == "s2m"
    assert len(config["dataset"]["fingerprint"]) == 64
    assert config["dataset"]["val_episodes"] and set(config["dataset"]["val_episodes"]).isdisjoint(
        config["dataset"]["train_episodes"]
    )
    assert load_policy(tmp_path / "run").kind == "s2m"


def test_without_validation_every_demonstration_trains(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=4, val_per_height=0, **TINY)
    result = fit(cfg, tiny_episodes, tmp_path / "run")
    ds = json.loads((result.checkpoint_path / "config.json").read_text())["dataset"]
    assert ds["val_episodes"] == [] and ds["train_episodes"] == sorted(e.index for e in tiny_episodes)
    rows = [json.loads(line) for line in result.metrics_path.read_text().splitlines()]
    assert result.best_val_loss == min(r["val_loss"] for r in rows)  # on the training sequences
    with pytest.raises(UserError, match="val_per_height"):
        TrainConfig(val_per_height=-1)


def weights(result) -> dict[str, torch.Tensor]:
    return load_file(str(result.checkpoint_path / "model.safetensors"))


def test_equal_seeds_give_equal_weights(tiny_episodes, tmp_path) -> None:
    kw = dict(model="s2sm", autoregression=2, epochs=3, input_noise_std=0.05, **TINY)
    a = weights(fit(TrainConfig(seed=5, **kw), tiny_episodes, tmp_path / "a"))
    b = weights(fit(TrainConfig(seed=5, **kw), tiny_episodes, tmp_path / "b"))
    c = weights(fit(TrainConfig(seed=6, **kw), tiny_episodes, tmp_path / "c"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_refuses_to_overwrite_without_permission(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(model="s2m", epochs=1, **TINY)
    fit(cfg, tiny_episodes, tmp_path / "run")
    with pytest.raises(UserError, match="--overwrite"):
        fit(cfg, tiny_episodes, tmp_path / "run")
    fit(cfg, tiny_episodes, tmp_path / "run", overwrite=True)


def test_bad_config_is_a_user_error() -> None:
    for kw in (dict(model="nope"), dict(autoregression=0), dict(model="s2m", autoregression=5)):
        with pytest.raises(UserError):
            TrainConfig(**kw)
    with pytest.raises(UserError, match="lr"):
        TrainConfig(lr=-1.0)


def interrupt_at(epoch_to_fail: int, monkeypatch) -> None:
    real = trainer._train_epoch
    count = {"n": 0}

    def fake(*args, **kwargs):
        count["n"] += 1
        if count["n"] == epoch_to_fail:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer, "_train_epoch", fake)


def test_ctrl_c_leaves_a_complete_checkpoint_or_none(tiny_episodes, tmp_path, monkeypatch) -> None:
    cfg = TrainConfig(model="s2sm", epochs=10, **TINY)
    interrupt_at(1, monkeypatch)  # before any evaluation: no checkpoint at all
    with pytest.raises(KeyboardInterrupt):
        fit(cfg, tiny_episodes, tmp_path / "early")
    assert not (tmp_path / "early" / "checkpoint").exists()
    interrupt_at(4, monkeypatch)  # after three evaluated epochs: best of those, complete
    with pytest.raises(KeyboardInterrupt):
        fit(cfg, tiny_episodes, tmp_path / "late")
    config = json.loads((tmp_path / "late" / "checkpoint" / "config.json").read_text())
    assert config["results"]["interrupted"] is True and config["results"]["epochs"] == 3
    load_policy(tmp_path / "late")
    leftovers = [
        p.name for p in (tmp_path / "late").iterdir() if p.name.startswith(".") and p.name != MARKER_FILE
    ]
    assert leftovers == []


def test_truncated_bptt_trains(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(model="s2sm", autoregression=2, epochs=2, tbptt_steps=25, **TINY)
    result = fit(cfg, tiny_episodes, tmp_path / "run")
    assert result.epochs == 2


def test_device_auto_falls_back_to_cpu_and_missing_cuda_is_a_user_error() -> None:
    assert trainer.resolve_device("cpu").type == "cpu"
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert trainer.resolve_device("auto").type == expected
    if not torch.cuda.is_available():
        with pytest.raises(UserError, match="CUDA"):
            trainer.resolve_device("cuda")
    with pytest.raises(UserError, match="unknown device"):
        trainer.resolve_device("tpu9")


def test_snapshots_are_loadable_checkpoints(tiny_episodes, tmp_path) -> None:
    cfg = TrainConfig(
        model="s2sm", autoregression=2, epochs=4, snapshot_every=2, feedback_noise_std=0.05, **TINY
    )
    fit(cfg, tiny_episodes, tmp_path / "run")
    snaps = sorted(p.name for p in (tmp_path / "run" / trainer.SNAPSHOT_DIR).iterdir())
    assert snaps == ["epoch_0002", "epoch_0004"]
    assert load_policy(tmp_path / "run" / trainer.SNAPSHOT_DIR / "epoch_0002").kind == "s2sm"


def test_new_options_are_validated() -> None:
    for kw in (dict(feedback_noise_std=-0.1), dict(snapshot_every=-1), dict(snapshot_every=1.5),
               dict(detach_feedback="yes")):  # fmt: skip
        with pytest.raises(UserError):
            TrainConfig(**kw)


def test_input_jitter_picks_frames_within_j_ms_of_each_input() -> None:
    stride, t, e = 4, 6, 2
    frame = torch.arange(t)[None, :] * stride + torch.arange(stride)[:, None]  # (stride, T)
    x = torch.stack([frame + 1000 * i for i in range(e)]).reshape(e * stride, t, 1).float()
    g = torch.Generator().manual_seed(0)
    assert torch.equal(trainer.jitter_inputs(x, stride, 0, g), x)
    y = trainer.jitter_inputs(x, stride, 2, g)
    shift = y - x
    assert shift.abs().max() <= 2 and (shift != 0).any()
    assert ((y // 1000) == (x // 1000)).all()  # never another episode's frames


def test_input_lag_only_takes_older_frames_of_the_same_episode() -> None:
    stride, t, e = 4, 8, 2
    frame = torch.arange(t)[None, :] * stride + torch.arange(stride)[:, None]  # (stride, T)
    x = torch.stack([frame + 1000 * i for i in range(e)]).reshape(e * stride, t, 1).float()
    g = torch.Generator().manual_seed(1)
    y = trainer.jitter_inputs(x, stride, 0, g, lag=3)
    shift = x - y  # how many ms older each input is
    assert shift.min() >= 0 and shift.max() == 3  # never newer, never more than L ms older
    assert ((y // 1000) == (x // 1000)).all()
    with pytest.raises(UserError, match="input_lag_ms"):
        TrainConfig(input_lag_ms=20)


def test_rollout_loss_adds_the_k_step_free_running_error(tiny_episodes, tmp_path) -> None:
    # A residual model starts at its "next = current" guess whatever its LSTM weights, so its
    # first-epoch loss is its own N-step rollout error plus w times its K-step one.
    import json

    kw = dict(model="s2sm", autoregression=2, epochs=1, input_noise_std=0.0, tau_noise_std=0.0,
              tbptt_steps=None, **TINY)  # fmt: skip
    fit(TrainConfig(**kw), tiny_episodes, tmp_path / "plain")
    fit(TrainConfig(rollout_steps=10, rollout_weight=0.5, **kw), tiny_episodes, tmp_path / "long")
    plain = json.loads((tmp_path / "plain" / "metrics.jsonl").read_text().splitlines()[0])
    long = json.loads((tmp_path / "long" / "metrics.jsonl").read_text().splitlines()[0])
    model = make_model(TrainConfig(**kw).policy_config())
    split = json.loads((tmp_path / "plain" / "checkpoint" / "config.json").read_text())["dataset"]
    train_eps = [e for e in tiny_episodes if e.index in set(split["train_episodes"])]
    model.set_normalization({k: v for k, v in load_policy(tmp_path / "plain").model.state_dict().items()
                             if k in ("s_mean", "s_std", "m_mean", "m_std")})  # fmt: skip
    batch = trainer._make_batch(model, trainer.make_sequences(train_eps, 20), torch.device("cpu"))
    batch.weight = trainer.delta_weights(batch)
    with torch.no_grad():
        errs = [trainer._masked_mse(model.rollout(batch.x, k)[0], batch.y, batch.mask, batch.weight)
                for k in (2, 10)]  # fmt: skip
    err_n, err_k = (float(e) for e in errs)
    assert err_k > err_n  # holding a state for 10 steps is worse than for 2
    assert plain["train_loss"] == pytest.approx(err_n, rel=1e-5)
    assert long["train_loss"] == pytest.approx(err_n + 0.5 * err_k, rel=1e-5)
    with pytest.raises(UserError, match="rollout_steps"):
        TrainConfig(model="s2sm", autoregression=5, rollout_steps=5)


def test_input_jitter_trains_with_and_without_segments(tiny_episodes, tmp_path) -> None:
    for seg in (None, 5):
        cfg = TrainConfig(
            model="s2sm", autoregression=2, epochs=2, input_jitter_ms=5, segment_steps=seg, **TINY
        )
        assert fit(cfg, tiny_episodes, tmp_path / f"run{seg}").epochs == 2
    with pytest.raises(UserError):
        TrainConfig(input_jitter_ms=20)


def test_select_last_keeps_the_last_epoch(tiny_episodes, tmp_path) -> None:
    kw = dict(model="s2sm", autoregression=1, epochs=6, patience=0, **TINY)
    last = fit(TrainConfig(select="last", **kw), tiny_episodes, tmp_path / "last")
    rows = [json.loads(line) for line in last.metrics_path.read_text().splitlines()]
    assert last.best_epoch == 6 and last.best_val_loss == rows[-1]["val_loss"]
    with pytest.raises(UserError, match="select"):
        TrainConfig(select="best")


def test_auto_recipe_depends_on_n() -> None:
    one, five = TrainConfig(autoregression=1), TrainConfig(autoregression=5)
    assert (one.segment_steps, one.tbptt_steps, one.select, one.max_epochs) == (100, None, "val", 400)
    assert (five.segment_steps, five.tbptt_steps, five.select, five.max_epochs) == (None, 100, "val", 60)
    assert TrainConfig(autoregression=5, segment_steps=100, select="val").segment_steps == 100
    with pytest.raises(UserError, match="segment_steps"):
        TrainConfig(segment_steps="whole")


def test_speed_changed_replays_faster_with_scaled_velocity(tiny_episodes) -> None:
    ep = tiny_episodes[0]
    fast = trainer.speed_changed(ep, 1.25, 99)
    s = np.asarray(ep.columns["observation.state"])
    f = fast.columns["observation.state"]
    assert fast.index == 99 and len(f) == len(np.arange(0.0, len(s) - 1, 1.25))
    k = 400  # frame 400 of the fast replay is frame 500 of the original
    np.testing.assert_allclose(f[k, :3], s[500, :3])
    np.testing.assert_allclose(f[k, 3:6], 1.25 * s[500, 3:6])
    np.testing.assert_allclose(f[k, 6:], s[500, 6:])
    with pytest.raises(UserError, match="speed_factors"):
        TrainConfig(speed_factors=[3.0])


def test_tau_noise_touches_the_torque_channels_of_every_input_part_only() -> None:
    x = torch.zeros(3, 50, 18)  # SM2SM's input: S then M, 9 channels each
    gen = lambda: torch.Generator().manual_seed(7)  # noqa: E731
    base = TrainConfig(model="sm2sm", autoregression=3, input_noise_std=0.1, **TINY)
    plain = trainer.add_input_noise(x, base, gen())
    assert torch.equal(plain, 0.1 * torch.randn(x.shape, generator=gen()))  # unchanged draw without it
    noisy = trainer.add_input_noise(
        x, TrainConfig(**{**base.__dict__, "tau_noise_std": 0.5, "tau_noise_joints": [1, 2, 3]}), gen()
    )
    extra = (noisy - plain).reshape(-1, 18)
    tau = [6, 7, 8, 15, 16, 17]
    assert torch.count_nonzero(extra[:, [c for c in range(18) if c not in tau]]) == 0
    assert abs(float(extra[:, tau].std()) - 0.5) < 0.05  # the τ channels got the extra std
    with pytest.raises(UserError, match="tau_noise_std"):
        TrainConfig(tau_noise_std=-1.0)
    only2 = trainer.add_input_noise(
        x, TrainConfig(**{**base.__dict__, "tau_noise_std": 0.5, "tau_noise_joints": [2]}), gen()
    )
    touched = torch.nonzero((only2 - plain).reshape(-1, 18).abs().sum(0)).flatten().tolist()
    assert touched == [7, 16]  # τ2 of S and of M
    with pytest.raises(UserError, match="tau_noise_joints"):
        TrainConfig(tau_noise_joints=[0])


def test_s2sm_recipe_puts_tau_noise_on_tau2_and_old_checkpoints_keep_none() -> None:
    from bilateral_il.training.act_trainer import make_train_config

    five, ten = TrainConfig(model="s2sm", autoregression=5), TrainConfig(model="s2sm", autoregression=10)
    assert (five.tau_noise_std, five.tau_noise_joints) == (trainer.S2SM_AR_TAU_NOISE[2], [2])
    assert ten.tau_noise_std == trainer.S2SM_AR_TAU_NOISE[2]
    assert TrainConfig(model="sm2sm", autoregression=5).tau_noise_std == 0.0
    saved = {k: v for k, v in asdict(five).items() if k not in ("tau_noise_std", "tau_noise_joints")}
    assert make_train_config(saved).tau_noise_std == 0.0  # trained before the option: none
    assert make_train_config(asdict(five)).tau_noise_std == five.tau_noise_std
