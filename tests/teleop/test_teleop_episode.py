"""The foundation 4ch episode (45 mm, 13 s) meets its figures; seeds decide the run exactly."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.signals import COLUMNS, DEMO_COLUMNS
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.episode import summarize
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


@pytest.fixture(scope="module")
def episode_45mm():
    settings = TeleopSettings(duration_s=13.0)
    (record,), (meta,) = run_teleop([HeightSchedule.constant(45)], [0], settings)
    return record, meta, summarize(record, settings.task)


def test_45mm_episode_meets_the_4ch_figures(episode_45mm):
    _, _, summary = episode_45mm
    m = summary["metrics"]
    # measured (seed 0): sync 0.00076 rad, force-sum 0.100, RFOB 0.101, contact 0.92
    assert m["sync_position_rms_rad"] < 0.01
    assert m["force_sum_ratio"] < 0.2
    assert m["rfob_rel_error"] < 0.15
    assert m["contact_fraction"] > 0.9
    assert m["closest_a_mm"] < 5.0 and m["closest_b_mm"] < 5.0
    assert summary["success"], summary["reason"]
    assert summary["all_goals_met"]


def test_record_layout_and_meta(episode_45mm):
    record, meta, _ = episode_45mm
    assert set(record) == set(DEMO_COLUMNS)
    for name, value in record.items():
        assert value.shape == (13000,) + COLUMNS[name].shape, name
        assert value.dtype == np.float64 and value.flags.c_contiguous
        assert np.all(np.isfinite(value)), name
    assert meta["paper_height_mm"] == 45.0 and meta["seed"] == 0
    assert meta["controller"]["dob_cutoff_rad_s"] == 150.0
    # the recorded torques are the ones applied, within the actuator limit
    assert np.abs(record["control.tau_motor_s"]).max() <= 0.5
    np.testing.assert_array_equal(record["truth.paper_height_m"], 0.045)
    # S is θ, ω, τ_res of the slave; the master's angle tracks the true one within counts
    assert np.abs(record["action"][:, :3] - record["truth.theta_m"]).max() < 1e-3


def _short(seeds, heights=(45.0,)):
    settings = TeleopSettings(duration_s=1.5)
    schedules = [HeightSchedule.constant(h) for h in heights]
    return run_teleop(schedules, seeds, settings)[0]


def test_equal_seeds_give_bit_identical_records():
    a, b = _short([3]), _short([3])
    for name in DEMO_COLUMNS:
        np.testing.assert_array_equal(a[0][name], b[0][name], err_msg=name)


def test_different_seeds_give_different_records():
    a, b = _short([3]), _short([4])
    assert not np.array_equal(a[0]["observation.state"], b[0]["observation.state"])
    assert np.abs(a[0]["truth.theta_m"] - b[0]["truth.theta_m"]).max() > 1e-3


def test_height_schedule_moves_the_paper():
    settings = TeleopSettings(duration_s=0.6)
    (rec,), _ = run_teleop([HeightSchedule.parse("45,31@0.3")], [1], settings)
    h = rec["truth.paper_height_m"][:, 0]
    np.testing.assert_array_equal(h[:300], 0.045)
    np.testing.assert_array_equal(h[300:], 0.031)
