"""Parts of the real-time runtime: the timing record, the fast watchdog, the policy handoff."""

from __future__ import annotations

import time

import numpy as np

from bilateral_il.execution.watchdog import Watchdog, WatchdogConfig
from bilateral_il.runtime.handoff import PolicyWorker
from bilateral_il.runtime.steps import RealtimeWatchdog
from bilateral_il.runtime.timing import TickTimer


def _timer(starts_us, absolute):
    t = TickTimer(len(starts_us), 0.001, absolute=absolute)
    t.start_ns[:] = np.asarray(starts_us, dtype=np.int64) * 1000
    t.n = len(starts_us)
    return t


def test_deadline_misses_count_ticks_that_start_more_than_1_ms_late():
    starts = [0, 1000, 2000, 4500, 5000, 6000, 7000]  # tick 3 is 1.5 ms late, then it catches up
    st = _timer(starts, absolute=True).stats([0.001, 0.002, 0.003])
    assert st["ticks"] == 7 and st["deadline_misses"] == 1
    assert st["period_max_us"] == 2500 and st["period_p50_us"] == 1000
    assert np.isclose(st["policy_latency_p50_ms"], 2.0)
    # the servo loop's schedule is the device's: due one period after the previous tick
    assert _timer([0, 1000, 3100, 4100], absolute=False).stats()["deadline_misses"] == 1
    assert _timer([0, 1000, 3100, 4100], absolute=True).stats()["deadline_misses"] == 2  # still late at 4100
    assert _timer([0, 1000, 2000], absolute=True).stats()["policy_latency_p99_ms"] is None


def test_the_fast_watchdog_decides_exactly_as_the_watchdog():
    rng = np.random.default_rng(3)
    cfg = WatchdogConfig(saturation_duration_s=0.005)
    for trial in range(20):
        a, b = Watchdog(cfg, 1), RealtimeWatchdog(cfg, 1)
        for k in range(60):
            theta = rng.normal(0, 0.5, (1, 3))
            omega = rng.normal(0, 1, (1, 3))
            tau = rng.choice([0.1, 0.499, 0.5], size=(1, 3)) * rng.choice([-1, 1], size=(1, 3))
            cmd = rng.normal(size=(1, 9))
            if rng.random() < 0.02:
                cmd[0, 3] = np.nan
            if rng.random() < 0.02:
                theta[0, 1] = 2.0
            ra = a.check(theta, omega, tau, np.full(3, 0.5), cmd, None)
            rb = b.check(theta, omega, tau, np.full(3, 0.5), cmd, None)
            assert list(ra) == list(rb), (trial, k)
            assert np.array_equal(a._sat_count, b._sat_count) and a.stop_step[0] == b.stop_step[0]


class _Echo:
    kind = "s2sm"

    def __init__(self, sleep_s=0.0):
        self.sleep_s = sleep_s

    def reset(self, batch_size):
        pass

    def step(self, s_res, m_prev=None):
        time.sleep(self.sleep_s)
        if not np.isfinite(s_res).all():
            raise ValueError("nan in")
        return s_res + 1, s_res + 2


def _wait_take(w, timeout_s=2.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        r = w.take()
        if r is not None:
            return r
        time.sleep(0.001)
    return None


def test_the_worker_answers_each_request_once_and_reports_a_failure():
    w = PolicyWorker(_Echo())
    w.start()
    try:
        assert w.take() is None
        w.post(0, np.zeros((1, 9)))
        r = _wait_take(w)
        assert r.seq == 0 and r.error == "" and np.all(r.m_hat == 2) and r.latency_s > 0
        assert w.take() is None  # taken once
        w.post(20, np.full((1, 9), np.nan))
        r = _wait_take(w)
        assert r.seq == 20 and r.error == "ValueError: nan in"
    finally:
        w.stop()


def test_a_busy_worker_skips_to_the_latest_request():
    w = PolicyWorker(_Echo(sleep_s=0.05))
    w.start()
    try:
        for seq in range(3):
            w.post(seq, np.full((1, 9), float(seq)))
        time.sleep(0.2)
        seen = []
        while (r := w.take()) is not None or not seen:
            if r is not None:
                seen.append(r.seq)
        assert seen[-1] == 2 and len(w.latencies_s) <= 2
    finally:
        w.stop()
