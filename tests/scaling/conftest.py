"""One Ray instance for the whole test session (num_cpus=2, no dashboard), and a micro preset."""

from __future__ import annotations

import pytest
from scaling_helpers import MICRO_SRC

from bilateral_il.experiments.reproduce import Preset


@pytest.fixture(scope="session")
def micro() -> Preset:
    return eval(MICRO_SRC, {"Preset": Preset})


@pytest.fixture(scope="session")
def ray_session():
    """Ray started once for every Ray test; shut down (no processes left) at the end."""
    pytest.importorskip("ray")
    from bilateral_il.scaling.executors import init_ray, require_ray

    ray = require_ray()
    started = init_ray(num_cpus=2)
    yield ray
    if started:
        ray.shutdown()
