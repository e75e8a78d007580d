"""Autoregression semantics (DESIGN.md §7), checked on the inputs the backbone receives."""

from __future__ import annotations

import pytest
import torch

from bilateral_il.policies import make_config, make_model


def instrumented(kind: str, n: int):
    torch.manual_seed(0)
    model = make_model(make_config(kind, hidden_size=8, num_layers=1, autoregression=n))
    torch.nn.init.normal_(model.backbone.head.weight)  # residual models start with a zero head
    calls: list[dict] = []

    def hook(module, args, output):
        x, state = args
        calls.append({"x": x.detach().clone(), "state_in": state, "y": output[0], "state": output[1]})

    model.backbone.register_forward_hook(hook)
    return model, calls


@pytest.mark.parametrize("kind", ["s2m", "sm2sm", "s2sm"])
def test_n1_every_input_is_the_recorded_state(kind: str) -> None:
    model, calls = instrumented(kind, 1)
    d_in = 9 * len(model.input_parts)
    x_rec = torch.randn(4, 12, d_in)
    y, _ = model.rollout(x_rec, 1)
    assert y.shape == (4, 12, 9 * len(model.output_parts))
    assert len(calls) == 1 and calls[0]["state_in"] is None
    assert torch.equal(calls[0]["x"], x_rec)


@pytest.mark.parametrize("kind", ["sm2sm", "s2sm"])
@pytest.mark.parametrize("n", [2, 3, 5])
def test_recorded_state_only_at_window_starts_else_own_prediction(kind: str, n: int) -> None:
    model, calls = instrumented(kind, n)
    t_steps = 11
    d_in = 9 * len(model.input_parts)
    x_rec = torch.randn(3, t_steps, d_in)
    y, _ = model.rollout(x_rec, n)
    assert len(calls) == t_steps
    for t, call in enumerate(calls):
        x_t = call["x"][:, 0]  # (B, d_in)
        if t % n == 0:
            assert torch.equal(x_t, x_rec[:, t]), f"t={t}: window start must be recorded"
        else:
            prev = y[:, t - 1]  # (B, d_out) the model's prediction of step t
            fed = prev if kind == "sm2sm" else prev[:, :9]  # SM2SM: Ŝ and M̂; S2SM: Ŝ
            assert torch.equal(x_t, fed), f"t={t}: input must be the previous prediction"
            assert not torch.equal(x_t, x_rec[:, t])
        # The hidden state runs on across windows (never reset at a window start).
        if t > 0:
            assert call["state_in"] is calls[t - 1]["state"]


def test_s2m_cannot_feed_back() -> None:
    model, _ = instrumented("s2m", 1)
    with pytest.raises(ValueError, match="cannot feed back"):
        model.rollout(torch.randn(1, 4, 9), 2)
    with pytest.raises(ValueError, match="must be 1"):
        make_config("s2m", autoregression=5)


def test_gradient_flows_through_the_fed_back_predictions() -> None:
    model, _ = instrumented("s2sm", 3)
    x_rec = torch.randn(2, 6, 9)
    grads = []
    for detach in (False, True):
        model.zero_grad()
        y, _ = model.rollout(x_rec, 3, detach_feedback=detach)
        y[:, 2].square().sum().backward()  # third step of a window: two feedbacks deep
        grads.append(model.backbone.head.weight.grad.clone())
    assert not torch.allclose(grads[0], grads[1])


@pytest.mark.parametrize("n", [1, 4])
def test_chunked_rollout_equals_full_rollout(n: int) -> None:
    model, _ = instrumented("sm2sm", n)
    x_rec = torch.randn(2, 16, 18)
    with torch.no_grad():
        full, _ = model.rollout(x_rec, n)
        a, state = model.rollout(x_rec[:, :8], n)
        b, _ = model.rollout(x_rec[:, 8:], n, state, t0=8)
    torch.testing.assert_close(torch.cat([a, b], dim=1), full)
    with pytest.raises(ValueError, match="multiple"):
        model.rollout(x_rec[:, 3:], 4, t0=3)


def test_feedback_noise_touches_only_the_fed_back_inputs() -> None:
    model, calls = instrumented("s2sm", 3)
    x_rec = torch.randn(2, 6, 9)
    y, _ = model.rollout(x_rec, 3, feedback_noise_std=0.1, generator=torch.Generator().manual_seed(0))
    for t, call in enumerate(calls):
        x_t = call["x"][:, 0]
        if t % 3 == 0:
            assert torch.equal(x_t, x_rec[:, t])  # recorded window start: no feedback noise
        else:
            diff = x_t - y[:, t - 1, :9]
            assert 0 < diff.abs().max() < 1.0  # own prediction plus noise
