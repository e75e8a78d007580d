"""Small statistics for success rates: the Wilson score interval."""

from __future__ import annotations

import math

__all__ = ["CELL_SUCCESS_RATE", "wilson_interval"]

#: A cell of ours is marked ✓ when at least this fraction of its runs succeeded (issue 8).
CELL_SUCCESS_RATE = 0.8


def wilson_interval(successes: int, runs: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial rate, 95 % by default.

    ``(p + z²/2n ± z √(p(1−p)/n + z²/4n²)) / (1 + z²/n)`` with ``p = k/n``. Unlike the normal
    approximation it stays inside [0, 1] and is not degenerate at 0/n or n/n (e.g. 10/10
    gives [0.72, 1.00]). ``runs == 0`` gives ``(0, 1)``.
    """
    if runs < 0 or successes < 0 or successes > runs:
        raise ValueError(f"need 0 <= successes <= runs, got {successes}/{runs}")
    if runs == 0:
        return 0.0, 1.0
    p = successes / runs
    z2 = z * z
    centre = (p + z2 / (2 * runs)) / (1 + z2 / runs)
    half = z * math.sqrt(p * (1 - p) / runs + z2 / (4 * runs * runs)) / (1 + z2 / runs)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == runs else min(1.0, centre + half)
    return lo, hi
