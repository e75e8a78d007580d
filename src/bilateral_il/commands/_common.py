"""Argument helpers shared by the subcommands: checked numbers, output folders, progress."""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from bilateral_il.control.link import MAX_DELAY_MS
from bilateral_il.errors import UserError, is_finite_number
from bilateral_il.io import acquire_lock, check_apart, check_replaceable
from bilateral_il.sim.world import MAX_MISMATCH
from bilateral_il.task import MAX_HEIGHT_MM, MIN_HEIGHT_MM, HeightSchedule


@dataclass(frozen=True)
class Number:
    """An argparse ``type`` for a finite number in a range: one clear line for anything else.

    ``Number(float, low=0, low_open=True)`` accepts finite numbers > 0. The range is data
    (:meth:`accepts`, :meth:`describe`), so the tests can check every option against it.
    """

    kind: type = float
    low: float | None = None
    low_open: bool = False
    high: float | None = None
    high_open: bool = False

    @property
    def __name__(self) -> str:  # argparse names the type in some messages
        return self.describe()

    def describe(self) -> str:
        what = "a whole number" if self.kind is int else "a number"
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high is not None:
            parts.append(f"{'<' if self.high_open else '<='} {self.high:g}")
        return f"{what} {' and '.join(parts)}".strip()

    def accepts(self, value: float) -> bool:
        if not is_finite_number(value):  # an int too large for a float (1e400 written out) too
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or (value < self.high if self.high_open else value <= self.high)

    def __call__(self, text: str) -> int | float:
        try:
            value = int(text) if self.kind is int else float(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text!r}") from None
        if not self.accepts(value):
            raise argparse.ArgumentTypeError(f"must be {self.describe()}, got {text}")
        return value


positive_float = Number(float, low=0.0, low_open=True)

# Upper bounds of the size options (docs/execution.md, "Limits"): beyond them one line and
# exit 2 before any work; within them :func:`check_memory` compares the estimated need with
# the memory the machine has free.
#: One episode or run, in s of simulated time (an hour at 1 kHz: about 2.4 GB of record).
MAX_DURATION_S = 3600.0
#: ``run --trials``, ``evaluate --seeds``, ``collect --trials-per-height``.
MAX_TRIALS = 1000
#: Trials simulated together (``collect --batch-size``), training windows per step.
MAX_BATCH = 1024
#: Width of a network (``train --hidden-size``, ``--dim-model``), its layers, epochs, steps.
MAX_WIDTH = 4096
MAX_LAYERS = 16
MAX_EPOCHS = 100_000
MAX_STEPS = 100_000
duration_s = Number(float, low=0.0, low_open=True, high=MAX_DURATION_S)
trial_count = Number(int, low=1, high=MAX_TRIALS)
batch_count = Number(int, low=1, high=MAX_BATCH)
width = Number(int, low=1, high=MAX_WIDTH)
layer_count = Number(int, low=1, high=MAX_LAYERS)
epoch_count = Number(int, low=1, high=MAX_EPOCHS)
step_count = Number(int, low=0, high=MAX_STEPS)
positive_step_count = Number(int, low=1, high=MAX_STEPS)
#: Bytes one simulated env holds per simulated second: 83 float64 channels at 1 kHz, about
#: three copies in flight (the loop's buffers, the record, its summary).
RECORD_BYTES_PER_S = 83 * 8 * 1000 * 3


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable, or a smaller cgroup limit; None if unknown."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit, used = (
            Path("/sys/fs/cgroup", f).read_text().strip() for f in ("memory.max", "memory.current")
        )
        if limit != "max":
            room = int(limit) - int(used)
            avail = room if avail is None else min(avail, room)
    except (OSError, ValueError):
        pass
    return avail


def check_memory(need_bytes: float, what: str) -> None:
    """Refuse (UserError) work whose estimated memory exceeds what the machine has free."""
    avail = available_memory()
    if avail is not None and need_bytes > avail:
        raise UserError(
            f"{what} needs about {need_bytes / 2**30:.1f} GiB of memory and {max(avail, 0) / 2**30:.1f} "
            "GiB is free; ask for less (docs/execution.md, Limits)"
        )


def check_record_memory(envs: int, duration_s: float, what: str) -> None:
    """:func:`check_memory` for ``envs`` simulated episodes of ``duration_s`` held at once."""
    check_memory(envs * duration_s * RECORD_BYTES_PER_S, what)


