"""Helpers of the scaling tests: a micro preset's source, its tables, killing a subprocess's session."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

#: A reproduction small enough to run several times in a test: S2M and S2SM N = 2, one
#: test height, one dev height, one sudden change. Source text, so that a subprocess
#: builds exactly the same preset.
MICRO_SRC = (
    "Preset('micro', train_heights_mm=(45.0, 19.0), trials_per_height=1, demo_duration_s=2.0, "
    "test_heights_mm=(45.0,), test_seeds=1, dev_heights_mm=(38.0,), dev_seeds=1, train_seeds=1, "
    "run_duration_s=1.5, epochs={1: 2, 2: 2}, hidden_size=8, configs=(('s2m', 1), ('s2sm', 2)), "
    "sudden_schedules=('45,19@0.8',), sudden_seeds=1)"
)


def session_pids(sid: int) -> list[int]:
    """Live (not zombie) processes of session ``sid``: the ones a subprocess started."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z" and int(fields[3]) == sid:
            pids.append(int(d.name))
    return pids


def kill_session(sid: int, timeout_s: float = 10.0) -> None:
    """SIGKILL the session a subprocess (``start_new_session=True``) made, and wait until it is gone."""
    deadline = time.monotonic() + timeout_s
    while (pids := session_pids(sid)) and time.monotonic() < deadline:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)
    assert not session_pids(sid), "processes of the killed run are left behind"


def wait_for(predicate, timeout_s: float, proc) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert proc.poll() is None, "the run ended before it could be killed"
        assert time.monotonic() < deadline, "timed out waiting for the run"
        time.sleep(0.2)


def tables(out: Path) -> dict:
    """The report's tables, without what may differ between runs: times, paths, settings."""
    res = json.loads((out / "report" / "results.json").read_text())
    res.pop("settings")
    res.pop("figure_paths")
    for row in res["train_rows"]:
        row.pop("wall_time_s")
    return res
