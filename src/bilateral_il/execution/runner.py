"""Autonomous execution (paper Sec. III-C, DESIGN.md §8): the policy drives the slave alone.

Every 20 ms the policy reads the measured slave state S_res (SM2SM also its own previous
M̂) and predicts Ŝ[t+1], M̂[t+1]; the command generator turns that into the slave's command
(conv: eqs. 3–5, fb: eqs. 12–15); every 1 ms the slave's controller
(:class:`~bilateral_il.control.CommandFollower`, the slave half of the 4ch law) follows the
command, held constant between policy steps. The policy sees the estimate made at the
previous control tick (a 1 ms computation delay, as on a real controller).

A watchdog stops an environment safely (damped hold) on non-finite values, joint limits or
sustained torque saturation; the episode is then recorded to the end as a failure with
its reason, and the other environments of the batch run on.

This module's loop is the reference; by default the 1 ms periods between policy steps
run compiled (:mod:`bilateral_il.sim.fastrun`, docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from bilateral_il import kinematics
from bilateral_il.control import CommandFollower, ControllerConfig, DelayLine, LinkConfig
from bilateral_il.errors import UserError
from bilateral_il.execution.command import COMMANDS, check_compatible
from bilateral_il.execution.kernel import PolicyKernel, policy_period_steps, run_meta
from bilateral_il.execution.watchdog import Watchdog, WatchdogConfig, stop_text
from bilateral_il.operator.virtual_operator import OperatorConfig, draw_trials
from bilateral_il.signals import CONTROL_PERIOD_S, STEPS_PER_POLICY, allocate
from bilateral_il.sim.device import SimSlaveDevice
from bilateral_il.sim.world import SimConfig, TouchWorld
from bilateral_il.task import DrawingTask, HeightSchedule

#: The largest policy latency δ (ms) a :class:`RunSettings` accepts: one policy period less 1 ms.
MAX_POLICY_LATENCY_MS = STEPS_PER_POLICY - 1

RUN_COLUMNS = (
    "observation.state", "command.state", "prediction.slave", "prediction.master",
    "control.tau_ref_s", "control.tau_motor_s", "control.tau_dis_s",
    "truth.theta_s", "truth.tau_paper_s", "truth.contact_force_n", "truth.pen_tip_m",
    "truth.paper_height_m",
)  # fmt: skip


class PolicyLike(Protocol):
    kind: str

    def reset(self, batch_size: int) -> None: ...

    def step(
        self, s_res: np.ndarray, m_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray | None, np.ndarray]: ...


@dataclass
class RunSettings:
    """What defines a batch of autonomous runs (saved in every run's metadata)."""

    duration_s: float = 13.0
    command: str = "conv"
    lpf_k: float = 0.5
    lpf_rate: str = "control"
    """Where the fb command's LPF (eq. 15) steps: "control" (every 1 ms, on the command
    held between policy steps, smoothing its 20 ms staircase: the paper's "to avoid
    chattering"), or "policy" (once per 20 ms policy step). See docs/execution.md."""
    lpf_lead: bool = False
    """With the 1 ms LPF (fb, ``lpf_rate="control"``) and the linear hold: whether the hold
    leads by the filter's delay on a ramp, ``lpf_k / (1 − lpf_k)`` control periods (1 ms for
    K = 0.5), so that the *filtered* command reaches each frame's own instant, as the
    unfiltered hold's does (docs/execution.md, "The LPF's delay"). No effect on conv, on the
    20 ms LPF or on the zero-order hold."""
    command_hold: str = "linear"
    """How the 20 ms command reaches the 1 ms controller between policy steps: "linear"
    (default; first-order hold: the command of frame t + j moves linearly from the previous
    prediction, for t − 1, to the new one, for t + 19, so every frame gets the command *for
    its own instant*, as the slave got M[t] at frame t in the demonstrations) or "zoh" (the
    prediction for t + 20 ms is held from t on, a lead of 0–19 ms). Chosen on the dev
    protocol; see docs/execution.md."""
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    task: DrawingTask = field(default_factory=DrawingTask)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    start: OperatorConfig = field(default_factory=OperatorConfig)
    """Start poses are drawn like the demonstrations' (same ranges), per seed."""
    link: LinkConfig = field(default_factory=LinkConfig)
    """Delay between the policy's computer and the slave's controller, both ways: the slave
    gets each 1 ms command and the policy side (policy and command generator) each measured
    S_res this late (0 = none; docs/simulation.md)."""
    policy_latency_ms: int = 0
    """Policy latency δ, whole ms (0 .. policy period − 1; DESIGN.md §8): the prediction made
    from S_res of frame k reaches the slave's command from frame k + δ on; until then the
    previous command goes on. With the linear hold, frames k .. k + δ − 1 keep the previous
    segment's last command, and from k + δ the ramp toward the new prediction goes on where
    it would be without latency (docs/execution.md). 0 = the paper's idealisation."""

    def __post_init__(self) -> None:
        # checked once here, for every runner (batch, compiled, real-time)
        COMMANDS.get(self.command)  # UserError for an unknown command
        if not (0.0 <= self.lpf_k < 1.0):
            raise UserError(f"lpf_k must be in [0, 1), got {self.lpf_k}")
        if self.lpf_rate not in ("control", "policy"):
            raise UserError(f"lpf_rate must be 'control' or 'policy', got {self.lpf_rate!r}")
        if not isinstance(self.lpf_lead, (bool, np.bool_)):
            raise UserError(f"lpf_lead must be true or false, got {self.lpf_lead!r}")
        self.lpf_lead = bool(self.lpf_lead)
        if self.command_hold not in ("zoh", "linear"):
            raise UserError(f"command_hold must be 'zoh' or 'linear', got {self.command_hold!r}")
        lat = self.policy_latency_ms
        whole = isinstance(lat, (int, np.integer)) and not isinstance(lat, bool)
        if not whole or not 0 <= lat <= MAX_POLICY_LATENCY_MS:
            raise UserError(
                f"policy_latency_ms must be a whole number of ms in 0..{MAX_POLICY_LATENCY_MS}, got {lat!r}"
            )
        self.policy_latency_ms = int(lat)

    @classmethod
    def for_task(cls, task, **fields) -> RunSettings:
        """The settings of ``task`` (a :class:`~bilateral_il.tasks.Task`): start poses drawn
        like its demonstrations', its geometry, its world (``sim`` through the task's
        :meth:`~bilateral_il.tasks.Task.sim_config`); ``fields`` are passed on."""
        fields["sim"] = task.sim_config(fields.get("sim") or SimConfig())
        return cls(task=task.geometry(), start=task.operator_config(), **fields)

    def check_period(self, period_steps: int) -> None:
        """Refuse a policy latency that is not shorter than the policy period (in 1 ms steps)."""
        if self.policy_latency_ms >= period_steps:
            raise UserError(
                f"policy latency {self.policy_latency_ms} ms must be shorter than the policy period "
                f"({period_steps} ms)"
            )


@dataclass
class RunResult:
    """One environment's autonomous episode."""

    record: dict[str, np.ndarray]
    meta: dict
    stop_reason: str


def start_theta(schedules: list[HeightSchedule], seeds: list[int], cfg: OperatorConfig,
                task: DrawingTask) -> np.ndarray:  # fmt: skip
    """Start poses ``(B, 3)`` drawn as the demonstrations' (above the paper, at the arc centre)."""
    trials = draw_trials(cfg, seeds)
    h0 = np.array([sc.height_m_at(0.0) for sc in schedules]) + trials.start_height_above_paper_m
    r = task.arc_radius_m + trials.radius_offset_m
    phi = trials.center_rad
    return kinematics.inverse(np.stack([r * np.cos(phi), r * np.sin(phi), h0], axis=-1))


def run_per_surface(run, schedules: list[HeightSchedule], seeds: list[int], settings,
                    progress: Callable[[int], None] | None = None) -> list:  # fmt: skip
    """Run the envs of each surface as a batch of their own, in the envs' order.

    ``run(envs, schedules, seeds, settings, progress)`` runs the envs ``envs`` (their
    indices) as one batch on one world; a surface is a property of the world's contact
    (:data:`~bilateral_il.task.SURFACES`, over ``settings.sim``), so envs on different
    surfaces cannot share a model. Each env's metadata records its surface and its
    schedule's full label. ``run`` returns one item per env, a :class:`RunResult` or
    ``(record, meta)``.
    """
    import dataclasses

    from bilateral_il.task import SURFACES

    groups: dict[str | None, list[int]] = {}
    for i, sc in enumerate(schedules):
        groups.setdefault(sc.surface, []).append(i)
    out: list = [None] * len(schedules)
    done = [0.0, 0]

    def share(n: int) -> None:  # the bar's total is one batch: each group is its share of it
        done[0] += n * len(idx) / len(schedules)
        whole = int(done[0]) - done[1]
        if whole > 0 and progress is not None:
            done[1] += whole
            progress(whole)

    for surface, idx in groups.items():
        sim = dataclasses.replace(settings.sim, **(SURFACES[surface] if surface else {}))
        st = dataclasses.replace(settings, sim=sim)
        scs = [dataclasses.replace(schedules[i], surface=None) for i in idx]
        items = run(idx, scs, [seeds[i] for i in idx], st, share)
        for i, item in zip(idx, items, strict=True):
            meta = item.meta if isinstance(item, RunResult) else item[1]
            meta.update(surface=surface, height_schedule=schedules[i].label())
            out[i] = item
    return out


def run_autonomous(
    policy: PolicyLike,
    schedules: list[HeightSchedule],
    seeds: list[int],
    settings: RunSettings | None = None,
    progress: Callable[[int], None] | None = None,
    engine: str = "auto",
    threads: int | None = None,
    on_step: Callable[[TouchWorld, int], None] | None = None,
) -> list[RunResult]:
    """Run one autonomous episode per (schedule, seed) as one simulated batch.

    Returns one :class:`RunResult` per environment; never raises for a misbehaving
    policy (non-finite outputs end that environment's episode through the watchdog).
    ``engine``: "c" (the 1 ms periods between policy steps compiled,
    :mod:`bilateral_il.sim.fastrun`: each env alone on its own MuJoCo data, on ``threads``
    threads), "python" (this loop, one MuJoCo model for the batch) or "auto" (C where it
    supports the settings, else Python). Per env, "c" equals "python" run with that env
    alone, bit for bit (docs/performance.md).
    ``on_step(world, k)`` is called after every control step (the live viewer); it must not
    change the world. It needs the Python loop: with ``on_step``, "auto" runs "python".
    """
    s = settings or RunSettings()
    if any(sc.surface is not None for sc in schedules):  # a world per surface

        def one(envs, scs, sds, st, prog):  # a policy bound to its envs (a replay) takes its own
            part = policy.subset(envs) if hasattr(policy, "subset") else policy
            return run_autonomous(part, scs, sds, st, prog, engine, threads, on_step)

        return run_per_surface(one, schedules, seeds, s, progress)
    check_compatible(s.command, policy.kind)
    s.check_period(policy_period_steps(policy))
    b = len(seeds)
    steps = max(1, int(round(s.duration_s / CONTROL_PERIOD_S)))
    if engine not in ("auto", "c", "python"):
        raise ValueError(f"engine must be 'auto', 'c' or 'python', got {engine!r}")
    if on_step is not None and engine == "c":
        raise ValueError("on_step needs the Python loop (engine 'python' or 'auto')")
    if engine != "python" and on_step is None:
        from bilateral_il.sim import fastrun

        why = fastrun.unsupported_reason(s, schedules)
        if why is None:
            return _run_compiled(policy, schedules, seeds, s, steps, progress, threads)
        if engine == "c":
            raise ValueError(f"the compiled loop cannot run these settings: {why}")
    world = TouchWorld(b, s.sim)
    device = SimSlaveDevice(world)  # the slave through the device interface (DESIGN.md §10)
    follower = CommandFollower(s.controller, b)
    watchdog = Watchdog(s.watchdog, b)
    theta0 = start_theta(schedules, seeds, s.start, s.task)
    world.reset(theta0, [sc.height_m_at(0.0) for sc in schedules], seeds=seeds)
    follower.reset(theta0)
    policy.reset(b)
    kernel = PolicyKernel(policy, s, theta0)
    period = kernel.period
    rec = allocate(RUN_COLUMNS, steps, batch_size=b)
    changes = sorted({t for sc in schedules for t in sc.times_s if t > 0})
    tau_applied = follower.tau_rest
    s_res = np.concatenate([theta0, np.zeros((b, 3)), np.zeros((b, 3))], axis=1)  # at rest
    d = s.link.delay_steps
    cmd_line = DelayLine(d, kernel.cmd.shape) if d else None  # policy side -> slave
    state_line = DelayLine(d, s_res.shape) if d else None  # slave -> policy side
    if d:
        cmd_line.reset(kernel.cmd)
        state_line.reset(s_res)
    s_seen = s_res  # S_res as the policy side has it
    lat = kernel.latency  # δ: frames k .. k + δ - 1 of a policy step keep the previous command
    pending = None  # a prediction on its way to the command (δ > 0), checked when it arrives
    for k in range(steps):
        t = k * CONTROL_PERIOD_S
        if changes and t >= changes[0] - 1e-12:
            changes.pop(0)
            world.set_paper_height([sc.height_m_at(t) for sc in schedules])
        prediction = None
        j = k % period
        if j == 0:
            s_hat_next, m_hat_next, error = kernel.call(s_seen)
            if error:
                watchdog.stop(np.ones(b, bool), f"policy raised {error}")
            prediction = kernel.update(s_hat_next, m_hat_next, s_seen)
        if lat:
            if j == 0:
                pending, prediction = prediction, None
            elif j == lat:  # the prediction reaches the command now (and the watchdog's check)
                pending, prediction = None, pending
        cmd = kernel.frame_command(j, first=k == 0)
        cmd_slave = cmd if cmd_line is None else cmd_line.push(cmd).copy()  # as the slave gets it
        enc = device.get_observation()
        out = follower.step(enc, cmd_slave, tau_applied)
        reasons = watchdog.check(out.theta, out.omega, out.tau_motor, None, cmd_slave, prediction)
        truth = world.truth()  # ground truth of this instant, before the step
        # damped hold once stopped
        tau_applied = device.send_action(watchdog.safe_torque(out.tau_motor, out.omega))
        s_res = np.concatenate([out.theta, out.omega, out.tau_res], axis=1)
        s_seen = s_res if state_line is None else state_line.push(s_res).copy()
        rec["observation.state"][:, k] = s_res
        rec["command.state"][:, k] = cmd_slave
        if j == period - 1:
            # The prediction made at tick k - P + 1 from S_res of frame k - P is for frame k:
            # the S_res the next tick reads, and compares with it in eqs. 12-14.
            kernel.arrived()
        if kernel.s_hat_rec is not None:
            rec["prediction.slave"][:, k] = kernel.s_hat_rec
        if kernel.m_hat_rec is not None:
            rec["prediction.master"][:, k] = kernel.m_hat_rec
        rec["control.tau_ref_s"][:, k] = out.tau_ref
        rec["control.tau_motor_s"][:, k] = tau_applied
        rec["control.tau_dis_s"][:, k] = out.tau_dis
        for name in ("truth.theta_s", "truth.tau_paper_s", "truth.contact_force_n",
                     "truth.pen_tip_m", "truth.paper_height_m"):  # fmt: skip
            rec[name][:, k] = truth[name]
        if on_step is not None:
            on_step(world, k)
        if progress is not None and (k + 1) % 100 == 0:
            progress(100)
    reasons = [str(r) for r in reasons]
    return _results(schedules, seeds, s, policy.kind, period, rec, reasons, watchdog.stop_step)


def _results(schedules, seeds, s: RunSettings, kind: str, period: int, rec: dict[str, np.ndarray],
             reasons: list[str], stop_step: np.ndarray) -> list[RunResult]:  # fmt: skip
    results = []
    for i in range(len(seeds)):
        stop_s = float(stop_step[i] * CONTROL_PERIOD_S) if stop_step[i] >= 0 else None
        meta = run_meta(s, schedules[i], seeds[i], kind, period, reasons[i], stop_s)
        results.append(RunResult({c: rec[c][i] for c in RUN_COLUMNS}, meta, str(reasons[i])))
    return results


def _run_compiled(
    policy: PolicyLike, schedules: list[HeightSchedule], seeds: list[int], s: RunSettings, steps: int,
    progress: Callable[[int], None] | None, threads: int | None,
) -> list[RunResult]:  # fmt: skip
    """:func:`run_autonomous` with the periods between policy steps in C (same records, per env)."""
    from bilateral_il.sim.fastrun import CompiledSlaves

    b = len(seeds)
    theta0 = start_theta(schedules, seeds, s.start, s.task)
    policy.reset(b)
    kernel = PolicyKernel(policy, s, theta0)
    period = kernel.period
    slaves = CompiledSlaves(s, schedules, seeds, theta0, steps, kernel.lpf_per_ms, threads, period)
    rec = allocate(RUN_COLUMNS, steps, batch_size=b)
    s_res = np.concatenate([theta0, np.zeros((b, 3)), np.zeros((b, 3))], axis=1)  # at rest
    external: dict[int, str] = {}  # stops decided here (a policy that raised), by env
    try:
        for k in range(0, steps, period):
            s_hat_next, m_hat_next, error = kernel.call(s_res)
            if error:
                for i in np.flatnonzero(~slaves.stopped()):
                    external[int(i)] = f"policy raised {error}"
                slaves.stop(np.ones(b, bool), k)
            held = kernel.s_hat_rec, kernel.m_hat_rec  # recorded until this segment's last frame
            prediction = kernel.update(s_hat_next, m_hat_next, s_res)
            slaves.run(k, kernel.x_prev, kernel.x_next, prediction)
            end = min(k + period, steps)
            s_res = slaves.out["obs"][:, end - 1].copy()
            for name, h in zip(("prediction.slave", "prediction.master"), held, strict=True):
                if h is not None:
                    rec[name][:, k:end] = h[:, None]
            if k + period - 1 < steps:  # the prediction for frame k + P - 1 has come
                kernel.arrived()
                last = k + period - 1
                if kernel.s_hat_rec is not None:
                    rec["prediction.slave"][:, last] = kernel.s_hat_rec
                if kernel.m_hat_rec is not None:
                    rec["prediction.master"][:, last] = kernel.m_hat_rec
            if progress is not None:
                for done in range(k + 1, end + 1):
                    if done % 100 == 0:
                        progress(100)
    finally:
        slaves.close()
    out = slaves.out
    names = {
        "observation.state": "obs", "command.state": "cmd_rec", "control.tau_ref_s": "ref",
        "control.tau_motor_s": "mot", "control.tau_dis_s": "dis", "truth.theta_s": "th",
        "truth.tau_paper_s": "paper", "truth.contact_force_n": "contact", "truth.pen_tip_m": "pen_tip",
        "truth.paper_height_m": "height",
    }  # fmt: skip
    for col, key in names.items():
        rec[col] = out[key]
    reasons = []
    for i in range(b):
        code, joint, value = slaves.stop_code(i)
        reasons.append(external.get(i) or stop_text(code, s.watchdog, joint, value))
    stop_step = np.array([e.stop_step for e in slaves.envs], dtype=np.int64)
    return _results(schedules, seeds, s, policy.kind, period, rec, reasons, stop_step)