nonneg_float = Number(float, low=0.0)
positive_int = Number(int, low=1)
nonneg_int = Number(int, low=0)
#: K of the LPF of eq. 15, in [0, 1): K = 1 would never move.
lpf_coefficient = Number(float, low=0.0, high=1.0, high_open=True)
#: A paper height in mm, within the range the simulated desk can place the sheet.
height_mm = Number(float, low=MIN_HEIGHT_MM, high=MAX_HEIGHT_MM)


def height_schedule(text: str) -> HeightSchedule:
    """``45`` or ``45,31@6`` (31 mm from 6 s), each height in range (argparse ``type``)."""
    try:
        return HeightSchedule.parse(text)
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


_GIVEN = "_given_options"


def record_given_options(parser: argparse.ArgumentParser) -> None:
    """Make ``parser`` note which options the command line gave (see :func:`given_options`)."""
    for action in parser._actions:
        if not action.option_strings or action.nargs == 0:
            continue
        base = type(action)

        def call(self, p, namespace, values, option_string=None, _base=base):
            _base.__call__(self, p, namespace, values, option_string)
            setattr(namespace, _GIVEN, getattr(namespace, _GIVEN, frozenset()) | {self.dest})

        action.__class__ = type("Given" + base.__name__, (base,), {"__call__": call})


def given_options(args: argparse.Namespace) -> frozenset[str]:
    """The ``dest`` of every option given on the command line (after :func:`record_given_options`)."""
    return getattr(args, _GIVEN, frozenset())


def check_output_dir(
    path: str | os.PathLike[str], overwrite: bool, what: str = "output", *, kind: str | None = None,
    inputs: dict[str, object] | None = None, reuse: bool = False, lock: bool = True,
) -> Path:  # fmt: skip
    """Check that ``path`` can be written and holds nothing we would lose; take its lock.

    The one guard of every command that writes a folder (docs/datasets.md, "Output folders"):

    - ``path`` must name a folder: not empty text, not a file, not a symbolic link;
    - it may not be, hold or lie inside any of ``inputs`` (option name -> path);
    - an existing non-empty folder is refused without ``overwrite`` (``reuse``: a command that
      continues its own folder, such as ``reproduce``, accepts it), and with it unless this
      tool made the folder (its marker file, :data:`bilateral_il.io.MARKER_FILE`) as the same
      ``kind`` of output;
    - its parent must be creatable and writable (tried with a temporary file);
    - the folder's lock (:func:`bilateral_il.io.acquire_lock`) is taken for the rest of the
      command, so a second writer on the same folder is refused (``lock=False``: the caller's
      writer takes it, as the dataset writer does).
    """
    if not str(path).strip():
        raise UserError(f"{what}: give a folder name (got {str(path)!r})")
    out = Path(path)
    if out.is_symlink():
        raise UserError(f"{what} {out} is a symbolic link; give the folder itself (the link is kept)")
    if out.exists() and not out.is_dir():
        raise UserError(f"{what} {out} exists and is not a folder")
    check_apart(out, inputs or {}, what="--out")
    nonempty = out.is_dir() and any(out.iterdir())
    if nonempty and not (overwrite or reuse):
        raise UserError(f"{what} {out} already exists and is not empty; pass --overwrite to replace it")
    if nonempty:
        check_replaceable(out, what, kind=kind)
    parent = out.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UserError(f"cannot write {what} {out}: {exc.strerror or exc}") from None
    if lock:
        acquire_lock(out, what)
    return out


def add_device_arguments(p: argparse.ArgumentParser, master: bool) -> None:
    """``--device`` (sim, sim-realtime, touch) and the Touch options (docs/hardware.md)."""
    p.add_argument("--device", choices=["sim", "sim-realtime", "touch"], default="sim",
                   help="sim: batch simulator (default); sim-realtime: the simulator paced by the "
                   "wall clock through the real-time runtime; touch: Touch devices")  # fmt: skip
    if master:
        p.add_argument("--master", metavar="NAME", help="Touch device name of the master (--device touch)")
    p.add_argument("--slave", metavar="NAME", help="Touch device name of the slave (--device touch)")
    p.add_argument("--libhd", metavar="PATH", default=None,
                   help="libHD.so to load (default: $BILATERAL_IL_LIBHD, else libHD.so by name)")  # fmt: skip
    p.add_argument("--servo", choices=["auto", "c", "python"], default="auto",
                   help="where the 1 kHz tick of --device sim-realtime or touch runs: c (in C: a thread "
                   "on absolute deadlines, or the HD servo callback), python (the former Python "
                   "session, for comparison), auto (default: c where it builds, else python)")  # fmt: skip


