"""The 50 Hz policy in its own thread, and the handoff between it and the 1 kHz step.

The control step never waits: it *posts* the measured S_res (one reference store and an
``Event.set``) and, every tick, *takes* a finished prediction if there is one (one
reference load). Each side owns the object it writes and never mutates it after
publishing, so the only shared state is two slots holding immutable tuples; under the
GIL a reference store is atomic, so no lock is held across a policy step. A request
overwritten before the worker picked it up is simply skipped (latest wins).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from bilateral_il.execution.kernel import call_policy


@dataclass(frozen=True)
class Prediction:
    """A finished policy step for request ``seq``."""

    seq: int
    s_hat: np.ndarray | None  # (B, 9) Ŝ[t+1], None for S2M
    m_hat: np.ndarray  # (B, 9) M̂[t+1]
    latency_s: float
    error: str = ""
    """Non-empty when the policy raised: ``"ValueError: ..."``."""


class PolicyWorker:
    """Runs ``policy.step`` on posted states in a daemon thread.

    Parameters
    ----------
    policy : object with ``kind``, ``reset(B)`` and ``step(s_res, m_prev)``
        (:class:`bilateral_il.policies.policy.Policy` or a test double).
    """

    def __init__(self, policy, fifo_priority: int = 40) -> None:
        self.policy = policy
        self.fifo_priority = fifo_priority
        """SCHED_FIFO priority asked for the policy thread (below the control loop's 50; 0:
        don't ask); granted only where the process may. :attr:`scheduling` says what it got."""
        self.scheduling = "SCHED_OTHER"
        self._request: tuple[int, np.ndarray, float] | None = None
        self._result: Prediction | None = None
        self._wake = threading.Event()
        self._stop = False
        self._taken = -1
        self.latencies_s: list[float] = []
        self._thread = threading.Thread(target=self._run, name="policy-50Hz", daemon=True)

    def start(self) -> None:
        self.policy.reset(1)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def post(self, seq: int, s_res: np.ndarray) -> None:
        """Ask for a prediction from ``s_res`` ``(1, 9)`` (never blocks)."""
        self._request = (seq, s_res.copy(), time.perf_counter())
        self._wake.set()

    def take(self) -> Prediction | None:
        """The newest prediction not taken yet, else None (never blocks)."""
        r = self._result
        if r is None or r.seq == self._taken:
            return None
        self._taken = r.seq
        return r

    def _run(self) -> None:
        from bilateral_il.runtime.clocks import request_fifo

        self.scheduling = request_fifo(self.fifo_priority) or self.scheduling
        torch = sys.modules.get("torch")  # one intra-op thread: the 1 kHz loop needs the other core
        if torch is not None:  # never import it here: that takes seconds while the session runs
            torch.set_num_threads(1)
        done = -1
        m_prev = None
        while not self._stop:
            self._wake.wait(0.1)
            self._wake.clear()
            req = self._request
            if req is None or req[0] == done:
                continue
            seq, s_res, t_post = req
            done = seq
            s_hat, m_hat, error = call_policy(self.policy, s_res, m_prev)
            if error:  # reported to the control step, which stops safely
                self._result = Prediction(seq, None, m_hat, 0.0, error)
                return
            m_prev = m_hat
            latency = time.perf_counter() - t_post
            self.latencies_s.append(latency)
            self._result = Prediction(seq, s_hat, m_hat, latency)
