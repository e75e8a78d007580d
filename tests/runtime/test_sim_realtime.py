"""The simulator paced by the wall clock through the runtime: same behaviour as the batch runners."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bilateral_il.cli import main
from bilateral_il.execution.replay import ReplayPolicy
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.runtime.api import realtime_run
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

H45 = HeightSchedule.constant(45)


@pytest.fixture(scope="module")
def demo():
    recs, _ = run_teleop([H45], [7], TeleopSettings(duration_s=3.0))
    return recs[0]


@pytest.mark.parametrize("hold", ["zoh", "linear"])
def test_realtime_run_follows_the_batch_runner(demo, hold):
    settings = RunSettings(duration_s=3.0, command="fb", command_hold=hold)
    batch = run_autonomous(ReplayPolicy(demo["observation.state"], demo["action"]), [H45], [3], settings)[0]
    rr, res = realtime_run(ReplayPolicy(demo["observation.state"], demo["action"]), "sim-realtime", settings,
                           H45, 3)  # fmt: skip
    assert res.ended_by == "completed" and rr.stop_reason == ""
    assert set(batch.record) == set(rr.record)
    a, b = batch.record["truth.theta_s"], rr.record["truth.theta_s"]
    assert a.shape == b.shape == (3000, 3)
    # the same command a tick or two later (the policy's latency): trajectories stay close
    assert np.abs(a - b).max() < 0.02
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.005
    rt = res.realtime
    assert rt["policy_requests"] == 150 and rt["policy_misses"] <= 3
    assert 900 < rt["period_p50_us"] < 1100
    assert rt["period_p99_us"] < 5000  # generous: the test machine is loaded


def test_teleop_and_run_commands_on_sim_realtime(tmp_path, capsys, demo):
    out = tmp_path / "teleop"
    assert main(["teleop", "--device", "sim-realtime", "--duration-s", "1", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["device"] == "sim-realtime" and summary["realtime"]["servo"] == "C"
    assert summary["realtime"]["ticks"] == 1000  # the batch loop's tick: no priming tick, no last one
    assert {"timing.png", "pen_trace.png", "record.npz"} <= {p.name for p in out.iterdir()}
    rec = np.load(out / "record.npz")
    assert "truth.pen_tip_m" in rec.files and len(rec["action"]) == 1000
    assert main(["run", "--model", str(tmp_path / "none"), "--device", "sim-realtime", "--out",
                 str(tmp_path / "r")]) == 2  # fmt: skip
