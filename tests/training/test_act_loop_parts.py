"""The three parts of LeRobot's training loop that our ACT trainer can take (issue 24/27 bisection):
windows drawn without replacement, padded end-of-episode windows, normalisation from every episode."""

from __future__ import annotations

import pytest
import torch

from bilateral_il.errors import UserError
from bilateral_il.policies.act.modeling_act import ACTModel
from bilateral_il.training.act_trainer import ACTTrainConfig, _l1, _window_index, fit_act, make_windows
from bilateral_il.training.sequences import make_sequences
from bilateral_il.training.synthetic import synthetic_episodes


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes(4, 3.0, heights_mm=(19.0, 45.0, 70.0))


def _windows(episodes, pad: bool):
    cfg = ACTTrainConfig(progress=False)
    model = ACTModel(cfg.policy_config())
    return make_windows(model, make_sequences(episodes, cfg.stride), torch.device("cpu"), pad_chunk=pad)


def test_shuffle_draws_every_window_once_per_pass_and_replacement_does_not(episodes) -> None:
    w = _windows(episodes, pad=False)
    n = len(w)
    cfg = ACTTrainConfig(window_order="shuffle", batch_size=64, seed=3, progress=False)
    g = torch.Generator().manual_seed(0)
    steps = -(-2 * n // 64)  # two passes and a bit
    drawn = torch.cat([_window_index(w, cfg, g, s) for s in range(steps)])
    first, second = drawn[:n], drawn[n : 2 * n]
    assert torch.equal(first.sort().values, torch.arange(n))  # a permutation: each window exactly once
    assert torch.equal(second.sort().values, torch.arange(n))
    assert not torch.equal(first, second)  # a new order each pass
    # the same step gives the same batch whatever came before (a resumed run draws the same)
    assert torch.equal(_window_index(w, cfg, torch.Generator(), steps - 1), drawn[-64:])
    rep = ACTTrainConfig(batch_size=64, progress=False)
    with_repl = torch.cat([_window_index(w, rep, g, s) for s in range(n // 64)])
    assert len(with_repl.unique()) < len(with_repl)  # randint draws some windows twice


def test_padded_windows_reach_the_end_and_their_padded_steps_leave_the_loss(episodes) -> None:
    whole, padded = _windows(episodes, pad=False), _windows(episodes, pad=True)
    k = whole.chunk
    n_seq = len(padded.lengths)
    assert len(padded) == int(padded.lengths.sum()) == len(whole) + n_seq * k  # every step of every sequence
    assert whole.keep(torch.arange(len(whole))) is None
    idx = torch.arange(len(padded))
    keep = padded.keep(idx)
    steps_left = padded.lengths[padded.rows] - 1 - padded.t  # real steps after t
    assert torch.equal(keep.sum(dim=1), steps_left.clamp(max=k))
    _, y, _ = padded.gather(idx)
    last = padded.y[padded.rows, padded.lengths[padded.rows] - 1]  # the episode's last real step
    pad_mask = ~keep
    assert torch.equal(y[pad_mask], last[:, None].expand_as(y)[pad_mask])  # padding repeats the last frame
    # the loss does not see what stands in the padded steps
    y_hat = torch.randn_like(y)
    y2 = y.clone()
    y2[pad_mask] += 100.0
    assert torch.equal(_l1(y_hat, y, None, keep), _l1(y_hat, y2, None, keep))
    # and with nothing padded it is the plain mean
    sub = idx[keep.all(dim=1)]
    _, ys, _ = padded.gather(sub)
    assert torch.allclose(_l1(y_hat[sub], ys, None, keep[sub]), _l1(y_hat[sub], ys, None))


def test_the_normalisation_comes_from_every_episode_or_the_training_split(episodes, tmp_path) -> None:
    from bilateral_il.policies.checkpoint import load_checkpoint

    tiny = {"seed": 0, "epochs": 1, "steps_per_epoch": 2, "batch_size": 16, "progress": False}
    fit_act(ACTTrainConfig(**tiny), episodes, tmp_path / "train")
    fit_act(ACTTrainConfig(norm_episodes="all", **tiny), episodes, tmp_path / "all")
    a, b = (load_checkpoint(tmp_path / d)[0].s_mean.detach() for d in ("train", "all"))
    assert not torch.equal(a, b)  # the validation episodes moved the statistics
    from bilateral_il.training.normalization import compute_norm_stats

    every = compute_norm_stats(make_sequences(episodes, 20))
    assert torch.allclose(b.double(), torch.as_tensor(every.s_mean), atol=1e-6)


def test_lerobots_three_parts_train_together_and_resume_as_one_run(episodes, tmp_path, monkeypatch) -> None:
    from safetensors.torch import load_file

    from bilateral_il.training import act_trainer

    parts = {"window_order": "shuffle", "pad_chunk": True, "norm_episodes": "all"}
    tiny = {"seed": 1, "epochs": 3, "steps_per_epoch": 3, "batch_size": 16, "progress": False}
    cfg = ACTTrainConfig(**tiny, **parts)
    full = fit_act(cfg, episodes, tmp_path / "full")
    real, count = act_trainer._train_epoch, {"n": 0}

    def crash_in_epoch_3(*args, **kwargs):
        count["n"] += 1
        if count["n"] == 3:
            raise RuntimeError("simulated crash")
        return real(*args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(act_trainer, "_train_epoch", crash_in_epoch_3)
        with pytest.raises(RuntimeError, match="simulated crash"):
            fit_act(cfg, episodes, tmp_path / "cut")
    resumed = fit_act(cfg, episodes, tmp_path / "cut", resume=True)
    a, b = (load_file(str(tmp_path / d / "checkpoint" / "model.safetensors")) for d in ("full", "cut"))
    assert all(torch.equal(a[k], b[k]) for k in a)  # the shuffled order picks up where it stopped
    assert resumed.best_val_loss == full.best_val_loss
    plain = fit_act(ACTTrainConfig(**tiny), episodes, tmp_path / "plain")
    assert plain.best_val_loss != full.best_val_loss


@pytest.mark.parametrize(
    "field, value", [("window_order", "random"), ("pad_chunk", "yes"), ("norm_episodes", "val")]
)
def test_a_bad_value_is_refused_in_one_line(field, value) -> None:
    with pytest.raises(UserError, match=field):
        ACTTrainConfig(**{field: value})
