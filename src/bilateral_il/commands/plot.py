"""``bilateral-il plot PATH --out DIR``: figures of a dataset, one set per paper height."""

from __future__ import annotations

import argparse

from bilateral_il.commands._common import check_output_dir
from bilateral_il.commands.info import episode_height_mm
from bilateral_il.datasets import load_dataset
from bilateral_il.errors import UserError
from bilateral_il.io import atomic_dir
from bilateral_il.plots import plot_joints, plot_pen_trace, plot_theta1_tau1
from bilateral_il.tasks import task_for_episodes


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``plot`` subcommand."""
    p = subparsers.add_parser(
        "plot",
        help="plot a dataset's joints and pen traces per paper height",
        description="Write PNGs: θ and τ of master and slave over time (one figure per "
        "paper height, all its trials), θ1/τ1, and the pen traces on the paper with A and B.",
    )
    p.add_argument("path", metavar="PATH", help="dataset folder")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG files")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier plot folder")
    p.add_argument(
        "--episodes",
        metavar="I,J,...",
        default=None,
        help="only these episode indices (default: all)",
    )
    p.set_defaults(func=run)


def _parse_episodes(text: str | None, n: int) -> list[int] | None:
    if text is None:
        return None
    try:
        chosen = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--episodes: expected comma-separated integers, got {text!r}") from None
    bad = [i for i in chosen if not 0 <= i < n]
    if bad or not chosen:
        raise UserError(f"--episodes: {bad or text!r} not in 0..{n - 1}")
    return chosen


def run(args: argparse.Namespace) -> int:
    """Write the figures and print their paths."""
    out = check_output_dir(args.out, args.overwrite, kind="plot", inputs={"PATH": args.path})
    ds = load_dataset(args.path)
    chosen = _parse_episodes(args.episodes, len(ds.episodes))
    episodes = [e for e in ds.episodes if chosen is None or e.index in chosen]
    groups: dict[str, list] = {}
    for e in episodes:
        h = episode_height_mm(e)
        groups.setdefault("unknown" if h is None else f"{h:g}", []).append(e)
    task = task_for_episodes(ds.episodes).geometry()  # the dataset's task (its points, its threshold)
    names = []
    with atomic_dir(out, marker="plot") as tmp:  # all the figures, or the old folder as it was
        for h, eps in sorted(groups.items(), key=lambda kv: (kv[0] == "unknown", _num(kv[0]))):
            records = [e.columns for e in eps]
            labels = [f"ep {e.index}" for e in eps]
            tag = f"h{h}mm"
            where = f"paper height {h} mm" if h != "unknown" else "paper height unknown"
            figures = ((f"joints_{tag}.png", plot_joints, f"θ and τ, {where}"),
                       (f"theta1_tau1_{tag}.png", plot_theta1_tau1, f"θ1 and τ1, {where}"))  # fmt: skip
            for name, plot, title in figures:
                plot(records, labels, tmp / name, title=title)
                names.append(name)
            plot_pen_trace(records, labels, tmp / f"pen_{tag}.png", task=task, title=f"pen traces, {where}")
            names.append(f"pen_{tag}.png")
    for name in names:
        print(out / name)
    return 0


def _num(h: str) -> float:
    try:
        return float(h)
    except ValueError:
        return 0.0
