"""Demonstration references: every height gets one, or the trainer says which height has none."""

from __future__ import annotations

import pytest

from bilateral_il.datasets.reader import Episode
from bilateral_il.errors import UserError
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop
from bilateral_il.training.trainer import demonstration_references


def _episode(i: int, height_mm: float, duration_s: float) -> Episode:
    (rec,), _ = run_teleop([HeightSchedule.constant(height_mm)], [i], TeleopSettings(duration_s=duration_s))
    return Episode(index=i, columns=rec, meta={"paper_height_mm": height_mm})


@pytest.fixture(scope="module")
def drawn() -> Episode:
    return _episode(0, 45.0, 2.5)  # touches the paper about 1 s in


def test_every_height_with_a_touchdown_gets_a_reference(drawn):
    refs = demonstration_references([drawn])
    assert list(refs) == ["45"] and refs["45"]["n_demos"] == 1


def test_a_height_without_touchdown_is_an_error_naming_it(drawn):
    """Before: one such height made every reference vanish, and runs were judged loose as "strict"."""
    short = _episode(1, 19.0, 0.4)  # ends before the pen reaches the paper
    with pytest.raises(UserError, match="19 mm"):
        demonstration_references([drawn, short])


def test_data_without_ground_truth_has_no_references(drawn):
    cols = {k: v for k, v in drawn.columns.items() if not k.startswith("truth.")}
    assert demonstration_references([Episode(0, cols, {"paper_height_mm": 45.0})]) is None
