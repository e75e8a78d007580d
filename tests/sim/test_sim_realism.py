"""Model error (SimConfig.mismatch) and torque-sensing noise of the simulated devices."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from bilateral_il.control import ControllerConfig, NominalModel
from bilateral_il.errors import UserError
from bilateral_il.sim.world import TRUE_PARAMETER_ERROR, SimConfig, TouchWorld

THETA = np.array([[0.1, 0.5, -0.6]])


def _true_gravity(mismatch: float) -> np.ndarray:
    """MuJoCo's gravity torque ``(2, 3)`` (master, slave) at rest at THETA."""
    world = TouchWorld(1, SimConfig(mismatch=mismatch))
    world.reset(THETA, 0.01)
    mujoco.mj_forward(world.model, world.data)
    return world.data.qfrc_bias[world._vadr[0]]


def test_the_true_gravity_differs_from_the_nominal_model_as_the_mismatch_says():
    nominal = NominalModel(ControllerConfig()).gravity(THETA)[0]  # (3,)
    exact = _true_gravity(0.0)
    # at mismatch 0 the nominal model is the simulator's gravity (0.3 % rounding of a, b)
    np.testing.assert_allclose(exact[:, 1:], np.tile(nominal[1:], (2, 1)), rtol=3e-3)
    for scale in (1.0, 2.0):
        rel = _true_gravity(scale)[:, 1:] / exact[:, 1:] - 1.0  # (2, 2): j2, j3
        for r, role in enumerate(("master", "slave")):
            mass_err = scale * np.array(TRUE_PARAMETER_ERROR["link_mass"][role])
            # j3 carries the forearm (and the pen, unscaled): close to the forearm's error
            assert abs(rel[r, 1] - mass_err[2]) < 0.01 * scale, (role, rel)
            # j2 carries both links: between the upper arm's and the forearm's error
            lo, hi = sorted(mass_err[1:])
            assert lo - 1e-9 <= rel[r, 0] <= hi + 1e-9, (role, rel)


def test_torque_noise_is_on_the_reported_torque_only_and_leaves_the_encoders_alone():
    quiet = TouchWorld(2, SimConfig(), seed=3)
    noisy = TouchWorld(2, SimConfig(torque_noise_nm=0.002), seed=3)
    for w in (quiet, noisy):
        w.reset(np.tile(THETA, (2, 1)), 0.01)
    tau = np.full((2, 2, 3), 0.05)
    diffs = []
    for _ in range(400):
        assert np.array_equal(quiet.read_encoders(), noisy.read_encoders())
        reported_q, reported_n = quiet.step(tau), noisy.step(tau)
        assert np.array_equal(quiet.tau_applied, noisy.tau_applied)  # the physics got the same
        np.testing.assert_array_equal(reported_q, tau)
        diffs.append(reported_n - tau)
    assert np.std(diffs) == pytest.approx(0.002, rel=0.1)
    np.testing.assert_array_equal(quiet.qpos, noisy.qpos)


@pytest.mark.parametrize("field,value", [("mismatch", -1.0), ("mismatch", 5.0), ("torque_noise_nm", -0.1),
                                         ("cone", "round")])  # fmt: skip
def test_bad_realism_settings_are_refused(field, value):
    with pytest.raises(UserError):
        SimConfig(**{field: value})
