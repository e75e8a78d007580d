"""Collecting demonstrations: batches of teleoperated trials committed to a dataset.

Episode ``i`` (in height-major order) uses seed ``seed * 10000 + i``, so a trial's
demonstration depends only on the collection seed and its index (and, on the compiled loop,
not on the batch it ran in). Trials run as simulated batches of ``batch_size`` (default
:func:`default_batch_size`); while one batch is simulated (in a background thread: the
compiled loop releases the GIL), the previous batch's episodes are summarised and committed
to the dataset one by one (atomically), so the writer keeps up and an interruption keeps
every committed episode.

:func:`collect_touch` does the same on two Touch devices, one prompted trial at a time.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from tqdm import tqdm

from bilateral_il import progress
from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.errors import UserError
from bilateral_il.runtime.session import SessionSettings
from bilateral_il.task import HeightSchedule, check_height_mm
from bilateral_il.tasks import Task, get_task
from bilateral_il.teleop.loop import TeleopSettings, run_teleop, run_teleop_realtime

#: The arcs' task string (:attr:`bilateral_il.tasks.arcs.ArcsTask.description`).
TASK_TEXT = "draw arcs through A and B"


def parse_options(items: list[str], cls: type) -> dict:
    """``["name=json", ...]`` as keyword arguments of dataclass ``cls`` (lists become tuples).

    Each value must have the field's type (``float``: a finite number, ``tuple[float, float]``:
    a list of two numbers, ``str | None``: text or null, ...); anything else is one line
    (UserError) naming the option, the type it needs and the value given.
    """
    import json

    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise UserError(
                f"{cls.__name__} option {item!r}: write NAME=VALUE with NAME one of {sorted(fields)}"
            )
        try:
            value = json.loads(text)
        except (json.JSONDecodeError, RecursionError):
            value = text
        annotation = fields[name].type if isinstance(fields[name].type, str) else str(fields[name].type)
        out[name] = typed_value(value, annotation, f"{cls.__name__} option {name}")
    return out


def typed_value(value, annotation: str, what: str):
    """``value`` (parsed JSON) as the type ``annotation`` names, or UserError in one line."""
    import math
    import re

    for alt in (a.strip() for a in annotation.split("|")):
        if alt == "None" and value is None:
            return None
        is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if alt == "float" and is_number and math.isfinite(value):
            return float(value)
        if alt == "int" and is_number and float(value).is_integer() and abs(value) < 2**62:
            return int(value)
        if alt == "str" and isinstance(value, str):
            return value
        if alt == "bool" and isinstance(value, bool):
            return value
        m = re.fullmatch(r"tuple\[(.*)\]", alt)
        if m and isinstance(value, list):
            parts = [p.strip() for p in m.group(1).split(",")]
            if len(parts) == len(value):
                try:
                    return tuple(typed_value(v, p, what) for v, p in zip(value, parts, strict=True))
                except UserError:
                    pass
    shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
    raise UserError(f"{what}: expected {annotation}, got {shown}")


def build_config(cls: type, items: list[str]):
    """``cls(**parse_options(items, cls))``; a value its checks refuse is one line (UserError)."""
    kwargs = parse_options(items, cls)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, OverflowError) as exc:
        raise UserError(f"{cls.__name__} options {' '.join(items)}: {exc}") from None


def episode_seed(seed: int, index: int) -> int:
    return seed * 10_000 + index


def default_batch_size(settings: TeleopSettings, schedules: list[HeightSchedule] | None = None) -> int:
    """Trials per simulated batch: 2 per CPU on the compiled loop, else 8.

    The compiled loop runs each trial alone on a thread, so a batch only needs enough
    trials to keep every CPU busy (2 per CPU balance uneven trials) while memory stays small
    (about 6 MB per 13 s trial, two batches in flight). The Python loop steps one MuJoCo
    model for the whole batch; 8 amortises its per-step overhead (docs/performance.md).
    """
    from bilateral_il.sim import fastloop

    if fastloop.unsupported_reason(settings, schedules or [HeightSchedule.constant(45.0)]) is None:
        return 2 * max(1, len(os.sched_getaffinity(0)))
    return 8


def collect(
    out: str, heights_mm: list[float], trials_per_height: int, duration_s: float, seed: int,
    batch_size: int | None = None, overwrite: bool = False, append: bool = False, quiet: bool = False,
    settings: TeleopSettings | None = None, realtime: bool = False, task: Task | None = None,
    surfaces: list[str | None] | None = None,
) -> list[dict]:  # fmt: skip
    """Collect demonstrations into ``out``; returns each episode's summary.

    ``task`` (a :class:`~bilateral_il.tasks.Task`, default the arcs) names the episodes'
    task in the dataset and summarises them; ``settings`` (operator, sim, controller
    options; its duration is replaced by ``duration_s``) defaults to the task's
    :meth:`~bilateral_il.teleop.loop.TeleopSettings.for_task`; ``surfaces`` (default: the
    task's training surfaces; None in it = the paper on the desk) multiply the heights, in
    height-major order; ``batch_size`` defaults to
    :func:`default_batch_size`. ``realtime``: sim-realtime, one trial after another with
    the 1 kHz tick in C paced by the wall clock (runtime/servo.py); the same episodes.
    """
    for h in heights_mm:
        check_height_mm(h)
    start = 0
    if append:
        try:
            start = len(load_dataset(out).episodes)
        except UserError:
            start = 0
    task = task or get_task()
    surfaces = list(task.surfaces("train") if surfaces is None else surfaces)
    jobs = [(h, sf, k) for h in heights_mm for sf in surfaces for k in range(trials_per_height)]
    settings = dataclasses.replace(settings or TeleopSettings.for_task(task), duration_s=duration_s)
    summaries: list[dict] = []
    steps = int(round(duration_s * 1000))
    if realtime:
        batch_size = 1
    elif batch_size is None:
        batch_size = default_batch_size(settings, [HeightSchedule.constant(h) for h in heights_mm])
    starts = list(range(0, len(jobs), batch_size))

    def simulate(b0: int) -> tuple[list[dict], list[dict]]:
        batch = jobs[b0 : b0 + batch_size]
        seeds = [episode_seed(seed, start + b0 + i) for i in range(len(batch))]
        schedules = [HeightSchedule.constant(h, sf) for h, sf, _ in batch]
        desc = f"trials {b0 + 1}-{b0 + len(batch)}/{len(jobs)}"
        if realtime:
            return run_teleop_realtime(schedules, seeds, settings)
        with progress.bar(total=steps, unit="ms", desc=desc, disable=quiet, leave=False) as bar:
            return run_teleop(schedules, seeds, settings, progress=bar.update)

    def write(writer: DatasetWriter, b0: int, records: list[dict], metas: list[dict]) -> None:
        by_seed = {
            episode_seed(seed, start + b0 + i): job for i, job in enumerate(jobs[b0 : b0 + batch_size])
        }
        for record, meta in zip(records, metas, strict=True):
            h, sf, k = by_seed[meta["seed"]]
            summary = task.summarize(record)
            meta.update(trial=k, metrics=summary["metrics"], success=summary["success"],
                        reason=summary["reason"], all_goals_met=summary["all_goals_met"])  # fmt: skip
            writer.add_episode(record, meta, task=task.description)
            summaries.append(meta)
            if not quiet:
                m = summary["metrics"]
                tqdm.write(
                    f"  {h:g} mm{' ' + sf if sf else ''} trial {k}: "
                    f"sync {m['sync_position_rms_rad'] or float('nan'):.4f} rad, "
                    f"force-sum {m['force_sum_ratio'] or float('nan'):.3f}, RFOB "
                    f"{m['rfob_rel_error'] or float('nan'):.3f}, contact "
                    f"{m['contact_fraction'] or 0:.2f}, {task.progress_text(summary)}"
                    f"{'' if summary['all_goals_met'] else '  (goal missed: ' + summary['reason'] + ')'}"
                )

    with DatasetWriter(out, overwrite=overwrite, append=append, task_name=task.name) as writer:
        if realtime:  # in this thread, one after another: a signal ends the running trial at once
            for b0 in starts:
                write(writer, b0, *simulate(b0))
            return summaries
        with ThreadPoolExecutor(1) as sim:
            pending = sim.submit(simulate, starts[0]) if starts else None
            for n, b0 in enumerate(starts):
                records, metas = pending.result()
                # the next batch simulates while this one is summarised and written
                pending = sim.submit(simulate, starts[n + 1]) if n + 1 < len(starts) else None
                write(writer, b0, records, metas)
                del records, metas
            if pending is not None:
                pending.cancel()
    return summaries


def collect_touch(
    out: str, master: str, slave: str, heights_mm: list[float], trials_per_height: int, duration_s: float,
    libhd: str | None = None, overwrite: bool = False, append: bool = False,
    prompt: Callable[[str], str] | None = None, session: SessionSettings | None = None, tick: str = "auto",
    task: Task | None = None,
) -> list[dict]:  # fmt: skip
    """Demonstrations on two Touch devices: one prompted real-time 4ch episode per trial
    (``tick``: where the 1 kHz tick runs, as in :func:`~bilateral_il.runtime.api.realtime_teleop`).

    Before each trial the operator is asked to set the paper at the height and hold both
    devices still; Enter starts it, ``q`` ends the collection (every committed episode is
    kept). Each episode is committed atomically as soon as it ends; an episode that did
    not complete (watchdog, Ctrl-C) is not committed, and Ctrl-C or SIGTERM then ends the
    collection (KeyboardInterrupt with the signal's name: exit 130 or 143). Records hold no
    ``truth.*``.
    """
    from bilateral_il.runtime.api import hardware_teleop_summary, realtime_teleop

    for h in heights_mm:
        check_height_mm(h)
    prompt = prompt or input  # looked up at call time
    task = task or get_task()
    settings = TeleopSettings(duration_s=duration_s)
    jobs = [(h, k) for h in heights_mm for k in range(trials_per_height)]
    summaries: list[dict] = []
    with DatasetWriter(out, overwrite=overwrite, append=append, task_name=task.name) as writer:
        for i, (h, k) in enumerate(jobs):
            answer = prompt(f"trial {i + 1}/{len(jobs)}: paper at {h:g} mm, hold both devices still, "
                            "then press Enter (q to stop) ")  # fmt: skip
            if answer.strip().lower() == "q":
                break
            result, meta = realtime_teleop("touch", settings, HeightSchedule.constant(h), 0, master, slave,
                                           libhd, session, tick=tick)  # fmt: skip
            summary = hardware_teleop_summary(result.record)
            if result.ended_by != "completed":
                print(f"  trial {i + 1}: {result.ended_by} ({result.stop_reason}); not committed")
                if result.ended_by in ("SIGINT", "SIGTERM"):  # the committed episodes stay; exit 130/143
                    raise KeyboardInterrupt(result.ended_by)
                continue
            meta.update(paper_height_mm=h, height_schedule=f"{h:g}", trial=k, metrics=summary["metrics"],
                        realtime=result.realtime)  # fmt: skip
            writer.add_episode(result.record, meta, task=task.description)
            summaries.append(meta)
            m = summary["metrics"]
            print(f"  {h:g} mm trial {k}: sync {m['sync_position_rms_rad']:.4f} rad, force-sum "
                  f"{m['force_sum_rms_nm']:.4f} N m, {result.realtime['deadline_misses']} "
                  "deadline misses")  # fmt: skip
    return summaries
