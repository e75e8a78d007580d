"""sim-realtime with the servo tick in C (runtime/servo.py, issue 19): with a policy that
meets δ the record is the batch runner's at the same δ and seed; late answers, policy
failures and signals end or count as they should."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.runtime import servo
from bilateral_il.runtime.api import realtime_run
from bilateral_il.task import HeightSchedule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "execution"))
from test_runner_compiled import Press  # noqa: E402

pytestmark = pytest.mark.skipif(servo.available() is not None, reason="no compiled loop here")
H45 = HeightSchedule.parse("45")


class Slow(Press):
    """:class:`Press` that takes ``sleep_s`` per step."""

    def __init__(self, heights_m, sleep_s: float, **kw):
        super().__init__(heights_m, **kw)
        self.sleep_s = sleep_s

    def step(self, s_res, m_prev=None):
        import time

        time.sleep(self.sleep_s)
        return super().step(s_res, m_prev)


@pytest.mark.parametrize("command", ["fb", "conv"])
def test_a_policy_that_meets_delta_gives_the_batch_record(command):
    s = RunSettings(duration_s=0.8, command=command, policy_latency_ms=8)
    rr, session = realtime_run(Press([0.045]), "sim-realtime", s, H45, 3)
    rt = session.realtime
    assert rt["servo"] == "C" and session.ended_by == "completed" and rt["ticks"] == 800
    assert rt["late_predictions"] == 0 and rt["policy_misses"] == 0 and rt["policy_requests"] == 40
    assert rt["policy_latency_p99_ms"] < 8
    for engine in ("c", "python"):
        batch = run_autonomous(Press([0.045]), [H45], [3], s, engine=engine)[0]
        assert np.abs(batch.record["truth.theta_s"] - rr.record["truth.theta_s"]).max() <= 1e-9
        for name in batch.record:  # in fact the same bits: the same compiled tick
            assert np.array_equal(batch.record[name], rr.record[name], equal_nan=True), (engine, name)
        assert {k: rr.meta[k] for k in batch.meta} == batch.meta
    assert rr.record["truth.contact_force_n"].max() > 0.3  # it did press on the paper


def test_a_late_policy_is_counted_and_the_previous_command_goes_on():
    s = RunSettings(duration_s=0.4, command="conv", policy_latency_ms=2)
    rr, session = realtime_run(Slow([0.045], 0.006), "sim-realtime", s, H45, 3)
    rt = session.realtime
    # 6 ms answers against δ = 2 ms: late, but for a tick stalled by the machine's load (the
    # ticks after a stall catch up, so an answer can then come within δ ticks)
    assert rt["late_predictions"] >= 10
    assert rt["late_predictions"] + rt["policy_misses"] <= rt["policy_requests"]
    assert rr.meta["late_predictions"] == rt["late_predictions"]
    c = rr.record["command.state"]
    moved = 0
    for k in range(20, 400, 20):  # no new command before the answer: at least frames k, k + 1 hold
        np.testing.assert_array_equal(c[k : k + 2], np.repeat(c[k - 1][None], 2, axis=0))
        moved += not np.array_equal(c[k + 15], c[k - 1])
    assert moved >= 10  # and each new command does come, later


class SlowFirst(Press):
    """:class:`Press` whose first step takes 30 ms (a model's first call, warming up)."""

    def step(self, s_res, m_prev=None):
        import time

        if self.k == 0:
            time.sleep(0.03)
        return super().step(s_res, m_prev)


def test_a_slow_first_answer_holds_the_start_pose_not_a_zero_command():
    s = RunSettings(duration_s=0.3, command="conv", policy_latency_ms=5)
    rr, session = realtime_run(SlowFirst([0.045]), "sim-realtime", s, H45, 3)
    rt = session.realtime
    assert session.ended_by == "completed" and rt["late_predictions"] + rt["policy_misses"] >= 1
    c = rr.record["command.state"]
    np.testing.assert_array_equal(c[:20], np.repeat(c[:1], 20, axis=0))  # the start pose, held
    assert (np.abs(c[:, :3]).max(axis=1) > 0.1).all()  # never a zero angle command


def test_a_policy_that_raises_stops_the_slave_in_the_damped_hold():
    s = RunSettings(duration_s=0.5, command="fb", policy_latency_ms=5)
    rr, session = realtime_run(Press([0.045], fail_at=5), "sim-realtime", s, H45, 3)
    assert session.ended_by == "policy failure" and rr.stop_reason == "policy raised RuntimeError: diverged"
    assert 0.080 <= rr.meta["stop_time_s"] <= 0.100  # asked at 80 ms; the tick sees it at the next ticks
    assert len(rr.record["observation.state"]) == 500  # recorded to the end, as in the batch runner


def test_sigint_ends_the_run_with_the_record_so_far():
    s = RunSettings(duration_s=3.0, command="conv", policy_latency_ms=5)
    timer = threading.Timer(0.4, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        rr, session = realtime_run(Press([0.045]), "sim-realtime", s, H45, 3)
    finally:
        timer.cancel()
    assert session.ended_by == "SIGINT" and 100 < session.ticks < 2000
    assert len(rr.record["observation.state"]) == session.ticks


def test_run_trials_on_sim_realtime_one_after_another(tmp_path, capsys):
    import torch

    from bilateral_il.cli import main
    from bilateral_il.policies import make_config, make_model
    from bilateral_il.policies.checkpoint import save_checkpoint
    from bilateral_il.policies.normalization import NormStats

    torch.manual_seed(0)
    model = make_model(make_config("s2sm", hidden_size=8, num_layers=1, autoregression=1))
    norm = NormStats(np.zeros(9), np.ones(9), np.zeros(9), np.ones(9))
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    ckpt = save_checkpoint(tmp_path / "ckpt", model, norm, {"results": {"epochs": 0}})
    out = tmp_path / "run"
    code = main(["run", "--model", str(ckpt), "--device", "sim-realtime", "--trials", "2",
                 "--duration-s", "0.5", "--command", "fb", "--out", str(out)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert [t["seed"] for t in summary["trials"]] == [0, 1] and "late_predictions" in summary
    for seed in (0, 1):
        meta = json.loads((out / f"seed-{seed}" / "meta.json").read_text())
        assert meta["servo"] == "C" and meta["policy_latency_ms"] == servo.DEFAULT_REALTIME_LATENCY_MS
        assert meta["seed"] == seed
    assert "C tick" in capsys.readouterr().out


def test_teleop_on_sim_realtime_ticks_in_c_and_gives_the_batch_record():
    from bilateral_il.runtime.api import realtime_teleop
    from bilateral_il.teleop.loop import TeleopSettings, run_teleop

    s = TeleopSettings(duration_s=1.2)
    res, meta = realtime_teleop("sim-realtime", s, H45, 5)
    rt = res.realtime
    assert res.ended_by == "completed" and rt["servo"] == "C" and meta["servo"] == "C" and rt["ticks"] == 1200
    assert 900 < rt["period_p50_us"] < 1100
    for engine in ("c", "python"):  # the compiled batch loop, and the Python reference with the env alone
        batch = run_teleop([H45], [5], s, engine=engine)[0][0]
        assert set(batch) == set(res.record)
        for name in batch:
            assert np.abs(batch[name] - res.record[name]).max() <= 1e-9, (engine, name)
    assert meta["operator"] == run_teleop([H45], [5], s)[1][0]["operator"]
    # the virtual operator lowered the stylus (2 cm in 1.2 s) and the slave went with the master
    tip = res.record["truth.stylus_tip_m"]
    assert tip[0, 2] - tip[-1, 2] > 0.02
    assert np.abs(res.record["action"][:, :3] - res.record["observation.state"][:, :3]).max() < 0.01


def test_collect_on_sim_realtime_writes_the_batch_episodes(tmp_path, capsys):
    from bilateral_il.cli import main
    from bilateral_il.datasets import load_dataset

    common = [
        "collect",
        "--heights-mm",
        "45",
        "--trials-per-height",
        "2",
        "--duration-s",
        "0.4",
        "--seed",
        "3",
    ]
    assert main([*common, "--device", "sim-realtime", "--out", str(tmp_path / "rt")]) == 0
    assert main([*common, "--device", "sim", "--out", str(tmp_path / "batch")]) == 0
    rt, batch = load_dataset(tmp_path / "rt"), load_dataset(tmp_path / "batch")
    assert len(rt.episodes) == len(batch.episodes) == 2
    for a, b in zip(rt.episodes, batch.episodes, strict=True):
        assert a.meta["seed"] == b.meta["seed"] and a.meta["device"] == "sim-realtime"
        assert a.meta["realtime"]["servo"] == "C" and a.meta["realtime"]["ticks"] == 400
        assert set(a.columns) == set(b.columns)
        for name in b.columns:
            assert np.array_equal(a.columns[name], b.columns[name], equal_nan=True), name
        assert a.meta["operator"] == b.meta["operator"]


def test_servo_picks_the_tick_and_is_refused_on_the_batch_simulator(tmp_path, capsys):
    from bilateral_il.cli import main

    out = tmp_path / "py"
    assert main(["teleop", "--device", "sim-realtime", "--servo", "python", "--duration-s", "0.3",
                 "--out", str(out)]) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["realtime"]["servo"] == "python" and summary["realtime"]["ticks"] == 1 + 300 + 1
    capsys.readouterr()
    for argv in (["teleop", "--device", "sim", "--servo", "c"],
                 ["collect", "--device", "sim-realtime", "--servo", "python"]):  # fmt: skip
        assert main([*argv, "--duration-s", "0.3", "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--servo" in err


def test_a_watchdog_stop_in_the_c_teleop_tick_holds_then_ends():
    from bilateral_il.execution.watchdog import WatchdogConfig
    from bilateral_il.teleop.loop import TeleopSettings, run_teleop

    s = TeleopSettings(duration_s=1.2)
    # the operator lowers the stylus: θ2 falls from 0.59 rad through 0.5 rad within the run
    wd = WatchdogConfig(joint_min_rad=(-1.2, 0.5, -2.7))
    res, tj = servo.servo_teleop(s, H45, 5, 1.2, watchdog=wd, hold_ticks=100)
    assert res.ended_by == "watchdog" and "joint 2 limit exceeded" in res.stop_reason
    stops = [int(w.stop_step) for w in tj.wd_states]  # master, slave: each its own watchdog
    k = min(stops)
    assert 0 < k < 1000 and abs(res.stop_time_s - k / 1000) < 1e-12
    assert res.ticks == k + 1 + 100  # the damped hold, then the end
    rec, batch = res.record, run_teleop([H45], [5], s)[0][0]
    for name in batch:  # the batch loop's record up to the stop (it has no watchdog)
        assert np.array_equal(rec[name][:k], batch[name][:k], equal_nan=True), name
    # from its stop on, each device gets the damped hold −D·ω
    roles = (("control.tau_motor_m", "action"), ("control.tau_motor_s", "observation.state"))
    for (motor, state), k_r in zip(roles, stops, strict=True):
        assert 0 <= k_r < res.ticks
        hold = -wd.damping_nms * rec[state][k_r:, 3:6]
        np.testing.assert_allclose(rec[motor][k_r:], hold, rtol=0, atol=1e-15)
        assert np.abs(rec[motor][k_r:]).max() < 0.01 < np.abs(batch[motor][k_r : res.ticks]).max()


def test_a_sim_realtime_collect_commits_no_trial_the_watchdog_stopped(tmp_path, capsys):
    """A demonstration the watchdog cut is not a demonstration: one line, not committed, the
    collection goes on (as on Touch devices)."""
    import dataclasses

    from bilateral_il.control import ControllerConfig
    from bilateral_il.teleop.collect import collect
    from bilateral_il.teleop.loop import TeleopSettings

    weak_motors = dataclasses.replace(ControllerConfig(), torque_limit_nm=(0.02, 0.02, 0.02))
    weak = TeleopSettings(controller=weak_motors)
    got = collect(str(tmp_path / "d"), [45.0], 2, 1.5, 0, quiet=True, settings=weak, realtime=True)
    out = capsys.readouterr().out
    assert got == [] and out.count("watchdog") == 2 and out.count("not committed") == 2, out
    assert not (tmp_path / "d").exists()  # nothing was committed, so no dataset was made
