"""Episode stats: the quantile shortcut for NaN-free columns gives nanquantile's values exactly."""

from __future__ import annotations

import numpy as np

from bilateral_il.datasets.lerobot_v3 import QUANTILES, _nan_stats


def test_quantiles_equal_nanquantile_with_and_without_nan():
    rng = np.random.default_rng(0)
    values = rng.standard_normal((1301, 9)) * [1, 10, 0.01, 1, 1, 1, 3, 3, 3]
    values[::5] = np.round(values[::5], 2)  # ties, as quantised encoders give
    with_nan = values.copy()
    with_nan[:40, 2] = np.nan  # prediction columns start with NaN
    for v in (values, with_nan):
        stats = _nan_stats(v)
        for name, q in QUANTILES.items():
            assert np.array_equal(stats[name], np.nanquantile(v, q, axis=0)), name
    assert np.isfinite(_nan_stats(with_nan)["q50"]).all()
