"""The MuJoCo world: B master/slave Touch pairs with pen and paper, stepped as one batch.

``touch_pair.xml`` (beside this file) describes one environment. For a batch, B copies
are attached to one MjSpec at 1 m spacing; only pen tips and papers collide, so the
copies never interact and one ``mj_step`` advances them all. This layer holds the
simulator's state and ground truth (dm_control's *Physics*); the robot side only reads
quantised encoder angles and writes motor torques (see :mod:`bilateral_il.sim.device`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import mujoco
import numpy as np

from bilateral_il import kinematics

MJCF_PATH = Path(__file__).with_name("touch_pair.xml")
ENV_SPACING_M = 1.0
ROLES = ("master", "slave")

#: Relative error of the simulator's true parameters against the controller's nominal ones at
#: ``SimConfig.mismatch = 1``: true = nominal × (1 + mismatch × error), per role, per joint
#: (masses: turret, upper arm, forearm). Signs differ between the two robots, so the errors do
#: not cancel in the 4ch loop. Magnitudes and sources: docs/simulation.md ("Model error").
TRUE_PARAMETER_ERROR: dict[str, dict[str, tuple[float, float, float]]] = {
    "link_mass": {"master": (0.05, 0.05, -0.05), "slave": (-0.05, -0.05, 0.05)},
    "rotor_inertia": {"master": (0.10, -0.10, 0.10), "slave": (-0.10, 0.10, -0.10)},
    "viscous": {"master": (0.30, -0.30, 0.30), "slave": (-0.30, 0.30, -0.30)},
    "coulomb": {"master": (-0.30, 0.30, 0.30), "slave": (0.30, -0.30, -0.30)},
}
_LINK_BODIES = ("turret", "upper", "fore")
#: Largest ``SimConfig.mismatch`` (in units of the typical identification error).
MAX_MISMATCH = 3.0


@dataclass(frozen=True)
class SimConfig:
    """True (simulated) device properties the controllers do not know exactly."""

    physics_dt_s: float = 0.0005
    """MuJoCo time step; must divide the 1 ms control period."""
    control_period_s: float = 0.001
    encoder_counts_per_rev: int = 16384
    """Encoder resolution (quantum 2π/counts ≈ 0.38 mrad)."""
    encoder_noise_rad: float = 5e-5
    """Gaussian angle noise before quantisation [rad]."""
    coulomb_nm: tuple[float, float, float] = (0.003, 0.003, 0.003)
    """Coulomb joint friction [N m] at ``mismatch`` 0 (the nominal value), smoothed over
    ``coulomb_smoothing_rad_s``; the true one is scaled as the other parameters (``mismatch``)."""
    coulomb_smoothing_rad_s: float = 0.02
    torque_limit_nm: tuple[float, float, float] = (0.5, 0.5, 0.5)
    contact_solref: tuple[float, float] | None = None
    """Pen-paper contact ``solref`` (time constant [s], damping ratio) for both geoms;
    None keeps touch_pair.xml's (0.02, 1). See docs/simulation.md (contact)."""
    contact_solimp: tuple[float, float, float] | None = None
    """Pen-paper contact ``solimp`` (d0, dwidth, width [m]); None keeps (0.5, 0.95, 0.0002)."""
    contact_friction: tuple[float, float, float] | None = None
    """Pen-paper friction (sliding, torsional, rolling); None keeps (0.15, 0.005, 0.0001)."""
    integrator: str | None = None
    """MuJoCo integrator ("Euler", "implicitfast", "RK4"); None keeps the MJCF's Euler."""
    cone: str | None = None
    """Friction cone ("elliptic", "pyramidal"); None keeps the MJCF's elliptic (the pyramidal
    cone makes the sliding pen's normal force chatter, docs/simulation.md)."""
    mismatch: float = 1.0
    """Scale of the identification error: the true link masses, rotor inertias and joint
    friction differ from the controller's nominal ones by ``mismatch`` × :data:`TRUE_PARAMETER_ERROR`
    (0 = the exact model). See docs/simulation.md for the magnitudes and their sources."""
    torque_noise_nm: float = 0.0
    """Gaussian noise [N m] on the applied motor torque the device *reports* (the current
    sensing that the DOB reads); the physics gets the noise-free torque. 0 = off."""

    def __post_init__(self) -> None:
        from bilateral_il.errors import UserError

        if self.cone is not None and self.cone not in ("elliptic", "pyramidal"):
            raise UserError(f"SimConfig.cone must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        for name in ("mismatch", "torque_noise_nm", "encoder_noise_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise UserError(f"SimConfig.{name} must be a finite number >= 0, got {value}")
        if self.mismatch > MAX_MISMATCH:
            raise UserError(f"SimConfig.mismatch must be <= {MAX_MISMATCH:g} ({MAX_MISMATCH:g} × the typical "
                            f"identification error), got {self.mismatch}")  # fmt: skip

        ratio = self.control_period_s / self.physics_dt_s if self.physics_dt_s > 0 else 0.0
        if self.physics_dt_s <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise UserError(
                f"physics step {self.physics_dt_s * 1e3:g} ms must divide the control period "
                f"{self.control_period_s * 1e3:g} ms"
            )

    @property
    def substeps(self) -> int:
        return int(round(self.control_period_s / self.physics_dt_s))

    def to_dict(self) -> dict:
        return asdict(self)


def build_model(batch_size: int, config: SimConfig) -> mujoco.MjModel:
    """Compile B copies of ``touch_pair.xml`` into one model (prefix ``e{i}/``)."""
    if batch_size == 1:
        spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    else:
        spec = mujoco.MjSpec()
        child = mujoco.MjSpec.from_file(str(MJCF_PATH))
        spec.option.timestep = child.option.timestep
        spec.option.integrator = child.option.integrator
        spec.option.cone = child.option.cone
        for i in range(batch_size):
            frame = spec.worldbody.add_frame(pos=[0.0, ENV_SPACING_M * i, 0.0])
            spec.attach(mujoco.MjSpec.from_file(str(MJCF_PATH)), prefix=f"e{i}/", frame=frame)
    spec.option.timestep = config.physics_dt_s
    for geom in spec.geoms:
        if geom.name.endswith("paper") or geom.name.endswith("slave_pen_tip"):
            if config.contact_solref is not None:
                geom.solref = list(config.contact_solref)
            if config.contact_solimp is not None:
                geom.solimp = list(config.contact_solimp) + list(geom.solimp[3:])
            if config.contact_friction is not None:
                geom.friction = list(config.contact_friction)
    if config.integrator is not None:
        spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{config.integrator.upper()}")
    if config.cone is not None:
        spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{config.cone.upper()}")
    if config.mismatch:
        _apply_mismatch(spec, config.mismatch)
    lim = np.asarray(config.torque_limit_nm)
    for act in spec.actuators:
        j = int(act.name[-1]) - 1
        act.ctrlrange = [-lim[j], lim[j]]
    return spec.compile()


def _apply_mismatch(spec: mujoco.MjSpec, scale: float) -> None:
    """Scale the true link masses (so gravity and inertia), rotor inertias (armature) and
    viscous joint friction (damping) by ``1 + scale × TRUE_PARAMETER_ERROR`` (every env alike)."""
    err = TRUE_PARAMETER_ERROR
    for body in spec.bodies:
        for role in ROLES:
            for j, link in enumerate(_LINK_BODIES):
                if body.name.endswith(f"{role}_{link}"):
                    for geom in body.geoms:
                        if geom.mass > 0 and not geom.name.endswith("pen_tip"):
                            geom.mass = geom.mass * (1.0 + scale * err["link_mass"][role][j])
    for joint in spec.joints:
        for role in ROLES:
            for j in range(3):
                if joint.name.endswith(f"{role}_j{j + 1}"):
                    joint.armature = joint.armature * (1.0 + scale * err["rotor_inertia"][role][j])
                    damping = list(joint.damping)
                    damping[0] *= 1.0 + scale * err["viscous"][role][j]
                    joint.damping = damping


def true_coulomb_nm(config: SimConfig) -> np.ndarray:
    """True Coulomb friction ``(2, 3)`` (master, slave) [N m] under ``config.mismatch``."""
    err = np.array([TRUE_PARAMETER_ERROR["coulomb"][r] for r in ROLES])
    return np.asarray(config.coulomb_nm, dtype=float) * (1.0 + config.mismatch * err)


class TouchWorld:
    """B environments of the bilateral setup, stepped together at the control period.

    Parameters
    ----------
    batch_size : number of environments B.
    config : true device properties and time steps.
    seed : default seed of the encoder noise (see :meth:`reset`); equal seeds, equal runs.
    """

    def __init__(self, batch_size: int, config: SimConfig | None = None, seed: int = 0) -> None:
        self.config = config or SimConfig()
        self.batch_size = batch_size
        self.model = build_model(batch_size, self.config)
        self.data = mujoco.MjData(self.model)
        self.seed = seed
        self.time_s = 0.0
        m = self.model
        prefixes = [""] if batch_size == 1 else [f"e{i}/" for i in range(batch_size)]

        def ids(kind: mujoco.mjtObj, fmt: str) -> np.ndarray:
            return np.array(
                [[[mujoco.mj_name2id(m, kind, f"{p}{fmt.format(role=r, j=j)}") for j in (1, 2, 3)]
                  for r in ROLES] for p in prefixes]
            )  # fmt: skip

        joints = ids(mujoco.mjtObj.mjOBJ_JOINT, "{role}_j{j}")  # (B, 2, 3)
        self._qadr = m.jnt_qposadr[joints]
        self._vadr = m.jnt_dofadr[joints]
        acts = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, "{role}_m{j}")
        self._act = acts
        self._tip_site = np.array(
            [[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{p}{r}_tip") for r in ROLES]
             for p in prefixes]
        )  # fmt: skip
        paper_body = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{p}paper") for p in prefixes]
        self._paper_mocap = m.body_mocapid[paper_body]
        self._paper_geom = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{p}paper") for p in prefixes]
        )
        pen = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{p}slave_pen_tip") for p in prefixes]
        self._geom_env = np.full(m.ngeom, -1)
        self._geom_env[self._paper_geom] = np.arange(batch_size)
        self._geom_env[np.array(pen)] = np.arange(batch_size)
        self._base_offset = np.zeros((batch_size, 2, 3))
        self._base_offset[:, :, 1] = ENV_SPACING_M * np.arange(batch_size)[:, None]
        self._base_offset[:, 0, 1] += 0.5  # the master stands 0.5 m along +y
        self._quantum = 2 * np.pi / self.config.encoder_counts_per_rev
        self._coulomb = (
            true_coulomb_nm(self.config) if self.config.mismatch else np.asarray(self.config.coulomb_nm)
        )  # (2, 3) or (3,)
        self.paper_height_m = np.zeros(batch_size)
        self._hand_force = np.zeros((batch_size, 3))
        self.tau_applied = np.zeros((batch_size, 2, 3))
        # Per-step buffers and views (the 1 kHz path allocates almost nothing). In the
        # compiled model each env's six joints and actuators are consecutive (master, then
        # slave), so qpos/qvel/ctrl/qfrc_* are reshapes of MuJoCo's arrays; the generic
        # fancy-index path stays for any other layout.
        d = self.data
        self._qpos_v = _block_view(d.qpos, self._qadr)
        self._qvel_v = _block_view(d.qvel, self._vadr)
        self._ctrl_v = _block_view(d.ctrl, self._act)
        self._qfrc_v = _block_view(d.qfrc_applied, self._vadr)
        self._qcon_v = _block_view(d.qfrc_constraint, self._vadr)
        self._limit = np.asarray(self.config.torque_limit_nm, dtype=float)
        self._neg_limit = -self._limit
        self._neg_coulomb = -self._coulomb
        self._enc = np.zeros((batch_size, 2, 3))
        self._qfrc = np.zeros((batch_size, 2, 3))
        self._jac_m = np.zeros((batch_size, 3, 3))
        self._jac_valid = False
        self._edge = np.arange(4)
        self._pyramidal = m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL

    # -- state ---------------------------------------------------------------------------
    _NOISE_BLOCK = 1000

    def layout(self, env: int = 0) -> dict:
        """Where env ``env``'s devices live in the model, and the world's true constants (for
        the compiled loops): ``qadr``, ``vadr``, ``act`` ``(2, 3)`` (role 0 master, 1 slave),
        ``base_offset`` ``(2, 3)``, ``tip_site`` ``(2,)``, ``paper_mocap``, ``quantum`` (rad per
        encoder count), ``coulomb`` ``(2, 3)`` (N m, per role), ``limit`` ``(3,)`` (N m),
        ``pyramidal`` (the contact cone)."""
        return {
            "qadr": self._qadr[env].copy(), "vadr": self._vadr[env].copy(), "act": self._act[env].copy(),
            "base_offset": self._base_offset[env].copy(), "tip_site": self._tip_site[env].copy(),
            "paper_mocap": int(self._paper_mocap[env]), "quantum": float(self._quantum),
            "coulomb": np.broadcast_to(self._coulomb, (2, 3)).copy(),
            "limit": np.array(self._limit, dtype=float), "pyramidal": bool(self._pyramidal),
        }  # fmt: skip

    def encoder_noise(self, env: int, steps: int) -> np.ndarray:
        """The encoder noise ``(steps, 2, 3)`` (rad) env ``env``'s next ``steps`` reads would add,
        drawn from its generator as :meth:`read_encoders` does (in blocks of 1000; it advances
        that generator, so call it once, right after :meth:`reset`)."""
        g = self._rngs[env]
        nblocks = -(-steps // self._NOISE_BLOCK)
        z = np.concatenate([g.standard_normal((self._NOISE_BLOCK, 2, 3)) for _ in range(nblocks)])
        return self.config.encoder_noise_rad * z[:steps]

    def reset(
        self, theta: np.ndarray, paper_height_m: np.ndarray | float,
        seeds: list[int] | np.ndarray | None = None,
    ) -> None:  # fmt: skip
        """Put both devices of every env at rest at ``theta`` ``(B, 3)``; set paper heights.

        ``seeds`` (one per env) seed the encoder noise; by default the world's seed + env index.
        """
        if seeds is None:
            seeds = [self.seed + i for i in range(self.batch_size)]
        self._rngs = [np.random.default_rng([int(s), 0x5E4]) for s in seeds]  # stream: sensors
        self._noise = np.zeros((0, self.batch_size, 2, 3))
        self._noise_k = 0
        # torque-sensing noise has its own stream, so turning it on leaves the encoders' alone
        self._torque_rngs = [np.random.default_rng([int(s), 0x7A0]) for s in seeds]
        self._torque_noise = np.zeros((0, self.batch_size, 2, 3))
        self._torque_noise_k = 0
        mujoco.mj_resetData(self.model, self.data)
        theta = np.broadcast_to(np.asarray(theta, dtype=float), (self.batch_size, 3))
        self.data.qpos[self._qadr] = theta[:, None, :]
        self._jac_valid = False
        self.set_paper_height(paper_height_m)
        self.time_s = 0.0
        self.tau_applied[...] = 0.0
        self._hand_force[...] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_velocity(self, qvel: np.ndarray) -> None:
        """Set the true joint velocities ``(B, 2, 3)`` (a start in motion, e.g. a takeover)."""
        qvel = np.broadcast_to(np.asarray(qvel, dtype=float), (self.batch_size, 2, 3))
        self.data.qvel[self._vadr] = qvel
        mujoco.mj_forward(self.model, self.data)

    def set_paper_height(self, paper_height_m: np.ndarray | float) -> None:
        """Move each env's paper so its top is ``paper_height_m`` above the desk."""
        h = np.broadcast_to(np.asarray(paper_height_m, dtype=float), (self.batch_size,))
        self.paper_height_m[...] = h
        self.data.mocap_pos[self._paper_mocap, 2] = h

    @property
    def qpos(self) -> np.ndarray:
        """True joint angles ``(B, 2, 3)`` (role 0 master, 1 slave); a copy."""
        return self._read(self.data.qpos, self._qpos_v, self._qadr)

    @property
    def qvel(self) -> np.ndarray:
        """True joint velocities ``(B, 2, 3)``; a copy."""
        return self._read(self.data.qvel, self._qvel_v, self._vadr)

    @staticmethod
    def _read(array: np.ndarray, view: np.ndarray | None, index: np.ndarray) -> np.ndarray:
        return array[index] if view is None else view.copy()

    def read_encoders(self) -> np.ndarray:
        """Measured angles ``(B, 2, 3)``: true angle + noise, quantised to encoder counts."""
        if self._noise_k == len(self._noise):
            self._refill_noise()
        noisy = self._enc
        q = self.data.qpos[self._qadr] if self._qpos_v is None else self._qpos_v
        np.add(q, self._noise[self._noise_k], out=noisy)
        self._noise_k += 1
        np.divide(noisy, self._quantum, out=noisy)
        np.rint(noisy, out=noisy)  # = np.round(noisy), half to even
        return noisy * self._quantum

    def _refill_noise(self) -> None:
        self._noise = self.config.encoder_noise_rad * _noise_block(self._rngs, self._NOISE_BLOCK)
        self._noise_k = 0

    def _reported_torque(self, applied: np.ndarray) -> np.ndarray:
        """The applied torque as the device reports it: + Gaussian sensing noise when set."""
        if not self.config.torque_noise_nm:
            return applied.copy()
        if self._torque_noise_k == len(self._torque_noise):
            block = _noise_block(self._torque_rngs, self._NOISE_BLOCK)
            self._torque_noise = self.config.torque_noise_nm * block
            self._torque_noise_k = 0
        self._torque_noise_k += 1
        return applied + self._torque_noise[self._torque_noise_k - 1]

    def master_jacobian(self) -> np.ndarray:
        """Jacobian ``(B, 3, 3)`` of the master's stylus tip at the present true angles.

        Computed once per control period and shared by the hand torque ``J^T F``, the
        ground truth and the operator's tip velocity; do not modify or keep it.
        """
        if not self._jac_valid:
            q = self.data.qpos[self._qadr] if self._qpos_v is None else self._qpos_v
            kinematics.jacobian(q[:, 0], out=self._jac_m)
            self._jac_valid = True
        return self._jac_m

    def master_tip_velocity(self) -> np.ndarray:
        """True velocity ``(B, 3)`` of the master's stylus tip, ``J(θ_m) ω_m`` [m/s]."""
        v = self.data.qvel[self._vadr] if self._qvel_v is None else self._qvel_v
        return np.einsum("bij,bj->bi", self.master_jacobian(), v[:, 0])

    # -- stepping --------------------------------------------------------------------------
    def step(
        self, tau_motor: np.ndarray, hand_force_n: np.ndarray | None = None,
        external_torque_nm: np.ndarray | None = None,
    ) -> np.ndarray:  # fmt: skip
        """Advance one control period.

        Parameters
        ----------
        tau_motor : ``(B, 2, 3)`` motor torques requested [N m]; clipped to the limits.
        hand_force_n : ``(B, 3)`` force of the operator's hand on the master's stylus tip
            (desk frame) [N], or None.
        external_torque_nm : ``(B, 2, 3)`` extra joint torques applied to the robots by
            the environment (tests: a known disturbance), or None.

        Returns
        -------
        The motor torques really applied ``(B, 2, 3)`` (a new array), as the device reports
        them: with ``SimConfig.torque_noise_nm`` > 0, plus that sensing noise.
        """
        applied = self.tau_applied
        np.minimum(tau_motor, self._limit, out=applied)
        np.maximum(applied, self._neg_limit, out=applied)
        d = self.data
        if self._ctrl_v is None:
            d.ctrl[self._act] = applied
        else:
            self._ctrl_v[...] = applied
        v = d.qvel[self._vadr] if self._qvel_v is None else self._qvel_v
        qfrc = self._qfrc  # (B, 2, 3): smoothed Coulomb friction, hand, external torques
        np.divide(v, self.config.coulomb_smoothing_rad_s, out=qfrc)
        np.tanh(qfrc, out=qfrc)
        qfrc *= self._neg_coulomb
        if hand_force_n is not None:
            self._hand_force[...] = hand_force_n
            qfrc[:, 0] += np.einsum("bij,bi->bj", self.master_jacobian(), hand_force_n)  # J^T F
        if external_torque_nm is not None:
            qfrc += external_torque_nm
        if self._qfrc_v is None:
            d.qfrc_applied[self._vadr] = qfrc
        else:
            self._qfrc_v[...] = qfrc
        for _ in range(self.config.substeps):
            mujoco.mj_step(self.model, d)
        self._jac_valid = False
        self.time_s += self.config.control_period_s
        return self._reported_torque(applied)

    # -- ground truth (tests and evaluation only) -------------------------------------------
    def tip_positions(self) -> np.ndarray:
        """Tip positions ``(B, 2, 3)`` in each device's desk frame."""
        return self.data.site_xpos[self._tip_site] - self._base_offset

    def contact_torque_slave(self) -> np.ndarray:
        """Joint torque ``(B, 3)`` of the paper on the slave (contacts are the only constraints)."""
        if self._qcon_v is None:
            return self.data.qfrc_constraint[self._vadr[:, 1]]
        return self._qcon_v[:, 1].copy()

    def contact_normal_force(self) -> np.ndarray:
        """Normal force of the paper on each pen ``(B,)`` [N]."""
        out = np.zeros(self.batch_size)
        ncon = self.data.ncon
        if ncon:
            con = self.data.contact
            env = self._geom_env[con.geom[:ncon, 0]]
            adr = con.efc_address[:ncon]
            if self._pyramidal:
                # every contact here is pen-on-paper, condim 3: 4 pyramid edges whose forces
                # sum to the normal force
                forces = self.data.efc_force[adr[:, None] + self._edge].sum(axis=1)
            else:  # elliptic: the first row of a contact is its normal force
                forces = self.data.efc_force[adr]
            np.add.at(out, env, forces)
        return out

    def truth(self) -> dict[str, np.ndarray]:
        """Ground-truth signals of this instant, named as in :data:`bilateral_il.signals.COLUMNS`.

        Call it before :meth:`step`; ``truth.tau_hand_m`` uses the last hand force.
        """
        tips = self.tip_positions()
        q = self.qpos
        return {
            "truth.theta_m": q[:, 0].copy(),
            "truth.theta_s": q[:, 1].copy(),
            "truth.tau_hand_m": self.hand_torque(),
            "truth.tau_paper_s": -self.contact_torque_slave(),
            "truth.contact_force_n": self.contact_normal_force()[:, None],
            "truth.pen_tip_m": tips[:, 1].copy(),
            "truth.paper_height_m": self.paper_height_m[:, None].copy(),
            "truth.stylus_tip_m": tips[:, 0].copy(),
        }

    def hand_torque(self) -> np.ndarray:
        """Joint torque ``(B, 3)`` the master exerts on the hand, ``−J^T F_hand`` (last force)."""
        return -np.einsum("bij,bi->bj", self.master_jacobian(), self._hand_force)


def _noise_block(rngs: list[np.random.Generator], steps: int) -> np.ndarray:
    """Standard normal draws ``(steps, B, 2, 3)``, one generator per env (an env's noise
    depends only on its own seed)."""
    return np.stack([g.standard_normal((steps, 2, 3)) for g in rngs], axis=1)


def _block_view(array: np.ndarray, index: np.ndarray) -> np.ndarray | None:
    """``array[index]`` ``(B, 2, 3)`` as a view of ``array`` when its layout allows, else None.

    The MJCF lists the slave before the master, so an env's six entries are consecutive
    with the roles reversed: a reshape with a flipped role axis is then a view.
    """
    lo, n = int(index.min()), index.size
    block = np.arange(lo, lo + n).reshape(index.shape)
    if lo + n > array.shape[0]:
        return None
    view = array[lo : lo + n].reshape(index.shape)
    for candidate, ids in ((view, block), (view[:, ::-1], block[:, ::-1])):
        if np.array_equal(ids, index):
            return candidate
    return None
