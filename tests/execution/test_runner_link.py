"""The policy-slave link in autonomous runs (RunSettings.link)."""

from __future__ import annotations

import numpy as np

from bilateral_il.control import LinkConfig
from bilateral_il.execution.replay import ReplayPolicy
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def test_the_slave_gets_every_command_one_link_delay_late():
    (demo,), _ = run_teleop([HeightSchedule.constant(45)], [7], TeleopSettings(duration_s=2.0))
    cmds = {}
    for d in (0, 4):
        policy = ReplayPolicy(demo["observation.state"], demo["action"])  # ignores what it measures
        settings = RunSettings(duration_s=2.0, command="conv", link=LinkConfig(delay_ms=d))
        (res,) = run_autonomous(policy, [HeightSchedule.constant(45)], [3], settings)
        assert res.meta["link"]["delay_ms"] == d
        cmds[d] = res.record["command.state"]
    np.testing.assert_array_equal(cmds[4][4:], cmds[0][:-4])
    # before the first command arrives the slave holds its start pose at rest
    np.testing.assert_array_equal(cmds[4][:4, 3:], 0.0)
    np.testing.assert_array_equal(cmds[4][:4, :3], np.repeat(cmds[4][:1, :3], 4, axis=0))
