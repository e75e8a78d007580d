"""The compiled 1 kHz teleoperation loop (``fastloop.c``): whole demonstrations in C, on threads.

:func:`run_teleop_c` computes exactly what :func:`bilateral_il.teleop.loop.run_teleop`'s
Python reference path computes for each env *alone* (a single-env :class:`TouchWorld`),
bit for bit, but with no Python in the 1 kHz loop and with the envs spread over threads:
every env has its own ``MjData`` on one shared single-env ``MjModel``, so a trial's record
never depends on the batch it ran in. See docs/performance.md for the measurements and the
choice, and tests/sim/test_fastloop.py for the equality it keeps.

The C source is compiled at first use with the system C compiler into a cache folder
(``$BILATERAL_IL_CACHE``, default ``~/.cache/bilateral-il``), keyed by the source, MuJoCo and
numpy versions; without a compiler :func:`unsupported_reason` says so and the caller keeps
the Python path. Code is built and loaded only in a folder of the user's own that nobody
else may write, and a library is loaded only when its sha256 equals the one recorded beside
it at build time (a planted, stale or damaged one is rebuilt first; docs/performance.md).
Options the C loop does not implement (the operator's human-like
behaviours, DART, any simulator, controller or operator field it does not know that is set
away from its default) also send the caller to the Python path.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import mujoco
import numpy as np

from bilateral_il import kinematics
from bilateral_il.control import ControllerConfig, FourChannelBilateral
from bilateral_il.operator.virtual_operator import OperatorConfig, VirtualOperator, draw_trials
from bilateral_il.signals import CONTROL_PERIOD_S, DEMO_COLUMNS, StopCode
from bilateral_il.sim.world import SimConfig, TouchWorld

SOURCE = Path(__file__).with_name("fastloop.c")
#: The C sources compiled together into the one library: the batch loops, the real-time thread,
#: the HD servo shim, the layouts; and the headers they share (the control law among them).
SOURCES = [SOURCE.with_name(n) for n in ("fastloop.c", "servo_rt.c", "servo_hd.c", "servo_layout.c")]
HEADERS = [SOURCE.with_name(n) for n in ("fastloop.h", "servo_law.h", "servo_handoff.h", "servo_hd.h")]

#: Fields the C loop reads (or that do not enter the loop); any other field of these
#: configs must keep its default, or the Python path runs (e.g. options added later).
_KNOWN = {
    SimConfig: {
        "physics_dt_s", "control_period_s", "encoder_counts_per_rev", "encoder_noise_rad",
        "coulomb_nm", "coulomb_smoothing_rad_s", "torque_limit_nm", "contact_solref",
        "contact_solimp", "contact_friction", "integrator",
        # handled through the model (masses, armature, damping, cone) and the per-role Coulomb
        # friction and contact-force rule the job carries
        "mismatch", "cone",
    },
    ControllerConfig: {
        "control_period_s", "inertia_nominal_kgm2", "velocity_cutoff_rad_s", "dob_cutoff_rad_s",
        "kp", "kd", "kf", "gravity_coeff_nm", "coulomb_nm", "viscous_nms",
        "friction_smoothing_rad_s", "torque_limit_nm",
    },
    OperatorConfig: {
        "hand_stiffness_n_m", "hand_damping_ns_m", "period_s", "amplitude_rad", "center_rad",
        "press_force_n", "radius_offset_m", "reaction_delay_s", "tremor_m", "tremor_hz",
        "start_height_above_paper_m", "descend_speed_m_s", "force_gain_m_ns", "settle_s",
        "modulation_hz", "correction_source", "dart_hz",
    },
}  # fmt: skip

_D = ctypes.POINTER(ctypes.c_double)
_I64 = ctypes.POINTER(ctypes.c_int64)
_LOOP = ctypes.c_void_p


class Law(ctypes.Structure):
    """Mirror of ``Law`` in servo_law.h: numpy's inner loops and the controller's constants."""

    _fields_ = [
        ("f_tanh", _LOOP), ("f_sin", _LOOP), ("f_cos", _LOOP),
        ("d_tanh", ctypes.c_void_p), ("d_sin", ctypes.c_void_p), ("d_cos", ctypes.c_void_p),
        ("pd_a", ctypes.c_double), ("pd_g", ctypes.c_double), ("lp_a", ctypes.c_double),
        ("lp_b", ctypes.c_double), ("j_n_g", ctypes.c_double * 3), ("grav_a", ctypes.c_double),
        ("grav_b", ctypes.c_double), ("nom_coulomb", ctypes.c_double * 3),
        ("viscous", ctypes.c_double * 3), ("omega_s", ctypes.c_double),
        ("half_jkp", ctypes.c_double * 3), ("half_jkd", ctypes.c_double * 3),
        ("half_kf", ctypes.c_double), ("ctrl_limit", ctypes.c_double * 3),
    ]  # fmt: skip


class WdConfig(ctypes.Structure):
    """Mirror of ``WdConfig`` in servo_law.h: the watchdog's limits."""

    _fields_ = [("lo", ctypes.c_double * 3), ("hi", ctypes.c_double * 3), ("sat_level", ctypes.c_double * 3),
                ("damping", ctypes.c_double), ("sat_steps", ctypes.c_int64)]  # fmt: skip


