"""Timing of a loop that keeps real time: tick periods, deadline misses, policy latency.

A tick's *lateness* is how long after its due time it started. On the clock-paced thread
the due times are the absolute schedule ``t0 + k·T``; in the HD servo loop the scheduler
owns the schedule (the device's clock), so a tick is due one period after the previous
one started. A *deadline miss* is a tick that starts more than ``miss_after_s`` (1 ms)
late (the issue's definition). Buffers are preallocated: recording costs two stores.
"""

from __future__ import annotations

import time

import numpy as np


class TickTimer:
    """Start times of up to ``capacity`` ticks (``time.perf_counter_ns``)."""

    def __init__(self, capacity: int, period_s: float = 0.001, absolute: bool = True,
                 miss_after_s: float = 0.001) -> None:  # fmt: skip
        self.period_ns = int(round(period_s * 1e9))
        self.absolute = absolute
        self.miss_after_ns = int(round(miss_after_s * 1e9))
        self.start_ns = np.zeros(capacity, dtype=np.int64)
        self.n = 0

    def mark(self) -> int:
        """Record the start of the next tick; returns its index."""
        k = self.n
        if k < len(self.start_ns):
            self.start_ns[k] = time.perf_counter_ns()
        self.n = k + 1
        return k

    def lateness_ns(self) -> np.ndarray:
        """``(n,)`` how late each tick started [ns] (0 for the first)."""
        t = self.start_ns[: min(self.n, len(self.start_ns))]
        if len(t) == 0:
            return t
        if self.absolute:
            due = t[0] + self.period_ns * np.arange(len(t), dtype=np.int64)
        else:
            due = np.concatenate([t[:1], t[:-1] + self.period_ns])
        return t - due

    def stats(self, policy_latency_s: list[float] | np.ndarray = ()) -> dict:
        """The ``"realtime"`` block of summary.json."""
        t = self.start_ns[: min(self.n, len(self.start_ns))]
        periods_us = np.diff(t) / 1e3
        lat_ms = np.asarray(policy_latency_s, dtype=float) * 1e3

        def pct(x: np.ndarray, q: float) -> float | None:
            return float(np.percentile(x, q)) if x.size else None

        return {
            "ticks": int(len(t)),
            "period_p50_us": pct(periods_us, 50),
            "period_p99_us": pct(periods_us, 99),
            "period_max_us": float(periods_us.max()) if periods_us.size else None,
            "deadline_misses": int(np.sum(self.lateness_ns() > self.miss_after_ns)),
            "policy_latency_p50_ms": pct(lat_ms, 50),
            "policy_latency_p99_ms": pct(lat_ms, 99),
        }

    def periods_us(self) -> np.ndarray:
        t = self.start_ns[: min(self.n, len(self.start_ns))]
        return np.diff(t) / 1e3
