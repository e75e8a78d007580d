"""The pair session under the LeRobot plugins: its 1 kHz record is our teleop's for the same seed,
and a session stopped early ends with the tick stopped and is recorded up to there."""

from __future__ import annotations

import time

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.episode import summarize
from bilateral_il.teleop.loop import TeleopSettings, run_teleop
from bilateral_il.teleop.pair import PairSession, PairSettings, attach, detach, session_of


def test_a_whole_session_is_our_teleop_bit_for_bit_and_so_are_its_4ch_figures(tmp_path) -> None:
    s = PairSettings(
        device="sim-realtime", duration_s=0.4, height_mm="31", seed=7, record_dir=str(tmp_path / "r")
    )
    session = PairSession(s)
    session.start()
    seen = []
    while session.running:
        seen.append(session.latest())
        time.sleep(0.02)
    result = session.stop()
    assert result.ended_by == "completed" and result.ticks == 400
    ref = run_teleop([HeightSchedule.parse("31")], [7], TeleopSettings(duration_s=0.4))[0][0]
    for c, v in ref.items():
        assert np.array_equal(result.record[c], v), c
    task = TeleopSettings().task
    assert summarize(result.record, task)["metrics"] == summarize(ref, task)["metrics"]
    # what a slower loop read is the record's row of that tick
    for got in seen:
        k = got["tick"] - 1
        assert np.array_equal(got["observation.state"], ref["observation.state"][k])
        assert np.array_equal(got["action"], ref["action"][k])
    assert (tmp_path / "r" / "summary.json").is_file()


def test_a_pair_starts_once_both_roles_attach_and_stops_at_the_first_detach() -> None:
    s = PairSettings(device="sim-realtime", duration_s=5.0, seed=1)
    assert attach("t-pair", "robot", "sim-realtime", s) is None
    with pytest.raises(UserError, match="different devices"):
        attach("t-pair", "teleop", "touch")
    session = attach("t-pair", "teleop", "sim-realtime")
    assert session is session_of("t-pair") and session.running
    time.sleep(0.05)
    detach("t-pair", "teleop")
    assert not session.running and session.result.ended_by == "stopped"
    assert 0 < session.result.ticks < 5000 and len(session.result.record["action"]) == session.result.ticks
    detach("t-pair", "robot")
    assert session_of("t-pair") is None


def test_bad_settings_are_one_line_errors() -> None:
    with pytest.raises(UserError, match="device must be one of"):
        PairSettings(device="sim")
    with pytest.raises(UserError, match="two different device names"):
        PairSettings(device="touch", master="a", slave="a")
    with pytest.raises(UserError, match="duration_s"):
        PairSettings(duration_s=0)
