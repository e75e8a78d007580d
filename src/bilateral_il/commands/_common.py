"""Argument helpers shared by the subcommands: checked numbers, output folders, progress."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from bilateral_il.errors import UserError


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def lpf_coefficient(text: str) -> float:
    """K of the LPF of eq. 15, in [0, 1): K = 1 would never move."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return value


def nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def positive_int(text: str) -> int:
    value = nonneg_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def check_output_dir(path: str | os.PathLike[str], overwrite: bool, what: str = "output") -> Path:
    """Check that ``path`` can be written and holds nothing we would lose.

    An existing non-empty folder is refused without ``overwrite``; a path whose parent
    cannot be created or written is refused with one line.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"{what} {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise UserError(f"{what} {out} already exists and is not empty; pass --overwrite to replace it")
    parent = out.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create {what} {out}: {exc.strerror or exc}") from None
    if not os.access(parent, os.W_OK):
        raise UserError(f"cannot write {what} {out}: {parent} is not writable")
    return out


def add_device_arguments(p: argparse.ArgumentParser, master: bool, realtime_only: bool = False) -> None:
    """``--device`` (sim, sim-realtime, touch) and the Touch options (docs/hardware.md)."""
    choices = ["sim", "touch"] if realtime_only else ["sim", "sim-realtime", "touch"]
    p.add_argument("--device", choices=choices, default="sim",
                   help="sim: batch simulator (default); sim-realtime: the simulator paced by the "
                   "wall clock through the real-time runtime; touch: Touch devices")  # fmt: skip
    if master:
        p.add_argument("--master", metavar="NAME", help="Touch device name of the master (--device touch)")
    p.add_argument("--slave", metavar="NAME", help="Touch device name of the slave (--device touch)")
    p.add_argument("--libhd", metavar="PATH", default=None,
                   help="libHD.so to load (default: $BILATERAL_IL_LIBHD, else libHD.so by name)")  # fmt: skip


#: Exit codes of a real-time session that did not complete: Ctrl-C and SIGTERM as a shell has them.
_SIGNAL_EXIT = {"SIGINT": 130, "SIGTERM": 143}


def exit_code(ended_by: str) -> int:
    """0 when the session completed or the watchdog stopped it (recorded), 130/143 for signals."""
    return _SIGNAL_EXIT.get(ended_by, 0)


def open_viewer(args: argparse.Namespace):
    """The live viewer hook for ``--viewer`` (None without it); refused off the batch simulator."""
    if not getattr(args, "viewer", False):
        return None
    if args.device != "sim":
        raise UserError(f"--viewer shows the batch simulator: use --device sim, not {args.device}")
    from bilateral_il.render.viewer import LiveViewer

    return LiveViewer()
