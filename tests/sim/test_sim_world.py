"""TouchWorld: timing checks, batch independence, encoders, torque limits."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.sim.world import SimConfig, TouchWorld
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


@pytest.mark.parametrize("dt_s", [0.0003, 0.0007, 0.0015, 0.0, -0.0005])
def test_physics_step_that_does_not_divide_1ms_is_refused(dt_s):
    with pytest.raises(UserError, match="divide the control period"):
        SimConfig(physics_dt_s=dt_s)


@pytest.mark.parametrize(("dt_s", "substeps"), [(0.001, 1), (0.0005, 2), (0.00025, 4)])
def test_physics_step_dividing_1ms(dt_s, substeps):
    assert SimConfig(physics_dt_s=dt_s).substeps == substeps


def test_batch_of_three_steps_as_independent_envs():
    """Env 0 of a B = 3 world matches a B = 1 world with the same seed and height.

    The copies share one mj_step, so the envs' floating-point rounding differs (bodies
    sit 1 m apart) and the contact solver runs over all contacts at once; over 1.5 s of
    4ch teleoperation with contact the measured difference is ~3e-18 rad in the joint
    angles and ~2e-15 N in the contact force (the encoders read identical counts).
    Tolerance: 1e-12 rad, 1e-9 N.
    """
    s = TeleopSettings(duration_s=1.5)
    (one,), _ = run_teleop([HeightSchedule.constant(45)], [5], s)
    three, _ = run_teleop([HeightSchedule.constant(h) for h in (45, 19, 70)], [5, 6, 7], s)
    other, _ = run_teleop([HeightSchedule.constant(h) for h in (45, 31, 55)], [5, 8, 9], s)
    assert one["truth.contact_force_n"][-200:].mean() > 0.3  # the pen is on the paper
    for rec in (three[0], other[0]):
        np.testing.assert_allclose(rec["truth.theta_s"], one["truth.theta_s"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(rec["truth.theta_m"], one["truth.theta_m"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            rec["truth.contact_force_n"], one["truth.contact_force_n"], rtol=0, atol=1e-9
        )
        np.testing.assert_array_equal(rec["observation.state"], one["observation.state"])
    # and the other envs really are different trials
    assert np.abs(three[1]["truth.theta_s"] - three[0]["truth.theta_s"]).max() > 1e-3


def test_encoders_are_quantised_noisy_true_angles():
    world = TouchWorld(2, SimConfig(encoder_noise_rad=0.0))
    theta = np.array([[0.1, 0.5, -1.0], [-0.2, 0.4, -0.8]])
    world.reset(theta, 0.02)
    quantum = 2 * np.pi / world.config.encoder_counts_per_rev
    enc = world.read_encoders()
    np.testing.assert_allclose(enc / quantum, np.round(enc / quantum), atol=1e-9)
    assert np.abs(enc - world.qpos).max() <= quantum / 2 + 1e-15
    # at rest the error is the offset to the nearest count plus noise (σ = 0.05 mrad)
    noisy = TouchWorld(1, seed=4)
    noisy.reset(theta[:1], 0.02)
    err = np.array([noisy.read_encoders() for _ in range(500)]) - noisy.qpos
    assert np.abs(err).max() < quantum / 2 + 5 * noisy.config.encoder_noise_rad
    # noise well above the quantum: zero mean, σ² + quantum²/12
    big = TouchWorld(1, SimConfig(encoder_noise_rad=1e-3), seed=4)
    big.reset(theta[:1], 0.02)
    err = np.array([big.read_encoders() for _ in range(3000)]) - big.qpos  # (3000, 1, 2, 3)
    assert abs(err.mean()) < 4 * 1e-3 / np.sqrt(err.size)
    assert err.std() == pytest.approx(np.sqrt(1e-6 + quantum**2 / 12), rel=0.05)


def test_motor_torques_are_clipped_and_reported():
    world = TouchWorld(1)
    world.reset(np.array([0.0, 0.5, -1.0]), 0.02)
    applied = world.step(np.array([[[0.9, -0.2, -3.0], [0.1, 0.0, 0.6]]]))
    np.testing.assert_array_equal(applied, [[[0.5, -0.2, -0.5], [0.1, 0.0, 0.5]]])
    # the returned array is the caller's: the next step must not change it
    world.step(np.zeros((1, 2, 3)))
    assert applied[0, 0, 0] == 0.5


def test_qpos_and_qvel_are_copies():
    world = TouchWorld(1)
    world.reset(np.array([0.0, 0.5, -1.0]), 0.02)
    q = world.qpos
    world.step(np.zeros((1, 2, 3)))  # unsupported arm falls under gravity
    assert not np.array_equal(q, world.qpos)
    assert world.qvel[0, 1, 1] < 0  # the shoulder falls


def test_truth_names_shapes_and_signs():
    from bilateral_il import kinematics
    from bilateral_il.signals import COLUMNS

    world = TouchWorld(2)
    theta = kinematics.inverse(np.array([[0.16, 0.0, 0.03], [0.16, 0.02, 0.03]]))
    world.reset(theta, [0.03, 0.03])
    hand = np.array([[0.0, 0.0, -0.5], [0.2, 0.0, 0.0]])
    motor = np.zeros((2, 2, 3))
    for _ in range(20):
        world.step(motor, hand)
    truth = world.truth()
    for name, value in truth.items():
        assert value.shape == (2,) + COLUMNS[name].shape, name
    np.testing.assert_array_equal(truth["truth.theta_m"], world.qpos[:, 0])
    jac = kinematics.jacobian(world.qpos[:, 0])
    np.testing.assert_allclose(truth["truth.tau_hand_m"], -np.einsum("bij,bi->bj", jac, hand))
    np.testing.assert_array_equal(truth["truth.pen_tip_m"], world.tip_positions()[:, 1])
    np.testing.assert_array_equal(truth["truth.paper_height_m"], [[0.03], [0.03]])
    # the unpowered slave falls onto the paper (its tip started on it): the paper pushes up
    assert np.all(truth["truth.contact_force_n"] > 0)
    np.testing.assert_array_equal(world.master_jacobian(), jac)
    np.testing.assert_allclose(world.master_tip_velocity(), np.einsum("bij,bj->bi", jac, world.qvel[:, 0]))
