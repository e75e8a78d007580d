"""Augmentations of the training inputs: jittered or lagged inputs, speed-changed demonstrations.

Used by :mod:`bilateral_il.training.trainer` (``input_jitter_ms``, ``input_lag_ms``,
``speed_factors``; docs/training.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from bilateral_il.training.sequences import EpisodeLike


@dataclass
class _SpedEpisode:
    index: int
    columns: dict[str, np.ndarray]
    meta: dict[str, Any]


def speed_changed(episode: EpisodeLike, factor: float, index: int) -> _SpedEpisode:
    """``episode`` replayed ``factor`` times as fast (S and M at 1 kHz, linear in time).

    Frame ``t`` of the result is the original at ``t · factor`` ms; angles and torques are
    interpolated, angular velocities interpolated and scaled by ``factor`` (a faster stroke
    through the same angles). The result is shorter for ``factor`` > 1.
    """
    out = {}
    for col in ("observation.state", "action"):
        x = np.asarray(episode.columns[col], dtype=np.float64)  # (T, 9)
        t_new = np.arange(0.0, len(x) - 1, factor)
        y = np.stack([np.interp(t_new, np.arange(len(x)), x[:, j]) for j in range(x.shape[1])], axis=1)
        y[:, 3:6] *= factor
        out[col] = y
    return _SpedEpisode(index, out, {**getattr(episode, "meta", {}), "speed_factor": factor})


def jitter_inputs(
    x: torch.Tensor, stride: int, jitter: int, generator: torch.Generator, lag: int = 0
) -> torch.Tensor:
    """Inputs shifted by a random ``δ ∈ [-jitter, jitter]`` 1 ms frames, per row and step
    (with ``lag``: ``δ ∈ [−max(jitter, lag), jitter]``, so inputs up to ``lag`` ms older).

    ``x`` is ``(E·stride, T, d)``: every episode's ``stride`` phases in phase order (as
    :func:`make_sequences` gives them), so phase ``p``, step ``k`` is frame ``k·stride + p``
    of its episode; the shifted input is that episode's frame ``k·stride + p + δ``
    (clamped to the episode).
    """
    b, t, d = x.shape
    e = b // stride
    full = x.reshape(e, stride, t, d).transpose(1, 2).reshape(e, t * stride, d)  # 1 kHz
    frame = torch.arange(t)[None, :] * stride + torch.arange(stride)[:, None]  # (stride, T)
    delta = torch.randint(-max(jitter, lag), jitter + 1, (e, stride, t), generator=generator)
    idx = (frame[None] + delta).clamp(0, t * stride - 1).reshape(e, stride * t)
    out = torch.gather(full, 1, idx.to(x.device)[..., None].expand(-1, -1, d))
    return out.reshape(b, t, d)
