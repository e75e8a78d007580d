"""The 4ch goals on two mock devices: a hand pushes the master, the slave meets a stiff wall.

MockDevice is a rigid double integrator per joint, ``J θ̈ = τ − τ_ext``, without gravity or
friction, so the controller's nominal model is set to match (J_n = J, no gravity, no
friction); what remains is the control law itself. At steady state the 4ch law must give
position tracking ``θ_m = θ_s`` (paper eq. 1) and the action–reaction law
``τ_m + τ_s = 0`` (eq. 2): the operator feels exactly the wall's reaction.

Signs: the hand pushes the master with ``τ_h`` (the environment torque of the mock is then
``τ_ext = −τ_h``); the wall at ``θ_wall`` pushes the slave back with ``k (θ_s − θ_wall)``
once penetrated (``τ_ext = +k·pen``, plus a little damping in the wall and in the hand,
as both have: without any, the common mode — two inertias on a spring under force
control — would oscillate undamped). The master exerts ``τ_res_m = −τ_h`` on the hand,
the slave ``τ_res_s = +k·pen`` on the wall.
"""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.control import ControllerConfig, FourChannelBilateral
from bilateral_il.devices import MockDevice

INERTIA = 1e-3
HAND_DAMPING_NMS = 0.02  # [N m s/rad]
WALL_DAMPING_NMS = 0.2
CFG = ControllerConfig(
    inertia_nominal_kgm2=(INERTIA,) * 3, gravity_coeff_nm=(0.0, 0.0), coulomb_nm=(0.0,) * 3,
    viscous_nms=(0.0,) * 3,
)  # fmt: skip


def teleoperate(tau_hand: np.ndarray, wall_k: float | None, steps: int = 3000) -> dict[str, np.ndarray]:
    master, slave = MockDevice(1, INERTIA), MockDevice(1, INERTIA)
    wall = np.array([[0.02, -0.03, 0.01]])  # wall positions θ_wall [rad], per joint
    ctrl = FourChannelBilateral(CFG, 1)
    ctrl.reset(master.theta, slave.theta)
    tau_m = tau_s = np.zeros((1, 3))
    direction = np.sign(tau_hand)
    for _ in range(steps):
        out = ctrl.step(master.get_observation(), slave.get_observation(), tau_m, tau_s)
        master.external_torque_nm = -tau_hand[None] + HAND_DAMPING_NMS * master.omega
        if wall_k is not None:  # penetration along the push
            pen = np.maximum(direction * (slave.theta - wall), 0.0)
            slave.external_torque_nm = (direction * wall_k * pen
                                        + (pen > 0) * WALL_DAMPING_NMS * slave.omega)  # fmt: skip
        tau_m = master.send_action(out.tau_motor_m)
        tau_s = slave.send_action(out.tau_motor_s)
    return {"theta_m": master.theta, "theta_s": slave.theta, "tau_m": out.tau_res_m,
            "tau_s": out.tau_res_s, "wall": wall, "omega": out.omega_m}  # fmt: skip


@pytest.mark.parametrize("wall_k", [2.0, 10.0])
def test_steady_state_contact_meets_both_4ch_goals(wall_k):
    tau_hand = np.array([0.03, -0.02, 0.015])  # [N m], pushes each joint toward its wall
    r = teleoperate(tau_hand, wall_k)
    assert np.abs(r["omega"]).max() < 1e-4  # settled
    # the slave rests in the wall, penetrated by τ_h / k
    pen = np.abs(r["theta_s"] - r["wall"])[0]
    np.testing.assert_allclose(pen, np.abs(tau_hand) / wall_k, rtol=0.01)
    # eq. 1: position tracking
    assert np.abs(r["theta_m"] - r["theta_s"]).max() < 1e-6
    # eq. 2: action-reaction, each side the torque it exerts on its environment
    assert np.abs(r["tau_m"] + r["tau_s"]).max() < 0.01 * np.abs(tau_hand).min()
    np.testing.assert_allclose(r["tau_m"][0], -tau_hand, rtol=0.01)
    np.testing.assert_allclose(r["tau_s"][0], tau_hand, rtol=0.01)


def test_free_motion_the_slave_follows_and_the_hand_feels_nothing():
    """No wall: master and slave move together; once the damped hand reaches its terminal
    speed (τ_h = D_h ω, after 10 time constants J_m+s/D_h), it feels almost no force."""
    tau_hand = np.array([0.003, 0.0, 0.0])
    r = teleoperate(tau_hand, wall_k=None, steps=1000)
    np.testing.assert_allclose(r["omega"][0, 0], tau_hand[0] / HAND_DAMPING_NMS, rtol=0.02)
    assert abs(r["theta_m"][0, 0] - r["theta_s"][0, 0]) < 1e-3 * r["theta_m"][0, 0]
    assert abs(r["tau_m"][0, 0]) < 0.05 * tau_hand[0]
    assert abs(r["tau_s"][0, 0]) < 0.05 * tau_hand[0]
