"""Diagnostics of the learned closed loop: step slopes, the replay baseline, hold ratios."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bilateral_il.evaluation.fidelity import references_by_height
from bilateral_il.execution.diagnostics import BatchReplayPolicy, hold_ratios, replay_baseline, step_slopes
from bilateral_il.policies import make_config, make_model
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


class _Ep:
    def __init__(self, index, columns, meta):
        self.index, self.columns, self.meta = index, columns, meta


@pytest.fixture(scope="module")
def demos():
    heights, seeds = [45.0, 45.0, 19.0], [3, 4, 5]
    recs, metas = run_teleop(
        [HeightSchedule.constant(h) for h in heights], seeds, TeleopSettings(duration_s=13.0)
    )
    return [_Ep(i, r, m) for i, (r, m) in enumerate(zip(recs, metas, strict=True))]


class _Oracle(torch.nn.Module):
    """Predicts the recorded next step scaled by ``g`` (a model that knows the future)."""

    input_parts = ("s",)
    kind = "s2sm"

    def __init__(self, s_next, m_next, g):
        super().__init__()
        self.s_next, self.m_next, self.g = s_next, m_next, g

    def forward(self, s, m=None):
        s_hat = s + self.g * (self.s_next - s)
        m_hat = s + self.g * (self.m_next - s)
        return s_hat, m_hat, None


def test_step_slope_of_a_model_that_does_not_move_is_zero(demos):
    model = make_model(make_config("s2sm", hidden_size=4))  # residual head at zero: "next = current"
    sl = step_slopes(model, demos[:1])
    assert sl.slave == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    # its M̂ guess is θ_m = θ_s: no lead at all
    assert sl.master == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert sl.n_steps == 20 * (13000 // 20 - 1)


def test_step_slope_measures_a_shrunk_step(demos, monkeypatch):
    ep = demos[0]
    s = torch.as_tensor(ep.columns["observation.state"][: 650 * 20].reshape(650, 20, 9).transpose(1, 0, 2),
                        dtype=torch.float32)  # fmt: skip
    m = torch.as_tensor(
        ep.columns["action"][: 650 * 20].reshape(650, 20, 9).transpose(1, 0, 2), dtype=torch.float32
    )
    for g in (1.0, 0.8):
        oracle = _Oracle(s[:, 1:], m[:, 1:], g)
        sl = step_slopes(oracle, [ep])
        assert sl.slave[0] == pytest.approx(g, rel=1e-4)
        assert sl.master[0] == pytest.approx(g, rel=1e-4)
        assert sl.master_calibration[0] == pytest.approx(1 / g, rel=1e-4)


def test_replaying_the_demonstrations_draws_like_them(demos):
    refs = references_by_height([e.columns for e in demos], [e.meta["paper_height_mm"] for e in demos])
    rows = replay_baseline(demos, refs, ("conv", "fb"))
    for r in rows:
        assert r.n == 3 and r.strict == 3, [x["reason"] for x in r.rows]
        assert r.period_ratio == pytest.approx(1.0, abs=0.05)
        assert r.amplitude_ratio == pytest.approx(1.0, abs=0.05)


def test_batch_replay_gives_each_env_its_own_demonstration(demos):
    p = BatchReplayPolicy(
        [e.columns["observation.state"] for e in demos], [e.columns["action"] for e in demos]
    )
    p.reset(3)
    s_hat, m_hat = p.step(np.zeros((3, 9)))
    for i, e in enumerate(demos):
        np.testing.assert_array_equal(s_hat[i], e.columns["observation.state"][20])
        np.testing.assert_array_equal(m_hat[i], e.columns["action"][20])
    with pytest.raises(ValueError, match="3 demonstrations"):
        p.reset(2)


def test_hold_ratio_is_one_for_repeating_and_zero_for_an_exact_prediction():
    rng = np.random.default_rng(0)
    s = np.cumsum(rng.normal(size=(2000, 9)), axis=0)
    repeat = np.full_like(s, np.nan)
    repeat[20:] = s[:-20]  # "the state 20 ms earlier" as the prediction
    r = hold_ratios([{"prediction.slave": repeat, "observation.state": s}])
    assert all(v == pytest.approx(1.0) for v in r.values())
    r = hold_ratios([{"prediction.slave": s.copy(), "observation.state": s}])
    assert all(v == pytest.approx(0.0) for v in r.values())