class WdState(ctypes.Structure):
    """Mirror of ``WdState`` in servo_law.h: one robot's watchdog counters and stop."""

    _fields_ = [
        ("sat_count", ctypes.c_int64 * 3), ("stop_step", ctypes.c_int64), ("stopped", ctypes.c_int),
        ("reason", ctypes.c_int), ("reason_joint", ctypes.c_int), ("reason_value", ctypes.c_double),
    ]  # fmt: skip


#: The leading fields that ``FlJob`` and ``FrJob`` (fastloop.h) share, in their order: the
#: controller's constants (``law``, anonymous: ``job.pd_a``), the model and the env's data,
#: the world's layout and true properties.
JOB_HEADER = [
    ("law", Law),
    ("m", ctypes.c_void_p), ("d", ctypes.POINTER(ctypes.c_void_p)),
    ("nenv", ctypes.c_int), ("nsteps", ctypes.c_int), ("substeps", ctypes.c_int),
    ("pyramidal", ctypes.c_int),
    ("qadr", (ctypes.c_int * 3) * 2), ("vadr", (ctypes.c_int * 3) * 2),
    ("act", (ctypes.c_int * 3) * 2), ("tip_site", ctypes.c_int * 2), ("paper_mocap", ctypes.c_int),
    ("base_offset", (ctypes.c_double * 3) * 2),
    ("quantum", ctypes.c_double), ("sim_coulomb", (ctypes.c_double * 3) * 2),
    ("coulomb_smoothing", ctypes.c_double), ("sim_limit", ctypes.c_double * 3),
]  # fmt: skip


class _Job(ctypes.Structure):
    """Mirror of ``FlJob`` in fastloop.h (same order; checked field by field at load)."""

    _anonymous_ = ("law",)
    _fields_ = JOB_HEADER + [
        ("l1", ctypes.c_double), ("l2", ctypes.c_double),
        ("dt", ctypes.c_double), ("hand_k", ctypes.c_double), ("hand_d", ctypes.c_double),
        ("force_gain", ctypes.c_double), ("descend_speed", ctypes.c_double), ("settle_s", ctypes.c_double),
        ("sweep_m", ctypes.c_double), ("sweep_period", ctypes.c_double),
        ("period", _D), ("amplitude", _D), ("center", _D), ("press", _D), ("radius", _D),
        ("z_int0", _D), ("tremor_m", _D), ("two_pi_hz", _D), ("tremor_phase", _D),
        ("delay_steps", _I64),
        ("theta0", _D), ("lpf_y0", _D), ("tau_rest", _D), ("noise", _D),
        ("nev", ctypes.c_int), ("ev_step", _I64), ("ev_height", _D),
        ("obs", _D), ("act_rec", _D), ("ref_m", _D), ("ref_s", _D), ("mot_m", _D), ("mot_s", _D),
        ("dis_m", _D), ("dis_s", _D), ("th_m", _D), ("th_s", _D), ("hand", _D), ("paper", _D),
        ("contact", _D), ("pen_tip", _D), ("height", _D), ("stylus_tip", _D),
        ("contact_time", _D), ("felt", _D), ("maxdepth", ctypes.c_int),
        ("wd_state", ctypes.POINTER(WdState)), ("wd", WdConfig), ("wd_hold_ticks", ctypes.c_int64),
    ]  # fmt: skip


