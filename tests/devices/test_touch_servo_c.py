"""The C servo shim on the stand-in applies the Python reference law to the angles it read.

The shim's record holds the angles each tick read (θ = A q), the torques it applied (after
the ramp-in, the limits and the mN m map) and the law's terms; replaying the same angles
through the Python controllers (control/bilateral.py) and the device map (devices/touch.py)
must give the same torques, so the C law is the one the simulator and the batch runners use.
"""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.control import CommandFollower, FourChannelBilateral
from bilateral_il.devices import touch
from bilateral_il.execution.runner import RunSettings
from bilateral_il.runtime import hdservo
from bilateral_il.runtime.api import TOUCH_TORQUE_LIMIT_NM, realtime_run, realtime_teleop, touch_controller
from bilateral_il.runtime.session import SessionSettings
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings

pytestmark = pytest.mark.skipif(hdservo.available() is not None, reason="no compiled servo shim")
H45 = HeightSchedule.constant(45)
TOL = 1e-12


def _device_map(tau_nm: np.ndarray, scale: float) -> np.ndarray:
    """TouchDevice.send_action without a device: what a motor torque becomes once applied."""
    applied = np.clip(tau_nm, -TOUCH_TORQUE_LIMIT_NM, TOUCH_TORQUE_LIMIT_NM) * scale
    tau_hd = np.clip(touch.ours_to_hd_mnm(applied), -350.0, 350.0)
    return touch.hd_mnm_to_ours(tau_hd)


def test_c_teleop_torques_are_the_python_4ch_law_on_the_same_angles(fake_hd):
    settings = TeleopSettings(duration_s=1.5)
    ss = SessionSettings(duration_s=1.5)
    res, _ = realtime_teleop("touch", settings, H45, 0, "master", "slave", fake_hd.path, ss, tick="c")
    rec, n = res.record, res.ticks
    assert res.ended_by == "completed" and n == 1500
    ctrl = FourChannelBilateral(touch_controller(settings.controller), 1)
    th0 = res.extra["start_theta"]  # (2, 3) the pose the C estimator started at
    ctrl.reset(th0[0:1], th0[1:2])
    tau_applied = ctrl.tau_rest[0]  # (2, 3)
    ramp = int(round(ss.ramp_s * 1000))
    for j in range(n):
        theta = np.stack([rec["action"][j, :3], rec["observation.state"][j, :3]])  # (2, 3)
        motor = ctrl.advance(theta[None], tau_applied[None])[0]
        state = ctrl.state[:, :, 0]  # (3, 2, 3): θ, ω, τ_res of master and slave
        np.testing.assert_allclose(state[:, 0].reshape(9), rec["action"][j], rtol=0, atol=TOL)
        np.testing.assert_allclose(state[:, 1].reshape(9), rec["observation.state"][j], rtol=0, atol=TOL)
        ref = [rec["control.tau_ref_m"][j], rec["control.tau_ref_s"][j]]
        np.testing.assert_allclose(ctrl.tau_ref[:, 0], ref, rtol=0, atol=TOL)
        scale = min(1.0, (j + 1) / ramp)
        expect = np.stack([_device_map(motor[r], scale) for r in range(2)])
        got = np.stack([rec["control.tau_motor_m"][j], rec["control.tau_motor_s"][j]])
        np.testing.assert_allclose(got, expect, rtol=0, atol=TOL)
        tau_applied = got
    # the 4ch goal θ_m − θ_s → 0: a position error gives restoring torques of opposite sign
    err = rec["action"][:, 0] - rec["observation.state"][:, 0]
    push = rec["control.tau_ref_s"][:, 0] - rec["control.tau_ref_m"][:, 0]
    moving = np.abs(err) > 1e-3
    assert moving.sum() > 100  # the hand really pulled the master ahead
    assert np.mean(np.sign(push[moving]) == np.sign(err[moving])) > 0.9
    fake_hd.assert_off("master", "slave")


class _HoldPolicy:
    kind = "s2sm"

    def reset(self, batch_size):
        pass

    def step(self, s_res, m_prev=None):
        m_hat = s_res.copy()
        m_hat[:, 0] = 0.05  # ask the slave's base joint to 0.05 rad: the follower has work to do
        m_hat[:, 3] = 0.0
        return s_res.copy(), m_hat


def test_c_autonomous_torques_are_the_python_follower_on_the_same_angles(fake_hd):
    settings = RunSettings(duration_s=1.0, command="conv", policy_latency_ms=5)
    ss = SessionSettings(duration_s=1.0)
    rr, res = realtime_run(_HoldPolicy(), "touch", settings, H45, 0, "slave", fake_hd.path, ss, tick="c")
    rec, n = rr.record, res.ticks
    assert res.ended_by == "completed" and n == 1000
    follower = CommandFollower(touch_controller(settings.controller), 1)
    follower.reset(res.extra["start_theta"][0:1])
    tau_applied = follower.tau_rest
    for j in range(n):
        out = follower.step(
            rec["observation.state"][j : j + 1, :3], rec["command.state"][j : j + 1], tau_applied
        )
        np.testing.assert_allclose(out.tau_ref[0], rec["control.tau_ref_s"][j], rtol=0, atol=TOL)
        expect = _device_map(out.tau_motor[0], min(1.0, (j + 1) / 500))
        np.testing.assert_allclose(rec["control.tau_motor_s"][j], expect, rtol=0, atol=TOL)
        tau_applied = rec["control.tau_motor_s"][j : j + 1]
    # the command went to 0.05 rad on the base joint (from the start pose, 0) and the slave followed
    assert abs(rec["command.state"][-1, 0] - 0.05) < 1e-9 and abs(rec["observation.state"][0, 0]) < 1e-3
    assert rec["observation.state"][-1, 0] > 0.025
    fake_hd.assert_off("slave")
