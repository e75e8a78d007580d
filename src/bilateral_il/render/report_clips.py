"""The report's clips: one run per Table II row at 45 mm and one per sudden-change row.

A stage of ``reproduce`` (:mod:`bilateral_il.experiments.reproduce`) like the others: each
clip is keyed by a content hash of the run's ``record.npz`` and ``summary.json``, the clip
settings and :data:`CLIP_VERSION`, kept in ``OUT/report/clips/clips.json``, and rendered
again only when its key changed. The clips show the runs whose records ``reproduce`` keeps
(training seed 0, the first run seed of the cell), over a window (:func:`clip_window`) so
that the report stays light and ``make demo`` fast: the first :data:`TABLE_CLIP_S` seconds
at 45 mm (touchdown and the first strokes), and from 1.5 s before a sudden change of height
to :data:`SUDDEN_AFTER_S` after it (5 s each).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from bilateral_il.io import write_json_atomic
from bilateral_il.task import HeightSchedule

#: Bumped when the rendering changes, so the report's clips are rendered again.
CLIP_VERSION = 2
TABLE_CLIP_S = 5.0
SUDDEN_BEFORE_S = 1.5
SUDDEN_AFTER_S = 3.5
CLIPS_DIR = "clips"


@dataclass(frozen=True)
class ClipRow:
    """One clip of the report (paths relative to the report folder)."""

    model: str
    n: int | None
    command: str
    schedule: str
    """The run's paper height schedule, "45" or e.g. "45,31@6"."""
    protocol: str
    """"test" (a Table II row at 45 mm) or "sudden"."""
    path: str
    start_s: float
    end_s: float
    run: str
    """The run's folder, relative to the reproduction's output."""


@dataclass(frozen=True)
class ClipRequest:
    model: str
    n: int | None
    command: str
    schedule: str
    protocol: str
    run_dir: Path
    name: str


def clip_window(schedule: str, duration_s: float) -> tuple[float, float]:
    """(start, end) of a report clip of a run with this height schedule, in seconds."""
    sched = HeightSchedule.parse(schedule)
    if len(sched.times_s) > 1:
        t = sched.times_s[1]
        return max(0.0, t - SUDDEN_BEFORE_S), min(duration_s, t + SUDDEN_AFTER_S)
    return 0.0, min(duration_s, TABLE_CLIP_S)


def _file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def _key(req: ClipRequest, settings: dict) -> str:
    text = json.dumps(
        {
            "record": _file_hash(req.run_dir / "record.npz"),
            "summary": _file_hash(req.run_dir / "summary.json"),
            "settings": settings,
            "version": CLIP_VERSION,
        },  # fmt: skip
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _render_job(job: dict) -> list[dict]:
    """Render a list of clips with one GL context; runs in a worker process."""
    from bilateral_il.render.clip import ClipRenderer, ClipSettings, render_clip
    from bilateral_il.render.source import load_run_folder

    base = ClipSettings(**job["settings"])
    out = []
    with ClipRenderer(base.width, base.height, base.shadows, base.antialias) as renderer:
        for c in job["clips"]:
            s = replace(base, start_s=c["start_s"], end_s=c["end_s"])
            stats = render_clip(load_run_folder(c["run_dir"]), c["file"], s, renderer)
            out.append({"name": c["name"], "wall_s": stats.wall_s, "frames": stats.frames})
    return out


def render_report_clips(
    out: Path, report_dir: Path, requests: list[ClipRequest], duration_s: float, size: tuple[int, int],
    workers: int, map_fn,
) -> tuple[list[ClipRow], bool, float]:  # fmt: skip
    """Render (or reuse) the requested clips into ``report_dir/clips``.

    ``map_fn(fn, jobs, workers, desc)`` runs jobs in worker processes (reproduce's pool).
    Returns the clips, whether all were reused, and the seconds spent rendering.
    """
    from bilateral_il.render.clip import ClipSettings

    t0 = time.perf_counter()
    clip_dir = report_dir / CLIPS_DIR
    clip_dir.mkdir(parents=True, exist_ok=True)
    index_path = clip_dir / "clips.json"
    try:
        index = json.loads(index_path.read_text())
    except (OSError, ValueError):
        index = {}
    settings = ClipSettings(width=size[0], height=size[1])
    rows, todo = [], []
    for req in requests:
        if not (req.run_dir / "record.npz").is_file():
            continue
        start, end = clip_window(req.schedule, duration_s)
        s = asdict(replace(settings, start_s=start, end_s=end))
        key = _key(req, s)
        file = clip_dir / f"{req.name}.mp4"
        if index.get(req.name) != key or not file.is_file():
            todo.append({"name": req.name, "run_dir": str(req.run_dir), "file": str(file), "start_s": start,
                         "end_s": end, "key": key})  # fmt: skip
        inside = req.run_dir.is_relative_to(out)
        rel_run = req.run_dir.relative_to(out).as_posix() if inside else str(req.run_dir)
        rows.append(ClipRow(req.model, req.n, req.command, req.schedule, req.protocol,
                            f"{CLIPS_DIR}/{req.name}.mp4", start, end, rel_run))  # fmt: skip
    if todo:
        k = max(1, min(workers, len(todo)))
        jobs = [{"settings": asdict(settings), "clips": todo[i::k]} for i in range(k)]
        map_fn(_render_job, jobs, k, "clips")
        for c in todo:
            index[c["name"]] = c["key"]
        write_json_atomic(index_path, index)
    return rows, not todo, time.perf_counter() - t0
