"""``bilateral-il collect``: the paper's demonstrations (Sec. IV-A) as a LeRobot v3 dataset.

Defaults follow the paper: paper heights 70, 45 and 19 mm, 5 trials each, 13 s per trial
at 1 kHz. Episode ``i`` (in height-major order) uses seed ``seed * 10000 + i``, so a
trial's demonstration depends only on ``--seed`` and its index. Trials run as simulated
batches of ``--batch-size``; each finished batch's episodes are committed to the dataset
one by one (atomically), so an interruption keeps every committed episode.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from tqdm import tqdm

from bilateral_il.commands._common import nonneg_int, positive_float, positive_int
from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.errors import UserError
from bilateral_il.task import TRAIN_HEIGHTS_MM, HeightSchedule, check_height_mm
from bilateral_il.teleop.episode import summarize
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

TASK_TEXT = "draw arcs through A and B"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "collect",
        help="collect teleoperated demonstrations into a dataset",
        description=__doc__.splitlines()[0].split(": ", 1)[1],
    )
    p.add_argument("--out", required=True, help="dataset folder (LeRobot v3 layout)")
    p.add_argument("--heights-mm", type=float, nargs="+", default=list(TRAIN_HEIGHTS_MM))
    p.add_argument("--trials-per-height", type=positive_int, default=5)
    p.add_argument("--duration-s", type=positive_float, default=13.0)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--batch-size", type=positive_int, default=8,
                   help="trials simulated together (default 8)")  # fmt: skip
    p.add_argument("--operator-option", action="append", default=[], metavar="NAME=VALUE",
                   help="set an OperatorConfig field, e.g. modulation_frac=0.05 (JSON value; repeatable)")
    p.add_argument("--sim-option", action="append", default=[], metavar="NAME=VALUE",
                   help="set a SimConfig field, e.g. contact_solref=[0.1,1] (JSON value; repeatable)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    mode.add_argument("--append", action="store_true", help="add episodes to an existing dataset")
    p.set_defaults(func=run)


def parse_options(items: list[str], cls: type) -> dict:
    """``["name=json", ...]`` as keyword arguments of dataclass ``cls`` (lists become tuples)."""
    import dataclasses
    import json

    known = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in known:
            raise UserError(f"{cls.__name__} option {item!r}: write NAME=VALUE with NAME one of {sorted(known)}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[name] = tuple(value) if isinstance(value, list) else value
    return out


def episode_seed(seed: int, index: int) -> int:
    return seed * 10_000 + index


def collect(
    out: str, heights_mm: list[float], trials_per_height: int, duration_s: float, seed: int,
    batch_size: int = 8, overwrite: bool = False, append: bool = False, quiet: bool = False,
    settings: TeleopSettings | None = None,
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
    if settings is None:
        settings = TeleopSettings(duration_s=duration_s)
    else:
        settings = dataclasses.replace(settings, duration_s=duration_s)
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


def run(args: argparse.Namespace) -> int:
    from bilateral_il.operator.virtual_operator import OperatorConfig
    from bilateral_il.sim.world import SimConfig

    t0 = time.perf_counter()
    settings = TeleopSettings(
        duration_s=args.duration_s,
        operator=OperatorConfig(**parse_options(args.operator_option, OperatorConfig)),
        sim=SimConfig(**parse_options(args.sim_option, SimConfig)),
    )
    summaries = collect(
        args.out, args.heights_mm, args.trials_per_height, args.duration_s, args.seed,
        args.batch_size, args.overwrite, args.append, settings=settings,
    )  # fmt: skip
    ok = sum(s["all_goals_met"] for s in summaries)
    print(
        f"collected {len(summaries)} episodes into {args.out} in {time.perf_counter() - t0:.1f} s; "
        f"{ok}/{len(summaries)} meet every 4ch goal and pass A and B"
    )
    return 0
