"""Metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.evaluation.metrics import (
    amplitude_and_mean,
    amplitude_difference,
    bilateral_metrics,
    first_touchdown_index,
    stroke_passes,
    success,
    variance_ratios,
    variances,
)
from bilateral_il.task import DrawingTask

TASK = DrawingTask()  # A, B at ±0.30 rad on r = 0.16 m, tolerance 5 mm, 3 strokes


def drawing_record(
    n_swings: int = 4, t_touch: int = 500, lift: tuple[int, int] | None = None, miss_b: bool = False
) -> dict[str, np.ndarray]:
    """Pen tip swinging on the arc between yaw +0.33 and −0.33 rad (A, B at ±0.30)."""
    period = 1000  # frames per A→B→A swing
    t_total = t_touch + n_swings * period
    k = np.arange(t_total)
    yaw = np.where(k < t_touch, 0.0, 0.33 * np.cos(2 * np.pi * (k - t_touch) / period))
    if miss_b:
        yaw = np.where(yaw < 0, 0.2 * yaw, yaw)  # never reaches B
    tip = np.stack([0.16 * np.cos(yaw), 0.16 * np.sin(yaw), np.full(t_total, 0.045)], axis=1)
    force = np.where(k >= t_touch, 0.5, 0.0)
    if lift is not None:
        force[lift[0] : lift[1]] = 0.0
    return {"truth.pen_tip_m": tip, "truth.contact_force_n": force[:, None]}


def test_stroke_passes_hand_case():
    # A = (0.16 cos .3, 0.16 sin .3). Frames: far, near A (in contact), near A (no contact),
    # far, near B, near B, far, near A.
    a, b = TASK.point_a_m, TASK.point_b_m
    far = np.array([0.16, 0.0])
    xy = np.array([far, a + [0.001, 0], a, far, b + [0, 0.004], b, far, a])
    contact = np.array([1, 1, 0, 1, 1, 1, 1, 1], dtype=bool)
    p = stroke_passes(xy, contact, TASK)
    np.testing.assert_array_equal(p.a_index, [1, 7])
    np.testing.assert_array_equal(p.b_index, [5])  # one run (4, 5), closest approach at 5
    np.testing.assert_allclose(p.a_s, [0.001, 0.007])
    assert p.alternating() == "ABA"


def test_success_ok():
    r = success(drawing_record(), TASK)
    assert r.success, r.reason
    # cos swing starting at A side: A,B,A,B,A,B,A,B,(A at the very end? no: 4 swings end at +0.33)
    assert r.passes_a >= 4 and r.passes_b == 4 and r.strokes == r.passes_a + r.passes_b - 1
    assert r.contact_fraction == 1.0
    assert r.reason.startswith("drew")


def test_success_failures_say_why():
    r = success(drawing_record(), TASK, stopped_reason="non-finite command")
    assert not r.success and r.reason == "safety stop: non-finite command"
    r = success(drawing_record(lift=(1500, 2500)), TASK)  # 1000 of 4000 frames off: 75 %
    assert not r.success and r.contact_fraction == pytest.approx(0.75)
    assert "left the paper" in r.reason and "75%" in r.reason
    r = success(drawing_record(miss_b=True), TASK)
    assert not r.success and r.passes_b == 0 and "A 1, B 0" in r.reason
    r = success(drawing_record(n_swings=2), TASK)  # only 2 B passes
    assert not r.success and "needs 3 each" in r.reason
    rec = drawing_record()
    rec["truth.contact_force_n"][:] = 0.0
    r = success(rec, TASK)
    assert not r.success and r.reason == "the pen never touched the paper"
    assert first_touchdown_index(rec, TASK) is None
    assert first_touchdown_index(drawing_record(), TASK) == 500


def test_variances_hand_case_and_nan_skipped():
    s_res = np.zeros((4, 9))
    s_hat = np.zeros((4, 9))
    s_hat[0] = np.nan  # before the first prediction
    s_hat[1:, 0] = [1.0, 2.0, 3.0]  # (1 + 4 + 9) / 3
    s_hat[1:, 8] = [0.1, 0.1, -0.1]
    v = variances(s_res, s_hat)
    assert v[0] == pytest.approx(14.0 / 3.0)
    assert v[8] == pytest.approx(0.01)
    assert np.all(v[1:8] == 0.0)
    assert np.isnan(variances(np.zeros((2, 9)), np.full((2, 9), np.nan))).all()


def test_variance_ratios_hand_case():
    v_fb = np.ones(9)
    v_conv = np.array([2.0, 4.0, 6.0, 1.0, 1.0, 1.0, 0.5, 0.5, 2.0])
    r = variance_ratios(v_conv, v_fb)
    assert r.theta == pytest.approx(4.0)
    assert r.omega == pytest.approx(1.0)
    assert r.tau == pytest.approx(1.0)
    assert r.total == pytest.approx(6.0)  # eq. 22: a sum
    assert r.mean == pytest.approx(2.0)


def test_amplitude_of_sine():
    t = np.arange(0, 10.0, 0.001)  # 10 whole periods of 1 Hz
    amp, mean = amplitude_and_mean(0.3 * np.sin(2 * np.pi * t) + 0.1)
    assert amp == pytest.approx(0.3 * np.sin(0.45 * np.pi), rel=1e-3)  # 0.2963
    assert mean == pytest.approx(0.1, abs=1e-9)
    sq = np.sign(np.sin(2 * np.pi * t + 0.1))
    assert amplitude_and_mean(sq)[0] == pytest.approx(1.0)
    assert np.isnan(amplitude_and_mean(np.full(3, np.nan))[0])


def _state_record(amp: float, offset: float, touch: int = 0) -> dict[str, np.ndarray]:
    t = np.arange(0, 4.0, 0.001)
    s = np.zeros((t.size, 9))
    s[:, 0] = amp * np.sin(2 * np.pi * t) + offset
    s[:, 6] = 2 * amp * np.sin(2 * np.pi * t)
    s[:touch, 0] = 5.0  # approach phase, ignored from touchdown
    force = np.where(np.arange(t.size) >= touch, 1.0, 0.0)[:, None]
    return {"observation.state": s, "truth.contact_force_n": force}


def test_amplitude_difference():
    train = [_state_record(0.2, 0.0), _state_record(0.4, 0.2)]
    run = _state_record(0.5, 0.3, touch=1000)
    d = amplitude_difference(train, run, "theta1")
    k = np.sin(0.45 * np.pi)
    assert d.channel == "theta1_rad"
    assert d.amplitude_train == pytest.approx(0.3 * k, rel=1e-3)
    assert d.amplitude_run == pytest.approx(0.5 * k, rel=1e-3)
    assert d.amplitude_abs_diff == pytest.approx(0.2 * k, rel=1e-2)
    assert d.mean_abs_diff == pytest.approx(0.2, abs=1e-6)
    d_tau = amplitude_difference(train, run, "tau1_nm")
    assert d_tau.amplitude_abs_diff == pytest.approx(0.4 * k, rel=1e-2)
    with_approach = amplitude_difference(train, run, 0, from_touchdown=False)
    assert with_approach.mean_run > 1.0
    with pytest.raises(ValueError, match="unknown channel"):
        amplitude_difference(train, run, "theta9")


def test_bilateral_metrics_hand_case():
    t_total = 10
    s = np.zeros((t_total, 9))
    m = np.zeros((t_total, 9))
    m[:, 0:3] = 0.01  # θ_m − θ_s = 0.01 on every joint → RMS 0.01
    s[:, 6:9] = [0.1, 0.2, 0.2]  # τ_s
    m[:, 6:9] = [-0.1, -0.2, -0.17]  # τ_m + τ_s = [0, 0, 0.03]
    tau_paper = np.tile([0.0, 0.2, 0.25], (t_total, 1))  # RFOB error [·, 0, −0.05]
    force = np.array([0, 0, 0, 1, 1, 1, 1, 0, 1, 1], dtype=float)[:, None]
    rec = {"observation.state": s, "action": m, "truth.tau_paper_s": tau_paper,
           "truth.contact_force_n": force}  # fmt: skip
    td = first_touchdown_index(rec, TASK)
    assert td == 3
    out = bilateral_metrics(rec, td)
    assert out["touchdown_time_s"] == pytest.approx(0.003)
    assert out["sync_position_rms_rad"] == pytest.approx(0.01)
    assert out["contact_fraction"] == pytest.approx(6 / 7)
    assert out["force_sum_rms_nm"] == pytest.approx(np.sqrt(0.03**2 / 3))
    assert out["force_sum_ratio"] == pytest.approx(np.sqrt(0.03**2 / 3) / np.sqrt(0.09 / 3))
    ref = np.sqrt((0.2**2 + 0.25**2) / 2)
    assert out["rfob_rel_error"] == pytest.approx(np.sqrt(0.05**2 / 2) / ref)
    none = bilateral_metrics(rec, None)
    assert set(none) == set(out) and all(v is None for v in none.values())
