"""Watchdog: each stop trigger, sticky stops, and no false stops on a healthy batch."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.execution.watchdog import Watchdog, WatchdogConfig, damped_hold_torque

CFG = WatchdogConfig(
    joint_min_rad=(-1.0, -1.8, -1.5),
    joint_max_rad=(1.0, 1.8, 1.5),
    torque_limit_nm=(0.4, 0.4, 0.4),
    saturation_fraction=0.98,
    saturation_duration_s=0.2,
)


def _zeros(b):
    return np.zeros((b, 3)), np.zeros((b, 3)), np.zeros((b, 3))


def test_config_validation():
    with pytest.raises(UserError, match="joint_min_rad"):
        WatchdogConfig(joint_min_rad=(0.0, 0.0, 0.0), joint_max_rad=(0.0, 1.0, 1.0))
    with pytest.raises(UserError, match="torque_limit_nm"):
        WatchdogConfig(torque_limit_nm=(0.4, -1.0, 0.4))
    with pytest.raises(UserError, match="saturation_fraction"):
        WatchdogConfig(saturation_fraction=1.5)
    with pytest.raises(UserError, match="saturation_duration_s"):
        WatchdogConfig(saturation_duration_s=0.0)
    with pytest.raises(UserError, match="3 finite numbers"):
        WatchdogConfig(joint_max_rad=(1.0, 1.0))
    assert CFG.saturation_steps == 200


def test_non_finite_command_and_prediction():
    wd = Watchdog(CFG, batch_size=3)
    th, om, tq = _zeros(3)
    cmd = np.zeros((3, 9))
    pred = np.zeros((3, 18))
    cmd[0, 4] = np.nan
    pred[1, 17] = np.inf
    r = wd.check(th, om, tq, None, cmd, pred)
    assert list(r) == ["non-finite command", "non-finite prediction", ""]
    # None means "no command/prediction yet": never a stop.
    assert list(Watchdog(CFG, 1).check(*_zeros(1), None, None, None)) == [""]


def test_non_finite_state():
    wd = Watchdog(CFG, batch_size=2)
    th, om, tq = _zeros(2)
    th[0, 1] = np.nan
    tq[1, 0] = np.nan
    assert list(wd.check(th, om, tq)) == ["non-finite joint state", "non-finite motor torque"]


def test_joint_limit_reason_text_and_sticky():
    wd = Watchdog(CFG, batch_size=3)
    th, om, tq = _zeros(3)
    th[0, 1] = 1.95
    th[2, 0] = -1.2
    r = wd.check(th, om, tq)
    assert r[0] == "joint 2 limit exceeded (1.95 rad > 1.80 rad)"
    assert r[1] == ""
    assert r[2] == "joint 1 limit exceeded (-1.20 rad < -1.00 rad)"
    # Back inside the limits: stays stopped with its first reason.
    r = wd.check(*_zeros(3))
    assert r[0].startswith("joint 2") and r[1] == "" and r[2].startswith("joint 1")
    assert list(wd.stop_step) == [0, -1, 0]
    np.testing.assert_array_equal(wd.stopped, [True, False, True])


def test_torque_saturation_after_duration_only():
    wd = Watchdog(CFG, batch_size=2)
    th, om, _ = _zeros(2)
    tq = np.zeros((2, 3))
    tq[0, 0] = 0.4  # at the limit, env 0, joint 1
    tq[1, 2] = -0.395  # 0.9875 of the limit, env 1, joint 3, but with a break below
    for k in range(199):
        tq_k = tq.copy()
        if k == 100:
            tq_k[1, 2] = -0.3  # a break resets env 1's counter
        r = wd.check(th, om, tq_k, np.array([0.4, 0.4, 0.4]))
        assert list(r) == ["", ""], k
    r = wd.check(th, om, tq, np.array([0.4, 0.4, 0.4]))
    assert r[0] == "torque saturation on joint 1 for 0.20 s"
    assert r[1] == ""
    # env 1's counter restarted after step 100: 99 saturated steps so far, 101 more needed.
    for _ in range(100):
        r = wd.check(th, om, tq)
    assert r[1] == ""
    r = wd.check(th, om, tq)
    assert r[1] == "torque saturation on joint 3 for 0.20 s"
    assert r[0] == "torque saturation on joint 1 for 0.20 s"


def test_per_env_tau_limit():
    cfg = WatchdogConfig(saturation_duration_s=0.002)
    wd = Watchdog(cfg, batch_size=2)
    th, om, _ = _zeros(2)
    tq = np.full((2, 3), 0.3)
    limit = np.array([[0.3, 1.0, 1.0], [1.0, 1.0, 1.0]])
    wd.check(th, om, tq, limit)
    r = wd.check(th, om, tq, limit)
    assert r[0] == "torque saturation on joint 1 for 0.00 s"  # 2 ms, printed to 0.01 s
    assert r[1] == ""


def test_healthy_batch_never_stopped():
    rng = np.random.default_rng(0)
    b = 16
    wd = Watchdog(CFG, batch_size=b)
    t = np.arange(5000) * 1e-3
    for k, tk in enumerate(t):
        th = 0.8 * np.sin(2 * np.pi * 0.5 * tk + np.arange(b)[:, None] * 0.3) * np.array([1, 1, 1])
        om = rng.normal(0, 1, (b, 3))
        # Torque touches the limit briefly (150 ms in every second) but never for 200 ms.
        tq = rng.uniform(-0.3, 0.3, (b, 3))
        if (k % 1000) < 150:
            tq[:, 1] = 0.4
        cmd = rng.normal(0, 1, (b, 9))
        r = wd.check(th, om, tq, None, cmd, rng.normal(0, 1, (b, 18)))
    assert np.all(r == "") and not wd.stopped.any()


def test_damped_hold_and_safe_torque():
    om = np.array([[1.0, -2.0, 0.5], [np.nan, 0.0, 1.0]])
    np.testing.assert_allclose(damped_hold_torque(om, 0.01), [[-0.01, 0.02, -0.005], [0, 0, -0.01]])
    np.testing.assert_allclose(damped_hold_torque(om[:1], np.array([1.0, 2.0, 3.0])), [[-1.0, 4.0, -1.5]])
    wd = Watchdog(CFG, batch_size=2)
    th, _, tq = _zeros(2)
    th[1, 0] = 5.0
    wd.check(th, np.zeros((2, 3)), tq)
    tau = np.full((2, 3), 0.2)
    om2 = np.ones((2, 3))
    out = wd.safe_torque(tau, om2)
    np.testing.assert_allclose(out[0], tau[0])
    np.testing.assert_allclose(out[1], -CFG.damping_nms * om2[1])
    wd.reset()
    assert not wd.stopped.any()


def test_default_limits_hold_the_drawing_workspace():
    from bilateral_il import kinematics

    h, r, yaw = np.meshgrid(
        np.linspace(0.010, 0.120, 12), np.linspace(0.12, 0.20, 5), np.linspace(-0.6, 0.6, 7)
    )
    p = np.stack([r * np.cos(yaw), r * np.sin(yaw), h], axis=-1).reshape(-1, 3)
    theta = kinematics.inverse(p)  # (B, 3)
    np.testing.assert_allclose(kinematics.forward(theta), p, atol=1e-9)
    wd = Watchdog(WatchdogConfig(), batch_size=len(p))
    r = wd.check(theta, np.zeros_like(theta), np.zeros_like(theta))
    assert np.all(r == ""), r[r != ""][:3]
