"""The timing figure of a real-time run: histograms of tick period and policy latency."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from bilateral_il.io import atomic_path


def plot_timing(periods_us: np.ndarray, latencies_ms: np.ndarray, realtime: dict,
                path: str | os.PathLike[str], title: str = "") -> Path:  # fmt: skip
    """Write a PNG: tick periods [µs] (log counts) and policy latencies [ms]."""
    fig = Figure(figsize=(9, 3.6))
    ax1, ax2 = fig.subplots(1, 2)
    p = np.asarray(periods_us, dtype=float)
    if p.size:
        ax1.hist(np.clip(p, 0, 5000), bins=100, color="tab:blue")
        ax1.set_yscale("log")
    ax1.axvline(1000, color="k", linestyle=":", linewidth=1)
    ax1.set_xlabel("tick period [µs] (clipped at 5 ms)")
    ax1.set_ylabel("ticks")
    ax1.set_title(
        f"p50 {realtime.get('period_p50_us') or float('nan'):.0f} µs, p99 "
        f"{realtime.get('period_p99_us') or float('nan'):.0f} µs, misses {realtime.get('deadline_misses')}",
        fontsize=9,
    )
    lat = np.asarray(latencies_ms, dtype=float)
    if lat.size:
        ax2.hist(lat, bins=50, color="tab:orange")
    ax2.set_xlabel("policy latency [ms]")
    ax2.set_ylabel("policy steps")
    ax2.set_title(f"p99 {realtime.get('policy_latency_p99_ms') or float('nan'):.2f} ms", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return Path(path)
