"""Per-episode statistics and their running aggregate (``meta/stats.json``), LeRobot's format.

Per feature: ``min``, ``max``, ``mean``, ``std`` (each of the feature's width), ``count``
(``[frames]``) and LeRobot 0.4's quantiles ``q01 q10 q50 q90 q99``.

- :func:`episode_stats` is exact per episode: NaN (allowed in prediction columns) is left
  out; the quantiles equal ``np.nanquantile`` bit for bit. The NaN-free channels of all
  features are reduced together, as one ``(channels, T)`` array sorted once, quantiles read
  off the sorted rows (about 4x faster than numpy's reductions per feature over ``(T, k)``
  arrays; docs/performance.md).
- :class:`RunningStats` merges episodes one at a time, so a commit costs the same whatever
  the number of episodes before it: mean and variance by Chan's pairwise update (the
  combination LeRobot's ``aggregate_stats`` computes over all episodes at once, to rounding),
  exact min/max, and LeRobot's approximation for the quantiles (the count-weighted mean of
  the episodes' quantiles). As in LeRobot, an episode weighs its frame count (``count``) in
  every channel; a channel with no finite value in an episode leaves that episode out of
  that channel's mean, std and quantiles (LeRobot's ``nansum`` would count it as zeros).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Iterator, Mapping

import numpy as np

#: Quantiles LeRobot 0.4.4 stores beside min/max/mean/std/count.
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}

Stats = dict[str, dict[str, np.ndarray]]


@contextlib.contextmanager
def _quiet_nan() -> Iterator[None]:
    """Silence numpy's 'All-NaN slice' warnings inside the nan-aware reductions."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def _nan_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats over the finite values of ``values`` ``(T, k)`` (a column with NaN)."""
    with _quiet_nan():
        return {
            "min": np.nanmin(values, axis=0),
            "max": np.nanmax(values, axis=0),
            "mean": np.nanmean(values, axis=0),
            "std": np.nanstd(values, axis=0),
            **{k: np.nanquantile(values, q, axis=0) for k, q in QUANTILES.items()},
        }


def _sorted_quantiles(rows: np.ndarray) -> np.ndarray:
    """:data:`QUANTILES` of each row of ``rows`` ``(K, T)``, sorted along T: ``(5, K)``.

    numpy's default ("linear", Hyndman & Fan type 7) method written out as
    ``np.quantile`` computes it: virtual index ``(n - 1) q``, the two order statistics
    around it, and its ``_lerp`` (``a + (b - a) t``, or ``b - (b - a)(1 - t)`` for ``t ≥ 0.5``),
    so the values equal ``np.quantile`` bit for bit (tested) without its partition.
    """
    n = rows.shape[1]
    q = np.array(list(QUANTILES.values()), dtype=np.float64)
    virtual = (n - 1) * q
    prev = np.floor(virtual)
    nxt = prev + 1
    top = virtual >= n - 1
    prev[top], nxt[top] = n - 1, n - 1
    bottom = virtual < 0
    prev[bottom], nxt[bottom] = 0, 0
    t = (virtual - np.where(top, -1, prev))[:, None]  # numpy's gamma (its index -1 is n - 1)
    a, b = rows[:, prev.astype(np.intp)].T, rows[:, nxt.astype(np.intp)].T  # (5, K)
    diff = b - a
    out = a + diff * t
    return np.where(t >= 0.5, b - diff * (1 - t), out)


