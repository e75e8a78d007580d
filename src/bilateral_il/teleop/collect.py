"""Collecting demonstrations: batches of teleoperated trials committed to a dataset.

Episode ``i`` (in height-major order) uses seed ``seed * 10000 + i``, so a trial's
demonstration depends only on the collection seed and its index. Trials run as simulated
batches of ``batch_size``; each finished batch's episodes are committed to the dataset one by
one (atomically), so an interruption keeps every committed episode.
"""

from __future__ import annotations

from tqdm import tqdm

from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.errors import UserError
from bilateral_il.task import HeightSchedule, check_height_mm
from bilateral_il.teleop.episode import summarize
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

TASK_TEXT = "draw arcs through A and B"


def episode_seed(seed: int, index: int) -> int:
    return seed * 10_000 + index


def collect(
    out: str, heights_mm: list[float], trials_per_height: int, duration_s: float, seed: int,
    batch_size: int = 8, overwrite: bool = False, append: bool = False, quiet: bool = False,
) -> list[dict]:  # fmt: skip
    """Collect demonstrations into ``out``; returns each episode's summary."""
    for h in heights_mm:
        check_height_mm(h)
    start = 0
    if append:
        try:
            start = len(load_dataset(out).episodes)
        except UserError:
            start = 0
    jobs = [(h, k) for h in heights_mm for k in range(trials_per_height)]
    settings = TeleopSettings(duration_s=duration_s)
    summaries: list[dict] = []
    steps = int(round(duration_s * 1000))
    with DatasetWriter(out, overwrite=overwrite, append=append) as writer:
        for b0 in range(0, len(jobs), batch_size):
            batch = jobs[b0 : b0 + batch_size]
            seeds = [episode_seed(seed, start + b0 + i) for i in range(len(batch))]
            schedules = [HeightSchedule.constant(h) for h, _ in batch]
            desc = f"trials {b0 + 1}-{b0 + len(batch)}/{len(jobs)}"
            with tqdm(total=steps, unit="ms", desc=desc, disable=quiet, leave=False) as bar:
                records, metas = run_teleop(schedules, seeds, settings, progress=bar.update)
            for (h, k), record, meta in zip(batch, records, metas, strict=False):
                summary = summarize(record, settings.task)
                meta.update(trial=k, metrics=summary["metrics"], success=summary["success"],
                            reason=summary["reason"], all_goals_met=summary["all_goals_met"])  # fmt: skip
                writer.add_episode(record, meta, task=TASK_TEXT)
                summaries.append(meta)
                if not quiet:
                    m = summary["metrics"]
                    tqdm.write(
                        f"  {h:g} mm trial {k}: sync {m['sync_position_rms_rad'] or float('nan'):.4f} rad, "
                        f"force-sum {m['force_sum_ratio'] or float('nan'):.3f}, RFOB "
                        f"{m['rfob_rel_error'] or float('nan'):.3f}, contact "
                        f"{m['contact_fraction'] or 0:.2f}, A/B passes "
                        f"{summary['passes_a']}/{summary['passes_b']}"
                        f"{'' if summary['all_goals_met'] else '  (goal missed: ' + summary['reason'] + ')'}"
                    )
    return summaries
