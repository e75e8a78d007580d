"""The Touch device on the HD API, through the stand-in libHD.so: joint map, units, clipping."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.devices import hdapi
from bilateral_il.devices.touch import JOINT_MAP, TouchDevice, hd_mnm_to_ours, hd_to_ours, ours_to_hd_mnm
from bilateral_il.errors import UserError


def test_joint_map_is_the_documented_one_and_torques_do_the_same_work():
    q = np.array([0.2, 0.5, -0.3])  # HD: base, shoulder, elbow (absolute)
    np.testing.assert_allclose(hd_to_ours(q), [-0.2, 0.5, -0.8])  # θ1 = −q1, θ2 = q2, θ3 = q3 − q2
    np.testing.assert_allclose(JOINT_MAP @ q, hd_to_ours(q))
    rng = np.random.default_rng(0)
    for _ in range(10):
        tau, dq = rng.normal(size=3), rng.normal(size=3)
        # power is the same in both sets of joints: τ·θ̇ [N m rad/s] = τ_hd·q̇ / 1000
        assert np.isclose(tau @ (JOINT_MAP @ dq), ours_to_hd_mnm(tau) @ dq / 1000.0)
        np.testing.assert_allclose(hd_mnm_to_ours(ours_to_hd_mnm(tau)), tau)


def _device(fake_hd, name="slave", **kw) -> TouchDevice:
    dev = TouchDevice(name, hdapi.HDLibrary(fake_hd.path), **kw)
    dev.connect()
    return dev


def test_angles_and_torques_through_the_hd_calls(fake_hd):
    dev = _device(fake_hd)
    fake_hd.set_joint_angles("slave", [0.1, 0.4, -0.2])
    np.testing.assert_allclose(dev.get_observation(), [[-0.1, 0.4, -0.6]])  # HD_CURRENT_JOINT_ANGLES
    for tau, expected_mnm in (([0.1, 0, 0], [-100, 0, 0]), ([0, 0.1, 0], [0, 100, 0]),
                              ([0, 0, 0.1], [0, -100, 100])):  # fmt: skip
        dev.begin_frame()
        applied = dev.send_action(np.array([tau]))
        dev.end_frame()
        np.testing.assert_allclose(fake_hd.last_torque_mnm("slave"), expected_mnm, atol=1e-9)
        np.testing.assert_allclose(applied, [tau], atol=1e-12)
    assert fake_hd.errors("slave") == 0  # every HD_CURRENT_JOINT_TORQUE was set inside a frame
    assert not fake_hd.force_enabled("slave")  # connect leaves force output off
    dev.disconnect()


def test_torques_are_clipped_in_our_joints_and_in_device_units(fake_hd):
    dev = _device(fake_hd, torque_limit_nm=0.35, device_limit_mnm=200.0)
    dev.begin_frame()
    applied = dev.send_action(np.array([[1.0, -1.0, 1.0]]))  # clip to ±0.35 N m, then map
    dev.end_frame()
    sent = np.array(fake_hd.last_torque_mnm("slave"))
    assert np.all(np.abs(sent) <= 200.0 + 1e-9)  # Aᵀ·(0.35, −0.35, 0.35)·1000 = (−350, −700, 350) → ±200
    np.testing.assert_allclose(sent, [-200, -200, 200])
    np.testing.assert_allclose(ours_to_hd_mnm(applied[0]), sent)  # what it reports is what was sent
    dev.force_scale = 0.5  # the ramp-in scales what is sent
    dev.begin_frame()
    dev.send_action(np.array([[0.1, 0.0, 0.0]]))
    dev.end_frame()
    np.testing.assert_allclose(fake_hd.last_torque_mnm("slave"), [-50, 0, 0])
    dev.disconnect()


def test_unknown_device_and_calibration_say_so_in_one_line(fake_hd, monkeypatch):
    with pytest.raises(UserError, match="'nope' not found") as exc:
        _device(fake_hd, "nope")
    assert "\n" not in str(exc.value)
    monkeypatch.setenv("FAKE_HD_UNCALIBRATED", "slave")
    fake_hd.reset()
    dev = _device(fake_hd)
    assert dev.calibration().startswith("needs an update")
    dev.disconnect()


def test_a_missing_library_is_a_user_error():
    with pytest.raises(UserError, match="cannot load /nonexistent/libHD.so"):
        hdapi.HDLibrary("/nonexistent/libHD.so")
    assert hdapi.LIBRARY_NAME == "libHD.so"  # loaded by name by default