def servo_tick(args: argparse.Namespace) -> str:
    """``--servo`` checked against ``--device`` (the batch simulator has no real-time tick)."""
    if args.device == "sim" and args.servo != "auto":
        raise UserError(f"--servo {args.servo} is for --device sim-realtime or touch; "
                        "the batch simulator (--device sim) has no real-time tick")  # fmt: skip
    return args.servo


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """``--executor local|ray``, ``--ray-address`` and ``--ray-shared-fs`` (docs/scaling.md)."""
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: worker processes on this machine (default); ray: Ray tasks "
                   "(a local Ray instance unless --ray-address names a cluster)")  # fmt: skip
    p.add_argument("--ray-address", metavar="ADDR", default=None,
                   help="a running Ray cluster (head host:port, or 'auto'); for --executor ray")  # fmt: skip
    p.add_argument("--ray-shared-fs", action="store_true",
                   help="every Ray node sees --out at the same path: tasks read and write it "
                   "directly instead of shipping folders through the driver")  # fmt: skip


def check_executor_options(args: argparse.Namespace) -> None:
    """``--ray-address`` and ``--ray-shared-fs`` are for ``--executor ray`` only (one line otherwise)."""
    if args.executor != "ray":
        pairs = (("--ray-address", args.ray_address), ("--ray-shared-fs", args.ray_shared_fs))
        given = [flag for flag, value in pairs if value]
        if given:
            raise UserError(f"{' and '.join(given)} need --executor ray (the local executor has no cluster)")


#: Exit codes of a real-time session that did not complete: Ctrl-C and SIGTERM as a shell has them.
_SIGNAL_EXIT = {"SIGINT": 130, "SIGTERM": 143, "device error": 1, "servo stalled": 1}


def exit_code(ended_by: str) -> int:
    """0 when the session completed or the watchdog stopped it (recorded), 130/143 for signals,
    1 when a device or the servo loop stopped answering (recorded up to there, force off)."""
    return _SIGNAL_EXIT.get(ended_by, 0)


#: ``--mismatch``: 0 (exact model) to MAX_MISMATCH typical identification errors (SimConfig.mismatch).
mismatch_scale = Number(float, low=0.0, high=MAX_MISMATCH)
#: ``--delay-ms``: whole milliseconds up to the link's MAX_DELAY_MS.
link_delay_ms = Number(int, low=0, high=MAX_DELAY_MS)


def add_lpf_lead_argument(p: argparse.ArgumentParser) -> None:
    """``--lpf-lead`` / ``--no-lpf-lead``: RunSettings.lpf_lead (docs/execution.md, "The LPF's delay")."""
    from bilateral_il.execution.runner import RunSettings

    on = RunSettings.lpf_lead
    p.add_argument("--lpf-lead", action=argparse.BooleanOptionalAction, default=on,
                   help="fb with the 1 ms LPF: the linear hold leads by the filter's delay, "
                   f"K/(1-K) ms, so the filtered command is on time (default {'on' if on else 'off'})",
                   )  # fmt: skip


def add_policy_latency_argument(p: argparse.ArgumentParser, realtime: bool = False) -> None:
    """``--policy-latency-ms MS``: RunSettings.policy_latency_ms (DESIGN.md §8); with
    ``realtime`` its default is None (the command picks: 0 in the batch simulator, the
    real-time default on --device sim-realtime and touch)."""
    from bilateral_il.execution.runner import MAX_POLICY_LATENCY_MS
    from bilateral_il.runtime.servo import DEFAULT_REALTIME_LATENCY_MS

    default = (f"0 with --device sim, {DEFAULT_REALTIME_LATENCY_MS} with --device sim-realtime or touch"
               if realtime else "0")  # fmt: skip
    p.add_argument("--policy-latency-ms", type=Number(int, low=0, high=MAX_POLICY_LATENCY_MS),
                   default=None if realtime else 0, metavar="MS",
                   help=f"policy latency, whole ms (default {default}): a prediction made from "
                   "S_res of frame k reaches the slave's command from frame k + MS on; until then "
                   "the previous command goes on (docs/execution.md)")  # fmt: skip