# -- building ---------------------------------------------------------------------------------
_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_lib_error: str | None = None


def _cache_dir() -> Path:
    return Path(os.environ.get("BILATERAL_IL_CACHE") or Path.home() / ".cache" / "bilateral-il")


class CacheRefused(OSError):
    """The cache folder or a file in it could have been written by another user."""


def _private(st: os.stat_result) -> bool:
    return st.st_uid == os.geteuid() and not st.st_mode & 0o022


def check_cache_dir(folder: Path) -> Path:
    """Create ``folder`` (mode 0700) if missing; refuse (CacheRefused, one line) a folder that
    is a symbolic link, is not ours, or that the group or others may write: code is built into
    and loaded from it, so anyone who can write there could plant a library we would run."""
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(folder)
    except OSError as exc:
        raise OSError(f"cache folder {folder}: {exc.strerror or exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise CacheRefused(f"cache folder {folder} is a link or a file, not a folder; set BILATERAL_IL_CACHE")
    if not _private(st):
        mode = f"writable by others (mode {st.st_mode & 0o777:o})"
        why = "owned by another user" if st.st_uid != os.geteuid() else mode
        raise CacheRefused(f"cache folder {folder} is {why}; refusing to build or load code there "
                           "(chmod go-w it, or set BILATERAL_IL_CACHE to a folder of your own)")  # fmt: skip
    return folder


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _sidecar(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def trusted_library(lib: Path) -> bool:
    """True when ``lib`` is a plain file of ours that nobody else may write and whose sha256
    equals the one written beside it when we built it (``NAME.so.sha256``); a missing, planted,
    truncated or stale library is not, and is rebuilt before anything loads it."""
    try:
        st, side = os.lstat(lib), _sidecar(lib)
        side_st = os.lstat(side)
        if not (stat.S_ISREG(st.st_mode) and stat.S_ISREG(side_st.st_mode)):
            return False
        if not (_private(st) and _private(side_st)):
            return False
        return side.read_text().strip() == file_sha256(lib)
    except (OSError, UnicodeDecodeError):
        return False


def _compile(out: Path, mjlib: Path) -> None:
    """Compile the C sources into ``out`` with its sha256 sidecar (both written atomically)."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise OSError("no C compiler (cc or gcc) on PATH")
    include = Path(mujoco.__file__).parent / "include"
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    os.close(fd)
    try:
        # no FMA contraction and no fast-math: every operation rounds as numpy's does
        cmd = [cc, "-O2", "-fPIC", "-shared", "-pthread", "-ffp-contract=off", "-fno-fast-math",
               f"-I{include}", "-o", tmp, *map(str, SOURCES), str(mjlib), f"-Wl,-rpath,{mjlib.parent}",
               "-ldl", "-lm"]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        os.chmod(tmp, 0o755)
        digest = file_sha256(Path(tmp))
        for p in (out, _sidecar(out)):  # a planted link or file is replaced, never written through
            if p.is_symlink() or p.exists():
                p.unlink()
        os.replace(tmp, out)
        side_fd, side_tmp = tempfile.mkstemp(suffix=".sha256", dir=out.parent)
        with os.fdopen(side_fd, "w") as fh:
            fh.write(digest + "\n")
        os.replace(side_tmp, _sidecar(out))
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _mujoco_lib() -> Path:
    pkg = Path(mujoco.__file__).parent
    libs = sorted(pkg.glob("libmujoco.so*"))
    if not libs:
        raise OSError(f"no libmujoco.so in {pkg}")
    return libs[0]


def library() -> ctypes.CDLL:
    """The compiled loop, built on first use (atomically) into the cache folder; raises OSError."""
    global _lib, _lib_error
    with _lock:
        if _lib is not None:
            return _lib
        if _lib_error is not None:
            raise OSError(_lib_error)
        try:
            lib = _build()
            for ufunc in (np.tanh, np.sin, np.cos):  # numpy's loops must be reachable too
                numpy_loop(ufunc)
            _lib = lib
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, "stderr", None) or exc
            _lib_error = f"cannot build the compiled loop: {str(detail).strip().splitlines()[-1]}"
            print(f"note: {_lib_error}; the Python loop runs instead (slower)", file=sys.stderr)
            raise OSError(_lib_error) from exc
        return _lib


def library_path() -> Path:
    """Where the compiled loop lives: ``$BILATERAL_IL_CACHE/fastloop-<key>.so``, the key a hash
    of the C sources and the MuJoCo and numpy versions."""
    src = b"".join(p.read_bytes() for p in SOURCES + HEADERS)
    mjlib = _mujoco_lib()
    key = hashlib.sha256(src + mujoco.__version__.encode() + np.__version__.encode() + str(mjlib).encode())
    return _cache_dir() / f"fastloop-{key.hexdigest()[:16]}.so"


def _build() -> ctypes.CDLL:
    """Build (if needed) and load the compiled loop: only from a private cache folder
    (:func:`check_cache_dir`), and only a library whose content hash is the one recorded when
    it was built here (:func:`trusted_library`); anything else there is rebuilt first."""
    out = library_path()
    check_cache_dir(out.parent)
    if not trusted_library(out):
        _compile(out, _mujoco_lib())
        if not trusted_library(out):  # changed under us while we built it
            raise CacheRefused(f"{out} changed while it was built; refusing to load it")
    lib = ctypes.CDLL(str(out))
    try:
        lib.fl_run_envs.argtypes = [ctypes.POINTER(_Job), ctypes.c_int, ctypes.c_int]
        lib.fl_run_envs.restype = ctypes.c_int
        lib.fl_job_size.restype = ctypes.c_size_t
        check_layout(lib, "Law", Law)
        check_layout(lib, "FlJob", _Job)
        check_stop_codes(lib)
    except AttributeError as exc:  # a library of other sources under our name and hash
        raise OSError(f"{out} is not this version's compiled loop ({exc}); delete it to rebuild") from None
    return lib


class _FieldInfo(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("offset", ctypes.c_size_t), ("size", ctypes.c_size_t)]


def c_layout(lib: ctypes.CDLL, name: str) -> tuple[dict[str, tuple[int, int]], int]:
    """``({field: (offset, size)}, sizeof)`` of C struct ``name`` as the compiled library has it."""
    lib.bil_layout.argtypes = [ctypes.c_char_p]
    lib.bil_layout.restype = ctypes.POINTER(_FieldInfo)
    lib.bil_struct_size.argtypes = [ctypes.c_char_p]
    lib.bil_struct_size.restype = ctypes.c_size_t
    table = lib.bil_layout(name.encode())
    if not table:
        raise OSError(f"the compiled loop exports no layout for {name}")
    fields, i = {}, 0
    while table[i].name is not None:
        fields[table[i].name.decode()] = (int(table[i].offset), int(table[i].size))
        i += 1
    return fields, int(lib.bil_struct_size(name.encode()))


def check_layout(lib: ctypes.CDLL, name: str, mirror: type[ctypes.Structure]) -> None:
    """Raise OSError unless ctypes ``mirror`` has C struct ``name``'s fields, in offset and
    size one by one, and its size (a field added on one side only fails here, not in a run)."""
    fields, size = c_layout(lib, name)
    mine = {f[0]: (getattr(mirror, f[0]).offset, getattr(mirror, f[0]).size) for f in mirror._fields_}
    if mine != fields or size != ctypes.sizeof(mirror):
        diff = sorted(k for k in set(mine) | set(fields) if mine.get(k) != fields.get(k))
        raise OSError(f"{name} layout mismatch between fastloop.c and its ctypes mirror: {diff or 'size'}")


def check_stop_codes(lib: ctypes.CDLL) -> None:
    """Raise OSError unless the C watchdog codes (WD_*) are execution.watchdog.StopCode, by name."""
    lib.bil_stop_code_name.argtypes = [ctypes.c_int]
    lib.bil_stop_code_name.restype = ctypes.c_char_p
    names = []
    while (n := lib.bil_stop_code_name(len(names))) is not None:
        names.append(n.decode())
    if names != [c.name for c in StopCode]:
        raise OSError(f"watchdog codes differ: fastloop.c {names}, StopCode {[c.name for c in StopCode]}")


class _UFunc(ctypes.Structure):
    """The head of numpy's ``PyUFuncObject`` (numpy/ufuncobject.h), to reach its inner loops."""

    _fields_ = [
        ("ob_refcnt", ctypes.c_ssize_t), ("ob_type", ctypes.c_void_p), ("nin", ctypes.c_int),
        ("nout", ctypes.c_int), ("nargs", ctypes.c_int), ("identity", ctypes.c_int),
        ("functions", ctypes.POINTER(ctypes.c_void_p)), ("data", ctypes.POINTER(ctypes.c_void_p)),
        ("ntypes", ctypes.c_int), ("reserved1", ctypes.c_int), ("name", ctypes.c_char_p),
        ("types", ctypes.POINTER(ctypes.c_char)),
    ]  # fmt: skip


_loops: dict[str, tuple[int, int]] = {}


def numpy_loop(ufunc: np.ufunc) -> tuple[int, int]:
    """Address of ``ufunc``'s float64 → float64 inner loop and its data pointer.

    The C loop calls numpy's own implementation so its results equal numpy's bit for bit
    (numpy's SIMD tanh differs from libm's). Checked against the ufunc on sample values
    once per process; raises OSError where numpy's ufunc layout is not the expected one.
    """
    if ufunc.__name__ in _loops:
        return _loops[ufunc.__name__]
    u = _UFunc.from_address(id(ufunc))
    if u.nin != 1 or u.nout != 1 or u.name != ufunc.__name__.encode():
        raise OSError(f"unexpected numpy ufunc layout for {ufunc.__name__}")
    dnum = np.dtype(np.float64).num
    for i in range(u.ntypes):
        if u.types[2 * i][0] == dnum and u.types[2 * i + 1][0] == dnum and u.functions[i]:
            fn, data = u.functions[i], u.data[i] or 0
            _check_loop(ufunc, fn, data)
            _loops[ufunc.__name__] = (fn, data)
            return fn, data
    raise OSError(f"numpy {ufunc.__name__} has no float64 loop")


def _check_loop(ufunc: np.ufunc, fn: int, data: int) -> None:
    proto = ctypes.CFUNCTYPE(None, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_ssize_t),
                             ctypes.POINTER(ctypes.c_ssize_t), ctypes.c_void_p)  # fmt: skip
    x = np.linspace(-4.0, 4.0, 1001)
    y = np.empty_like(x)
    args = (ctypes.c_void_p * 2)(x.ctypes.data, y.ctypes.data)
    proto(fn)(args, (ctypes.c_ssize_t * 1)(x.size), (ctypes.c_ssize_t * 2)(8, 8), data)
    if not np.array_equal(y, ufunc(x)):
        raise OSError(f"numpy {ufunc.__name__} inner loop does not reproduce the ufunc")


# -- what it supports -------------------------------------------------------------------------
def unsupported_reason(settings, schedules) -> str | None:
    """Why the compiled loop cannot run these settings (None: it can)."""
    op = settings.operator
    sweep_only = "radial_sweep" in type(op).__dict__  # a task's operator that only adds a sweep
    if type(op) is not OperatorConfig and not sweep_only:  # a task's own demonstrator (the letter's)
        return f"the {type(op).__name__} operator"
    if op.modulation_frac > 0 or op.correction_phase_gain_1_s > 0 or op.correction_amp_gain_1_s > 0:
        return "human-like operator options"
    if op.dart_force_n > 0 or op.dart_slave_torque_nm > 0:
        return "DART perturbations"
    # the settings' own fields: anything beyond these (an option added later) must be at
    # its default; DrawingTask enters only through the operator's arc radius
    why = unknown_field(settings, {"duration_s", "controller", "sim", "operator", "task"})
    own = {f.name for f in dataclasses.fields(op)} - {f.name for f in dataclasses.fields(OperatorConfig)}
    known = {
        type(settings.sim): _KNOWN[SimConfig],
        type(settings.controller): _KNOWN[ControllerConfig],
        type(op): _KNOWN[OperatorConfig] | own,
    }  # the sweep's own fields: through radial_sweep()
    for cfg in (settings.sim, settings.controller, op):
        why = why or unknown_field(cfg, known[type(cfg)])
    if not why and sweep_only:
        amp, period = op.radial_sweep() or (0.0, 1.0)
        if not (np.isfinite(amp) and np.isfinite(period) and period > 0):
            why = f"a radial sweep of {amp} m every {period} s"
    if why:
        return why
    if abs(settings.controller.control_period_s - CONTROL_PERIOD_S) > 1e-15:
        return "a control period other than 1 ms"
    if abs(settings.sim.control_period_s - CONTROL_PERIOD_S) > 1e-15:
        return "a control period other than 1 ms"
    try:
        library()
    except OSError as exc:
        return str(exc)
    return None


def unknown_field(cfg, known: set[str]) -> str | None:
    """The first field of dataclass ``cfg`` outside ``known`` that is away from its default."""
    default = type(cfg)()
    for f in dataclasses.fields(cfg):
        if f.name not in known and getattr(cfg, f.name) != getattr(default, f.name):
            return f"{type(cfg).__name__}.{f.name} is not implemented in the compiled loop"
    return None


# -- running ----------------------------------------------------------------------------------
def _arr(a: np.ndarray, dtype=np.float64) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


def _ptr(a: np.ndarray, kind=_D):
    return a.ctypes.data_as(kind)


def height_events(schedules, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The control steps at which the loop moves the papers, and the heights ``(nev, B)``.

    The same rule as the Python loop: at most one change is applied per step, at the first
    step whose time reaches it.
    """
    changes = sorted({t for sc in schedules for t in sc.times_s if t > 0})
    ev_step, ev_h = [], []
    for k in range(steps):
        if not changes:
            break
        t = k * CONTROL_PERIOD_S
        if t >= changes[0] - 1e-12:
            changes.pop(0)
            ev_step.append(k)
            ev_h.append([sc.height_m_at(t) for sc in schedules])
    heights = np.array(ev_h, dtype=float).reshape(len(ev_step), len(schedules))
    return np.array(ev_step, dtype=np.int64), heights


def env_datas(world: TouchWorld, theta0: np.ndarray, heights0: np.ndarray, seeds, steps: int):
    """One ``MjData`` per env of the single-env ``world``, each reset at its start pose and
    paper height, and each env's encoder noise ``(B, steps, 2, 3)`` (the world's own stream)."""
    datas, noise = [], np.empty((len(seeds), steps, 2, 3))
    for i in range(len(seeds)):
        world.reset(theta0[i : i + 1], heights0[i], seeds=[seeds[i]])
        datas.append(mujoco.MjData(world.model))
        mujoco.mj_copyData(datas[-1], world.model, world.data)
        noise[i] = world.encoder_noise(0, steps)
    return datas, noise


def fill_job_header(job, world: TouchWorld, sim: SimConfig, ctrl, data_ptrs, steps: int) -> None:
    """Fill the :data:`JOB_HEADER` fields of a job (FlJob or FrJob) from the single-env world,
    its config and a controller (``BilateralController`` or ``CommandFollower``: the same
    estimator, gains and limits)."""
    fill_law(job.law, ctrl)
    job.m, job.d = world.model._address, data_ptrs
    job.nenv, job.nsteps, job.substeps = len(data_ptrs), steps, sim.substeps
    lay = world.layout(0)
    job.pyramidal = int(lay["pyramidal"])
    for r in range(2):
        for q in range(3):
            job.qadr[r][q] = int(lay["qadr"][r, q])
            job.vadr[r][q] = int(lay["vadr"][r, q])
            job.act[r][q] = int(lay["act"][r, q])
            job.base_offset[r][q] = float(lay["base_offset"][r, q])
        job.tip_site[r] = int(lay["tip_site"][r])
    job.paper_mocap = lay["paper_mocap"]
    job.quantum = lay["quantum"]
    for r, row in enumerate(lay["coulomb"]):  # per role under mismatch
        job.sim_coulomb[r][:] = [float(v) for v in row]
    job.coulomb_smoothing = sim.coulomb_smoothing_rad_s
    job.sim_limit[:] = [float(v) for v in lay["limit"]]


def fill_watchdog(wd: WdConfig, config, tau_limit=None) -> None:
    """Fill a :class:`WdConfig` from a :class:`~bilateral_il.execution.watchdog.WatchdogConfig`
    (the saturation level against ``tau_limit``, default the config's torque limit)."""
    wd.lo[:] = [float(v) for v in config.joint_min_rad]
    wd.hi[:] = [float(v) for v in config.joint_max_rad]
    limit = config.torque_limit_nm if tau_limit is None else tau_limit
    sat_level = config.saturation_fraction * np.broadcast_to(np.asarray(limit, dtype=np.float64), 3)
    wd.sat_level[:] = [float(v) for v in sat_level]
    wd.damping, wd.sat_steps = float(config.damping_nms), config.saturation_steps


def fill_law(law: Law, ctrl) -> None:
    """Fill a :class:`Law` from a controller (``BilateralController``, ``CommandFollower``: the
    same estimator, gains and limits) and numpy's inner loops."""
    for name, ufunc in (("tanh", np.tanh), ("sin", np.sin), ("cos", np.cos)):
        fn, data = numpy_loop(ufunc)
        setattr(law, f"f_{name}", fn)
        setattr(law, f"d_{name}", data)
    est = ctrl.estimator
    law.pd_a, law.pd_g = est.velocity.coefficients
    law.lp_a, law.lp_b = est.dob.lpf.coefficients
    law.j_n_g[:] = [float(v) for v in est.dob.j_n_g]
    nominal = est.rfob.model
    law.grav_a, law.grav_b = nominal.a, nominal.b
    law.nom_coulomb[:] = [float(v) for v in np.broadcast_to(nominal.coulomb, 3)]
    law.viscous[:] = [float(v) for v in np.broadcast_to(nominal.viscous, 3)]
    law.omega_s = nominal.omega_s
    law.half_jkp[:] = [float(v) for v in ctrl.half_jkp]
    law.half_jkd[:] = [float(v) for v in ctrl.half_jkd]
    law.half_kf = float(ctrl.half_kf)
    law.ctrl_limit[:] = [float(v) for v in ctrl.limit]


class TeleopJob:
    """A filled ``FlJob`` for B envs, with everything it points into kept alive.

    Attributes: ``job`` (the ctypes struct), ``out`` (the ``(B, T, k)`` output arrays the C
    loop writes), ``op`` (the virtual operator's draw), ``contact_time`` ``(B,)``.
    The batch (:func:`run_teleop_c`) runs all its steps at once; sim-realtime's C thread
    (``rt_start_teleop``, runtime/servo.py) ticks env 0 once per millisecond.
    """

    def __init__(self, schedules, seeds: list[int], settings, steps: int, watchdog=None,
                 hold_ticks: int = 0) -> None:  # fmt: skip
        """``watchdog``: a WatchdogConfig for the real-time thread's watchdog (its damped hold
        for ``hold_ticks`` before the end; ``wd_states`` then has each env's master and
        slave); None (the batch): none."""
        s = settings
        b = len(seeds)
        sim, cc, oc = s.sim, s.controller, s.operator
        world = TouchWorld(1, sim)  # the single-env model every env's MjData shares
        trials = draw_trials(oc, seeds)
        heights0 = np.array([sc.height_m_at(0.0) for sc in schedules])
        op = VirtualOperator(trials, heights0, oc, s.task, CONTROL_PERIOD_S)
        theta0 = op.start_theta()  # (B, 3)
        ctrl = FourChannelBilateral(cc, b)
        ctrl.reset(theta0, theta0)
        lpf_y0 = ctrl.estimator.dob.lpf.y.reshape(2, b, 3).transpose(1, 0, 2)  # (B, 2, 3)
        tau_rest = ctrl.tau_rest  # (B, 2, 3)
        datas, noise = env_datas(world, theta0, heights0, seeds, steps)
        ev_step, ev_h = height_events(schedules, steps)
        cols = {
            "obs": (9,), "act_rec": (9,), "ref_m": (3,), "ref_s": (3,), "mot_m": (3,), "mot_s": (3,),
            "dis_m": (3,), "dis_s": (3,), "th_m": (3,), "th_s": (3,), "hand": (3,), "paper": (3,),
            "contact": (1,), "pen_tip": (3,), "height": (1,), "stylus_tip": (3,),
        }  # fmt: skip
        out = {k: np.empty((b, steps) + shape) for k, shape in cols.items()}
        contact_time = np.full(b, np.nan)
        maxdepth = int(trials.reaction_delay_steps.max()) + 1
        felt = np.zeros((b, maxdepth))
        # per-env operator parameters, as the Python operator holds them
        per_env = dict(
            period=_arr(trials.period_s), amplitude=_arr(trials.amplitude_rad),
            center=_arr(trials.center_rad), press=_arr(trials.press_force_n), radius=_arr(op.radius),
            z_int0=_arr(op.z_int),
            tremor_m=_arr(op._tremor_m[:, 0]), two_pi_hz=_arr(op._two_pi_hz[:, 0]),
            tremor_phase=_arr(trials.tremor_phase),
        )  # fmt: skip
        delay = _arr(trials.reaction_delay_steps, np.int64)
        theta0, lpf_y0, tau_rest, ev_h = _arr(theta0), _arr(lpf_y0), _arr(tau_rest), _arr(ev_h)
        data_ptrs = (ctypes.c_void_p * b)(*[d._address for d in datas])
        job = _Job()
        fill_job_header(job, world, sim, ctrl, data_ptrs, steps)
        job.l1, job.l2 = kinematics.GEOMETRY.link1_m, kinematics.GEOMETRY.link2_m
        job.dt = op.dt
        job.hand_k, job.hand_d = oc.hand_stiffness_n_m, oc.hand_damping_ns_m
        job.force_gain, job.descend_speed = oc.force_gain_m_ns, oc.descend_speed_m_s
        job.settle_s = oc.settle_s
        job.sweep_m, job.sweep_period = oc.radial_sweep() or (0.0, 1.0)
        for name, a in per_env.items():
            setattr(job, name, _ptr(a))
        job.delay_steps = _ptr(delay, _I64)
        job.theta0, job.lpf_y0, job.tau_rest, job.noise = (_ptr(a) for a in (theta0, lpf_y0, tau_rest, noise))
        job.nev, job.ev_step, job.ev_height = len(ev_step), _ptr(ev_step, _I64), _ptr(ev_h)
        for name, a in out.items():
            setattr(job, name, _ptr(a))
        job.contact_time, job.felt, job.maxdepth = _ptr(contact_time), _ptr(felt), maxdepth
        self.wd_states = None
        if watchdog is not None:
            self.wd_states = (WdState * (2 * b))()
            for w in self.wd_states:
                w.stop_step = -1
            job.wd_state = self.wd_states
            fill_watchdog(job.wd, watchdog, ctrl.limit)
            job.wd_hold_ticks = int(hold_ticks)
        self.job, self.out, self.op, self.contact_time = job, out, op, contact_time
        # what the job points into, kept alive as long as the job
        self._keep = (world, datas, data_ptrs, noise, per_env, delay, theta0, lpf_y0, tau_rest, ev_step, ev_h,
                      felt)  # fmt: skip


def run_teleop_c(
    schedules, seeds: list[int], settings, steps: int,
    progress: Callable[[int], None] | None = None, threads: int | None = None,
) -> tuple[dict[str, np.ndarray], VirtualOperator, np.ndarray]:  # fmt: skip
    """Run the batch in C; returns ``(B, T, k)`` column arrays, the operator and contact times.

    ``threads`` (default: the CPUs this process may use, at most B) run blocks of envs.
    """
    lib = library()
    b = len(seeds)
    tj = TeleopJob(schedules, seeds, settings, steps)
    n_threads = max(1, min(b, threads or len(os.sched_getaffinity(0))))

    def one(i: int) -> None:
        lib.fl_run_envs(ctypes.byref(tj.job), i, 1)
        if progress is not None:
            progress(steps // b if i < b - 1 else steps - (b - 1) * (steps // b))

    if n_threads == 1:
        for i in range(b):
            one(i)
    else:
        with ThreadPoolExecutor(n_threads) as pool:
            list(pool.map(one, range(b)))
    return tj.out, tj.op, tj.contact_time


def records_from_c(out: dict[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
    """Per-env records from the C loop's ``(B, T, k)`` outputs (C-contiguous ``(T, k)`` views)."""
    names = {
        "observation.state": "obs", "action": "act_rec",
        "control.tau_ref_m": "ref_m", "control.tau_ref_s": "ref_s",
        "control.tau_motor_m": "mot_m", "control.tau_motor_s": "mot_s",
        "control.tau_dis_m": "dis_m", "control.tau_dis_s": "dis_s",
        "truth.theta_m": "th_m", "truth.theta_s": "th_s",
        "truth.tau_hand_m": "hand", "truth.tau_paper_s": "paper",
        "truth.contact_force_n": "contact", "truth.pen_tip_m": "pen_tip",
        "truth.paper_height_m": "height", "truth.stylus_tip_m": "stylus_tip",
    }  # fmt: skip
    b = len(out["obs"])
    return [{c: out[names[c]][i] for c in DEMO_COLUMNS} for i in range(b)]