def _dense_stats(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Stats of NaN-free channels given as rows ``(K, T)``: one sort, then every reduction."""
    rows.sort(axis=1)  # in place: the caller's copy
    q = _sorted_quantiles(rows)  # (5, K)
    with np.errstate(over="ignore", invalid="ignore"):  # huge values: inf/NaN, null in JSON
        mean0 = rows.mean(axis=1)
        d = rows - mean0[:, None]  # (K, T)
        d_mean = d.mean(axis=1)  # the corrected two-pass mean: a constant channel stays exact
        var = np.maximum(np.einsum("kt,kt->k", d, d) / rows.shape[1] - d_mean * d_mean, 0.0)
    return {
        "min": rows[:, 0].copy(),
        "max": rows[:, -1].copy(),
        "mean": mean0 + d_mean,
        "std": np.sqrt(var),
        **dict(zip(QUANTILES, q, strict=True)),
    }


def episode_stats(values: Mapping[str, np.ndarray]) -> Stats:
    """LeRobot-style stats of one episode: per feature min/max/mean/std/count/quantiles.

    Parameters
    ----------
    values : mapping of feature name -> ndarray, shape (T, k)
        Every feature of the data file (recorded columns and LeRobot's index columns), as
        numbers; all share ``T``.

    Returns
    -------
    dict
        Per feature, each stat of shape ``(k,)``; ``count`` is ``[T]``.
    """
    arrays = {name: np.asarray(v, dtype=np.float64).reshape(len(v), -1) for name, v in values.items()}
    n = len(next(iter(arrays.values()))) if arrays else 0
    dense = [name for name, v in arrays.items() if not np.isnan(v).any()]
    out: Stats = {}
    if dense and n:
        rows = np.concatenate([arrays[name].T for name in dense])  # (K, T), a copy
        flat = _dense_stats(rows)
        start = 0
        for name in dense:
            k = arrays[name].shape[1]
            out[name] = {s: v[start : start + k] for s, v in flat.items()}
            start += k
    for name, v in arrays.items():
        if name not in out:
            out[name] = _nan_stats(v)
    count = np.array([n], dtype=np.int64)
    return {name: {**out[name], "count": count} for name in arrays}


class RunningStats:
    """The dataset's stats, merged one episode at a time (see the module docstring)."""

    def __init__(self) -> None:
        self._acc: dict[str, dict[str, np.ndarray]] = {}

    def add(self, stats: Stats) -> None:
        """Merge one episode's :func:`episode_stats`."""
        for name, s in stats.items():
            count = float(np.asarray(s["count"]).reshape(-1)[0])
            mean = np.asarray(s["mean"], dtype=np.float64)
            var = np.asarray(s["std"], dtype=np.float64) ** 2
            finite = np.isfinite(mean)
            w = np.where(finite, count, 0.0)  # (k,) this episode's weight per channel
            m = np.where(finite, mean, 0.0)
            m2 = np.where(finite, var, 0.0) * w
            acc = self._acc.get(name)
            if acc is None:
                self._acc[name] = acc = {
                    "frames": np.zeros(1),
                    "w": np.zeros_like(w),
                    "mean": np.zeros_like(w),
                    "m2": np.zeros_like(w),
                    "min": np.full_like(w, np.nan),
                    "max": np.full_like(w, np.nan),
                    **{q: np.zeros_like(w) for q in QUANTILES},
                }
            total = acc["w"] + w
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                share = np.where(total > 0, w / total, 0.0)
                delta = m - acc["mean"]
                acc["m2"] = acc["m2"] + m2 + delta * delta * acc["w"] * share
                acc["mean"] = acc["mean"] + delta * share
            acc["w"] = total
            acc["frames"] = acc["frames"] + count
            acc["min"] = np.fmin(acc["min"], np.asarray(s["min"], dtype=np.float64))
            acc["max"] = np.fmax(acc["max"], np.asarray(s["max"], dtype=np.float64))
            for q in QUANTILES:
                acc[q] = acc[q] + np.where(finite, np.asarray(s[q], dtype=np.float64), 0.0) * w

    def result(self) -> Stats:
        """The aggregate, per feature as :func:`episode_stats` gives it (NaN: no finite data)."""
        out: Stats = {}
        for name, acc in self._acc.items():
            w = acc["w"]
            none = w <= 0
            with np.errstate(invalid="ignore", divide="ignore"):
                agg = {
                    "min": acc["min"].copy(),
                    "max": acc["max"].copy(),
                    "mean": np.where(none, np.nan, acc["mean"]),
                    "std": np.where(none, np.nan, np.sqrt(np.maximum(acc["m2"], 0.0) / w)),
                    "count": acc["frames"].astype(np.int64),
                    **{q: np.where(none, np.nan, acc[q] / w) for q in QUANTILES},
                }
            out[name] = agg
        return out


def aggregate_stats(stats_list: list[Stats]) -> Stats:
    """Combine per-episode stats (:class:`RunningStats` over the list)."""
    running = RunningStats()
    for s in stats_list:
        running.add(s)
    return running.result()


def stats_to_json(stats: Stats) -> dict[str, dict[str, list]]:
    """Stats as JSON lists; a value with no finite data becomes ``null``."""

    def clean(v: np.ndarray) -> list:
        return [
            None if isinstance(x, float) and not math.isfinite(x) else x
            for x in np.asarray(v).reshape(-1).tolist()
        ]

    return {k: {s: clean(v) for s, v in d.items()} for k, d in stats.items()}


def stats_columns(stats: Stats) -> dict[str, list[float]]:
    """Flatten episode stats to ``stats/<feature>/<stat>`` columns (LeRobot's episodes file)."""
    return {
        f"stats/{k}/{s}": np.asarray(v, dtype=np.float64).reshape(-1).tolist()
        for k, d in stats.items()
        for s, v in d.items()
    }


def stats_from_row(row: Mapping[str, object], features: Mapping[str, object]) -> Stats:
    """Inverse of :func:`stats_columns` for one episodes-file row."""
    out: Stats = {}
    for key in features:
        d = {}
        for s in ("min", "max", "mean", "std", "count", *QUANTILES):
            v = row.get(f"stats/{key}/{s}")
            if v is None:
                break
            d[s] = np.asarray(v, dtype=np.float64)
        else:
            out[key] = d
    return out
