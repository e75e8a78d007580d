"""Autonomous execution: the loop with scripted policies (no training needed)."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.evaluation.metrics import success
from bilateral_il.execution.replay import ReplayPolicy
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.task import DrawingTask, HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


@pytest.fixture(scope="module")
def demo():
    recs, _ = run_teleop([HeightSchedule.constant(45)], [7], TeleopSettings(duration_s=13.0))
    return recs[0]


def test_replaying_a_demonstration_draws_through_a_and_b(demo):
    # motion copying: the demonstration's master trajectory as the conv command reproduces it
    policy = ReplayPolicy(demo["observation.state"], demo["action"])
    (res,) = run_autonomous(policy, [HeightSchedule.constant(45)], [3], RunSettings(command="conv"))
    assert res.stop_reason == ""
    ok = success(res.record, DrawingTask())
    assert ok.success, ok.reason
    # the slave follows the command: θ error at the policy ticks stays small after contact
    s, cmd = res.record["observation.state"], res.record["command.state"]
    assert np.sqrt(np.mean((s[3000:, :3] - cmd[3000:, :3]) ** 2)) < 0.02


class _NanForEnv0:
    kind = "s2sm"

    def reset(self, batch_size):
        self.b = batch_size

    def step(self, s_res, m_prev=None):
        s_hat = s_res.copy()
        m_hat = s_res.copy()
        m_hat[:, 6:] *= -1
        s_hat[0] = np.nan
        m_hat[0] = np.nan
        return s_hat, m_hat


def test_nan_policy_is_stopped_by_the_watchdog_and_the_rest_of_the_batch_runs():
    results = run_autonomous(_NanForEnv0(), [HeightSchedule.constant(45)] * 2, [0, 1],
                             RunSettings(duration_s=0.5, command="fb"))  # fmt: skip
    assert results[0].stop_reason.startswith("non-finite")
    assert results[0].meta["stop_time_s"] == 0.0
    assert results[1].stop_reason == ""
    # the stopped env is held safely: its motor torque is the damped hold, finite
    assert np.all(np.isfinite(results[0].record["control.tau_motor_s"]))
    assert not success(results[0].record, DrawingTask(), results[0].stop_reason).success


class _Raising:
    kind = "s2sm"

    def reset(self, batch_size):
        pass

    def step(self, s_res, m_prev=None):
        raise RuntimeError("boom")


def test_a_policy_that_raises_ends_the_episode_instead_of_crashing():
    (res,) = run_autonomous(_Raising(), [HeightSchedule.constant(45)], [0],
                            RunSettings(duration_s=0.2, command="conv"))  # fmt: skip
    assert "boom" in res.stop_reason


def test_s2m_with_command_feedback_is_refused():
    class S2M(_NanForEnv0):
        kind = "s2m"

    with pytest.raises(UserError, match="fb"):
        run_autonomous(S2M(), [HeightSchedule.constant(45)], [0], RunSettings(command="fb"))


def test_height_schedule_moves_the_paper_during_the_run(demo):
    policy = ReplayPolicy(demo["observation.state"], demo["action"])
    sched = HeightSchedule.parse("45,31@1")
    (res,) = run_autonomous(policy, [sched], [0], RunSettings(duration_s=1.5))
    h = res.record["truth.paper_height_m"][:, 0]
    assert h[999] == pytest.approx(0.045) and h[1000] == pytest.approx(0.031)


class _Offset:
    """Ŝ = a constant c (so Ŝ − S_res is known from the record), M̂ = a constant m0."""

    kind = "s2sm"

    def __init__(self, c, m0):
        self.c, self.m0 = c, m0

    def reset(self, batch_size):
        self.b = batch_size

    def step(self, s_res, m_prev=None):
        return np.tile(self.c, (self.b, 1)), np.tile(self.m0, (self.b, 1))


@pytest.mark.parametrize("lead", [False, True])
@pytest.mark.parametrize("hold", ["linear", "zoh"])
@pytest.mark.parametrize("lpf_rate", ["control", "policy"])
def test_command_feedback_in_the_loop_follows_eqs_12_to_15(lpf_rate, hold, lead):
    from bilateral_il.execution.runner import start_theta
    from bilateral_il.operator.virtual_operator import OperatorConfig

    theta0 = start_theta([HeightSchedule.constant(45)], [5], OperatorConfig(), DrawingTask())[0]
    m0 = np.concatenate([theta0 + [0.01, 0.0, 0.0], np.zeros(3), [0.0, -0.02, 0.0]])
    c = np.concatenate([theta0 + [0.005, 0.0, 0.0], np.zeros(3), [0.0, 0.03, 0.0]])
    k_lpf = 0.5
    settings = RunSettings(duration_s=0.2, command="fb", lpf_k=k_lpf, lpf_rate=lpf_rate, command_hold=hold,
                           lpf_lead=lead)  # fmt: skip
    # the hold's lead: the 1 ms LPF's delay on a ramp, K / (1 - K) frames (linear hold only)
    lead_frames = k_lpf / (1 - k_lpf) if lead and lpf_rate == "control" and hold == "linear" else 0.0
    (res,) = run_autonomous(_Offset(c, m0), [HeightSchedule.constant(45)], [5], settings)
    rec = res.record
    s_meas = rec["observation.state"]
    d = np.concatenate([np.ones(6), -np.ones(3)])  # + for θ, ω (eqs. 12, 13), − for τ (eq. 14)
    rest = np.concatenate([theta0, np.zeros(6)])  # the command before the first policy step
    y = y_policy = None
    target = prev = rest
    for k in range(len(s_meas)):
        if k % 20 == 0:
            s_res = rest if k == 0 else s_meas[k - 1]
            x = m0 + (d * (c - s_res) if k > 0 else 0.0)  # no Ŝ[t] yet at the first tick
            if lpf_rate == "policy":
                y_policy = x if y_policy is None else k_lpf * y_policy + (1 - k_lpf) * x
                x = y_policy
            prev, target = target, x  # the commands for frames k - 1 and k + 19
        # linear: frame k + j gets the command for its own instant; zoh: the target from k on
        w = min((20 + lead_frames) / 20, (k % 20 + 1 + lead_frames) / 20)
        x_now = prev + w * (target - prev) if hold == "linear" else target
        if lpf_rate == "control":
            y = x_now if y is None else k_lpf * y + (1 - k_lpf) * x_now  # eq. 15 every 1 ms
        else:
            y = x_now
        np.testing.assert_allclose(rec["command.state"][k], y, rtol=0, atol=1e-12)


@pytest.mark.parametrize("k_lpf", [0.5, 0.8])
def test_with_the_lead_the_filtered_command_reaches_each_frames_own_instant_on_a_ramp(k_lpf):
    """On a steady ramp (predictions on a line), eq. 15 at 1 ms delays the linear hold by
    K / (1 - K) frames; with ``lpf_lead`` the filtered command is the ramp at its own instant."""
    from bilateral_il.execution.kernel import PolicyKernel

    period, slope = 20, np.linspace(0.001, 0.009, 9)  # per frame
    errors = {}
    for lead in (False, True):
        s = RunSettings(command="fb", lpf_k=k_lpf, lpf_lead=lead)
        kern = PolicyKernel(type("P", (), {"kind": "s2sm"})(), s, np.zeros((1, 3)))
        first, worst = True, 0.0
        for step in range(40):  # the prediction of step n is for frame 20 n + 19
            kern.update(None, (slope * (period * step + period - 1))[None], np.zeros((1, 9)))
            for phase in range(period):
                frame = period * step + phase
                cmd = kern.frame_command(phase, first)
                first = False
                if step >= 10:  # the filter's start has died out
                    worst = max(worst, float(np.max(np.abs(cmd[0] - slope * frame))))
        errors[lead] = worst
    delay = k_lpf / (1 - k_lpf)
    assert errors[False] == pytest.approx(delay * slope.max(), rel=1e-6)  # lags K/(1-K) frames
    assert errors[True] < 1e-9  # on time


class _CopyInputOverReplay:
    """Ŝ = the input S_res (a "next = current" slave predictor); M̂ replays a demonstration."""

    kind = "s2sm"

    def __init__(self, replay):
        self.replay = replay

    def reset(self, batch_size):
        self.replay.reset(batch_size)

    def step(self, s_res, m_prev=None):
        _, m_hat = self.replay.step(s_res, m_prev)
        return s_res.copy(), m_hat


def test_prediction_is_recorded_for_its_own_instant_so_a_copying_policy_scores_persistence(demo):
    # Issue 8: prediction.slave at frame t is the Ŝ made one policy step earlier FOR t. A
    # policy that copies its input predicts S[t] = S_res[t - 20 ms], so eqs. 16-18 must give
    # the 20 ms persistence error, not ~0 (which pairing Ŝ[t + 20 ms] with frame t gives).
    from bilateral_il.execution.outputs import policy_ticks, run_metrics

    policy = _CopyInputOverReplay(ReplayPolicy(demo["observation.state"], demo["action"]))
    (res,) = run_autonomous(policy, [HeightSchedule.constant(45)], [3], RunSettings(duration_s=3.0))
    rec = res.record
    s, s_hat = rec["observation.state"], rec["prediction.slave"]
    ticks = policy_ticks(rec)
    assert ticks[0] == 19 and np.all(np.diff(ticks) == 20)
    later = ticks[1:]  # the first prediction was made from the rest state, not a recorded frame
    np.testing.assert_array_equal(s_hat[later], s[later - 20])
    v = np.asarray(run_metrics(res, DrawingTask())["variances"])
    persistence = np.mean((s[later] - s[later - 20]) ** 2, axis=0)
    np.testing.assert_allclose(v, np.mean((s[ticks] - s_hat[ticks]) ** 2, axis=0))
    assert np.all(v[:3] > 0.5 * persistence[:3])  # the θ channels: the persistence error, not 0
    # the old pairing (the prediction at the frame it was made) scores only 1 ms of motion
    old = np.mean((s[later - 19, 0] - s_hat[later, 0]) ** 2)
    assert v[0] > 50 * old > 0


def _random_policy(seed: int):
    import torch

    from bilateral_il.policies import Policy, make_config, make_model

    model = make_model(
        make_config("s2sm", hidden_size=8, autoregression=1), torch.Generator().manual_seed(seed)
    )
    return Policy(model, {})


def test_equal_seeds_give_bit_identical_runs_and_the_seed_matters():
    """The runner with a real (untrained) LSTM policy: same seeds, same records, bit for bit."""
    import torch

    settings = RunSettings(duration_s=0.6, command="fb")
    runs = []
    for seeds in ([4, 9], [4, 9], [5, 9]):
        torch.manual_seed(len(runs))  # the global torch seed must not matter
        runs.append(run_autonomous(_random_policy(0), [HeightSchedule.constant(45)] * 2, seeds, settings))
    (a0, a1), (b0, b1), (c0, c1) = runs
    for x, y in ((a0, b0), (a1, b1), (a1, c1)):  # env 1 has seed 9 in every batch
        assert x.record.keys() == y.record.keys()
        for k in x.record:
            assert np.array_equal(x.record[k], y.record[k], equal_nan=True), k
    assert not np.array_equal(a0.record["truth.theta_s"], c0.record["truth.theta_s"])  # seed 4 vs 5
