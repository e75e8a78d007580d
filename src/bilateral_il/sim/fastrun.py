"""The compiled slave loop of autonomous execution: the 1 ms periods between policy steps in C.

:class:`CompiledSlaves` runs, for B envs each on its own ``MjData`` of the single-env model,
the periods of :func:`bilateral_il.execution.runner.run_autonomous` between two policy steps:
the command hold and 1 ms LPF, the slave's encoders, :class:`~bilateral_il.control.CommandFollower`,
the watchdog, the ground truth, the world step with the idle master's damped hold, and the
recording. The policy and the command generator stay in Python. Bit for bit the Python path
run with each env alone (tests/execution/test_runner_compiled.py); see docs/performance.md.
"""

from __future__ import annotations

import ctypes
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from bilateral_il.control import CommandFollower
from bilateral_il.signals import CONTROL_PERIOD_S, STEPS_PER_POLICY, StopCode
from bilateral_il.sim import fastloop
from bilateral_il.sim.world import TouchWorld

_D = ctypes.POINTER(ctypes.c_double)
_I64 = ctypes.POINTER(ctypes.c_int64)
_KNOWN_RUN = {"duration_s", "command", "lpf_k", "lpf_rate", "lpf_lead", "command_hold", "controller", "sim",
              "task", "watchdog", "start", "policy_latency_ms"}  # fmt: skip
_KNOWN_WATCHDOG = {"joint_min_rad", "joint_max_rad", "torque_limit_nm", "saturation_fraction",
                   "saturation_duration_s", "control_period_s", "damping_nms"}  # fmt: skip


class _Env(ctypes.Structure):
    """Mirror of ``FrEnv`` in fastloop.h (its watchdog state ``wd`` anonymous: ``env.stopped``)."""

    _anonymous_ = ("wd",)
    _fields_ = [
        ("theta", ctypes.c_double * 3), ("omega", ctypes.c_double * 3), ("tau_res", ctypes.c_double * 3),
        ("theta_prev", ctypes.c_double * 3), ("lpf_y", ctypes.c_double * 3), ("applied", ctypes.c_double * 3),
        ("cmd", ctypes.c_double * 9), ("wd", fastloop.WdState), ("ev", ctypes.c_int),
        ("cur_height", ctypes.c_double),
    ]  # fmt: skip


class _Job(ctypes.Structure):
    """Mirror of ``FrJob`` in fastloop.h (its leading fields: :data:`fastloop.JOB_HEADER`)."""

    _anonymous_ = ("law",)
    _fields_ = fastloop.JOB_HEADER + [
        ("linear", ctypes.c_int), ("lpf_per_ms", ctypes.c_int), ("lpf_k", ctypes.c_double),
        ("wd", fastloop.WdConfig),
        ("k0", ctypes.c_int), ("nseg", ctypes.c_int), ("npred", ctypes.c_int), ("delta", ctypes.c_int),
        ("x_prev", _D), ("x_next", _D), ("pred", _D), ("noise", _D),
        ("nev", ctypes.c_int), ("ev_step", _I64), ("ev_height", _D), ("env", ctypes.POINTER(_Env)),
        ("obs", _D), ("cmd_rec", _D), ("ref", _D), ("mot", _D), ("dis", _D), ("th", _D), ("paper", _D),
        ("contact", _D), ("pen_tip", _D), ("height", _D),
    ]  # fmt: skip


def unsupported_reason(settings, schedules) -> str | None:
    """Why the compiled slave loop cannot run these :class:`RunSettings` (None: it can)."""
    why = fastloop.unknown_field(settings, _KNOWN_RUN)
    why = why or fastloop.unknown_field(settings.watchdog, _KNOWN_WATCHDOG)
    for cfg in (settings.sim, settings.controller):
        why = why or fastloop.unknown_field(cfg, fastloop._KNOWN[type(cfg)])
    if why:
        return why
    if abs(settings.watchdog.control_period_s - CONTROL_PERIOD_S) > 1e-15:
        return "a watchdog period other than 1 ms"
    for period in (settings.controller.control_period_s, settings.sim.control_period_s):
        if abs(period - CONTROL_PERIOD_S) > 1e-15:
            return "a control period other than 1 ms"
    try:
        lib = fastloop.library()
    except OSError as exc:
        return str(exc)
    try:
        for name, mirror in (("WdConfig", fastloop.WdConfig), ("WdState", fastloop.WdState), ("FrJob", _Job),
                             ("FrEnv", _Env)):  # fmt: skip
            fastloop.check_layout(lib, name, mirror)
    except OSError as exc:
        return str(exc)
    return None


