"""kinematics.py against the MuJoCo model: forward = tip site, Jacobian = finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il import kinematics
from bilateral_il.sim.world import TouchWorld


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = np.array([-0.8, -0.2, -2.2]), np.array([0.8, 1.2, -0.3])  # elbow up (θ3 < 0)
    return rng.uniform(lo, hi, size=(n, 3))


@pytest.mark.parametrize("batch", [1, 3])
def test_forward_equals_mujoco_tip_sites(batch):
    world = TouchWorld(batch)
    for theta in _random_poses(4 * batch, seed=batch).reshape(4, batch, 3):
        world.reset(theta, 0.010)
        tips = world.tip_positions()  # (B, 2, 3), each device's desk frame
        expected = kinematics.forward(theta)
        np.testing.assert_allclose(tips[:, 0], expected, atol=1e-12)  # master
        np.testing.assert_allclose(tips[:, 1], expected, atol=1e-12)  # slave


def test_jacobian_equals_finite_differences():
    theta = _random_poses(20, seed=1)
    jac = kinematics.jacobian(theta)
    h = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        fd = (kinematics.forward(theta + d) - kinematics.forward(theta - d)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-9)


def test_jacobian_out_buffer_gives_the_same_matrix():
    theta = _random_poses(5, seed=2)
    out = np.full((5, 3, 3), np.nan)
    assert kinematics.jacobian(theta, out=out) is out
    np.testing.assert_array_equal(out, kinematics.jacobian(theta))


def test_inverse_of_forward_is_identity_on_the_elbow_up_branch():
    theta = _random_poses(50, seed=3)
    np.testing.assert_allclose(kinematics.inverse(kinematics.forward(theta)), theta, atol=1e-10)


def test_inverse_refuses_a_point_out_of_reach():
    with pytest.raises(ValueError, match="reach"):
        kinematics.inverse(np.array([[0.5, 0.0, 0.12]]))  # beyond l1 + l2 = 0.266 m
