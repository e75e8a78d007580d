"""The compiled slave loop of autonomous runs equals the Python runner, env by env, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il import kinematics
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.sim import fastloop
from bilateral_il.task import HeightSchedule

try:
    fastloop.library()
    HAVE_C = True
except OSError:
    HAVE_C = False
pytestmark = pytest.mark.skipif(not HAVE_C, reason="no C compiler for the compiled loop")


class Press:
    """Draws a small arc 4 mm below each paper's surface, pressing: the pen touches down."""

    kind = "s2sm"

    def __init__(self, heights_m: list[float], fail_at: int | None = None) -> None:
        self.h = np.asarray(heights_m)
        self.fail_at = fail_at

    def reset(self, batch_size: int) -> None:
        self.k = 0

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None):
        self.k += 1
        if self.k == self.fail_at:
            raise RuntimeError("diverged")
        yaw = 0.25 * np.sin(self.k * 0.06)
        b = len(s_res)
        tip = np.stack([np.full(b, 0.16 * np.cos(yaw)), np.full(b, 0.16 * np.sin(yaw)), self.h - 0.004], -1)
        m_hat = np.zeros((b, 9))
        m_hat[:, :3] = kinematics.inverse(tip)
        m_hat[:, 7] = 0.02
        return s_res + 1e-3, m_hat


class Runaway:
    """Swings joint 1 ever further: the watchdog stops it at the joint limit."""

    kind = "sm2sm"

    def reset(self, batch_size: int) -> None:
        self.k = 0

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None):
        self.k += 1
        m_hat = s_res.copy()
        m_hat[:, 0] += 0.03 * self.k
        m_hat[:, 6:] = 0.0
        return s_res.copy(), m_hat


def _compare(make_policy, heights_mm, seeds, settings):
    batch = run_autonomous(make_policy(slice(None)), [HeightSchedule.parse(h) for h in heights_mm], seeds,
                           settings, engine="c", threads=2)  # fmt: skip
    for i, (h, seed) in enumerate(zip(heights_mm, seeds, strict=True)):
        ref = run_autonomous(make_policy(slice(i, i + 1)), [HeightSchedule.parse(h)], [seed], settings,
                             engine="python")[0]  # fmt: skip
        assert ref.record.keys() == batch[i].record.keys()
        for name in ref.record:
            assert np.array_equal(ref.record[name], batch[i].record[name], equal_nan=True), name
        assert ref.meta == batch[i].meta and ref.stop_reason == batch[i].stop_reason
    return batch


@pytest.mark.parametrize(("command", "lead"), [("conv", False), ("fb", False), ("fb", True)])
def test_compiled_run_equals_python_run_per_env_with_contact(command, lead):
    heights = [0.019, 0.045, 0.070]
    batch = _compare(lambda sl: Press(heights[sl]), ["19", "45,40@0.6", "70"], [4, 8, 15],
                     RunSettings(duration_s=1.0, command=command, lpf_lead=lead))  # fmt: skip
    for r in batch:
        assert r.stop_reason == "" and r.record["truth.contact_force_n"].max() > 0.3


def test_compiled_run_equals_python_run_through_stops():
    """A watchdog stop (joint limit), zoh with the policy-rate LPF, and a policy that raises."""
    s = RunSettings(duration_s=1.2, command="fb", lpf_rate="policy", command_hold="zoh")
    batch = _compare(lambda sl: Runaway(), ["45", "31"], [1, 2], s)
    assert all(r.stop_reason.startswith("joint 1 limit exceeded") for r in batch)
    batch = _compare(lambda sl: Press([0.045, 0.045][sl], fail_at=7), ["45", "45"], [3, 9],
                     RunSettings(duration_s=0.3))  # fmt: skip
    assert all(r.stop_reason == "policy raised RuntimeError: diverged" for r in batch)
    assert batch[0].meta["stop_time_s"] == pytest.approx(0.12)
