"""A killed or interrupted ``bilateral-il collect`` leaves a valid dataset of its finished episodes."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from bilateral_il.cli import main
from bilateral_il.datasets import load_dataset
from bilateral_il.errors import UserError

#: Trials per height of the collect that is interrupted: enough that a kill after the second
#: episode comes well before the last one, now that an episode commits in tens of ms.
TRIALS = 50


def _start(out) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(out), "--heights-mm", "45",
         "19", "--trials-per-height", str(TRIALS), "--duration-s", "1", "--batch-size", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
    )  # fmt: skip


def _default_sigint() -> None:
    # A shell's background job starts with SIGINT ignored, and Python then never turns it
    # into KeyboardInterrupt: give the child the default, as a terminal's Ctrl-C would find.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_episodes(out, proc, n: int, timeout_s: float = 120.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s and proc.poll() is None:
        try:
            got = len(load_dataset(out).episodes)
            if got >= n:
                return got
        except UserError:
            pass
        time.sleep(0.05)
    raise AssertionError("collect finished or timed out before the episodes appeared")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_collect_keeps_its_committed_episodes(tmp_path, sig):
    out = tmp_path / "data"
    proc = _start(out)
    _wait_for_episodes(out, proc, 2)
    proc.send_signal(sig)
    proc.wait(timeout=60)
    ds = load_dataset(out)  # valid: validation raises on any damage
    assert 2 <= len(ds.episodes) < 2 * TRIALS  # interrupted before the last episode
    assert all(e.length == 1000 for e in ds.episodes)
    if sig == signal.SIGINT:
        assert proc.returncode == 130  # Ctrl-C: one line, finished work kept
    # --append after the crash adds to what is there
    n = len(ds.episodes)
    assert main(["collect", "--out", str(out), "--append", "--heights-mm", "45",
                 "--trials-per-height", "1", "--duration-s", "1"]) == 0  # fmt: skip
    assert len(load_dataset(out).episodes) == n + 1


def test_collect_refuses_to_overwrite_without_the_flag(tmp_path, capsys):
    out = tmp_path / "data"
    assert main(["collect", "--out", str(out), "--heights-mm", "45", "--trials-per-height", "1",
                 "--duration-s", "0.5"]) == 0  # fmt: skip
    capsys.readouterr()
    code = main(["collect", "--out", str(out), "--heights-mm", "45", "--trials-per-height", "1",
                 "--duration-s", "0.5"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--overwrite" in err[0]
    assert len(load_dataset(out).episodes) == 1


def test_collect_rejects_bad_heights(capsys, tmp_path):
    assert main(["collect", "--out", str(tmp_path / "d"), "--heights-mm", "5"]) == 2
    assert "must be a number >= 10 and <= 80" in capsys.readouterr().err


def test_ctrl_c_ends_a_sim_realtime_collect_at_once_and_keeps_the_committed_trials(tmp_path):
    """On sim-realtime the trials run in the main thread: Ctrl-C stops the running trial's C
    ticks at once (not at the trial's end), drops that trial and exits 130."""
    out = tmp_path / "data"
    proc = subprocess.Popen(
        [sys.executable, "-m", "bilateral_il.cli", "collect", "--device", "sim-realtime", "--out", str(out),
         "--heights-mm", "45", "--trials-per-height", "3", "--duration-s", "3"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
    )  # fmt: skip
    _wait_for_episodes(out, proc, 1)
    time.sleep(0.3)  # inside the second 3 s trial
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    took = time.monotonic() - t0
    assert took < 2.5  # not the 2.7 s left of the trial (and the exit: ~0.8 s here)
    assert proc.returncode == 130
    ds = load_dataset(out)
    assert len(ds.episodes) == 1 and ds.episodes[0].length == 3000