class CompiledSlaves:
    """B slave envs of an autonomous run, stepped in C between policy steps.

    Parameters
    ----------
    settings : the run's :class:`~bilateral_il.execution.runner.RunSettings`.
    schedules, seeds : one per env.
    theta0 : start poses ``(B, 3)``.
    steps : control periods of the episode.
    lpf_per_ms : how the fb command's LPF runs (:func:`~bilateral_il.execution.kernel.lpf_mode`):
        0 not at the control period, 1 every 1 ms, 2 every 1 ms with the hold's lead.
    threads : threads over envs (default: the CPUs this process may use).
    period_steps : control periods per policy step (the policy's, default 20).
    """

    def __init__(self, settings, schedules, seeds, theta0: np.ndarray, steps: int, lpf_per_ms: int,
                 threads: int | None = None, period_steps: int = STEPS_PER_POLICY) -> None:  # fmt: skip
        lib = fastloop.library()
        lib.fr_run_segment.argtypes = [ctypes.POINTER(_Job), ctypes.c_int, ctypes.c_int]
        self._lib = lib
        s = settings
        b = self.batch_size = len(seeds)
        self.steps = steps
        self.world = world = TouchWorld(1, s.sim)
        follower = CommandFollower(s.controller, b)
        follower.reset(theta0)
        heights0 = np.array([sc.height_m_at(0.0) for sc in schedules])
        self._datas, self._noise = fastloop.env_datas(world, theta0, heights0, seeds, steps)
        self._ev_step, ev_h = fastloop.height_events(schedules, steps)
        self._ev_h = np.ascontiguousarray(ev_h)
        self.envs = (_Env * b)()
        est = follower.estimator
        for i, env in enumerate(self.envs):
            env.theta[:] = est.theta[i].tolist()
            env.theta_prev[:] = est.velocity.theta_prev[i].tolist()
            env.omega[:] = est.omega[i].tolist()
            env.tau_res[:] = est.tau_res[i].tolist()
            env.lpf_y[:] = est.dob.lpf.y[i].tolist()
            env.applied[:] = follower.tau_rest[i].tolist()
            env.cmd[:] = np.concatenate([theta0[i], np.zeros(6)]).tolist()
            env.stop_step, env.stopped, env.reason, env.ev = -1, 0, 0, 0
            env.cur_height = float(heights0[i])
        cols = {"obs": 9, "cmd_rec": 9, "ref": 3, "mot": 3, "dis": 3, "th": 3, "paper": 3, "contact": 1,
                "pen_tip": 3, "height": 1}  # fmt: skip
        self.out = {k: np.full((b, steps, n), np.nan) for k, n in cols.items()}
        self._x_prev = np.zeros((b, 9))
        self._x_next = np.zeros((b, 9))
        self._pred = np.zeros((b, 1))
        job = self._job = _Job()
        self._data_ptrs = (ctypes.c_void_p * b)(*[d._address for d in self._datas])
        fastloop.fill_job_header(job, world, s.sim, follower, self._data_ptrs, steps)
        job.linear, job.lpf_per_ms, job.lpf_k = (
            int(s.command_hold == "linear"),
            int(lpf_per_ms),
            float(s.lpf_k),
        )
        fastloop.fill_watchdog(job.wd, s.watchdog)
        self.latency_steps = int(s.policy_latency_ms)  # δ in control periods (1 ms)
        self.period_steps = int(period_steps)
        job.x_prev, job.x_next = self._x_prev.ctypes.data_as(_D), self._x_next.ctypes.data_as(_D)
        job.noise = self._noise.ctypes.data_as(_D)
        job.nev = len(self._ev_step)
        job.ev_step = self._ev_step.ctypes.data_as(_I64)
        job.ev_height = self._ev_h.ctypes.data_as(_D)
        job.env = self.envs
        for name, a in self.out.items():
            setattr(job, name, a.ctypes.data_as(_D))
        self._threads = max(1, min(b, threads or len(os.sched_getaffinity(0))))
        self._pool = ThreadPoolExecutor(self._threads) if self._threads > 1 else None

    @property
    def job(self) -> _Job:
        """The filled job (constants, env state, outputs): what the real-time servo thread
        (``rt_start``, runtime/servo.py) ticks one env of."""
        return self._job

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()

    def stopped(self) -> np.ndarray:
        return np.array([bool(e.stopped) for e in self.envs])

    def stop(self, mask: np.ndarray, k: int) -> None:
        """Stop the running envs in ``mask`` at step ``k`` (a reason given by the caller)."""
        for i in np.flatnonzero(mask):
            env = self.envs[i]
            if not env.stopped:
                env.stopped, env.stop_step, env.reason = 1, k, 0

    def run(self, k0: int, x_prev: np.ndarray, x_next: np.ndarray, prediction: np.ndarray | None) -> None:
        """Periods ``k0 .. k0 + P - 1`` (or to the end) for every env."""
        self._x_prev[...] = x_prev
        self._x_next[...] = x_next
        job = self._job
        if prediction is None:
            job.npred = 0
        else:
            self._pred = np.ascontiguousarray(prediction, dtype=np.float64)
            job.npred = self._pred.shape[1]
            job.pred = self._pred.ctypes.data_as(_D)
        job.k0, job.nseg, job.delta = k0, self.period_steps, self.latency_steps
        if self._pool is None:
            self._lib.fr_run_segment(ctypes.byref(job), 0, self.batch_size)
        else:
            n = self.batch_size
            chunk = -(-n // self._threads)
            futures = [self._pool.submit(self._lib.fr_run_segment, ctypes.byref(job), i, chunk)
                       for i in range(0, n, chunk)]  # fmt: skip
            for f in futures:
                f.result()

    def s_res(self) -> np.ndarray:
        """The measured slave state ``(B, 9)`` of the last period run."""
        return np.array([list(e.theta) + list(e.omega) + list(e.tau_res) for e in self.envs])

    def stop_code(self, i: int) -> tuple[StopCode, int, float]:
        """Env ``i``'s watchdog stop as ``(code, joint, value)`` (NONE while it runs, or when
        the caller stopped it); ``execution.watchdog.stop_text`` words it."""
        env = self.envs[i]
        return StopCode(env.reason), int(env.reason_joint), float(env.reason_value)
