"""The fuzz suite (issue 26): every parser a user's file or option reaches, fed generated input.

Each case must end in success or one :class:`~bilateral_il.errors.UserError` line (exit 2 at
the CLI): never another exception, never a change to the input. ``CASES`` counts the
generated cases; the total is printed at the end of the run. ``BILATERAL_IL_FUZZ_SCALE``
(default 1) multiplies every test's number of examples, for longer local runs.
"""

from __future__ import annotations

import collections
import contextlib
import os
import shutil
from pathlib import Path

from hypothesis import HealthCheck, settings

CASES: collections.Counter[str] = collections.Counter()
SCALE = float(os.environ.get("BILATERAL_IL_FUZZ_SCALE", "1"))

settings.register_profile(
    "fuzz", deadline=None, derandomize=True, database=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                           HealthCheck.data_too_large, HealthCheck.filter_too_much],
)  # fmt: skip


def examples(n: int) -> int:
    return max(1, int(n * SCALE))


def check_user_error(exc: Exception) -> None:
    text = str(exc)
    assert text and "\n" not in text, repr(text)


@contextlib.contextmanager
def one_line_or_success():
    """Success, or one UserError line; any other exception fails the case."""
    from bilateral_il.errors import UserError

    try:
        yield
    except UserError as exc:
        check_user_error(exc)


def load_and_use(root: Path) -> None:
    """What info, plot and train do first with a dataset: load, summarise, make sequences."""
    from bilateral_il.commands.info import summary_lines
    from bilateral_il.datasets import load_dataset
    from bilateral_il.training.sequences import make_sequences, split_episodes

    ds = load_dataset(root)
    summary_lines(ds)
    try:
        make_sequences(ds.episodes, 20)
    except ValueError:  # too short for a 20 ms sequence: a documented caller's check
        return
    split_episodes(ds.episodes, seed=0)


def snapshot(root: Path) -> dict[str, object]:
    """Every entry under ``root``, hidden ones too: a file's bytes, a link's target, "dir"."""
    out: dict[str, object] = {}
    for top, dirs, files in os.walk(root):
        for name in sorted(dirs + files):
            p = Path(top) / name
            rel = p.relative_to(root).as_posix()
            out[rel] = ("link", os.readlink(p)) if p.is_symlink() else "dir" if p.is_dir() else p.read_bytes()
    return out


def restore(root: Path, snap: dict[str, object]) -> None:
    """Put ``root`` back as :func:`snapshot` saw it."""
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    for rel, entry in sorted(snap.items()):
        p = root / rel
        if entry == "dir":
            p.mkdir(parents=True, exist_ok=True)
        elif isinstance(entry, tuple):
            p.symlink_to(entry[1])
        else:
            p.write_bytes(entry)
