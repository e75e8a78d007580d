"""Fidelity and the strict success rule against the demonstrations (issue 8, DESIGN.md §9)."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.evaluation.fidelity import (
    Reference,
    fidelity,
    nearest_reference,
    period_s,
    reference_from_records,
    strict_success,
)
from bilateral_il.evaluation.metrics import success
from bilateral_il.task import DrawingTask

TASK = DrawingTask()


def drawing(amp=0.37, period=2.4, force=1.1, seconds=13.0, stop_swing_s=None, seed=0, touchdown_s=1.0):
    """A synthetic drawing record: θ1 swings like a sine, the pen on the arc through A and B."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 1000)) * 1e-3
    tau = np.clip(t - touchdown_s, 0, None)
    a = np.where(t < touchdown_s, 0.0, amp)
    if stop_swing_s is not None:
        a = np.where(t > stop_swing_s, 0.0, a)
    th1 = a * np.sin(2 * np.pi * tau / period) + 0.002 * rng.standard_normal(t.size)
    theta = np.stack([th1, np.full_like(t, 0.4), np.full_like(t, -0.9)], axis=1)
    r = TASK.arc_radius_m
    z = np.where(t < touchdown_s, 0.05, 0.045)
    tip = np.stack([r * np.cos(th1), r * np.sin(th1), z], axis=1)
    f = np.where(t < touchdown_s, 0.0, force + 0.05 * rng.standard_normal(t.size))
    return {"truth.theta_s": theta, "truth.pen_tip_m": tip, "truth.contact_force_n": f[:, None]}


@pytest.fixture(scope="module")
def ref():
    return reference_from_records([drawing(seed=k, period=2.3 + 0.05 * k) for k in range(4)], 45.0, TASK)


def test_period_of_a_noisy_sine_is_found():
    t = np.arange(20000) * 1e-3
    x = 0.3 * np.sin(2 * np.pi * t / 2.2) + 0.01 * np.random.default_rng(0).standard_normal(t.size)
    assert period_s(x) == pytest.approx(2.2, rel=0.01)
    assert np.isnan(period_s(np.zeros(1000)))


def test_reference_summarises_the_demonstrations(ref):
    assert ref.n_demos == 4
    assert ref.theta1_amplitude_rad == pytest.approx(0.37 * np.sin(0.45 * np.pi), rel=0.03)
    assert ref.theta1_period_s == pytest.approx(2.375, rel=0.02)
    assert ref.force_mean_n == pytest.approx(1.1, rel=0.02)
    assert ref.stroke_rate_hz == pytest.approx(2 / 2.375, rel=0.15)  # two strokes per cycle
    assert ref.cycle_array.shape == (50, 3)
    back = Reference.from_dict(ref.to_dict())
    assert back == ref


def test_a_run_like_the_demonstrations_succeeds_strictly(ref):
    res = strict_success(drawing(seed=9, period=2.35), ref, TASK)
    assert res.success, res.reason
    f = res.fidelity
    assert f.theta1_amplitude_ratio == pytest.approx(1.0, abs=0.03)
    assert f.theta1_period_ratio == pytest.approx(2.35 / 2.375, abs=0.02)
    assert f.cycle_rms_rad < 0.01
    assert f.max_gap_periods < 0.6


@pytest.mark.parametrize(
    ("kwargs", "criterion"),
    [
        ({"amp": 0.55}, "amplitude"),  # swings far past A and B: loose success, strict failure
        ({"period": 2.0}, "period"),  # 16 % faster
        ({"force": 2.5}, "force"),  # presses twice as hard as anyone demonstrated
        ({"stop_swing_s": 6.0}, "gap"),  # stops drawing halfway
    ],
)
def test_each_strict_criterion_catches_its_failure(ref, kwargs, criterion):
    rec = drawing(seed=11, **kwargs)
    res = strict_success(rec, ref, TASK)
    assert not res.success
    assert criterion in res.failed, res.reason
    if criterion in ("amplitude", "period", "force"):
        assert success(rec, TASK).success  # the loose rule accepts it: the point of the strict one


def test_safety_stop_and_no_touchdown_fail(ref):
    assert "safety_stop" in strict_success(drawing(), ref, TASK, stopped_reason="joint 2 limit").failed
    rec = drawing()
    rec["truth.contact_force_n"][:] = 0.0
    res = strict_success(rec, ref, TASK)
    assert res.failed == ("no_touchdown",)
    assert fidelity(rec, ref, TASK).drawing_time_s == 0.0


def test_nearest_reference_picks_the_closest_training_height(ref):
    from dataclasses import replace

    refs = {h: replace(ref, height_mm=h) for h in (70.0, 45.0, 19.0)}
    assert nearest_reference(refs, 62.0).height_mm == 70.0
    assert nearest_reference(refs, 25.0).height_mm == 19.0
    assert nearest_reference(refs, 38.0).height_mm == 45.0
    assert nearest_reference(refs, 45.0).height_mm == 45.0


@pytest.mark.parametrize("missing", [0.0, float("nan")])
def test_a_reference_without_figures_gives_reasons_in_words_not_nan(ref, missing):
    """Short demonstrations leave the reference without a stroke rate, period, amplitude or
    force (issue 26 probe 9: "nan% of the demonstrated 0.0"): the reasons say so in words."""
    from dataclasses import replace

    bare = replace(ref, stroke_rate_hz=missing, theta1_period_s=missing, theta1_amplitude_rad=missing,
                   force_p99_n=missing)  # fmt: skip
    res = strict_success(drawing(seed=9, period=2.35), bare, TASK)
    assert not res.success
    assert {"strokes", "gap", "amplitude", "period", "force"} <= set(res.failed), res.reason
    assert "nan" not in res.reason.lower() and "inf" not in res.reason.lower(), res.reason
    word = "zero" if missing == 0.0 else "undefined"
    for what in ("stroke count", "θ1 period", "amplitude", "period", "range"):
        assert f"{what} is {word}" in res.reason, res.reason


def test_a_run_too_short_to_measure_says_so(ref):
    rec = drawing(seconds=1.3)  # 0.3 s of drawing: no θ1 period, no stroke
    res = strict_success(rec, ref, TASK)
    assert not res.success and "nan" not in res.reason.lower(), res.reason
    assert "θ1 period: not measurable in this run" in res.reason, res.reason
