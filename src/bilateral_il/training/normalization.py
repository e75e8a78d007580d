"""Normalisation statistics from the training split (DESIGN.md §6); :class:`NormStats` is in policies."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bilateral_il.policies.normalization import STD_FLOOR, NormStats
from bilateral_il.training.sequences import Sequence20ms


def compute_norm_stats(sequences: Sequence[Sequence20ms], std_floor: float = STD_FLOOR) -> NormStats:
    """Mean and population std (ddof = 0) over every frame of ``sequences``, per channel.

    Parameters
    ----------
    sequences : sequence of Sequence20ms
        The *training* sequences only.
    std_floor : float
        ``std = max(std, std_floor)`` per channel.
    """
    if not sequences:
        raise ValueError("no training sequences to compute normalisation statistics from")
    s = np.concatenate([q.s for q in sequences])  # (N_frames, 9)
    m = np.concatenate([q.m for q in sequences])  # (N_frames, 9)
    return NormStats(
        s_mean=s.mean(axis=0),
        s_std=np.maximum(s.std(axis=0), std_floor),
        m_mean=m.mean(axis=0),
        m_std=np.maximum(m.std(axis=0), std_floor),
    )
