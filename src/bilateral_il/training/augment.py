"""Augmentations of the training inputs: jittered or lagged inputs, speed-changed demonstrations.

Used by :mod:`bilateral_il.training.trainer` (``input_jitter_ms``, ``input_lag_ms``,
``speed_factors``; docs/training.md).
"""

from __future__ import annotations

from collections.abc import Sequence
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


def height_shift_directions(
    values: torch.Tensor, heights: Sequence[float]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per window, the change of the channels' means one training height up and one down.

    ``values`` is ``(W, d)``: one row per training window (its current step, normalised
    units); ``heights`` its demonstration's paper height. For a window at height ``h`` the
    "up" direction is ``mean(h⁺) − mean(h)`` with ``h⁺`` the next training height above, the
    "down" direction ``mean(h⁻) − mean(h)``; at the highest (lowest) height, where there is
    no neighbour that way, the direction is the other one's mirror (linear extrapolation).
    Returns ``(up, down)``, each ``(W, d)``. Used by the height-shift augmentation
    (``ACTTrainConfig.height_shift``, docs/training.md): the postures of the training
    heights lie in separate clusters (θ2 at −1.2, 0 and +1.2 std for 19, 45 and 70 mm, ±0.2
    std within a height), and a window shifted part of the way towards a neighbour fills
    the gap a height the model was not shown falls into.
    """
    from bilateral_il.errors import require

    hs = np.asarray([float(h) for h in heights])
    levels = np.unique(hs)
    require(len(levels) >= 2, "the height shift needs demonstrations at two or more paper heights")
    means = torch.stack([values[torch.as_tensor(hs == h)].mean(dim=0) for h in levels])  # (L, d)
    up_of = torch.cat([means[1:] - means[:-1], (means[-1] - means[-2])[None]])  # (L, d)
    down_of = torch.cat([(means[0] - means[1])[None], means[:-1] - means[1:]])
    level = torch.as_tensor(np.searchsorted(levels, hs))
    return up_of[level], down_of[level]


def shift_windows(x: torch.Tensor, y: torch.Tensor, up_x: torch.Tensor, down_x: torch.Tensor,
                  up_y: torch.Tensor, down_y: torch.Tensor, amount: float,
                  generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Histories ``x (n, h, d_in)`` and targets ``y (n, k, d_out)`` moved, each window by a
    constant, ``u ∈ U(−amount, amount)`` of the way to its neighbouring training height (up
    for u > 0, down for u < 0; see :func:`height_shift_directions`, rows already gathered)."""
    u = (torch.rand(x.shape[0], generator=generator) * 2.0 - 1.0) * amount
    a = u.clamp_min(0.0)[:, None]
    b = (-u).clamp_min(0.0)[:, None]
    dx = (a * up_x + b * down_x).to(x.device)
    dy = (a * up_y + b * down_y).to(y.device)
    return x + dx[:, None], y + dy[:, None]
