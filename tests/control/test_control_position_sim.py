"""PositionController on the simulated slave in free space: step and sine tracking.

The paper is lowered to 10 mm and the arm posed high (tip 0.17 m above the desk), so the
pen touches nothing. PD gains Kp = 2500 s⁻², Kd = 100 s⁻¹ (ω_n = 50 rad/s, ζ = 1) with
DOB compensation make each joint a critically damped second-order system: 10–90 % rise
3.36/ω_n ≈ 67 ms, no overshoot. Measured (docs/control.md): rise 69–77 ms, overshoot
≤ 0.2 %, within 2 % after 140–154 ms, |e| < 0.16 mrad after 300 ms; sine 0.3 rad at
0.4 Hz with ω feed-forward: 0.17 mrad RMS, 0.56 mrad peak (1.0 mrad RMS at 1 Hz).
"""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il import kinematics
from bilateral_il.control import ControllerConfig, PositionController
from bilateral_il.sim.world import TouchWorld

THETA0 = np.array([0.0, 0.5, -0.6])


def track(command, steps: int, estimates: dict | None = None) -> np.ndarray:
    """Slave true angles ``(steps, 3)`` after each period; ``command(t)`` gives (θ_cmd, ω_cmd).

    ``estimates``, if given, receives the slave's ω and τ_res ``(steps, 3)``.
    """
    world = TouchWorld(1, seed=1)
    world.reset(THETA0, 0.010)
    ctrl = PositionController(ControllerConfig(), 2)  # master held at THETA0, slave tracks
    ctrl.reset(np.stack([THETA0, THETA0]))
    tau = ctrl.estimator.dob.tau_dis.copy()
    out = np.empty((steps, 3))
    omega, tau_res = np.empty((steps, 3)), np.empty((steps, 3))
    for k in range(steps):
        theta_cmd, omega_cmd = command(k * 1e-3)
        motor = ctrl.step(
            world.read_encoders()[0], np.stack([THETA0, theta_cmd]),
            np.stack([np.zeros(3), omega_cmd]), tau,
        )  # fmt: skip
        tau = world.step(motor[None])[0]
        out[k] = world.qpos[0, 1]
        omega[k], tau_res[k] = ctrl.estimator.omega[1], ctrl.estimator.tau_res[1]
        assert world.contact_normal_force()[0] == 0.0
    if estimates is not None:
        estimates.update(omega=omega, tau_res=tau_res)
    return out


def test_pose_is_in_free_space():
    assert kinematics.forward(THETA0[None])[0, 2] > 0.15


@pytest.mark.parametrize(("joint", "amp"), [(0, 0.1), (0, -0.1), (1, 0.1), (2, 0.1)])
def test_step_response(joint, amp):
    step = np.zeros(3)
    step[joint] = amp
    q = track(lambda t: (THETA0 + step * (t >= 0.1), np.zeros(3)), 500)
    r = (q[100:, joint] - THETA0[joint]) / amp  # normalised response from the step on
    rise_ms = np.argmax(r >= 0.9) - np.argmax(r >= 0.1)
    assert 55 <= rise_ms <= 90, rise_ms  # critically damped at 50 rad/s: 67 ms
    assert r.max() < 1.02  # overshoot below 2 % (measured ≤ 0.2 %)
    settle_ms = np.nonzero(np.abs(r - 1) > 0.02)[0].max() + 1
    assert settle_ms < 200, settle_ms  # measured 140–154 ms
    assert np.abs(q[400:, joint] - THETA0[joint] - amp).max() < 0.5e-3  # measured < 0.16 mrad


@pytest.mark.parametrize(
    ("amp", "hz", "rms_max", "peak_max"), [(0.3, 0.4, 0.4e-3, 1.0e-3), (0.3, 1.0, 2.0e-3, 3.5e-3)]
)
def test_sine_tracking_with_velocity_feed_forward(amp, hz, rms_max, peak_max):
    w = 2 * np.pi * hz
    q = track(
        lambda t: (THETA0 + [amp * np.sin(w * t), 0, 0], np.array([amp * w * np.cos(w * t), 0, 0])),
        2500,
    )
    t = (np.arange(2500) + 1) * 1e-3  # q[k] is the state after period k
    e = q[1000:, 0] - (THETA0[0] + amp * np.sin(w * t[1000:]))
    assert np.sqrt(np.mean(e**2)) < rms_max  # measured 0.17 / 0.99 mrad
    assert np.abs(e).max() < peak_max  # measured 0.56 / 1.75 mrad
    assert np.abs(q[1000:, 1:] - THETA0[1:]).max() < 1e-3  # the other joints hold


def test_rfob_reads_no_force_in_free_motion():
    """Swinging in free space, the RFOB sees no contact: the nominal friction model removes
    the friction (F_c = 3 mN m). Measured: mean τ_res·sign(ω) 0.04 mN m while moving, RMS
    3.5 mN m (encoder-quantisation noise); a friction model of the wrong sign gives 7.6 mN m,
    a simulator with 3× the friction 6.0 mN m."""
    amp, w = 0.3, 2 * np.pi * 0.4
    est: dict = {}
    track(
        lambda t: (THETA0 + [amp * np.sin(w * t), 0, 0], np.array([amp * w * np.cos(w * t), 0, 0])),
        2500, est,
    )  # fmt: skip
    tau, omega = est["tau_res"][1000:, 0], est["omega"][1000:, 0]
    moving = np.abs(omega) > 0.1
    assert abs(np.mean((tau * np.sign(omega))[moving])) < 1.5e-3
    assert np.sqrt(np.mean(tau**2)) < 5e-3
