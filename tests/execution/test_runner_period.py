"""The policy period is the policy's (``policy.period_steps``, default 20 ms): every runner
calls the policy, ramps the command and records Ŝ/M̂ on that period (issue 18 item 2)."""

from __future__ import annotations

import numpy as np
import pytest
from test_runner_compiled import HAVE_C, Press, _compare

from bilateral_il.errors import UserError
from bilateral_il.execution.kernel import policy_period_steps
from bilateral_il.execution.replay import ReplayPolicy
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.task import HeightSchedule

needs_c = pytest.mark.skipif(not HAVE_C, reason="no C compiler for the compiled loop")
H45 = [HeightSchedule.parse("45")]


class Every(Press):
    """:class:`Press` with a policy period, counting its calls."""

    def __init__(self, heights_m, period_steps=None, fail_at=None):
        super().__init__(heights_m, fail_at)
        if period_steps is not None:
            self.period_steps = period_steps


@pytest.mark.parametrize("engine", ["python", pytest.param("c", marks=needs_c)])
def test_a_20_ms_period_given_by_the_policy_changes_nothing(engine):
    s = RunSettings(duration_s=0.3, command="fb")
    a = run_autonomous(Every([0.045]), H45, [5], s, engine=engine)[0]
    b = run_autonomous(Every([0.045], period_steps=20), H45, [5], s, engine=engine)[0]
    for name in a.record:
        assert np.array_equal(a.record[name], b.record[name], equal_nan=True), name
    assert a.meta == b.meta and a.meta["policy_period_steps"] == 20


@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_a_10_ms_policy_is_called_ramped_and_recorded_every_10_ms(hold):
    s = RunSettings(duration_s=0.3, command="conv", command_hold=hold)
    pol = Every([0.045], period_steps=10)
    r = run_autonomous(pol, H45, [5], s, engine="python")[0]
    assert pol.k == 30 and r.meta["policy_period_steps"] == 10
    c = r.record["command.state"]
    steps = np.flatnonzero(np.any(np.diff(c, axis=0) != 0, axis=1)) + 1  # frames where the command moves
    if hold == "zoh":
        assert set(steps) <= set(range(0, 300, 10))  # a staircase on the 10 ms grid
    else:  # linear: the ramp from the previous prediction reaches the new one at frame k + 9
        m = r.record["prediction.master"]
        for k in range(10, 300, 10):
            np.testing.assert_allclose(c[k + 9], m[k + 9], rtol=0, atol=1e-12)
            assert not np.array_equal(c[k + 4], c[k + 9])
    # Ŝ/M̂ are recorded from the frame they are for, k + 9, and change only there
    m = r.record["prediction.master"]
    assert np.isnan(m[:9]).all() and np.isfinite(m[9:]).all()
    changes = np.flatnonzero(np.any(np.diff(m[9:], axis=0) != 0, axis=1)) + 10
    assert set(changes) <= set(range(19, 300, 10))


@needs_c
@pytest.mark.parametrize("lat", [0, 3])
def test_compiled_run_equals_python_run_with_a_10_ms_policy(lat):
    heights = [0.019, 0.045]
    for command, hold in (("fb", "linear"), ("conv", "zoh")):
        s = RunSettings(duration_s=0.4, command=command, command_hold=hold, policy_latency_ms=lat)
        batch = _compare(lambda sl: Every(heights[sl], period_steps=10), ["19", "45,40@0.2"], [4, 8], s)
        assert all(r.meta["policy_period_steps"] == 10 for r in batch)
    s = RunSettings(duration_s=0.3, policy_latency_ms=lat)  # a policy that raises, 10 ms period
    raising = lambda sl: Every([0.045, 0.045][sl], period_steps=10, fail_at=7)  # noqa: E731
    batch = _compare(raising, ["45", "45"], [3, 9], s)
    assert batch[0].meta["stop_time_s"] == pytest.approx(0.06)


def test_latency_must_be_shorter_than_the_policy_period():
    s = RunSettings(duration_s=0.1, policy_latency_ms=10)
    with pytest.raises(UserError, match="shorter than the policy period"):
        run_autonomous(Every([0.045], period_steps=10), H45, [1], s)
    run_autonomous(Every([0.045], period_steps=20), H45, [1], s)  # 10 < 20 ms: fine


@pytest.mark.parametrize("bad", [0, -5, 2.5, True, 1001])
def test_a_bad_policy_period_is_one_clear_error(bad):
    with pytest.raises(UserError, match="period_steps"):
        policy_period_steps(Every([0.045], period_steps=bad))
    assert policy_period_steps(object()) == 20


def test_replay_policy_plays_back_on_its_period():
    demo = np.arange(200 * 9, dtype=float).reshape(200, 9)
    p = ReplayPolicy(demo, -demo, period_steps=10)
    p.reset(1)
    s_hat, m_hat = p.step(np.zeros((1, 9)))
    assert p.period_steps == 10 and s_hat[0, 0] == demo[10, 0] and m_hat[0, 0] == -demo[10, 0]


def test_the_real_time_runtime_asks_the_policy_on_its_period():
    from bilateral_il.runtime.api import realtime_run

    s = RunSettings(duration_s=0.4, command="fb", policy_latency_ms=3)
    batch = run_autonomous(Every([0.045], period_steps=10), H45, [3], s)[0]
    rr, res = realtime_run(Every([0.045], period_steps=10), "sim-realtime", s, H45[0], 3)
    assert res.ended_by == "completed" and rr.meta["policy_period_steps"] == 10
    assert res.realtime["policy_requests"] == 40
    a, b = batch.record["truth.theta_s"], rr.record["truth.theta_s"]
    assert np.abs(a - b).max() < 0.01  # the same commands, unless a prediction came late
    assert rr.meta.keys() >= batch.meta.keys()  # one run_meta for both runners
