"""Closed-loop data: the operator takes over from a moving pen and goes on drawing (DAgger)."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.evaluation.fidelity import period_s
from bilateral_il.execution.replay import ReplayPolicy
from bilateral_il.operator.virtual_operator import OperatorConfig, draw_trials
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.dagger import SETTLE_S, DaggerConfig, takeover_episodes
from bilateral_il.teleop.loop import TeleopSettings, TeleopStart, run_teleop

H45 = HeightSchedule.constant(45)


@pytest.fixture(scope="module")
def demo():
    recs, _ = run_teleop([H45], [7], TeleopSettings(duration_s=13.0))
    return recs[0]


def test_a_takeover_in_mid_swing_keeps_drawing_at_the_operators_period(demo):
    # start both devices where the demonstration's slave is at 6 s, moving as it moves
    k = 6000
    th = demo["truth.theta_s"][k][None]
    qvel = (demo["truth.theta_s"][k] - demo["truth.theta_s"][k - 1])[None] / 1e-3
    assert abs(qvel[0, 0]) > 0.05  # really in motion
    recs, _ = run_teleop(
        [H45], [11], TeleopSettings(duration_s=5.0), engine="python", start=TeleopStart(th, qvel)
    )
    rec = recs[0]
    # the pen starts where it was and stays on the paper (no lift-off, no plunge)
    assert np.abs(rec["truth.theta_s"][0] - th[0]).max() < 1e-3
    contact = rec["truth.contact_force_n"][:, 0]
    assert (contact[200:] > 0.05).mean() > 0.95
    # and it swings at the new operator's own period, through the whole arc
    period = draw_trials(OperatorConfig(), [11]).period_s[0]
    assert period_s(rec["truth.theta_s"][:, 0]) == pytest.approx(period, rel=0.1)
    assert np.ptp(rec["truth.theta_s"][:, 0]) > 0.6
    # 4ch control holds: master and slave stay together
    assert np.abs(rec["truth.theta_m"][:, 0] - rec["truth.theta_s"][:, 0]).max() < 0.02


def test_takeover_episodes_are_cut_labelled_and_deterministic(demo):
    policy = ReplayPolicy(demo["observation.state"], demo["action"])
    cfg = DaggerConfig(runs_per_height=1, switch_s=(2.5, 3.0), takeover_s=1.2, commands=("conv",))
    a = takeover_episodes(policy, cfg, 0, first_index=100, heights_mm=(45.0,))
    b = takeover_episodes(policy, cfg, 0, first_index=100, heights_mm=(45.0,))
    assert len(a) == 1 and a[0].index == 100
    ep = a[0]
    assert len(ep.columns["observation.state"]) == round((1.2 - SETTLE_S) * 1000)
    assert ep.meta["dagger"]["command"] == "conv" and 2.5 <= ep.meta["dagger"]["switch_s"] <= 3.0
    assert ep.meta["paper_height_mm"] == 45.0
    for col in ep.columns:
        np.testing.assert_array_equal(ep.columns[col], b[0].columns[col])


def test_dagger_config_refuses_bad_values():
    with pytest.raises(UserError, match="rounds"):
        DaggerConfig(rounds=-1)
    with pytest.raises(UserError, match="switch_s"):
        DaggerConfig(switch_s=(5.0, 2.0))
    with pytest.raises(UserError, match="commands"):
        DaggerConfig(commands=("zoh",))
