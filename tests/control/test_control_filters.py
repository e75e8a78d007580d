"""The discrete filters and the DOB are the backward-Euler forms of their continuous filters."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from bilateral_il.control import ControllerConfig, DisturbanceObserver, LowPass, PseudoDerivative

T = 0.001
G = 150.0


def _reference(num, den, u):
    """Backward-difference discretisation of num/den, simulated from rest (scipy)."""
    numd, dend, dt = signal.cont2discrete((num, den), T, method="backward_diff")
    _, y = signal.dlsim((np.squeeze(numd), dend, dt), u)
    return y[:, 0]


@pytest.fixture
def u():
    rng = np.random.default_rng(7)
    return np.cumsum(rng.normal(size=400)) * 0.01 + np.sin(np.arange(400) * 0.05)


def _run(filt, u):
    return np.array([filt.update(np.full((1, 1), x))[0, 0] for x in u])


@pytest.mark.parametrize("g", [50.0, 150.0, 400.0])
def test_lowpass_is_backward_diff_of_g_over_s_plus_g(u, g):
    y = _run(LowPass(g, T, (1, 1)), u)
    np.testing.assert_allclose(y, _reference([g], [1.0, g], u), rtol=0, atol=1e-12)


@pytest.mark.parametrize("g", [50.0, 150.0, 400.0])
def test_pseudo_derivative_is_backward_diff_of_gs_over_s_plus_g(u, g):
    pd = PseudoDerivative(g, T, (1, 1))
    pd.reset(np.zeros((1, 1)))  # from rest at θ = 0, as dlsim starts
    w = _run(pd, u)
    np.testing.assert_allclose(w, _reference([g, 0.0], [1.0, g], u), rtol=0, atol=1e-12)


def test_pseudo_derivative_of_a_ramp_is_its_slope():
    pd = PseudoDerivative(G, T, (1, 3))
    pd.reset(np.zeros((1, 3)))
    slope = np.array([[0.5, -2.0, 1.0]])
    for k in range(1, 200):  # 200 ms = 30 time constants
        w = pd.update(slope * k * T)
    np.testing.assert_allclose(w, slope, rtol=1e-9)


def test_dob_on_a_still_robot_is_a_first_order_lag():
    """τ̂_dis = g/(s+g)·τ_motor when ω = 0: within 5 % after 5/g, not yet after 1/g."""
    cfg = ControllerConfig()
    g = cfg.dob_cutoff_rad_s
    dob = DisturbanceObserver(cfg, 1)
    dob.reset(0.0)
    tau = np.array([[0.1, -0.2, 0.05]])
    omega = np.zeros((1, 3))
    est = np.array([dob.update(tau, omega)[0].copy() for _ in range(100)])  # (100, 3)
    n1, n5 = round(1 / g / T), round(5 / g / T)  # 7 and 33 periods
    ratio = est / tau[0]
    assert np.all(ratio[n1 - 1] < 0.7)  # continuous: 1 − e⁻¹ = 0.63
    assert np.all(np.abs(ratio[n5 - 1] - 1) < 0.05)  # continuous: 1 − e⁻⁵ = 0.993
    expected = 1 - (1 / (1 + g * T)) ** np.arange(1, 101)
    np.testing.assert_allclose(ratio, np.repeat(expected[:, None], 3, 1), atol=1e-12)
