"""The 20 ms training view of 1 kHz demonstrations (paper Sec. III-B, DESIGN.md §6).

Each episode of ``T`` frames at 1 kHz gives ``stride`` sequences at 20 ms, one per phase
offset ``p`` (frames ``p, p+stride, p+2·stride, …``): a 20× augmentation. All phases of an
episode are cut to the same length ``T // stride`` so that they batch without padding.
Train and validation are split by *episode*, never by phase, so no phase of a validation
episode is seen in training.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bilateral_il.signals import STATE_DIM, STEPS_PER_POLICY

S_COLUMN = "observation.state"  # slave S
M_COLUMN = "action"  # master M


class EpisodeLike(Protocol):
    """What the training code needs of an episode (``bilateral_il.datasets.Episode``)."""

    index: int
    columns: dict[str, np.ndarray]


@dataclass(frozen=True)
class Sequence20ms:
    """One phase of one episode at the policy period (20 ms).

    Attributes
    ----------
    episode_index : int
        ``Episode.index`` of the source episode.
    phase : int
        Offset in 1 ms frames of the first sample, ``0 <= phase < stride``.
    s : np.ndarray
        ``(T20, 9)`` slave state S, float64, physical units.
    m : np.ndarray
        ``(T20, 9)`` master state M, float64, physical units.
    """

    episode_index: int
    phase: int
    s: np.ndarray
    m: np.ndarray

    def __len__(self) -> int:
        return self.s.shape[0]


def make_sequences(episodes: Sequence[EpisodeLike], stride: int = STEPS_PER_POLICY) -> list[Sequence20ms]:
    """Downsample every episode by ``stride`` with all ``stride`` phase offsets.

    Parameters
    ----------
    episodes : sequence of episodes
        Objects with ``.index`` and ``.columns`` holding ``observation.state`` (S) and
        ``action`` (M), each ``(T, 9)`` at 1 kHz.
    stride : int
        Frames per model step (20 for 1 ms → 20 ms).

    Returns
    -------
    list of Sequence20ms
        ``stride`` sequences per episode, in episode order then phase order, each of
        length ``T // stride`` (phase ``p`` holds frames ``p + k·stride``).
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    out: list[Sequence20ms] = []
    for ep in episodes:
        missing = [c for c in (S_COLUMN, M_COLUMN) if c not in ep.columns]
        if missing:  # a dataset whose meta/info.json lacks the feature (UserError: one line)
            from bilateral_il.errors import UserError

            raise UserError(
                f"episode {ep.index} has no {' and '.join(missing)} (feature missing from "
                "meta/info.json); training needs the slave's and the master's states"
            )
        s_all = np.asarray(ep.columns[S_COLUMN], dtype=np.float64)  # (T, 9)
        m_all = np.asarray(ep.columns[M_COLUMN], dtype=np.float64)  # (T, 9)
        if s_all.ndim != 2 or s_all.shape[1] != STATE_DIM or s_all.shape != m_all.shape:
            raise ValueError(
                f"episode {ep.index}: {S_COLUMN} {s_all.shape} and {M_COLUMN} {m_all.shape} "
                f"must both be (T, {STATE_DIM})"
            )
        n = s_all.shape[0] // stride
        if n < 2:
            raise ValueError(f"episode {ep.index} has {s_all.shape[0]} frames; needs >= {2 * stride}")
        for p in range(stride):
            idx = p + stride * np.arange(n)  # frames p, p+stride, …
            out.append(Sequence20ms(int(ep.index), p, s_all[idx], m_all[idx]))
    return out


def split_episodes(
    episodes: Sequence[Any],
    *,
    seed: int,
    val_per_height: int = 1,
    val_fraction: float = 0.2,
) -> tuple[list[int], list[int]]:
    """Split episodes (not phases) into training and validation, reproducibly from ``seed``.

    If every episode's ``meta`` has ``paper_height_mm``, ``val_per_height`` episodes of each
    height go to validation (only for heights with more episodes than that, so every height
    stays in training). Otherwise (or if no height has a spare episode)
    ``round(val_fraction · n)`` episodes, at least 1 when ``n >= 2``. With a single
    episode, or ``val_per_height=0`` (every demonstration trains; for a training whose
    checkpoint a closed-loop race chooses), validation is empty and training selects on the
    training loss.

    Returns
    -------
    train_indices, val_indices : list of int
        ``Episode.index`` values, each sorted.
    """
    rng = np.random.default_rng(seed)
    indices = [int(ep.index) for ep in episodes]
    if val_per_height == 0:
        return sorted(indices), []
    heights = [getattr(ep, "meta", {}).get("paper_height_mm") for ep in episodes]
    val: list[int] = []
    if len(indices) >= 2 and all(h is not None for h in heights):
        for h in sorted({float(h) for h in heights}):
            group = [i for i, hh in zip(indices, heights, strict=True) if float(hh) == h]
            if len(group) > val_per_height:
                val += [int(i) for i in rng.choice(group, size=val_per_height, replace=False)]
    if not val and len(indices) >= 2:  # heights unknown, or no height has a spare episode
        k = min(len(indices) - 1, max(1, round(val_fraction * len(indices))))
        val = [int(i) for i in rng.choice(indices, size=k, replace=False)]
    train = sorted(i for i in indices if i not in set(val))
    return train, sorted(val)


def stack_sequences(
    sequences: Sequence[Sequence20ms],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack sequences into one batch, padding shorter ones at the end.

    Returns
    -------
    s, m : np.ndarray
        ``(B, T, 9)`` float64; a shorter sequence repeats its last frame.
    mask : np.ndarray
        ``(B, T)`` bool, True on real frames. Padding sits after the real frames, so it
        never influences a real prediction (the LSTM is causal); the loss ignores it.
    """
    if not sequences:
        raise ValueError("no sequences to stack")
    t_max = max(len(q) for q in sequences)
    b = len(sequences)
    s = np.empty((b, t_max, STATE_DIM))
    m = np.empty((b, t_max, STATE_DIM))
    mask = np.zeros((b, t_max), dtype=bool)
    for i, q in enumerate(sequences):
        n = len(q)
        s[i, :n], m[i, :n], mask[i, :n] = q.s, q.m, True
        s[i, n:], m[i, n:] = q.s[-1], q.m[-1]
    return s, m, mask
