"""Policy latency δ (RunSettings.policy_latency_ms, DESIGN.md §8): a prediction made from S_res
of frame k reaches the slave's command from frame k + δ on; δ = 0 is the runner as it was."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import mujoco
import numpy as np
import pytest
from test_runner_compiled import Press, _compare

from bilateral_il.errors import UserError
from bilateral_il.execution.runner import MAX_POLICY_LATENCY_MS, RunSettings, run_autonomous
from bilateral_il.sim import fastloop
from bilateral_il.task import HeightSchedule

try:
    fastloop.library()
    HAVE_C = True
except OSError:
    HAVE_C = False
needs_c = pytest.mark.skipif(not HAVE_C, reason="no C compiler for the compiled loop")


def _fingerprint() -> str:
    """numpy's transcendental loops and the versions: where they differ, so may the records."""
    x = np.linspace(-4, 4, 4001)
    h = hashlib.sha256()
    for f in (np.tanh, np.sin, np.cos):
        h.update(f(x).tobytes())
    h.update(np.__version__.encode())
    h.update(mujoco.__version__.encode())
    return h.hexdigest()[:16]


def _records_hash(results) -> str:
    h = hashlib.sha256()
    for r in results:
        for k in sorted(r.record):
            h.update(k.encode())
            h.update(np.ascontiguousarray(r.record[k]).tobytes())
    return h.hexdigest()[:16]


#: Records of the runs below made with the runner *before* policy_latency_ms existed
#: (2026-12-17, numpy/MuJoCo of the project's venv), by engine, command and hold.
BEFORE = {
    "fingerprint": "0d87345abc0d07b3",
    ("python", "conv", "linear"): "f37739dd4f789a56",
    ("python", "fb", "linear"): "a33cbd683383cff4",
    ("python", "fb", "zoh"): "b1de0e1768958114",
    ("c", "conv", "linear"): "f01d9e85752104bf",
    ("c", "fb", "linear"): "9a4f2f6af38b6cc6",
    ("c", "fb", "zoh"): "3537cb8e7297cfcb",
}


@pytest.mark.parametrize("engine", ["python", pytest.param("c", marks=needs_c)])
def test_zero_latency_gives_the_records_made_before_the_setting(engine):
    if _fingerprint() != BEFORE["fingerprint"]:
        pytest.skip("other numpy/MuJoCo builds: the saved hashes do not apply")
    schedules = [HeightSchedule.parse("45"), HeightSchedule.parse("31,25@0.2")]
    for command, hold in (("conv", "linear"), ("fb", "linear"), ("fb", "zoh")):
        s = RunSettings(duration_s=0.4, command=command, command_hold=hold, policy_latency_ms=0)
        res = run_autonomous(Press([0.045, 0.031]), schedules, [3, 7], s, engine=engine)
        assert _records_hash(res) == BEFORE[(engine, command, hold)], (command, hold)
        assert res[0].meta["policy_latency_ms"] == 0


class Scripted:
    """Open loop: M̂ follows a fixed sine whatever S_res says (so the commands of two runs
    with different latencies come from the same predictions)."""

    kind = "s2m"

    def reset(self, batch_size: int) -> None:
        self.k = 0

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None):
        self.k += 1
        m = np.zeros((len(s_res), 9))
        m[:, 0] = 0.2 * np.sin(0.3 * self.k)
        m[:, 1] = 0.9 + 0.05 * np.cos(0.2 * self.k)
        m[:, 2] = -1.2
        return None, m


@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("lat", [2, 5])
def test_latency_delays_each_new_command_by_delta_and_keeps_the_previous_one_meanwhile(hold, lat):
    base = RunSettings(duration_s=0.3, command="conv", command_hold=hold)
    sched = [HeightSchedule.parse("45")]
    c0 = run_autonomous(Scripted(), sched, [1], base, engine="python")[0].record["command.state"]
    late = run_autonomous(Scripted(), sched, [1], replace(base, policy_latency_ms=lat), engine="python")[0]
    c = late.record["command.state"]
    assert late.meta["policy_latency_ms"] == lat
    assert not c[0, 3:].any() and not np.array_equal(c[0], c0[0])  # the start pose's command, at rest
    for k in range(0, 300, 20):
        # frames k .. k + δ - 1: the previous segment's last command (the start pose at k = 0)
        held = c0[k - 1] if k else c[0]
        for j in range(lat):
            np.testing.assert_array_equal(c[k + j], held)
        # from k + δ on: the command the frame would have without latency
        np.testing.assert_array_equal(c[k + lat : k + 20], c0[k + lat : k + 20])
    # and the slave really moves later: θ1 reaches 0.1 rad on its first swing later
    th0 = run_autonomous(Scripted(), sched, [1], base, engine="python")[0].record["observation.state"][:, 0]
    th = late.record["observation.state"][:, 0]
    lag = int(np.argmax(th > 0.1)) - int(np.argmax(th0 > 0.1))
    if hold == "zoh":  # the whole staircase δ later
        assert lat - 1 <= lag <= lat + 1, lag
    else:  # only the first δ frames of each ramp wait, then it goes on where it would be
        assert 1 <= lag <= lat, lag


@needs_c
@pytest.mark.parametrize("lat", [2, 5, MAX_POLICY_LATENCY_MS])
def test_compiled_run_equals_python_run_with_latency(lat):
    heights = [0.019, 0.045]
    for command, hold in (("conv", "linear"), ("fb", "zoh")):
        s = RunSettings(duration_s=0.5, command=command, command_hold=hold, policy_latency_ms=lat)
        _compare(lambda sl: Press(heights[sl]), ["19", "45,40@0.2"], [4, 8], s)


class NaNAt:
    """A finite policy whose 3rd prediction is NaN: the watchdog stops when it reaches the command."""

    kind = "s2sm"

    def reset(self, batch_size: int) -> None:
        self.k = 0

    def step(self, s_res, m_prev=None):
        self.k += 1
        m = s_res.copy()
        m[:, 6:] = 0.0
        if self.k == 3:
            m[:, 0] = np.nan
        return s_res.copy(), m


@pytest.mark.parametrize("engine", ["python", pytest.param("c", marks=needs_c)])
def test_a_bad_prediction_stops_the_slave_when_it_arrives(engine):
    s = RunSettings(duration_s=0.2, command="conv", policy_latency_ms=4)
    r = run_autonomous(NaNAt(), [HeightSchedule.parse("45")], [2], s, engine=engine)[0]
    assert r.stop_reason == "non-finite command"
    assert r.meta["stop_time_s"] == pytest.approx(0.040 + 0.004)  # made at frame 40, there at 44


@pytest.mark.parametrize("bad", [-1, MAX_POLICY_LATENCY_MS + 1, 2.5, True, "3"])
def test_latency_out_of_range_is_refused_once_in_run_settings(bad):
    with pytest.raises(UserError, match="policy_latency_ms"):
        RunSettings(policy_latency_ms=bad)
    with pytest.raises(UserError, match="policy_latency_ms"):
        replace(RunSettings(), policy_latency_ms=bad)


def test_other_settings_are_checked_in_run_settings_too():
    with pytest.raises(UserError, match="command_hold"):
        RunSettings(command_hold="cubic")
    with pytest.raises(UserError, match="lpf_rate"):
        RunSettings(lpf_rate="sometimes")
    with pytest.raises(UserError, match="unknown command"):
        RunSettings(command="pid")
    with pytest.raises(UserError, match="shorter than the policy period"):
        RunSettings(policy_latency_ms=12).check_period(10)
