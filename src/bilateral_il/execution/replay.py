"""A replay policy: plays back a demonstration's S and M at 20 ms (motion copying).

It ignores what it measures, so it shows what the autonomous loop does with a perfect
open-loop prediction of the demonstration; the tests use it to check the runner, and it
is a baseline for the learned models (``kind`` is ``"s2sm"`` so both commands apply).
"""

from __future__ import annotations

import numpy as np

from bilateral_il.signals import STEPS_PER_POLICY


class ReplayPolicy:
    """Predicts ``Ŝ[t+1], M̂[t+1]`` as the recorded demonstration's next sample, one policy
    period (``period_steps`` ms, default 20) later."""

    kind = "s2sm"

    def __init__(self, slave: np.ndarray, master: np.ndarray, offset: int = 0,
                 period_steps: int = STEPS_PER_POLICY) -> None:  # fmt: skip
        self.period_steps = int(period_steps)
        self.slave = np.asarray(slave, dtype=float)[offset :: self.period_steps]  # (T', 9)
        self.master = np.asarray(master, dtype=float)[offset :: self.period_steps]
        self._k = 0
        self._b = 1

    def reset(self, batch_size: int) -> None:
        self._k = 0
        self._b = batch_size

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None):
        i = min(self._k + 1, len(self.master) - 1)
        self._k += 1
        tile = lambda x: np.repeat(x[i][None], self._b, axis=0)  # noqa: E731
        return tile(self.slave), tile(self.master)