def add_realism_arguments(p: argparse.ArgumentParser) -> None:
    """``--mismatch``, ``--delay-ms``, ``--encoder-noise-rad``, ``--torque-noise-nm`` (docs/simulation.md)."""
    g = p.add_argument_group("simulated imperfections (docs/simulation.md)")
    g.add_argument("--mismatch", type=mismatch_scale, default=None, metavar="SCALE",
                   help="identification error of the nominal model, in units of a typical one "
                   "(default 1; 0 = the controller knows the simulator's exact parameters)")  # fmt: skip
    g.add_argument("--delay-ms", type=link_delay_ms, default=None, metavar="MS",
                   help="communication delay, both directions, whole ms (default 0): master-slave "
                   "in teleop/collect, policy-slave in run")  # fmt: skip
    g.add_argument("--encoder-noise-rad", type=nonneg_float, default=None, metavar="RAD",
                   help="Gaussian encoder noise before quantisation (default 5e-5 rad)")  # fmt: skip
    g.add_argument("--torque-noise-nm", type=nonneg_float, default=None, metavar="NM",
                   help="Gaussian noise on the reported motor torque that the observers read "
                   "(default 0)")  # fmt: skip


def realism_settings(args: argparse.Namespace, sim, link=None):
    """``(sim, link)`` with the realism options of ``args`` applied to ``sim`` (a SimConfig)
    and ``link`` (a LinkConfig, default none); options not given keep the configs' values.
    On ``--device touch`` (the real world) any of them is refused with one line."""
    from dataclasses import replace

    from bilateral_il.control import LinkConfig

    given = {name: getattr(args, name, None) for name in
             ("mismatch", "delay_ms", "encoder_noise_rad", "torque_noise_nm")}  # fmt: skip
    given = {k: v for k, v in given.items() if v is not None}
    device = getattr(args, "device", "sim")
    if given and device == "touch":
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise UserError(f"{flags}: simulated imperfections apply to --device sim, not to Touch devices")
    if "delay_ms" in given and given["delay_ms"] and device != "sim":
        raise UserError(f"--delay-ms applies to --device sim (the batch simulator), not --device {device}")
    link = link or LinkConfig()
    if "delay_ms" in given:
        link = replace(link, delay_ms=given.pop("delay_ms"))
    return replace(sim, **given), link


def open_viewer(args: argparse.Namespace):
    """The live viewer hook for ``--viewer`` (None without it); refused off the batch simulator."""
    if not getattr(args, "viewer", False):
        return None
    if args.device != "sim":
        raise UserError(f"--viewer shows the batch simulator: use --device sim, not {args.device}")
    from bilateral_il.render.viewer import LiveViewer

    return LiveViewer()


def add_progress_argument(p: argparse.ArgumentParser) -> None:
    """``--no-progress``: no progress bars (``bilateral_il.cli`` sets ``progress.ENV`` for the
    command, so bars in worker processes go too)."""
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def add_episode_output_arguments(p: argparse.ArgumentParser, master: bool) -> None:
    """What ``teleop`` and ``run`` share: ``--out``, ``--overwrite``, ``--viewer``, the device
    (:func:`add_device_arguments`), realism and progress options."""
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument(
        "--viewer",
        action="store_true",
        help="watch it live in MuJoCo's viewer at real time (--device sim; a display)",
    )
    add_device_arguments(p, master=master)
    add_realism_arguments(p)
    add_progress_argument(p)


def add_task_argument(p: argparse.ArgumentParser, from_model: bool = False) -> None:
    """``--task NAME``: a registered task (docs/tasks.md); the arcs by default, or, where the
    command reads a checkpoint (``from_model``), the task the checkpoint learned."""
    default = "the task the model learned" if from_model else "arcs, the paper's task"
    p.add_argument("--task", metavar="NAME", default=None,
                   help=f"the task (docs/tasks.md; default: {default}); "
                        "tasks of installed packages are found by name")  # fmt: skip


def task_from_args(args: argparse.Namespace):
    """The :class:`~bilateral_il.tasks.Task` that ``--task`` names (one line if unknown)."""
    from bilateral_il.tasks import get_task

    return get_task(getattr(args, "task", None))


def task_for_model(args: argparse.Namespace, policy):
    """The checkpoint's task; ``--task`` naming another is one line (UserError)."""
    from bilateral_il.tasks import check_same_task, get_task, task_of_checkpoint

    learned = task_of_checkpoint(getattr(policy, "checkpoint_config", None) or {}, args.model)
    return get_task(check_same_task(getattr(args, "task", None), learned, args.model))
