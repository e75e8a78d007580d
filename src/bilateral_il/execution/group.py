"""Several policies in one batch of the runner: the candidates of a selection, scored together.

:class:`PolicyGroup` looks like one policy to :func:`~bilateral_il.execution.runner.run_autonomous`:
its batch is the members' batches one after the other (member 0's ``sizes[0]`` envs, then
member 1's, ...), and each step hands every member its own rows. So K candidates × n runs
are one simulated batch of K·n envs (one call of the compiled loop per policy step) instead
of K batches of n. The physics of an env does not depend on its neighbours in the batch, and
each member sees exactly the rows it would see alone, so every run is the same as when the
member runs alone (``tests/execution/test_policy_group.py`` checks the records bit for bit).

A member that raises gets NaN predictions for its rows only (the watchdog ends those envs,
"non-finite prediction"), so one broken candidate does not stop the others' runs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bilateral_il.errors import require
from bilateral_il.execution.kernel import call_policy, policy_period_steps


class PolicyGroup:
    """``policies`` stepped as one batch, member ``i`` on ``sizes[i]`` consecutive envs."""

    def __init__(self, policies: Sequence, sizes: Sequence[int]) -> None:
        require(
            len(policies) >= 1 and len(policies) == len(sizes), "a policy group needs one size per policy"
        )
        kinds = {p.kind for p in policies}
        require(len(kinds) == 1, f"a policy group needs one model kind, got {sorted(kinds)}")
        periods = {policy_period_steps(p) for p in policies}
        require(len(periods) == 1, f"a policy group needs one policy period, got {sorted(periods)} ms")
        self.policies = list(policies)
        self.sizes = [int(n) for n in sizes]
        self.kind = next(iter(kinds))
        self.period_steps = next(iter(periods))
        self._bounds = np.cumsum([0, *self.sizes])

    def subset(self, envs: Sequence[int]) -> PolicyGroup:
        """The group on the envs ``envs`` only (ascending indices of this batch), members kept in order.

        The runner runs the envs of each surface as a batch of their own
        (:func:`~bilateral_il.execution.runner.run_per_surface`); each member then steps its
        envs on that surface, and members without any are left out of that batch.
        """
        idx = np.asarray(list(envs), dtype=int)
        require(
            idx.size > 0 and bool(np.all(np.diff(idx) > 0)), "a group's subset needs ascending env indices"
        )
        require(
            0 <= idx[0] and idx[-1] < self._bounds[-1], f"env indices outside this group's {self._bounds[-1]}"
        )
        counts = np.diff(np.searchsorted(idx, self._bounds))
        keep = [(p, int(n)) for p, n in zip(self.policies, counts, strict=True) if n > 0]
        return PolicyGroup([p for p, _ in keep], [n for _, n in keep])

    def reset(self, batch_size: int) -> None:
        require(
            batch_size == self._bounds[-1], f"policy group of {self._bounds[-1]} envs reset to {batch_size}"
        )
        for p, n in zip(self.policies, self.sizes, strict=True):
            p.reset(n)

    def step(
        self, s_res: np.ndarray, m_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray | None, np.ndarray]:
        s_parts, m_parts = [], []
        for p, lo, hi in zip(self.policies, self._bounds[:-1], self._bounds[1:], strict=True):
            # a member that raises gets NaN: its rows end through the watchdog, the others go on
            s_hat, m_hat, _ = call_policy(p, s_res[lo:hi], None if m_prev is None else m_prev[lo:hi])
            s_parts.append(s_hat)
            m_parts.append(np.asarray(m_hat, dtype=np.float64))
        s_all = None if self.kind == "s2m" else np.concatenate(s_parts)
        return s_all, np.concatenate(m_parts)


__all__ = ["PolicyGroup"]
