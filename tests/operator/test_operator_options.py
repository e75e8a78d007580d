"""The human-like operator options (docs/demonstrations.md): seeded, off by default, physical."""

from __future__ import annotations

import numpy as np

from bilateral_il.operator.virtual_operator import OperatorConfig, VirtualOperator, draw_trials


def _swing(config: OperatorConfig, gain: float, seconds: float = 12.0) -> tuple[float, float]:
    """Amplitude the person intends and the pen shows, when the pen swings only ``gain`` × the
    hand's yaw (a lossy transmission): the watched pen is the intended point, scaled in yaw."""
    trials = draw_trials(config, [3])
    op = VirtualOperator(trials, np.array([0.045]), config)
    c = trials.center_rad[0]
    op.phase[:] = op.DRAW  # already drawing (skip the descent)
    op.draw_start_s[:] = 0.0
    op._drawing = True
    yaws = []
    for _ in range(int(seconds / op.dt)):
        p = op.intended[0]
        yaw = c + gain * (np.arctan2(p[1], p[0]) - c)
        r = np.hypot(p[0], p[1])
        pen = np.array([[r * np.cos(yaw), r * np.sin(yaw), p[2]]])
        op.hand_force(op.intended.copy(), np.zeros((1, 3)), pen)
        yaws.append(yaw)
    last = np.asarray(yaws[-int(3 * trials.period_s[0] / op.dt) :])
    return float(trials.amplitude_rad[0]), float((last.max() - last.min()) / 2)


def test_a_correcting_operator_restores_the_swing_through_a_and_b():
    # without correction a transmission that loses 20 % of the swing shows 0.8 × the target
    target, seen = _swing(OperatorConfig(), gain=0.8)
    assert abs(seen / target - 0.8) < 0.02
    # watching the pen, the person widens their swing until the pen reaches the target again
    corrected = OperatorConfig(correction_amp_gain_1_s=1.0, correction_phase_gain_1_s=1.0)
    target, seen = _swing(corrected, gain=0.8)
    assert abs(seen / target - 1.0) < 0.04, seen / target


def test_options_are_seeded_and_leave_the_classic_draws_alone():
    seeds = [11, 12]
    plain = draw_trials(OperatorConfig(), seeds)
    cfg = OperatorConfig(modulation_frac=0.05, dart_force_n=0.3)
    human = draw_trials(cfg, seeds)
    # start poses (used by the runner) and every classic draw are unchanged
    for name in ("period_s", "amplitude_rad", "center_rad", "start_height_above_paper_m"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(human, name))
    again = draw_trials(cfg, seeds)
    np.testing.assert_array_equal(human.mod_hz, again.mod_hz)
    meta = human.episode(1)
    assert len(meta["mod_hz"]) == 2 and np.shape(meta["dart_coef"]) == (2, 4)
    assert "mod_hz" not in plain.episode(1)  # off: nothing extra in the metadata
    # unit RMS of each drift: sum of c^2 / 2 = 1
    np.testing.assert_allclose((human.mod_coef**2).sum(axis=-1) / 2, 1.0)
