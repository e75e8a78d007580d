"""``bilateral-il info PATH``: validate a dataset and print a short summary of it."""

from __future__ import annotations

import argparse
from collections import Counter
from numbers import Real

import numpy as np

from bilateral_il.datasets import Dataset, Episode, load_dataset
from bilateral_il.signals import COLUMNS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = subparsers.add_parser(
        "info",
        help="validate a dataset and summarise it",
        description="Validate a dataset (LeRobot v3 layout) and print episodes, heights, "
        "durations, channel ranges and the per-episode metrics stored with it.",
    )
    p.add_argument("path", metavar="PATH", help="dataset folder")
    p.set_defaults(func=run)


def episode_height_mm(ep: Episode) -> float | None:
    """Paper height of an episode: ``meta['paper_height_mm']``, else the recorded mean."""
    h = ep.meta.get("paper_height_mm")
    if isinstance(h, Real):
        return float(h)
    if "truth.paper_height_m" in ep.columns:
        return float(np.mean(ep.columns["truth.paper_height_m"]) * 1000.0)
    return None


def _fmt(v: object) -> str:
    if isinstance(v, bool) or not isinstance(v, Real):
        return str(v)
    return f"{float(v):.4g}"


def summary_lines(ds: Dataset) -> list[str]:
    """The lines ``info`` prints."""
    eps = ds.episodes
    lengths = [e.length for e in eps]
    frames = int(sum(lengths))
    lines = [
        f"dataset: {ds.root}  (LeRobot {ds.info['codebase_version']}, {ds.fps} fps)",
        f"episodes: {len(eps)}  frames: {frames}  duration: {frames / ds.fps:.2f} s total"
        + (f", {min(lengths) / ds.fps:.2f}-{max(lengths) / ds.fps:.2f} s per episode" if eps else ""),
    ]
    heights = Counter("?" if (h := episode_height_mm(e)) is None else f"{h:g}" for e in eps)
    lines.append(
        "paper heights [mm]: "
        + ", ".join(f"{h} ({n} ep)" for h, n in sorted(heights.items(), key=_height_key))
    )
    tasks = Counter(e.task for e in eps)
    lines.append("tasks: " + "; ".join(f"{t!r} ({n} ep)" for t, n in tasks.items()))
    cols = ds.columns
    width = sum(int(np.prod(COLUMNS[c].shape)) for c in cols)
    lines.append(f"channels: {len(cols)} columns, {width} values per frame")
    name_w = max((len(c) + 1 + max(len(n) for n in COLUMNS[c].names) for c in cols), default=0)
    lines.append(f"  {'channel':<{name_w}} {'min':>11} {'max':>11} {'mean':>11}")
    for c in cols:
        data = np.concatenate([e.columns[c] for e in eps]) if eps else np.zeros((0, 1))
        for k, n in enumerate(COLUMNS[c].names):
            v = data[:, k] if len(data) else np.array([np.nan])
            fin = v[np.isfinite(v)]
            lo, hi, mu = (fin.min(), fin.max(), fin.mean()) if fin.size else (np.nan,) * 3
            lo, hi, mu = lo + 0.0, hi + 0.0, mu + 0.0  # no "-0"
            lines.append(f"  {c + '.' + n:<{name_w}} {lo:>11.4g} {hi:>11.4g} {mu:>11.4g}")
    lines.append("per episode:")
    for e in eps:
        h = episode_height_mm(e)
        parts = [
            f"  #{e.index:<3d}",
            f"h={h:g} mm" if h is not None else "h=?",
            f"{e.duration_s:.2f} s",
        ]
        if "seed" in e.meta:
            parts.append(f"seed={e.meta['seed']}")
        metrics = e.meta.get("metrics")
        if isinstance(metrics, dict):
            parts += [f"{k}={_fmt(v)}" for k, v in metrics.items()]
        lines.append("  ".join(parts))
    return lines


def _height_key(item: tuple[str, int]) -> tuple[int, float]:
    try:
        return (0, float(item[0]))
    except ValueError:
        return (1, 0.0)


def run(args: argparse.Namespace) -> int:
    """Validate ``args.path`` and print its summary."""
    ds = load_dataset(args.path)
    print("\n".join(summary_lines(ds)))
    return 0
