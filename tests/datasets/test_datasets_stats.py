"""Episode stats and their running aggregate (datasets.stats)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bilateral_il.datasets.stats import QUANTILES, RunningStats, aggregate_stats, episode_stats


def _values(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    state = rng.standard_normal((n, 9)) * [1, 10, 0.01, 1, 1, 1, 3, 3, 3] + 100.0
    state[::5] = np.round(state[::5], 2)  # ties, as quantised encoders give
    pred = rng.standard_normal((n, 9))
    pred[:40, 2] = np.nan  # prediction columns start with NaN
    pred[:, 5] = np.nan  # a channel never predicted in this episode
    frame = np.arange(n)
    return {"observation.state": state, "prediction.slave": pred, "index": frame, "height": np.full(n, 0.045)}


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's own all-NaN reductions below
def test_episode_stats_equal_numpy_with_and_without_nan():
    """One sort of all NaN-free channels gives the per-column numpy values (quantiles bit for bit)."""
    v = _values(np.random.default_rng(0), 1301)
    stats = episode_stats(v)
    for name, x in v.items():
        x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
        s = stats[name]
        assert s["count"].tolist() == [1301]
        for q, p in QUANTILES.items():
            assert np.array_equal(s[q], np.nanquantile(x, p, axis=0), equal_nan=True), (name, q)
        assert np.array_equal(s["min"], np.nanmin(x, axis=0), equal_nan=True)
        assert np.array_equal(s["max"], np.nanmax(x, axis=0), equal_nan=True)
        exact = [math.fsum(c[np.isfinite(c)]) / np.isfinite(c).sum() if np.isfinite(c).any() else np.nan
                 for c in x.T]  # fmt: skip
        np.testing.assert_allclose(s["mean"], exact, rtol=1e-15, atol=1e-15 * np.nanmax(np.abs(x)))
        np.testing.assert_allclose(s["std"], np.nanstd(x, axis=0), rtol=1e-12, atol=1e-15)
    assert stats["height"]["mean"].tolist() == [0.045] and stats["height"]["std"].tolist() == [0.0]
    assert np.isfinite(stats["prediction.slave"]["q50"][2]) and np.isnan(stats["prediction.slave"]["q50"][5])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_running_stats_equal_the_stats_of_all_frames():
    """Merged one episode at a time: min/max exact, mean and std of the concatenated frames."""
    rng = np.random.default_rng(1)
    episodes = [_values(rng, n) for n in (700, 1301, 90, 2000)]
    running = RunningStats()
    for e in episodes:
        running.add(episode_stats(e))
    agg = running.result()
    for name in ("observation.state", "index", "height"):  # NaN-free: the stats of all frames
        allv = np.concatenate([np.asarray(e[name], float).reshape(len(e[name]), -1) for e in episodes])
        a = agg[name]
        assert a["count"].tolist() == [len(allv)]
        assert np.array_equal(a["min"], allv.min(0)) and np.array_equal(a["max"], allv.max(0))
        np.testing.assert_allclose(a["mean"], allv.mean(0), rtol=1e-13)
        np.testing.assert_allclose(a["std"], allv.std(0), rtol=1e-10, atol=1e-15)
    # with NaN, as LeRobot: each episode weighs its frame count in the channels it has
    counts = np.array([len(e["index"]) for e in episodes], float)
    means = np.array([episode_stats(e)["prediction.slave"]["mean"] for e in episodes])
    np.testing.assert_allclose(
        agg["prediction.slave"]["mean"][:5], (means * counts[:, None]).sum(0)[:5] / counts.sum()
    )
    allp = np.concatenate([e["prediction.slave"] for e in episodes])
    assert np.array_equal(agg["prediction.slave"]["min"], np.nanmin(allp, 0), equal_nan=True)
    # the constant channel stays exactly constant (no cancellation below zero)
    assert agg["height"]["std"].tolist() == [0.0] and agg["height"]["mean"].tolist() == [0.045]
    # a channel with no finite value anywhere is NaN (null in stats.json), not a number
    assert np.isnan(agg["prediction.slave"]["mean"][5]) and np.isnan(agg["prediction.slave"]["q50"][5])
    # quantiles: LeRobot's count-weighted mean of the episodes' quantiles
    q50 = np.array([episode_stats(e)["observation.state"]["q50"] for e in episodes])
    np.testing.assert_allclose(agg["observation.state"]["q50"], (q50 * counts[:, None]).sum(0) / counts.sum())


def test_merging_in_one_go_or_one_at_a_time_is_the_same():
    rng = np.random.default_rng(2)
    stats = [episode_stats(_values(rng, n)) for n in (300, 400)]
    whole = aggregate_stats(stats)
    running = RunningStats()
    for s in stats:
        running.add(s)
    for name, d in running.result().items():
        for k, v in d.items():
            assert np.array_equal(v, whole[name][k], equal_nan=True), (name, k)


def test_quantiles_equal_numpy_at_every_length():
    """The quantiles read off the sorted rows are np.quantile's, also for 1, 2 or 3 frames."""
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 100, 101, 13001):
        x = np.round(rng.standard_normal((n, 4)), 1)  # ties
        stats = episode_stats({"x": x})["x"]
        for q, p in QUANTILES.items():
            assert np.array_equal(stats[q], np.quantile(x, p, axis=0)), (n, q)
