"""Diagnostics of a learned closed loop (docs/evaluation.md, "Diagnostics").

Three figures say how far a model is from what the execution path allows:

- :func:`step_slopes`: the *open-loop* slope of the predicted 20 ms step on the true one,
  per θ channel, teacher forced on validation demonstrations (the LSTM state running on
  over each whole episode, as at run time). For M̂ the step is ``θ̂_m[t+1] − θ_s[t]`` (the
  lead the model commands) against ``θ_m[t+1] − θ_s[t]``; for Ŝ it is
  ``θ̂_s[t+1] − θ_s[t]`` against ``θ_s[t+1] − θ_s[t]``. Both the forward slope (predicted on
  true, < 1 when the prediction is shrunk *or* when part of the true step is unpredictable)
  and the calibration slope (true on predicted, 1 for a calibrated conditional mean, > 1
  when the model under-steps) are given.
- the closed-loop θ1 period and amplitude ratios on the dev protocol (from
  :func:`~bilateral_il.execution.outputs.run_metrics`, printed by ``evaluate``);
- :func:`replay_baseline`: every demonstration's own S and M (20 ms samples) replayed
  through the same runner at its own height and start seed, scored by the same strict
  rule: what a perfect open-loop prediction of the demonstration gives.

:func:`hold_ratios` says, per channel, how much of a Table III variance (Ŝ[t] against
S_res[t]) is the 20 ms change itself: the variance of "the state 20 ms earlier" as the
prediction. A ratio near 1 means the model does no better than repeating the current
value there, so a conv/fb ratio of that channel mostly measures noise-like change.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from bilateral_il.signals import STATE_DIM, STEPS_PER_POLICY

#: Channel names of the 9-vector (DESIGN.md §2).
CHANNELS = ("theta1", "theta2", "theta3", "omega1", "omega2", "omega3", "tau1", "tau2", "tau3")


def _slope(pred: np.ndarray, true: np.ndarray) -> float:
    den = float(np.dot(true, true))
    return float(np.dot(pred, true) / den) if den > 0 else float("nan")


@dataclass(frozen=True)
class StepSlopes:
    """Slopes of the predicted 20 ms θ step on the true one (per joint 1..3)."""

    #: M̂ lead ``θ̂_m[t+1] − θ_s[t]`` regressed on the true lead (forward slope).
    master: tuple[float, float, float]
    #: True lead regressed on the predicted one (calibration slope; 1 = calibrated).
    master_calibration: tuple[float, float, float]
    #: Ŝ step on the true slave step (None for S2M).
    slave: tuple[float, float, float] | None
    #: Frames (20 ms steps) the slopes were computed on.
    n_steps: int

    def to_dict(self) -> dict[str, Any]:
        return {"master": list(self.master), "master_calibration": list(self.master_calibration),
                "slave": None if self.slave is None else list(self.slave),
                "n_steps": self.n_steps}  # fmt: skip


def step_slopes(model: Any, episodes: Sequence[Any], stride: int = STEPS_PER_POLICY) -> StepSlopes:
    """Open-loop step slopes of ``model`` (a :class:`~bilateral_il.policies.BilateralModel`
    or a loaded policy) on ``episodes`` (objects with ``.columns``), teacher forced.

    Every phase offset of every episode is used (``stride`` sequences per episode), the
    LSTM state running on over the whole sequence. SM2SM gets the recorded M as its input.
    """
    model = getattr(model, "model", model)
    if not episodes:
        raise ValueError("step_slopes needs at least one episode")
    pm, tm, ps, ts = [], [], [], []
    model.eval()
    for ep in episodes:
        s_full = np.asarray(ep.columns["observation.state"], dtype=np.float64)
        m_full = np.asarray(ep.columns["action"], dtype=np.float64)
        t = len(s_full) // stride
        if t < 2:
            continue
        s = torch.as_tensor(s_full[: t * stride].reshape(t, stride, STATE_DIM).transpose(1, 0, 2),
                            dtype=torch.float32)  # (stride, T, 9): one row per phase  # fmt: skip
        m = torch.as_tensor(m_full[: t * stride].reshape(t, stride, STATE_DIM).transpose(1, 0, 2),
                            dtype=torch.float32)  # fmt: skip
        with torch.no_grad():
            s_hat, m_hat, _ = model(s[:, :-1], m[:, :-1] if "m" in model.input_parts else None)
        th = s[:, :-1, :3].numpy()  # (stride, T-1, 3)
        tm.append((m[:, 1:, :3].numpy() - th).reshape(-1, 3))
        pm.append((m_hat[..., :3].numpy() - th).reshape(-1, 3))
        if s_hat is not None:
            ts.append((s[:, 1:, :3].numpy() - th).reshape(-1, 3))
            ps.append((s_hat[..., :3].numpy() - th).reshape(-1, 3))
    if not tm:
        raise ValueError("every episode is shorter than two policy steps")
    tm_a, pm_a = np.concatenate(tm), np.concatenate(pm)
    master = tuple(_slope(pm_a[:, j], tm_a[:, j]) for j in range(3))
    calib = tuple(_slope(tm_a[:, j], pm_a[:, j]) for j in range(3))
    slave = None
    if ps:
        ts_a, ps_a = np.concatenate(ts), np.concatenate(ps)
        slave = tuple(_slope(ps_a[:, j], ts_a[:, j]) for j in range(3))
    return StepSlopes(master, calib, slave, int(len(tm_a)))  # type: ignore[arg-type]


class BatchReplayPolicy:
    """Plays back one demonstration per environment: ``Ŝ[t+1], M̂[t+1]`` are its next
    20 ms samples of S and M (what a perfect open-loop prediction would give).

    ``kind`` is ``"s2sm"`` so both the conv and the fb command apply. It ignores what it
    measures.
    """

    kind = "s2sm"

    def __init__(self, slaves: Sequence[np.ndarray], masters: Sequence[np.ndarray],
                 stride: int = STEPS_PER_POLICY) -> None:  # fmt: skip
        t = min(len(x) for x in slaves) // stride
        self.slave = np.stack(
            [np.asarray(x, dtype=float)[: t * stride : stride] for x in slaves]
        )  # (B, T, 9)
        self.master = np.stack([np.asarray(x, dtype=float)[: t * stride : stride] for x in masters])
        self._k = 0

    def reset(self, batch_size: int) -> None:
        if batch_size != len(self.slave):
            raise ValueError(f"this replay holds {len(self.slave)} demonstrations, not {batch_size}")
        self._k = 0

    def subset(self, envs: Sequence[int]) -> BatchReplayPolicy:
        """The replay of the demonstrations ``envs`` only (a batch of their own)."""
        out = object.__new__(BatchReplayPolicy)
        out.slave, out.master, out._k = self.slave[list(envs)], self.master[list(envs)], 0
        return out

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None):
        i = min(self._k + 1, self.slave.shape[1] - 1)
        self._k += 1
        return self.slave[:, i].copy(), self.master[:, i].copy()


@dataclass(frozen=True)
class ReplayRow:
    """The replay baseline with one command: strict and loose successes and medians."""

    command: str
    n: int
    strict: int
    loose: int
    period_ratio: float | None
    amplitude_ratio: float | None
    rows: tuple[dict, ...] = ()

    def to_dict(self, with_rows: bool = False) -> dict[str, Any]:
        d = {"command": self.command, "n": self.n, "strict": self.strict, "loose": self.loose,
             "period_ratio": self.period_ratio, "amplitude_ratio": self.amplitude_ratio}  # fmt: skip
        if with_rows:
            d["rows"] = list(self.rows)
        return d


def median_fidelity(rows: Sequence[dict], key: str) -> float | None:
    """Median of one fidelity figure over ``run_metrics`` rows that have it (None: none has)."""
    vals = [r["fidelity"].get(key) for r in rows if isinstance(r.get("fidelity"), dict)]
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    return float(np.median(vals)) if vals else None


def replay_baseline(episodes: Sequence[Any], references: dict, commands: Sequence[str] = ("conv", "fb"),
                    settings: Any = None, task: Any = None) -> list[ReplayRow]:  # fmt: skip
    """Replay every demonstration's own S and M through the runner (its height, its seed).

    ``episodes`` need ``paper_height_mm`` and ``seed`` in their meta (collect writes
    both); ``references`` are the checkpoint's (or :func:`~bilateral_il.evaluation.
    fidelity.references_by_height`'s) per-height references of the strict rule.
    ``settings`` is a :class:`~bilateral_il.execution.runner.RunSettings` whose command
    is replaced by each of ``commands`` (default: ``task``'s, the runner's defaults for the
    arcs); ``task`` (a :class:`~bilateral_il.tasks.Task`, default the arcs) judges the runs.
    """
    from dataclasses import replace

    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.task import HeightSchedule
    from bilateral_il.tasks import get_task

    eps = [e for e in episodes if "paper_height_mm" in e.meta and "seed" in e.meta]
    if not eps:
        raise ValueError("no episode has paper_height_mm and seed in its metadata")
    task = task or get_task()
    base = settings or RunSettings.for_task(task)
    duration = min(base.duration_s, min(len(e.columns["observation.state"]) for e in eps) / 1000.0)
    out = []
    for c in commands:
        st = replace(base, command=c, duration_s=duration)
        policy = BatchReplayPolicy(
            [e.columns["observation.state"] for e in eps], [e.columns["action"] for e in eps]
        )
        conditions = [
            HeightSchedule.constant(float(e.meta["paper_height_mm"]), e.meta.get("surface")) for e in eps
        ]
        res = run_autonomous(policy, conditions,
                             [int(e.meta["seed"]) for e in eps], st)  # fmt: skip
        rows = [task.judge(r, references) for r in res]
        out.append(ReplayRow(c, len(rows), int(sum(r["success"] for r in rows)),
                             int(sum(r["loose"]["success"] for r in rows)),
                             median_fidelity(rows, "theta1_period_ratio"),
                             median_fidelity(rows, "theta1_amplitude_ratio"),
                             tuple(rows)))  # fmt: skip
    return out


def hold_ratios(records: Sequence[dict[str, np.ndarray]], stride: int = STEPS_PER_POLICY) -> dict[str, float]:
    """Per channel: V(Ŝ[t] − S_res[t]) / V(S_res[t − 20 ms] − S_res[t]) over the runs (V: mean square).

    The numerator is the Table III variance (eqs. 16–18: the prediction made one policy
    step earlier for the instant t); the denominator is the same variance of "repeat the
    state of 20 ms earlier". Near 1 (or above): the model predicts that channel no better
    than repeating its current value, so a conv/fb ratio of it measures the channel's own
    20 ms noise-like change more than the command.
    """
    num = np.zeros(STATE_DIM)
    den = np.zeros(STATE_DIM)
    for rec in records:
        s_hat = np.asarray(rec["prediction.slave"])
        s_res = np.asarray(rec["observation.state"])
        idx = np.arange(2 * stride - 1, len(s_hat), stride)
        idx = idx[np.all(np.isfinite(s_hat[idx]), axis=1)]
        if len(idx) < 2:
            continue
        e = s_hat[idx] - s_res[idx]
        h = s_res[idx - stride] - s_res[idx]
        num += (e**2).sum(axis=0)  # the paper's V is a mean square (eqs. 16-18), not centred
        den += (h**2).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(den > 0, num / den, np.nan)
    return {name: float(v) for name, v in zip(CHANNELS, r, strict=True)}
