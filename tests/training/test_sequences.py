"""The 20 ms training view: phases, episode split, normalisation (hand-computed)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from bilateral_il.training.normalization import compute_norm_stats
from bilateral_il.training.sequences import make_sequences, split_episodes, stack_sequences


@dataclass
class FakeEpisode:
    index: int
    columns: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)


def ramp_episode(index: int, n_frames: int, offset: float = 0.0) -> FakeEpisode:
    """S[t, c] = t + 100 c + offset, M = −S: every frame is recognisable by its value."""
    t = np.arange(n_frames, dtype=float)[:, None]
    s = t + 100.0 * np.arange(9)[None, :] + offset
    return FakeEpisode(index, {"observation.state": s, "action": -s})


def test_phases_take_every_stride_th_frame_from_each_offset() -> None:
    seqs = make_sequences([ramp_episode(7, 45)], stride=20)
    assert len(seqs) == 20
    assert [q.phase for q in seqs] == list(range(20))
    # 45 // 20 = 2 frames per phase: phase p holds frames p and p + 20.
    for q in seqs:
        assert q.episode_index == 7
        assert q.s.shape == (2, 9) and q.m.shape == (2, 9)
        np.testing.assert_array_equal(q.s[:, 0], [q.phase, q.phase + 20])
        np.testing.assert_array_equal(q.s[:, 3], [q.phase + 300, q.phase + 320])
        np.testing.assert_array_equal(q.m, -q.s)


def test_short_episode_is_rejected() -> None:
    with pytest.raises(ValueError, match="frames"):
        make_sequences([ramp_episode(0, 30)], stride=20)


def test_norm_stats_by_hand_from_training_episodes_only() -> None:
    # stride 3, 7 frames → 2 per phase: phases use frames {0,3}, {1,4}, {2,5}.
    train = make_sequences([ramp_episode(0, 7)], stride=3)
    val = make_sequences([ramp_episode(1, 7, offset=1000.0)], stride=3)
    stats = compute_norm_stats(train, std_floor=1e-3)
    # Channel 0 over frames 0..5: mean 2.5, population variance (6² − 1) / 12 = 35 / 12.
    assert stats.s_mean[0] == pytest.approx(2.5)
    assert stats.s_std[0] == pytest.approx(np.sqrt(35 / 12))
    assert stats.s_mean[4] == pytest.approx(402.5)
    assert stats.m_mean[0] == pytest.approx(-2.5)
    assert stats.m_std[8] == pytest.approx(np.sqrt(35 / 12))
    both = compute_norm_stats(train + val)
    assert both.s_mean[0] != pytest.approx(stats.s_mean[0])  # val would have changed them


def test_std_floor_applies_to_constant_channels() -> None:
    ep = ramp_episode(0, 40)
    ep.columns["observation.state"][:, 2] = 5.0
    stats = compute_norm_stats(make_sequences([ep], stride=20), std_floor=0.25)
    assert stats.s_std[2] == 0.25
    assert stats.s_mean[2] == 5.0


def test_split_one_validation_episode_per_height_seeded() -> None:
    eps = [ramp_episode(i, 40) for i in range(15)]
    for i, ep in enumerate(eps):
        ep.meta["paper_height_mm"] = (70.0, 45.0, 19.0)[i % 3]
    train, val = split_episodes(eps, seed=4)
    assert len(val) == 3 and len(train) == 12
    assert set(train).isdisjoint(val) and set(train) | set(val) == set(range(15))
    assert sorted(eps[i].meta["paper_height_mm"] for i in val) == [19.0, 45.0, 70.0]
    assert split_episodes(eps, seed=4) == (train, val)
    assert any(split_episodes(eps, seed=s)[1] != val for s in range(5, 10))
    # val_per_height=0: every demonstration trains, with or without heights
    assert split_episodes(eps, seed=4, val_per_height=0) == (list(range(15)), [])
    assert split_episodes([ramp_episode(i, 40) for i in range(4)], seed=0, val_per_height=0)[1] == []


def test_split_without_heights_takes_a_fifth_and_keeps_phases_together() -> None:
    eps = [ramp_episode(i, 60) for i in range(10)]
    train, val = split_episodes(eps, seed=0)
    assert len(val) == 2 and len(train) == 8
    seqs = make_sequences(eps, stride=20)
    train_eps = {q.episode_index for q in seqs if q.episode_index in train}
    val_eps = {q.episode_index for q in seqs if q.episode_index in val}
    assert train_eps.isdisjoint(val_eps)
    assert split_episodes(eps[:1], seed=0) == ([0], [])
    for i, h in enumerate((70.0, 45.0, 19.0)):  # one episode per height: fall back to a fifth
        eps[i].meta["paper_height_mm"] = h
    assert len(split_episodes(eps[:3], seed=0)[1]) == 1


def test_stack_pads_at_the_end_and_masks() -> None:
    seqs = make_sequences([ramp_episode(0, 60), ramp_episode(1, 40)], stride=20)
    s, m, mask = stack_sequences(seqs)
    assert s.shape == (40, 3, 9)
    assert mask[:20].all() and mask[20:, :2].all() and not mask[20:, 2].any()
    np.testing.assert_array_equal(s[20:, 2], s[20:, 1])
