"""The fuzz suite's inputs (a tiny dataset, a tiny checkpoint) and its report: how many cases
it generated (fuzz_helpers.CASES)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fuzz_helpers import CASES


def pytest_terminal_summary(terminalreporter):
    if CASES:
        total = sum(CASES.values())
        parts = ", ".join(f"{k} {v}" for k, v in sorted(CASES.items()))
        terminalreporter.write_line(f"fuzz: {total} generated cases ({parts})")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """Two synthetic episodes of 0.2 s (each case that changes it puts it back)."""
    from bilateral_il.datasets import DatasetWriter
    from bilateral_il.training.synthetic import synthetic_episodes

    root = tmp_path_factory.mktemp("fuzz") / "demos"
    with DatasetWriter(root) as w:
        for ep in synthetic_episodes(2, duration_s=0.2, seed=5):
            w.add_episode(ep.columns, ep.meta)
    return root


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """An S2SM checkpoint of 4 hidden units with its normalisation and one reference."""
    import torch

    from bilateral_il.evaluation.fidelity import Reference
    from bilateral_il.policies.base import make_config, make_model
    from bilateral_il.policies.checkpoint import save_checkpoint
    from bilateral_il.training.normalization import compute_norm_stats
    from bilateral_il.training.sequences import make_sequences
    from bilateral_il.training.synthetic import synthetic_episodes

    torch.manual_seed(0)
    model = make_model(make_config("s2sm", hidden_size=4, num_layers=1, autoregression=1))
    eps = synthetic_episodes(2, duration_s=0.5, seed=5)
    norm = compute_norm_stats(make_sequences(eps))
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    ref = Reference(height_mm=45.0, n_demos=2, theta1_amplitude_rad=0.3, theta1_period_s=2.3,
                    stroke_rate_hz=0.9, force_mean_n=1.1, force_rms_n=1.2, force_p99_n=2.0,
                    contact_fraction=0.8, cycle=((0.1, 0.2, 0.3), (0.2, 0.1, 0.0)))  # fmt: skip
    info = {"references": {"45.0": ref.to_dict()}, "training": {"stride": 20}, "dataset": {"root": "demos"}}
    path = tmp_path_factory.mktemp("fuzz") / "ck"
    save_checkpoint(path, model, norm, info)
    return path
