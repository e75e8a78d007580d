"""Shared fixtures: one torch thread (the machine has 2 cores), tiny fake episodes."""

from __future__ import annotations

import pytest
import torch

from bilateral_il.training.synthetic import synthetic_episodes


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture
def tiny_episodes():
    """Six 2 s synthetic episodes (two per paper height): 100 steps of 20 ms each."""
    return synthetic_episodes(6, duration_s=2.0, seed=3)
