"""DOB and RFOB on the simulated Touch: a known torque or tip force comes back with its sign.

Sign convention (DESIGN.md §2): ``J θ̈ = τ_motor − τ_dis``. A torque ``τ_a`` applied to a
joint by the environment therefore shows as ``τ_dis = −τ_a + τ_g + τ_f``, and the RFOB
(``τ_res = τ̂_dis − τ̂_g − τ̂_f``) returns ``−τ_a``: the torque the robot exerts back on
what pushes it. A tip force ``F`` acts on the joints as ``J^T F``, so ``τ_res = −J^T F``.

Both robots are held at a pose by PositionController (DOB inside); the paper is lowered
to 10 mm so the pen touches nothing. In this closed loop the DOB estimate of a step does
not follow the bare first-order lag (that is test_control_filters.py): the held arm
moves a little, and the inertia error (J − J_n)θ̈ and the pseudo-derivative's lag make it
ring (overshoot up to 30 % at about 2/g, 0.77–1.06 of the step at 5/g). It settles
within 5 % (10 ms mean) after at most 110 ms (docs/control.md), so it is checked 150 ms
after the step, averaged over 100 ms of encoder-quantisation noise (σ ≈ 6 mN m per sample).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from bilateral_il import kinematics
from bilateral_il.control import ControllerConfig, PositionController
from bilateral_il.sim.world import TouchWorld

CFG = ControllerConfig()
STEP_AT = 300  # the disturbance starts at 300 ms, after the hold has settled
POSES = [np.array([0.2, 0.6, -1.2]), np.array([-0.3, 0.3, -0.9]), np.array([0.0, 0.9, -1.6])]


def hold(theta: np.ndarray, external, steps: int) -> dict[str, np.ndarray]:
    """Hold master and slave at ``theta``; ``external(k, world)`` gives the (1, 2, 3) torque."""
    world = TouchWorld(1, seed=3)
    world.reset(theta, 0.010)
    ctrl = PositionController(CFG, 2)  # rows: master, slave
    theta2 = np.stack([theta, theta])
    ctrl.reset(theta2)
    tau = ctrl.estimator.dob.tau_dis.copy()
    out = {"tau_dis": [], "tau_res": [], "gravity": []}
    for k in range(steps):
        motor = ctrl.step(world.read_encoders()[0], theta2, np.zeros((2, 3)), tau)
        out["tau_dis"].append(ctrl.estimator.dob.tau_dis[1].copy())
        out["tau_res"].append(ctrl.estimator.tau_res[1].copy())
        # true gravity torque at the present pose (qfrc_bias at ω ≈ 0), MuJoCo's sign
        out["gravity"].append(world.data.qfrc_bias[world._vadr[0, 1]].copy())
        tau = world.step(motor[None], external_torque_nm=external(k, world))[0]
    return {name: np.array(v) for name, v in out.items()}


def assert_within(actual: np.ndarray, expected: np.ndarray, tol: np.ndarray, what: str) -> None:
    err = np.abs(actual - expected)
    assert np.all(err <= tol), f"{what}: {actual} vs {expected} (error {err}, allowed {tol})"


def _settled(x: np.ndarray) -> np.ndarray:
    return x[STEP_AT + 150 : STEP_AT + 250].mean(axis=0)


@pytest.mark.parametrize("pose", range(len(POSES)))
def test_dob_and_rfob_estimate_a_constant_disturbance_torque(pose):
    theta = POSES[pose]
    tau_a = np.array([0.10, -0.10, 0.06]) * (1 if pose % 2 == 0 else -1)  # [N m]

    def external(k, world):
        ext = np.zeros((1, 2, 3))
        if k >= STEP_AT:
            ext[0, 1] = tau_a  # on the slave only
        return ext

    r = hold(theta, external, STEP_AT + 250)
    # RFOB: τ_res = −τ_a within 5 % of |τ_a| per joint (measured: within 1 %)
    tol = 0.05 * np.abs(tau_a)
    assert_within(_settled(r["tau_res"]), -tau_a, tol, "RFOB")
    # DOB minus the simulator's true gravity: −τ_a (+ friction, ≈ 0 at rest)
    dob_minus_g = _settled(r["tau_dis"] - r["gravity"])
    assert_within(dob_minus_g, -tau_a, tol, "DOB minus true gravity")
    # and the change of the DOB estimate is the applied step, sign included
    before = r["tau_dis"][STEP_AT - 100 : STEP_AT].mean(axis=0)
    assert_within(_settled(r["tau_dis"]) - before, -tau_a, tol, "DOB change")
    # the estimate is a filter, not instantaneous: one period after the step it has
    # moved less than a third of the way
    assert np.all(np.abs(r["tau_dis"][STEP_AT + 1] - before) < np.abs(tau_a) / 3)


@pytest.mark.parametrize("force", [np.array([0.0, 0.0, 1.0]), np.array([0.3, -0.4, 1.0])])
def test_rfob_estimates_a_static_tip_force(force):
    """A force F [N] on the pen tip (J^T F on the joints) reads as τ_res = −J^T F (10 %)."""
    theta = POSES[0]

    def external(k, world):
        ext = np.zeros((1, 2, 3))
        if k >= STEP_AT:
            jac = kinematics.jacobian(world.qpos[:, 1])[0]  # slave tip Jacobian (3, 3)
            ext[0, 1] = jac.T @ force
        return ext

    r = hold(theta, external, STEP_AT + 250)
    jt_f = kinematics.jacobian(theta[None])[0].T @ force
    tau_res = _settled(r["tau_res"])
    assert np.linalg.norm(tau_res + jt_f) < 0.10 * np.linalg.norm(jt_f)  # measured: 0.2 %
    # the force itself, recovered through the Jacobian, within 10 %
    f_hat = -np.linalg.solve(kinematics.jacobian(theta[None])[0].T, tau_res)
    assert np.linalg.norm(f_hat - force) < 0.10 * np.linalg.norm(force)


def test_qfrc_bias_is_gravity_at_rest():
    """The helper's 'true gravity' is MuJoCo's bias force at zero velocity."""
    world = TouchWorld(1)
    world.reset(POSES[0], 0.010)
    assert np.allclose(world.qvel, 0)
    bias = world.data.qfrc_bias[world._vadr[0, 1]]
    assert bias[0] == pytest.approx(0.0, abs=1e-12)  # the yaw axis is vertical
    assert bias[1] > 0.02  # holding the arm up takes a positive (raising) torque
    assert mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_JOINT, "slave_j2") >= 0


def test_a_mismatched_gravity_model_shows_up_as_a_phantom_reaction_torque():
    # identification error (ModelMismatch): with the nominal gravity model 20 % too strong,
    # the RFOB of an arm held in free space reads −0.2·τ_g, the part of gravity it wrongly
    # attributes to the model; with the matched model it reads ≈ 0.
    from bilateral_il.control import ModelMismatch

    theta = POSES[0]
    cfg = ModelMismatch(gravity_scale=1.2).apply(CFG)
    world = TouchWorld(1, seed=3)
    world.reset(theta, 0.010)
    theta2 = np.stack([theta, theta])
    readings = {}
    for name, c in (("matched", CFG), ("mismatched", cfg)):
        world.reset(theta, 0.010)
        ctrl = PositionController(c, 2)
        ctrl.reset(theta2)
        tau = ctrl.estimator.dob.tau_dis.copy()
        res = []
        for _ in range(400):
            motor = ctrl.step(world.read_encoders()[0], theta2, np.zeros((2, 3)), tau)
            res.append(ctrl.estimator.tau_res[1].copy())
            tau = world.step(motor[None])[0]
        readings[name] = np.mean(res[300:], axis=0)
    gravity = world.data.qfrc_bias[world._vadr[0, 1]]
    assert_within(readings["matched"], np.zeros(3), np.full(3, 2e-3), "matched model")
    assert_within(readings["mismatched"], -0.2 * gravity, np.full(3, 2e-3) + 0.05 * np.abs(gravity),
                  "20 % gravity mismatch")  # fmt: skip
