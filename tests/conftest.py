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


#: Folders whose tests run the 1 kHz tick in real time (a C thread on absolute deadlines, the
#: HD servo stand-in, LeRobot's loops over the pair) or start a Ray cluster: ``make test`` runs
#: them on their own after the rest, which runs on both cores (pytest-xdist), so that nothing
#: competes with a real-time thread for a core. A test there that ticks nothing in real time (it
#: trains, compares models, or is refused before anything ticks) is marked ``no_realtime`` and
#: runs in the parallel part.
SERIAL_DIRS = ("runtime", "devices", "lerobot")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        parts = item.path.relative_to(config.rootpath / "tests").parts
        serial = parts[0] in SERIAL_DIRS and item.get_closest_marker("no_realtime") is None
        if serial or item.get_closest_marker("ray") is not None:
            item.add_marker(pytest.mark.serial)
