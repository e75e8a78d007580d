"""The policy interface of the autonomous loop: stepping equals the batched forward."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bilateral_il.policies import POLICIES, Policy, S2MConfig, make_config, make_model


def random_model(kind: str, seed: int = 0):
    torch.manual_seed(seed)
    model = make_model(make_config(kind, hidden_size=12, num_layers=2))
    torch.nn.init.normal_(model.backbone.head.weight, std=0.3)  # residual head starts at 0
    g = torch.Generator().manual_seed(seed)
    stats = {
        "s_mean": torch.randn(9, generator=g),
        "s_std": torch.rand(9, generator=g) + 0.5,
        "m_mean": torch.randn(9, generator=g),
        "m_std": torch.rand(9, generator=g) + 0.5,
    }
    model.set_normalization(stats)
    return model.eval()


def test_registry_holds_the_three_models_and_act() -> None:
    assert POLICIES.names() == ["act", "s2m", "s2sm", "sm2sm"]


@pytest.mark.parametrize("kind", ["s2m", "sm2sm", "s2sm"])
def test_step_over_a_sequence_equals_the_batched_forward(kind: str) -> None:
    model = random_model(kind)
    rng = np.random.default_rng(1)
    s = rng.normal(size=(3, 15, 9))  # (B, T, 9) physical units
    m = rng.normal(size=(3, 15, 9))
    with torch.no_grad():
        s_ref, m_ref, _ = model(
            torch.as_tensor(s, dtype=torch.float32), torch.as_tensor(m, dtype=torch.float32)
        )
    policy = Policy(model)
    policy.reset(3)
    for t in range(15):
        s_hat, m_hat = policy.step(s[:, t], m[:, t])
        assert m_hat.dtype == np.float64 and m_hat.shape == (3, 9)
        np.testing.assert_allclose(m_hat, m_ref[:, t].numpy(), rtol=1e-5, atol=1e-5)
        if kind == "s2m":
            assert s_hat is None
        else:
            np.testing.assert_allclose(s_hat, s_ref[:, t].numpy(), rtol=1e-5, atol=1e-5)
    # reset restarts from a zero LSTM state
    policy.reset(3)
    _, m0 = policy.step(s[:, 0], m[:, 0])
    np.testing.assert_allclose(m0, m_ref[:, 0].numpy(), rtol=1e-5, atol=1e-5)


def test_sm2sm_first_step_stand_in_and_later_m_prev_required() -> None:
    model = random_model("sm2sm")
    policy = Policy(model)
    policy.reset(2)
    s0 = np.random.default_rng(2).normal(size=(2, 9))
    stand_in = s0.copy()
    stand_in[:, 6:] *= -1  # [θ_s, ω_s, −τ_s]
    a = policy.step(s0)
    policy.reset(2)
    b = policy.step(s0, stand_in)
    np.testing.assert_array_equal(a[1], b[1])
    with pytest.raises(ValueError, match="m_prev"):
        policy.step(s0)
    policy.step(s0, b[1])  # its own previous M̂


def test_step_checks_the_batch_shape() -> None:
    policy = Policy(random_model("s2sm"))
    policy.reset(2)
    with pytest.raises(ValueError, match=r"\(2, 9\)"):
        policy.step(np.zeros((3, 9)))


def test_configs_validate_and_name_the_field() -> None:
    with pytest.raises(ValueError, match="S2MConfig.autoregression"):
        S2MConfig(autoregression=5)
    with pytest.raises(ValueError, match="hidden_size"):
        make_config("s2sm", hidden_size=0)
    with pytest.raises(ValueError, match="num_layers"):
        make_config("sm2sm", num_layers=1.5)
    assert make_config("s2sm", autoregression=10).to_dict()["kind"] == "s2sm"


def test_feedback_lower_layer_starts_at_the_guess_steps_like_the_batch_and_round_trips(tmp_path) -> None:
    """PolicyConfig.lower='feedback' (issue 24): memory upstream, a memoryless layer of [h, x]."""
    from bilateral_il.policies.checkpoint import load_checkpoint, save_checkpoint
    from bilateral_il.policies.normalization import NormStats

    model = make_model(make_config("s2sm", hidden_size=8, autoregression=5, lower="feedback"),
                       torch.Generator().manual_seed(3))  # fmt: skip
    x = torch.randn(2, 6, 9)
    with torch.no_grad():  # residual: both last layers start at zero, so y = the "next = current" guess
        assert torch.equal(model.predict(x)[0], model.current_guess(x))
    for p in model.parameters():  # away from the start: the lower layer must now act
        torch.nn.init.normal_(p, std=0.3)
    with torch.no_grad():
        h, _ = model.backbone.lstm(x)
        assert not torch.allclose(model.predict(x)[0], model.backbone.head(h) + model.current_guess(x))
    norm = NormStats(np.zeros(9), np.ones(9), np.zeros(9), np.ones(9))
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    loaded, config = load_checkpoint(save_checkpoint(tmp_path / "ckpt", model, norm, {}))
    assert config["model"]["lower"] == "feedback"
    s = torch.randn(3, 20, 9)
    with torch.no_grad():
        assert torch.equal(model.eval()(s, None)[1], loaded(s, None)[1])
    policy = Policy(loaded)
    policy.reset(3)
    with torch.no_grad():
        _, m_ref, _ = loaded(s, None)
    for t in range(20):
        _, m_hat = policy.step(s[:, t].numpy().astype(np.float64), None)
        np.testing.assert_allclose(m_hat, m_ref[:, t].numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="lower"):
        make_config("s2sm", lower="mlp")
