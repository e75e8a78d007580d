"""The virtual operator: a model of a person drawing arcs with the master's stylus (DESIGN.md §5).

The hand is an impedance that pulls the stylus tip toward an intended point
``p_int`` (stiffness K_h, damping D_h). The intent, per trial:

1. *Descend*: from the start pose, lower ``z_int`` at a constant speed until the person
   feels contact — the vertical hand force they sense (delayed by the reaction time)
   exceeds half the pressing force they aim for.
2. *Draw*: swing the intended point along the arc of radius r around the yaw axis,
   ``φ(t) = φ_c + a(t)·sin(2π t / P)`` (amplitude ramped in over the first period), so the
   pen passes through A and B, while regulating the pressing force on what is felt:
   ``ż_int = k_i·(F_felt,z + F_press)`` with ``F_felt`` delayed by the reaction time.

Per-trial variation (period, amplitude, pressing force, radius offset, start pose,
reaction delay, tremor) is drawn from a seeded Generator. The operator reads the master's
true stylus position and velocity (a hand feels where it is).

Options for more human-like demonstrations (all off by default; docs/demonstrations.md):

- ``modulation_frac``: the period and amplitude drift slowly inside a trial (a sum of three
  low-frequency sines per quantity, random frequencies in ``modulation_hz``, unit RMS,
  scaled by the fraction). The swing is driven by a phase ``ψ`` integrated at the current
  rate ``2π/P(t)``, so a changing period never makes the phase jump.
- ``correction_phase_gain_1_s`` / ``correction_amp_gain_1_s``: the person *watches the pen*
  (``correction_source`` "slave": the slave's pen tip; "master": their own stylus), with
  their reaction delay, and corrects toward the orbit that passes through A and B: the
  intended phase is pulled toward the observed pen's phase (estimated in the phase plane
  of yaw and yaw rate), and the intended amplitude is integrated so that the observed
  swing amplitude reaches the trial's target. A perturbed pen is then led back to the
  orbit from where it is, not yanked back to a clock.
- ``dart_force_n``: DART-style noise: a band-limited tangential force (RMS in newtons,
  frequencies in ``dart_hz``) added to the hand force, which the correcting operator then
  has to recover from; the recorded master and slave show the corrected behaviour.

The extra per-trial draws come from their own stream, so the classic draws (and the start
poses the runner uses) do not change when an option is turned on.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from bilateral_il import kinematics
from bilateral_il.task import DrawingTask


@dataclass(frozen=True)
class OperatorConfig:
    """Ranges of the per-trial operator parameters (uniform draws) and fixed hand properties."""

    hand_stiffness_n_m: float = 300.0
    hand_damping_ns_m: float = 4.0
    period_s: tuple[float, float] = (2.1, 2.6)
    amplitude_rad: tuple[float, float] = (0.36, 0.40)
    """Swing amplitude about the centre; A and B sit at ±0.30 rad."""
    center_rad: tuple[float, float] = (-0.015, 0.015)
    press_force_n: tuple[float, float] = (0.9, 1.4)
    radius_offset_m: tuple[float, float] = (-0.0015, 0.0015)
    reaction_delay_s: tuple[float, float] = (0.10, 0.16)
    tremor_m: tuple[float, float] = (0.0002, 0.0005)
    tremor_hz: tuple[float, float] = (8.0, 11.0)
    start_height_above_paper_m: tuple[float, float] = (0.02, 0.03)
    descend_speed_m_s: float = 0.02
    force_gain_m_ns: float = 0.01
    """k_i: how fast the intended height moves per newton of pressing error [m/(N s)]."""
    settle_s: float = 0.3
    """Pause between feeling contact and starting to draw."""
    modulation_frac: float = 0.0
    """RMS of the slow relative drift of period and amplitude inside a trial (0: exact sine)."""
    modulation_hz: tuple[float, float] = (0.05, 0.3)
    """Frequency range of the drift's components [Hz]."""
    correction_source: str = "slave"
    """What the person watches for corrections: "slave" (pen tip) or "master" (stylus)."""
    correction_phase_gain_1_s: float = 0.0
    """Rate [1/s] at which the intended phase follows the observed pen's phase (0: off)."""
    correction_amp_gain_1_s: float = 0.0
    """Rate [1/s] of the integral correction of the intended amplitude (0: off)."""
    dart_force_n: float = 0.0
    """RMS [N] of the tangential perturbation force added to the hand (0: off)."""
    dart_hz: tuple[float, float] = (0.5, 3.0)
    """Frequency range of the perturbation's components [Hz]."""
    dart_slave_torque_nm: float = 0.0
    """RMS [N m] of a yaw torque pushing the *slave* (a bump on the pen) while drawing, same
    band as ``dart_force_n``, own phases; the operator feels it through 4ch control (0: off)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def operator_class() -> type:
        """The operator class these ranges configure (a task's own config names its own)."""
        return VirtualOperator

    def radial_sweep(self) -> tuple[float, float] | None:
        """(amplitude [m], period [s]) of a sweep of the swing's radius, or None (the arcs: none).

        A task's config that overrides this declares that its operator differs from this
        class's only by that sweep (``radius0 + min(τ/T, 1)·A·sin(2πτ/T)``, τ the time since
        drawing began), which the compiled loop then runs too (:mod:`bilateral_il.sim.fastloop`;
        the wipe's :class:`~bilateral_il.tasks.wipe.WipeOperator`). Its own fields enter the
        loop only through this method.
        """
        return None


def operator_class(config: OperatorConfig) -> type:
    """The :class:`VirtualOperator` (sub)class that ``config`` configures."""
    return config.operator_class()


@dataclass(frozen=True)
class TrialParams:
    """One trial's draw of the operator's parameters, arrays ``(B,)``."""

    period_s: np.ndarray
    amplitude_rad: np.ndarray
    center_rad: np.ndarray
    press_force_n: np.ndarray
    radius_offset_m: np.ndarray
    reaction_delay_steps: np.ndarray
    tremor_m: np.ndarray
    tremor_hz: np.ndarray
    tremor_phase: np.ndarray
    start_height_above_paper_m: np.ndarray
    mod_hz: np.ndarray | None = None
    """(B, 2, 3) frequencies of the period (0) and amplitude (1) drift components [Hz]."""
    mod_phase: np.ndarray | None = None
    mod_coef: np.ndarray | None = None
    """(B, 2, 3) component weights; sum of c² / 2 = 1 (unit RMS)."""
    dart_hz: np.ndarray | None = None
    """(B, 2, 4) frequencies of the perturbation components [Hz]: hand force (0), slave torque (1)."""
    dart_phase: np.ndarray | None = None
    dart_coef: np.ndarray | None = None

    def episode(self, i: int) -> dict:
        """The parameters of env ``i`` as a JSON-able dict (for episode metadata)."""
        return {k: np.asarray(v)[i].tolist() for k, v in asdict(self).items() if v is not None}


def draw_trials(config: OperatorConfig, seeds: list[int] | np.ndarray) -> TrialParams:
    """Draw one trial per seed; each env's draw depends on its own seed only."""
    rows = []
    for seed in seeds:
        rng = np.random.default_rng([int(seed), 0x0DE])  # stream 0x0DE: operator
        u = lambda lohi, rng=rng: rng.uniform(lohi[0], lohi[1])  # noqa: E731
        rows.append(
            dict(
                period_s=u(config.period_s),
                amplitude_rad=u(config.amplitude_rad),
                center_rad=u(config.center_rad),
                press_force_n=u(config.press_force_n),
                radius_offset_m=u(config.radius_offset_m),
                reaction_delay_steps=int(round(u(config.reaction_delay_s) / 0.001)),
                tremor_m=u(config.tremor_m),
                tremor_hz=u(config.tremor_hz),
                tremor_phase=rng.uniform(0, 2 * np.pi, 3),
                start_height_above_paper_m=u(config.start_height_above_paper_m),
            )
        )
    extra = _draw_extra(config, seeds)
    return TrialParams(**{k: np.array([r[k] for r in rows]) for k in rows[0]}, **extra)


def _sines(rng: np.random.Generator, shape: tuple[int, ...], hz: tuple[float, float]):
    """Frequencies, phases and unit-RMS weights of a random sum of sines over the last axis."""
    f = rng.uniform(hz[0], hz[1], shape)
    ph = rng.uniform(0, 2 * np.pi, shape)
    c = rng.uniform(0.5, 1.0, shape)
    c = c / np.sqrt((c * c).sum(axis=-1, keepdims=True) / 2)
    return f, ph, c


def _draw_extra(config: OperatorConfig, seeds) -> dict:
    """Draws of the optional behaviours (own stream 0x0DF), only for options that are on."""
    out: dict = {}
    rngs = [np.random.default_rng([int(s), 0x0DF]) for s in seeds]
    if config.modulation_frac > 0:
        m = [_sines(g, (2, 3), config.modulation_hz) for g in rngs]
        out.update(mod_hz=np.stack([x[0] for x in m]), mod_phase=np.stack([x[1] for x in m]),
                   mod_coef=np.stack([x[2] for x in m]))  # fmt: skip
    if config.dart_force_n > 0 or config.dart_slave_torque_nm > 0:
        d = [_sines(g, (2, 4), config.dart_hz) for g in rngs]
        out.update(dart_hz=np.stack([x[0] for x in d]), dart_phase=np.stack([x[1] for x in d]),
                   dart_coef=np.stack([x[2] for x in d]))  # fmt: skip
    return out


class VirtualOperator:
    """B operators, one per environment, stepping at the control period."""

    DESCEND, SETTLE, DRAW = 0, 1, 2

    def __init__(
        self,
        trials: TrialParams,
        paper_height_m: np.ndarray,
        config: OperatorConfig | None = None,
        task: DrawingTask | None = None,
        period_s: float = 0.001,
    ) -> None:
        self.config = config or OperatorConfig()
        self.task = task or DrawingTask()
        self.trials = trials
        self.dt = period_s
        b = len(trials.period_s)
        self.batch_size = b
        self.radius = self.task.arc_radius_m + trials.radius_offset_m
        h0 = np.asarray(paper_height_m, dtype=float) + trials.start_height_above_paper_m
        self.start_point = np.stack(
            [self.radius * np.cos(trials.center_rad), self.radius * np.sin(trials.center_rad), h0],
            axis=-1,
        )
        self.z_int = h0.copy()
        self.phase = np.full(b, self.DESCEND)
        self.draw_start_s = np.full(b, np.inf)
        self.contact_time_s = np.full(b, np.nan)
        self.time_s = 0.0
        depth = int(trials.reaction_delay_steps.max()) + 1
        self._felt = np.zeros((depth, b))  # ring buffer of vertical hand force
        self._k = 0
        self.intended = self.start_point.copy()
        # constants and buffers of the 1 kHz path
        self._env = np.arange(b)
        self._two_pi_hz = 2 * np.pi * trials.tremor_hz[:, None]  # (B, 1)
        self._tremor_m = trials.tremor_m[:, None]
        self._drawing = False  # True once every env draws: the phase logic is then idle
        self._ramped = False  # True once every env's amplitude ramp is complete (ramp = 1)
        # flat ring-buffer index of the delayed sample, per write position k: (depth, B)
        k = np.arange(depth)[:, None]
        self._read_at = ((k - trials.reaction_delay_steps) % depth) * b + self._env
        self._force = np.zeros((b, 3))
        cfg = self.config
        if cfg.correction_source not in ("slave", "master"):
            raise ValueError(f"correction_source must be 'slave' or 'master', got {cfg.correction_source!r}")
        self._human = (cfg.modulation_frac > 0 or cfg.correction_phase_gain_1_s > 0
                       or cfg.correction_amp_gain_1_s > 0 or cfg.dart_force_n > 0
                       or cfg.dart_slave_torque_nm > 0)  # fmt: skip
        if self._human:
            self.psi = np.zeros(b)  # intended swing phase [rad]
            self.amp_cmd = trials.amplitude_rad.copy()  # intended amplitude after correction
            self._seen = np.zeros((depth, b, 3))  # ring buffer of the watched tip position
            self._yaw_prev = None
            self._yaw_rate = np.zeros(b)
            self._lag = np.zeros(b)  # slow mean of the phase error (the usual lag)
            self._amp_seen = trials.amplitude_rad.copy()

    def take_over(self, yaw_rad: np.ndarray, yaw_rate_rad_s: np.ndarray, tip_z_m: np.ndarray) -> None:
        """Draw at once from a pen that is already on the paper and swinging (a takeover).

        For closed-loop data (DAgger, docs/training.md): the person takes the stylus over
        from an autonomous run. The swing's phase is read in the phase plane of the yaw
        (``sin ψ = (yaw − centre)/A``, ``cos ψ = rate/(ω0 A)``), so the intended swing goes
        on from where the pen is, at this trial's own period and amplitude; the intended
        height is set so that the hand already presses with the trial's force, and the
        amplitude ramp is complete. Arrays ``(B,)``; call before the first
        :meth:`hand_force`.
        """
        tr = self.trials
        w0 = 2 * np.pi / tr.period_s
        u = np.clip((np.asarray(yaw_rad) - tr.center_rad) / tr.amplitude_rad, -1.0, 1.0)
        v = np.asarray(yaw_rate_rad_s) / (w0 * tr.amplitude_rad)
        psi = np.arctan2(u, v)
        tau = np.mod(psi, 2 * np.pi) / w0 + tr.period_s  # ramp complete (tau > one period)
        self.draw_start_s = self.time_s - tau
        self.contact_time_s = np.full(self.batch_size, self.time_s)
        self.phase = np.full(self.batch_size, self.DRAW)
        self._drawing = self._ramped = True
        self.z_int = np.asarray(tip_z_m, dtype=float) - tr.press_force_n / self.config.hand_stiffness_n_m
        self._felt[...] = -tr.press_force_n  # it has been pressing as intended
        if self._human:
            self.psi = psi.copy()  # the intended phase, integrated from here on

    def start_theta(self) -> np.ndarray:
        """Joint angles ``(B, 3)`` of the start pose (both devices start there)."""
        return kinematics.inverse(self.start_point)

    def hand_force(self, tip_m: np.ndarray, tip_vel_m_s: np.ndarray,
                   pen_tip_m: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """Force ``(B, 3)`` [N] of the hand on the stylus, given the tip state; advances time.

        ``pen_tip_m`` ``(B, 3)``: the slave's pen tip, which the person sees (used only by the
        corrective behaviour with ``correction_source="slave"``).
        """
        cfg, tr = self.config, self.trials
        t = self.time_s
        # what the person feels now is what the hand sensed reaction_delay ago
        depth = self._felt.shape[0]
        delayed = self._felt.ravel()[self._read_at[self._k]]
        press_error = -delayed - tr.press_force_n  # > 0: pressing harder than intended
        rise = cfg.force_gain_m_ns * press_error * self.dt
        if self._drawing:
            self.z_int += rise
        else:
            descend = self.phase == self.DESCEND
            felt_contact = descend & (-delayed > 0.5 * tr.press_force_n)
            self.contact_time_s[felt_contact] = t
            self.draw_start_s[felt_contact] = t + cfg.settle_s
            self.phase[felt_contact] = self.SETTLE
            self.phase[(self.phase == self.SETTLE) & (t >= self.draw_start_s)] = self.DRAW
            descend = self.phase == self.DESCEND
            self.z_int = np.where(descend, self.z_int - cfg.descend_speed_m_s * self.dt,
                                  self.z_int + rise)  # fmt: skip
            self._drawing = bool(np.all(self.phase == self.DRAW))
        tau = np.maximum(t - self.draw_start_s, 0.0)
        p_int = self.intended = np.empty((self.batch_size, 3))
        self._write_intended_xy(p_int, t, tau, tip_m, pen_tip_m)
        p_int[:, 2] = self.z_int
        p_int += self._tremor_m * np.sin(self._two_pi_hz * t + tr.tremor_phase)
        force = np.subtract(p_int, tip_m, out=self._force)
        force *= cfg.hand_stiffness_n_m
        force -= cfg.hand_damping_ns_m * tip_vel_m_s
        if cfg.dart_force_n > 0:
            drawing = (tau > 0)[:, None]
            arg = 2 * np.pi * tr.dart_hz[:, 0] * t + tr.dart_phase[:, 0]
            w = (tr.dart_coef[:, 0] * np.sin(arg)).sum(axis=1)
            yaw = np.arctan2(tip_m[:, 1], tip_m[:, 0])
            tangent = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=-1)
            force += drawing * (cfg.dart_force_n * w)[:, None] * tangent
        self._k = (self._k + 1) % depth
        self._felt[self._k] = force[:, 2]
        self.time_s += self.dt
        return force.copy()

    def _write_intended_xy(self, p_int: np.ndarray, t: float, tau: np.ndarray, tip_m: np.ndarray,
                           pen_tip_m: np.ndarray | None) -> None:  # fmt: skip
        """The intended point in the desk plane into ``p_int[:, :2]``: the swing along the arc.

        ``tau`` ``(B,)``: seconds since drawing began (0 before). A task's own operator
        overrides this (the letter's path, the wipe's sweep); the descent, the force
        regulation, tremor and the hand's impedance stay this class's.
        """
        cfg, tr = self.config, self.trials
        # swing along the arc; amplitude ramps in over the first period (smooth start)
        if self._ramped:  # ramp = 1 exactly, so ramp·amplitude = amplitude
            amp = tr.amplitude_rad
        else:
            ramp = np.minimum(tau / tr.period_s, 1.0)
            ramp = ramp * ramp * (3 - 2 * ramp)
            amp = ramp * tr.amplitude_rad
            self._ramped = self._drawing and bool(np.all(ramp == 1.0))
        if self._human:
            phi = self._human_phi(t, tau, amp, tip_m if pen_tip_m is None or
                                  cfg.correction_source == "master" else pen_tip_m)  # fmt: skip
        else:
            phi = tr.center_rad + amp * np.sin(2 * np.pi * tau / tr.period_s)
        np.multiply(self.radius, np.cos(phi), out=p_int[:, 0])
        np.multiply(self.radius, np.sin(phi), out=p_int[:, 1])

    def slave_disturbance(self) -> np.ndarray | None:
        """Joint torque ``(B, 3)`` [N m] pushing the slave's yaw now (DART on the slave), or None."""
        cfg, tr = self.config, self.trials
        if cfg.dart_slave_torque_nm <= 0:
            return None
        t = self.time_s
        w = (tr.dart_coef[:, 1] * np.sin(2 * np.pi * tr.dart_hz[:, 1] * t + tr.dart_phase[:, 1])).sum(axis=1)
        out = np.zeros((self.batch_size, 3))
        out[:, 0] = np.where(t > self.draw_start_s, cfg.dart_slave_torque_nm * w, 0.0)
        return out

    # -- the optional human-like behaviours ---------------------------------------------------
    def _human_phi(self, t: float, tau: np.ndarray, amp_ramp: np.ndarray,
                   seen_now: np.ndarray) -> np.ndarray:  # fmt: skip
        """Intended yaw ``(B,)`` with drift, phase/amplitude correction on the watched tip."""
        cfg, tr, dt = self.config, self.trials, self.dt
        drawing = tau > 0
        if cfg.modulation_frac > 0:
            x = (tr.mod_coef * np.sin(2 * np.pi * tr.mod_hz * t + tr.mod_phase)).sum(axis=-1)
            period = tr.period_s * (1 + cfg.modulation_frac * x[:, 0])
            amp_target = tr.amplitude_rad * (1 + cfg.modulation_frac * x[:, 1])
        else:
            period, amp_target = tr.period_s, tr.amplitude_rad
        w0 = 2 * np.pi / period
        # what the person sees now is the tip reaction_delay ago
        depth = self._seen.shape[0]
        self._seen[self._k] = seen_now
        seen = self._seen.reshape(depth * self.batch_size, 3)[self._read_at[self._k]]
        yaw = np.arctan2(seen[:, 1], seen[:, 0])
        if self._yaw_prev is not None:  # yaw rate, first-order filtered at 20 rad/s
            self._yaw_rate += (20 * dt) * ((yaw - self._yaw_prev) / dt - self._yaw_rate)
        self._yaw_prev = yaw
        # observed phase and amplitude in the phase plane of (yaw - centre, rate / ω0)
        u, v = yaw - tr.center_rad, self._yaw_rate / w0
        self._amp_seen += (dt / 0.5) * (np.hypot(u, v) - self._amp_seen)
        psi_seen = np.arctan2(u, v)
        active = drawing & (tau > tr.period_s)  # corrections once the swing is established
        err = np.angle(np.exp(1j * (psi_seen - self.psi)))
        self._lag += np.where(active, (dt / 2.0) * (err - self._lag), 0.0)
        dpsi = w0 + np.where(active, cfg.correction_phase_gain_1_s * (err - self._lag), 0.0)
        self.psi += np.where(drawing, dpsi * dt, 0.0)
        if cfg.correction_amp_gain_1_s > 0:
            self.amp_cmd += np.where(active, cfg.correction_amp_gain_1_s * dt
                                     * (amp_target - self._amp_seen), 0.0)  # fmt: skip
            self.amp_cmd = np.clip(self.amp_cmd, 0.5 * amp_target, 1.5 * amp_target)
            amp = self.amp_cmd
        else:
            amp = amp_target
        ramp = amp_ramp / tr.amplitude_rad
        return tr.center_rad + ramp * amp * np.sin(self.psi)
