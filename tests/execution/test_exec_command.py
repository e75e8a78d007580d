"""Command generators: conv (eqs. 3–5) and fb (eqs. 12–15)."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.execution.command import COMMANDS, check_compatible, make_command


def test_registry_names():
    assert COMMANDS.names() == ["conv", "fb"]
    assert make_command("fb").requires_slave_prediction is True
    assert make_command("conv").requires_slave_prediction is False
    with pytest.raises(UserError, match="unknown command 'pid'"):
        make_command("pid")


def test_conv_is_m_hat_and_ignores_slave():
    gen = make_command("conv", batch_size=2)
    m_hat = np.arange(18.0).reshape(2, 9)
    s = np.full((2, 9), 100.0)
    np.testing.assert_array_equal(gen.update(m_hat, s, -s), m_hat)
    np.testing.assert_array_equal(gen.update(m_hat), m_hat)


def test_fb_scripted_policy_offset_through_lpf():
    """Ŝ is off by d; M̂ constant: command = m0 + D·d·(1 − 0.5**k) after k corrections."""
    b = 2
    m0 = np.tile(np.array([0.1, 0.2, 0.3, 1.0, 2.0, 3.0, 0.01, 0.02, 0.03]), (b, 1))
    d = np.array([0.04, -0.02, 0.01, 0.5, -0.5, 0.25, 0.008, -0.004, 0.002])
    s_res = np.tile(np.linspace(-1, 1, 9), (b, 1))
    gen = make_command("fb", batch_size=b, lpf_k=0.5)
    s_hat_prev = None  # Ŝ predicted one policy step earlier for "now"
    got = []
    for _ in range(4):
        got.append(gen.update(m0, s_hat_prev, s_res))
        s_hat_prev = s_res + d  # scripted policy: prediction for the next step is off by d
    sign = np.array([1, 1, 1, 1, 1, 1, -1, -1, -1.0])
    # Hand-computed (eq. 15, K = 0.5, y0 = x0):
    #   step 0: x = m0 (no Ŝ yet)          y = m0
    #   step 1: x = m0 + D d               y = 0.5 m0 + 0.5 (m0 + D d) = m0 + 0.5 D d
    #   step 2:                            y = m0 + 0.75 D d
    #   step 3:                            y = m0 + 0.875 D d
    for k, frac in enumerate([0.0, 0.5, 0.75, 0.875]):
        np.testing.assert_allclose(got[k], m0 + frac * sign * d, rtol=0, atol=1e-15)
    # τ moves opposite to the correction (eq. 14): Ŝ_τ too high → τ_cmd lower.
    assert got[3][0, 6] < m0[0, 6] and got[3][0, 0] > m0[0, 0]


def test_fb_explicit_numbers_single_joint():
    gen = make_command("fb", batch_size=1, lpf_k=0.5)
    m = np.zeros((1, 9))
    s_res = np.zeros((1, 9))
    s_hat = np.zeros((1, 9))
    s_hat[0, 0] = 0.2  # θ1 predicted 0.2 rad above the measurement
    s_hat[0, 6] = 0.1  # τ1 predicted 0.1 N m above the measurement
    assert gen.update(m, None, s_res)[0, 0] == 0.0
    c1 = gen.update(m, s_hat, s_res)[0]
    assert c1[0] == pytest.approx(0.1) and c1[6] == pytest.approx(-0.05)
    c2 = gen.update(m, s_hat, s_res)[0]
    assert c2[0] == pytest.approx(0.15) and c2[6] == pytest.approx(-0.075)


def test_fb_first_input_initialises_filter_and_reset():
    gen = make_command("fb", batch_size=1, lpf_k=0.5)
    m = np.full((1, 9), 3.0)
    np.testing.assert_array_equal(gen.update(m), m)  # no transient from zero
    gen.update(np.zeros((1, 9)))
    gen.reset(3)
    m3 = np.full((3, 9), -2.0)
    np.testing.assert_array_equal(gen.update(m3), m3)


def test_fb_k_zero_is_unfiltered_and_shape_checked():
    gen = make_command("fb", batch_size=1, lpf_k=0.0)
    gen.update(np.zeros((1, 9)))
    s_hat = np.ones((1, 9))
    out = gen.update(np.zeros((1, 9)), s_hat, np.zeros((1, 9)))
    np.testing.assert_array_equal(out, [[1, 1, 1, 1, 1, 1, -1, -1, -1]])
    with pytest.raises(ValueError, match="shape"):
        gen.update(np.zeros((2, 9)))
    with pytest.raises(UserError, match="lpf_k"):
        make_command("fb", lpf_k=1.0)


def test_fb_nan_propagates_for_watchdog():
    gen = make_command("fb", batch_size=2)
    s_hat = np.zeros((2, 9))
    s_hat[1, 2] = np.nan
    out = gen.update(np.zeros((2, 9)), s_hat, np.zeros((2, 9)))
    assert np.all(np.isfinite(out[0])) and not np.all(np.isfinite(out[1]))


def test_check_compatible():
    check_compatible("conv", "s2m")
    check_compatible("fb", "s2sm")
    check_compatible("fb", "SM2SM")
    with pytest.raises(UserError) as err:
        check_compatible("fb", "s2m")
    assert str(err.value) == (
        "S2M predicts no slave state Ŝ, so command feedback (fb) is not defined for it; use --command conv"
    )
    with pytest.raises(UserError, match="unknown model kind"):
        check_compatible("conv", "gpt")


def test_fb_signs_halve_a_constant_tracking_error():
    """Closed loop with a toy slave: θ_s follows the command minus a sag b; in 4ch the slave's
    reaction torque is τ_s = −τ_cmd − b_τ. A perfect scripted policy predicts Ŝ = [m_θ, m_ω,
    −m_τ]. conv leaves the error b; fb (eqs. 12–14) halves it in θ, ω and τ, so the variance
    ratio conv/fb of eqs. 19–21 is 4 in every group (the direction Table III reports)."""
    from bilateral_il.evaluation.metrics import variance_ratios, variances

    m0 = np.array([[0.1, 0.2, -1.7, 0.0, 0.0, 0.0, 0.02, 0.05, 0.01]])
    bias = np.array([0.01, -0.02, 0.03, 0.1, 0.1, -0.1, 0.004, -0.003, 0.002])
    s_hat_pred = m0.copy()
    s_hat_pred[:, 6:] = -m0[:, 6:]  # 4ch: τ_s = −τ_m

    def plant(cmd):
        s = cmd - bias
        s[:, 6:] = -cmd[:, 6:] - bias[6:]
        return s

    v = {}
    for name in ("conv", "fb"):
        gen = make_command(name, batch_size=1)
        s_res = plant(m0)
        s_hat_prev = None
        s_log, s_hat_log = [], []
        for _ in range(30):
            cmd = gen.update(m0, s_hat_prev, s_res)
            if s_hat_prev is not None:
                s_log.append(s_res[0])
                s_hat_log.append(s_hat_prev[0])
            s_hat_prev = s_hat_pred
            s_res = plant(cmd)
        err = s_log[-1] - s_hat_log[-1]
        np.testing.assert_allclose(np.abs(err), np.abs(bias) * (1.0 if name == "conv" else 0.5),
                                   rtol=1e-6)  # fmt: skip
        v[name] = variances(np.array(s_log[5:]), np.array(s_hat_log[5:]))
    r = variance_ratios(v["conv"], v["fb"])
    assert r.theta == pytest.approx(4.0) and r.omega == pytest.approx(4.0)
    assert r.tau == pytest.approx(4.0) and r.total == pytest.approx(12.0)
