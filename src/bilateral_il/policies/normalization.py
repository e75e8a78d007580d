"""Per-channel normalisation statistics from the training split (DESIGN.md §6).

``x_n = (x − mean) / std`` per channel of S and of M separately. ``std`` has a floor so a
channel that barely moves (e.g. a joint that stays still) is not blown up into noise.
The statistics are computed from the training sequences only
(:func:`bilateral_il.training.normalization.compute_norm_stats`) and stored in the
checkpoint (as model buffers and in ``config.json``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Default floor on a channel's standard deviation, in that channel's unit (rad, rad/s, N m).
STD_FLOOR = 1e-3


@dataclass(frozen=True)
class NormStats:
    """Means and standard deviations, each ``(9,)`` float64, of S (slave) and M (master)."""

    s_mean: np.ndarray
    s_std: np.ndarray
    m_mean: np.ndarray
    m_std: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-able lists, keyed ``s_mean, s_std, m_mean, m_std``."""
        return {k: [float(v) for v in getattr(self, k)] for k in ("s_mean", "s_std", "m_mean", "m_std")}

    @classmethod
    def from_dict(cls, d: dict[str, Sequence[float]]) -> NormStats:
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: np.asarray(d[k], dtype=np.float64) for k in ("s_mean", "s_std", "m_mean", "m_std")})
