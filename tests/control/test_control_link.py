"""The master-slave link (control/link.py): a fixed delay in both directions."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.control import DelayLine, LinkConfig
from bilateral_il.errors import UserError
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def test_a_delay_line_returns_what_was_sent_d_periods_ago():
    line = DelayLine(3, (2,))
    line.reset(-1.0)
    out = [line.push(np.array([k, 10 * k])).copy() for k in range(6)]
    assert [o[0] for o in out] == [-1, -1, -1, 0, 1, 2]
    assert out[5][1] == 20
    assert DelayLine(0, (2,)).push(np.array([4.0, 5.0])).tolist() == [4.0, 5.0]


@pytest.mark.parametrize("delay_ms", [1.5, -1.0, 1000.0, float("nan")])
def test_a_delay_that_is_not_whole_periods_or_out_of_range_is_refused(delay_ms):
    with pytest.raises(UserError):
        LinkConfig(delay_ms=delay_ms)


def test_each_side_feels_the_other_only_one_link_delay_later():
    from bilateral_il.control import ControllerConfig, FourChannelBilateral

    theta0 = np.array([[0.0, 0.5, -0.6]])
    ctrls = {d: FourChannelBilateral(ControllerConfig(), 1, LinkConfig(delay_ms=d)) for d in (0, 3)}
    first_seen = {}
    for d, ctrl in ctrls.items():
        ctrl.reset(theta0, theta0)
        applied = ctrl.tau_rest
        for k in range(10):
            theta = np.stack([theta0, theta0 + (0.01 if k >= 2 else 0.0)], axis=1)  # (1, 2, 3)
            applied = ctrl.advance(theta, applied).copy()
            # the master's position term reacts to the slave's step of 10 mrad at k = 2
            if d not in first_seen and abs(ctrl.tau_ref[0, 0, 0]) > 1e-4:
                first_seen[d] = k
    assert first_seen == {0: 2, 3: 5}


def test_a_delayed_4ch_loop_keeps_its_goals_and_the_operator_feels_more_drag():
    from bilateral_il.evaluation.metrics import bilateral_metrics, first_touchdown_index
    from bilateral_il.task import DrawingTask
    from bilateral_il.teleop.episode import GOALS

    task, force_sum = DrawingTask(), {}
    for d in (0, 5):
        (rec,), (meta,) = run_teleop([HeightSchedule.constant(45)], [4],
                                     TeleopSettings(duration_s=5.0, link=LinkConfig(delay_ms=d)))  # fmt: skip
        assert meta["link"]["delay_ms"] == d
        m = bilateral_metrics(rec, first_touchdown_index(rec, task), task)
        for name, (op, limit) in GOALS.items():
            assert (m[name] < limit) if op == "<" else (m[name] > limit), (d, name, m[name])
        force_sum[d] = m["force_sum_ratio"]
    # each side's position term pulls toward the other's past: a drag the sum τ_m + τ_s shows
    # (13 s, seeds 1-3: force-sum ratio 0.068-0.149 without delay, 0.095-0.171 at 5 ms)
    assert force_sum[5] > force_sum[0]
