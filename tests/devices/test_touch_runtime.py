"""Teleop and autonomous runs on two Touch devices through the stand-in's servo loop.

Each runs with the 1 kHz tick in C (the HD servo shim, the default) and in Python
(``tick="python"``). Every exit path must leave both devices with force output off and
zero torque. Timing asserts are generous: the test machine is shared and loaded.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from bilateral_il.devices import hdapi
from bilateral_il.errors import UserError
from bilateral_il.execution.runner import RunSettings
from bilateral_il.execution.watchdog import WatchdogConfig
from bilateral_il.runtime.api import realtime_run, realtime_teleop
from bilateral_il.runtime.plants import TouchPlant
from bilateral_il.runtime.session import Session, SessionSettings
from bilateral_il.runtime.steps import TeleopStep
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings

H45 = HeightSchedule.constant(45)


@pytest.fixture(params=["c", "python"])
def tick(request) -> str:
    """Where the 1 kHz tick runs: the C servo shim or the Python session."""
    if request.param == "c":
        from bilateral_il.runtime import hdservo

        why = hdservo.available()
        if why:
            pytest.skip(why)
    return request.param


def _teleop(fake_hd, duration_s=2.0, tick="c", **session):
    ss = SessionSettings(duration_s=duration_s, **session)
    return realtime_teleop("touch", TeleopSettings(duration_s=duration_s), H45, 0, "master", "slave",
                           fake_hd.path, ss, tick=tick)  # fmt: skip


def test_4ch_teleop_keeps_the_slave_with_the_master_and_ends_with_force_off(fake_hd, tick):
    res, meta = _teleop(fake_hd, 3.0, tick)
    assert res.ended_by == "completed" and res.stop_reason == ""
    assert meta["servo"] == ("C" if tick == "c" else "python")
    m, s = res.record["action"], res.record["observation.state"]
    assert len(m) == 3000
    assert np.ptp(m[:, 0]) > 0.3  # the hand really moved the master
    assert np.sqrt(np.mean((m[:, :3] - s[:, :3]) ** 2)) < 0.02  # the goal: 0.02 rad RMS
    # force output only once the controller was primed (100 ticks with force off)
    assert fake_hd.force_enabled_at("master") == fake_hd.force_enabled_at("slave") == 99
    # ramp-in: the first applied torque is at most 1/500 of the limit
    assert np.abs(res.record["control.tau_motor_m"][0]).max() <= 0.35 / 500 + 1e-12
    fake_hd.assert_off("master", "slave")
    assert fake_hd.errors("master") == fake_hd.errors("slave") == 0
    rt = res.realtime
    assert rt["ticks"] == 3000 + 100 + 1
    assert 900 < rt["period_p50_us"] < 1100
    assert "truth.pen_tip_m" not in res.record and meta["master"] == "master"


def test_an_exception_in_the_step_switches_both_devices_off(fake_hd, monkeypatch):
    orig = TeleopStep.compute

    def boom(self, j, theta):
        if j == 200:
            raise RuntimeError("injected")
        return orig(self, j, theta)

    monkeypatch.setattr(TeleopStep, "compute", boom)
    with pytest.raises(RuntimeError, match="injected"):
        _teleop(fake_hd, 1.0, "python")
    fake_hd.assert_off("master", "slave")


def test_an_exception_in_the_main_thread_while_the_c_tick_runs_switches_both_off(fake_hd, monkeypatch):
    from bilateral_il.runtime import hdservo
    from bilateral_il.runtime.hdservo import HdRun

    if hdservo.available():  # (the Python session's main thread is the test above)
        pytest.skip(hdservo.available())

    def boom(self, s):
        time.sleep(0.5)
        assert fake_hd.force_enabled("master")  # it was really running with force on
        raise RuntimeError("injected")

    monkeypatch.setattr(HdRun, "_wait", boom)
    with pytest.raises(RuntimeError, match="injected"):
        _teleop(fake_hd, 2.0, "c")
    fake_hd.assert_off("master", "slave")


def test_a_watchdog_stop_holds_then_switches_off(fake_hd, tick):
    from bilateral_il.control import ControllerConfig, FourChannelBilateral
    from bilateral_il.runtime.hdservo import HdRun

    lib = hdapi.HDLibrary(fake_hd.path)
    plant = TouchPlant(["master", "slave"], lib)
    wd = WatchdogConfig(joint_min_rad=(-0.1, -0.6, -2.7), joint_max_rad=(0.1, 1.6, 0.3))
    cc = ControllerConfig(torque_limit_nm=(0.35,) * 3)
    ss = SessionSettings(duration_s=3.0)
    if tick == "c":
        res = HdRun(plant, FourChannelBilateral(cc, 1), wd, ss).run()
    else:
        res = Session(plant, TeleopStep(cc, wd, 3000), ss).run()
    assert res.ended_by == "watchdog"
    assert "joint 1 limit exceeded" in res.stop_reason
    assert res.ticks < 3000 and res.ticks == int(round(res.stop_time_s * 1000)) + 200 + 1
    fake_hd.assert_off("master", "slave")


@pytest.mark.parametrize("problem, match", [("FAKE_HD_UNCALIBRATED", "not calibrated"),
                                            ("FAKE_HD_MOVING", "hold both still")])  # fmt: skip
def test_checks_before_start_refuse_with_one_line(fake_hd, monkeypatch, problem, match, tick):
    monkeypatch.setenv(problem, "slave")
    fake_hd.reset()
    with pytest.raises(UserError, match=match) as exc:
        _teleop(fake_hd, 1.0, tick)
    assert "\n" not in str(exc.value)
    assert fake_hd.frames("master") == 100  # it never left the priming phase
    fake_hd.assert_off("master", "slave")


def test_a_missing_device_is_refused_before_anything_moves(fake_hd, tick):
    with pytest.raises(UserError, match="'other' not found"):
        realtime_teleop("touch", TeleopSettings(duration_s=1.0), H45, 0, "master", "other", fake_hd.path,
                        tick=tick)  # fmt: skip
    fake_hd.assert_off("master")


class _HoldPolicy:
    """Predicts the slave stays where it is (M̂ = S_res with τ mirrored); optionally slow or failing."""

    kind = "s2sm"

    def __init__(self, sleep_s: float = 0.0, fail_at: int = -1) -> None:
        self.sleep_s, self.fail_at = sleep_s, fail_at

    def reset(self, batch_size):
        self.k = 0

    def step(self, s_res, m_prev=None):
        self.k += 1
        if self.k == self.fail_at:
            raise ValueError("broken model")
        if self.sleep_s:
            time.sleep(self.sleep_s)
        m_hat = s_res.copy()
        m_hat[:, 6:] *= -1
        return s_res.copy(), m_hat


def _run(fake_hd, policy, duration_s=1.5, tick="c", latency_ms=5):
    settings = RunSettings(duration_s=duration_s, command="fb", policy_latency_ms=latency_ms)
    ss = SessionSettings(duration_s=duration_s)
    return realtime_run(policy, "touch", settings, H45, 0, "slave", fake_hd.path, ss, tick=tick)


def test_autonomous_run_on_the_slave_and_its_timing(fake_hd, tick):
    rr, res = _run(fake_hd, _HoldPolicy(), tick=tick)
    assert res.ended_by == "completed" and rr.meta["servo"] == ("C" if tick == "c" else "python")
    assert res.realtime["policy_misses"] == 0 and res.realtime["policy_requests"] == 75
    assert res.realtime["late_predictions"] <= 3  # δ = 5 ms: a quick policy meets it (the load aside)
    assert res.realtime["policy_latency_p99_ms"] < 20
    assert np.all(np.isfinite(rr.record["prediction.slave"][19:]))
    assert rr.meta["device"] == "touch" and "sim" not in rr.meta
    fake_hd.assert_off("slave")


def test_a_failing_policy_stops_the_slave_and_switches_it_off(fake_hd, tick):
    rr, res = _run(fake_hd, _HoldPolicy(fail_at=5), tick=tick)
    assert res.ended_by == "policy failure"
    assert rr.stop_reason == "policy raised ValueError: broken model"
    assert res.ticks < 1500
    fake_hd.assert_off("slave")


def test_a_slow_policy_counts_misses_while_the_servo_loop_keeps_its_period(fake_hd, tick):
    rr, res = _run(fake_hd, _HoldPolicy(sleep_s=0.03), duration_s=2.0, tick=tick)  # 30 ms > the 20 ms period
    rt = res.realtime
    assert res.ended_by == "completed"
    assert rt["policy_misses"] >= 20  # about every other request is late
    assert 900 < rt["period_p50_us"] < 1100  # the 1 kHz loop never waited for the policy
    assert rt["deadline_misses"] < 0.05 * rt["ticks"]
    fake_hd.assert_off("slave")


def test_collect_on_two_touch_devices_commits_one_prompted_episode_per_trial(fake_hd, tmp_path, monkeypatch):
    from bilateral_il.cli import main
    from bilateral_il.datasets import load_dataset

    answers = iter(["", "", "q"])
    prompts = []
    monkeypatch.setattr("builtins.input", lambda text: prompts.append(text) or next(answers))
    out = tmp_path / "data"
    code = main(["collect", "--device", "touch", "--master", "master", "--slave", "slave", "--libhd",
                 fake_hd.path, "--heights-mm", "45", "--trials-per-height", "3", "--duration-s", "0.5",
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    assert len(prompts) == 3 and "paper at 45 mm" in prompts[0]
    ds = load_dataset(out)
    assert len(ds.episodes) == 2
    ep = ds.episodes[1]
    assert ep.meta["paper_height_mm"] == 45 and ep.meta["device"] == "touch"
    assert ep.length == 500 and not [c for c in ep.columns if c.startswith("truth.")]
    fake_hd.assert_off("master", "slave")


def test_ctrl_c_in_a_touch_collect_keeps_the_committed_episodes_and_exits_130(fake_hd, tmp_path, monkeypatch):
    """Ctrl-C during the second prompted trial: that trial is not committed, the first stays,
    force ends off, and collect exits 130 as it does on the simulator."""
    import os
    import signal
    import threading

    from bilateral_il.cli import main
    from bilateral_il.datasets import load_dataset

    def answer(text: str) -> str:
        if text.startswith("trial 2/"):  # half a second into the second trial's 2 s
            threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
        return ""

    monkeypatch.setattr("builtins.input", answer)
    out = tmp_path / "data"
    code = main(["collect", "--device", "touch", "--master", "master", "--slave", "slave", "--libhd",
                 fake_hd.path, "--heights-mm", "45", "--trials-per-height", "3", "--duration-s", "2",
                 "--out", str(out)])  # fmt: skip
    assert code == 130
    assert len(load_dataset(out).episodes) == 1
    fake_hd.assert_off("master", "slave")


def test_a_real_time_loop_ended_by_sigterm_exits_143(monkeypatch, tmp_path):
    from bilateral_il.cli import main
    from bilateral_il.commands import collect as collect_cmd

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt("SIGTERM")

    monkeypatch.setattr(collect_cmd, "collect", stopped)
    assert main(["collect", "--device", "sim-realtime", "--out", str(tmp_path / "d"), "--heights-mm", "45",
                 "--trials-per-height", "1"]) == 143  # fmt: skip


def test_scheduler_jitter_is_lived_with_and_both_devices_end_off(fake_hd, monkeypatch, tick):
    """Every wake-up of the stand-in's scheduler comes 0-0.4 ms late, on an absolute schedule
    (``t0 + k·1 ms``, as OpenHaptics' servo loop keeps the device's clock): the session ends
    normally, 4ch holds, both devices end off, and the ticks keep that schedule.

    The schedule is checked as each tick's lateness against ``t0 + k·1 ms``, not as the median
    period. With iid wake-up delays the period is 1 ms plus the difference of two of them,
    symmetric about 1 ms (28 % of periods under 0.9 ms). A tick that stalls (the Python tick
    waits for the GIL while its holder is preempted on a loaded machine, or a garbage
    collection runs in the tick) is followed by a catch-up burst: the scheduler calls the ticks
    it owes back to back, each period only the tick's own work, until it is back on schedule.
    Measured with a full garbage collection holding the GIL mid-run: one 0.35 s stall in this
    1.5 s run pulled the median period to 930 µs, two to 730 µs (the flaky ``950 < p50`` of
    the long serial run saw 899 µs), while the mean period stayed 1000.2 µs and the median
    lateness 263 and 399 µs (202 µs without a stall). The median lateness stays within the
    jitter however the ticks are bunched, as long as the loop is on schedule most of the
    time; a loop at the wrong rate, one that loses or adds ticks, or a tick slower than the
    period drifts off linearly (1 % off is 16 ms by the end) and fails it."""
    monkeypatch.setenv("FAKE_HD_JITTER_US", "400")  # every tick wakes 0-0.4 ms late
    fake_hd.reset()
    res, _ = _teleop(fake_hd, 1.5, tick)
    rt = res.realtime
    assert res.ended_by == "completed"
    assert rt["period_max_us"] > 1200  # the jitter is there (periods of up to ~1.4 ms)
    starts_us = np.concatenate([[0.0], np.cumsum(res.periods_us)])
    late_us = starts_us - 1000.0 * np.arange(len(starts_us))
    late_us -= late_us.min()  # against the schedule of the earliest tick (the first may wake late)
    assert rt["ticks"] == 1500 + 100 + 1
    assert np.median(late_us) < 700  # on the 1 kHz schedule: within the 0.4 ms jitter (+ the tick)
    m, s = res.record["action"], res.record["observation.state"]
    assert np.sqrt(np.mean((m[:, :3] - s[:, :3]) ** 2)) < 0.02  # 4ch still holds the slave to the master
    fake_hd.assert_off("master", "slave")


def test_a_device_that_stops_answering_ends_the_session_with_force_off(fake_hd, monkeypatch, tick):
    monkeypatch.setenv("FAKE_HD_DEAD", "slave,700")  # after 0.7 s (priming included) every slave call fails
    fake_hd.reset()
    res, _ = _teleop(fake_hd, 2.0, tick)
    assert res.ended_by == "device error" and "HD error 0x0302" in res.stop_reason
    assert 400 < res.ticks < 700  # the record goes up to the failing tick
    assert not fake_hd.force_enabled("master") and not fake_hd.force_enabled("slave")
    assert fake_hd.last_torque_mnm("master") == [0.0, 0.0, 0.0]  # the one still answering got zero torque


def test_a_servo_loop_that_hangs_is_caught_by_the_main_thread_and_switched_off(fake_hd, monkeypatch, tick):
    monkeypatch.setenv("FAKE_HD_STALL_MS", "600")  # the scheduler stops calling the callback
    fake_hd.reset()
    t0 = time.perf_counter()
    res, _ = _teleop(fake_hd, 3.0, tick)
    assert res.ended_by == "servo stalled" and time.perf_counter() - t0 < 2.5
    assert 400 < res.ticks <= 600
    assert not fake_hd.force_enabled("master") and not fake_hd.force_enabled("slave")


def test_a_garbage_collection_beside_the_session_does_not_stall_the_tick(fake_hd, tick):
    """A full garbage collection in another thread (``gc.collect()``, which holds the GIL) mid-run
    does not stop the tick: the Python tick's session freezes the heap it starts with
    (``gc.freeze()``), so a collection scans only what the session made (without it one such
    collection stalled the Python tick 0.3 s with force on, past the 0.25 s stall watchdog,
    which needs the GIL too); the C tick needs no GIL."""
    import gc
    import threading

    junk = [[{"i": i}, [i]] for i in range(300_000)]  # a heap of the size a session runs beside
    done = threading.Event()

    def collect() -> None:
        time.sleep(0.6)
        for _ in range(3):
            gc.collect()
        done.set()

    side = threading.Thread(target=collect)
    side.start()
    res, _ = _teleop(fake_hd, 1.5, tick)
    side.join()
    assert done.is_set() and res.ended_by == "completed"
    assert (
        res.realtime["period_max_us"] < 60_000
    )  # no tick waits 60 ms (one collection scanned ~0.9 M objects)
    fake_hd.assert_off("master", "slave")
    del junk
