"""Writing a letter: a cursive "e" in one stroke on paper at an unknown height (docs/tasks.md).

The field's later bilateral papers write characters (arXiv 2411.12255, 2602.06620); unlike
the arcs, the path is not periodic: the model must know where in the letter it is, and
the pen must stay on the paper, pressing, for the whole stroke at a height it was not
shown.

**The demonstrator.** :class:`LetterOperator` is the arcs' virtual operator (the same hand
impedance, descent, force regulation on what is felt, reaction delay, tremor), whose
intended point follows the letter instead of the swing: from the start point it writes
:func:`letter_path` (a bar to the right that bends up into a counter-clockwise loop, over
the bar and down its left side, (1.6 + 1.4π)a long with the loop radius a = ``size_m``) in
``period_s`` seconds (drawn per trial) on a minimum-jerk time law, then holds the pen still
on the paper at the end point until the episode ends. The letter's x axis is the desk's
+y (the joint-1 swing), its y axis the desk's −x.

Why the loop turns 1.4π (``loop_pi``; 2026-12-22, docs/tasks.md): the former letter's loop
turned 1.6π and ended 6 mm above its own bar, heading back into it; a learned policy (ACT,
dev protocol) mostly did not stop there but wrote on into a second loop, the slow end
looking like the letter's slow beginning. The letter now ends 13 mm from any earlier part
of it. ``lift_m`` (off by default) lifts the pen at the end instead, a variant that made
the policy worse (the settle after touchdown and the pause before the lift look alike).

**The judge** (ground truth, :func:`judge_letter`): the *ink path* is the pen tip in contact
from the first touchdown; the *stroke* ends at the last frame the tip moves faster than
:data:`MOVING_M_S` on the paper (in contact: a pen held in the air trembles, writing nothing).
Strict success needs, against the demonstrations at the nearest training height: no safety
stop; contact for at least :data:`MIN_CONTACT` of the stroke;
the discrete Fréchet distance between the run's stroke and the demonstrations' mean stroke
(both shifted to start at their touchdown point, resampled at :data:`PATH_POINTS` instants)
at most :data:`MAX_FRECHET_MM`; the stroke's duration within :data:`DURATION_TOLERANCE` of
the demonstrations'. Loose success: the pen touched and stayed on the paper for
:data:`MIN_CONTACT` of the stroke, and the ink is at least half the demonstrated length.
The thresholds were chosen on the demonstrations (docs/tasks.md, "letter").
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
from bilateral_il.operator.virtual_operator import OperatorConfig, VirtualOperator
from bilateral_il.signals import CONTROL_PERIOD_S
from bilateral_il.task import TEST_HEIGHTS_MM, TRAIN_HEIGHTS_MM
from bilateral_il.tasks.base import Task, register_task

#: Points of the resampled strokes (the reference's path and a run's, for the Fréchet distance).
PATH_POINTS = 120
#: Tip speed [m/s] above which the pen counts as moving (the stroke's end is the last such frame
#: in contact: a pen held in the air after the letter trembles faster than this, writing nothing).
MOVING_M_S = 0.004
#: Largest discrete Fréchet distance [mm] between a run's stroke and the demonstrations' mean.
MAX_FRECHET_MM = 4.0
#: Largest relative difference of the stroke's duration from the demonstrations' mean.
DURATION_TOLERANCE = 0.25
#: Smallest fraction of the stroke's frames in contact.
MIN_CONTACT = 0.95


@dataclass(frozen=True)
class LetterOperatorConfig(OperatorConfig):
    """The arcs' operator ranges, and the letter: ``period_s`` is the writing time per trial."""

    period_s: tuple[float, float] = (5.5, 6.5)
    """Time [s] to write the letter (uniform per trial), from the end of the settling pause."""
    size_m: float = 0.012
    """Loop radius a of the "e" [m] (the letter is about 2a wide and 2a high)."""
    loop_pi: float = 1.4
    """How far the loop turns after the bar's bend, in units of π (the demonstrator of before
    2026-12-22: 1.6, whose end pointed back into its own bar 6 mm away)."""
    lift_m: float = 0.0
    """How far [m] the hand's intended height rises at the letter's end (the pen lifts off the
    paper and is held still above it); 0: the pen rests on the paper at the end point (the
    demonstrator of before 2026-12-22)."""
    lift_pause_s: float = 0.2
    """Pause [s] on the paper at the end point before the lift."""
    lift_s: float = 0.5
    """Duration [s] of the lift (minimum jerk)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.loop_pi) and 0.5 <= self.loop_pi <= 1.8):
            raise ValueError(f"loop_pi must be between 0.5 and 1.8, got {self.loop_pi}")
        if not (np.isfinite(self.lift_m) and 0.0 <= self.lift_m <= 0.03):
            raise ValueError(f"lift_m must be between 0 and 0.03 m, got {self.lift_m}")
        if not (0.0 <= self.lift_pause_s <= 5.0 and 0.05 <= self.lift_s <= 5.0):
            raise ValueError(f"lift_pause_s must be in [0, 5] s and lift_s in [0.05, 5] s, got "
                             f"{self.lift_pause_s}, {self.lift_s}")  # fmt: skip
        if not (np.isfinite(self.size_m) and 0.002 <= self.size_m <= 0.03):
            raise ValueError(f"size_m must be between 0.002 and 0.03 m, got {self.size_m}")
        if not (0 < self.period_s[0] <= self.period_s[1] <= 60):
            raise ValueError(f"period_s (the writing time) must be a range in (0, 60] s, got {self.period_s}")

    @staticmethod
    def operator_class() -> type:
        return LetterOperator


def letter_path(size_m: float, points: int = 2001, loop_pi: float = 1.4) -> np.ndarray:
    """The "e" as ``(points, 2)`` positions [m] from its start, equally spaced in arc length.

    Curvature 0 along a bar of length 1.2a, rising linearly to 1/a over 0.4a (a smooth
    turn of 0.2 rad, no corner), then a loop of curvature 1/a turning ``loop_pi``·π more;
    the letter is (1.6 + ``loop_pi``·π)a long and turns ``loop_pi``·π + 0.2 rad
    counter-clockwise in all (the default 1.4: it ends heading down the loop's left side,
    13 mm above its bar).
    """
    a = float(size_m)
    bar, ramp = 1.2 * a, 0.4 * a
    loop = loop_pi * np.pi * a  # at curvature 1/a: loop_pi·π after the ramp's own turn of ramp / (2a)
    length = bar + ramp + loop
    s = np.linspace(0.0, length, 20001)
    kappa = np.clip((s - bar) / ramp, 0.0, 1.0) / a
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))])
    d = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(0.5 * (d[1:] + d[:-1]) * np.diff(s)[:, None], axis=0)])
    u = np.linspace(0.0, length, points)
    return np.stack([np.interp(u, s, xy[:, 0]), np.interp(u, s, xy[:, 1])], axis=-1)


def min_jerk(u: np.ndarray) -> np.ndarray:
    """The minimum-jerk time law ``10u³ − 15u⁴ + 6u⁵`` on ``u`` clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10 + u * (-15 + 6 * u))


class LetterOperator(VirtualOperator):
    """The virtual operator writing :func:`letter_path` instead of swinging (module docstring)."""

    def __init__(self, trials, paper_height_m, config=None, task=None, period_s: float = 0.001) -> None:
        config = config if config is not None else LetterOperatorConfig()
        super().__init__(trials, paper_height_m, config, task, period_s)
        self._path = letter_path(
            getattr(config, "size_m", LetterOperatorConfig.size_m),
            loop_pi=getattr(config, "loop_pi", LetterOperatorConfig.loop_pi),
        )  # (P, 2)
        c = trials.center_rad
        # letter x = desk +y-ish (tangent of the arc at the start), letter y = desk −x (radial in)
        self._ex = np.stack([-np.sin(c), np.cos(c)], axis=-1)  # (B, 2)
        self._ey = -np.stack([np.cos(c), np.sin(c)], axis=-1)
        self._start_xy = self.start_point[:, :2].copy()
        self._lift = (getattr(config, "lift_m", 0.0), getattr(config, "lift_pause_s", 0.0),
                      getattr(config, "lift_s", 1.0))  # fmt: skip
        self._z_lift0 = np.full(self.batch_size, np.nan)  # intended height when the lift began

    def _intended_xy(self, tau: np.ndarray) -> np.ndarray:
        """Intended pen position ``(B, 2)`` at ``tau`` s after the settling pause."""
        s = min_jerk(tau / self.trials.period_s)  # (B,) fraction of the letter
        k = s * (len(self._path) - 1)
        i = np.minimum(k.astype(np.int64), len(self._path) - 2)
        f = (k - i)[:, None]
        local = self._path[i] * (1 - f) + self._path[i + 1] * f  # (B, 2)
        return self._start_xy + local[:, :1] * self._ex + local[:, 1:] * self._ey

    def _write_intended_xy(self, p_int, t, tau, tip_m, pen_tip_m) -> None:
        p_int[:, :2] = self._intended_xy(tau)
        lift_m, pause_s, lift_s = self._lift
        if lift_m > 0:  # the pen lifts off at the letter's end: the intended height rises, held
            u = (tau - self.trials.period_s - pause_s) / lift_s
            lifting = (u >= 0) & np.isfinite(self.draw_start_s)
            if lifting.any():
                self._z_lift0 = np.where(lifting & np.isnan(self._z_lift0), self.z_int, self._z_lift0)
                self.z_int = np.where(lifting, self._z_lift0 + lift_m * min_jerk(u), self.z_int)


# --------------------------------------------------------------------------- the judge


def discrete_frechet(p: np.ndarray, q: np.ndarray) -> float:
    """Discrete Fréchet distance between polylines ``p`` ``(n, 2)`` and ``q`` ``(m, 2)``
    (Eiter and Mannila 1994), by dynamic programming over the coupling table."""
    d = np.linalg.norm(p[:, None, :] - q[None, :, :], axis=-1)  # (n, m)
    n, m = d.shape
    ca = np.empty_like(d)
    ca[0, 0] = d[0, 0]
    ca[0, 1:] = np.maximum.accumulate(d[0, 1:].clip(min=d[0, 0]))
    ca[1:, 0] = np.maximum.accumulate(d[1:, 0].clip(min=d[0, 0]))
    for i in range(1, n):  # each row from the previous one: min over the three predecessors
        prev = ca[i - 1]
        best = np.minimum(prev[1:], prev[:-1])  # (m-1,) diagonal and from above
        row = ca[i]
        for j in range(1, m):
            row[j] = max(min(best[j - 1], row[j - 1]), d[i, j])
    return float(ca[n - 1, m - 1])


@dataclass(frozen=True)
class Stroke:
    """A record's written letter, from ground truth (all empty if the pen never touched)."""

    touched: bool
    path_m: np.ndarray
    """``(PATH_POINTS, 2)`` tip positions from touchdown to the stroke's end, equally spaced
    in time, relative to the touchdown point."""
    duration_s: float
    contact_fraction: float
    length_m: float
    force_n: np.ndarray
    """The normal force in contact during the stroke."""


def stroke(record: Mapping[str, np.ndarray], contact_force_min_n: float, end: int | None = None) -> Stroke:
    """The letter a record wrote (module docstring: the ink path and the stroke's end)."""
    force = np.nan_to_num(np.asarray(record["truth.contact_force_n"], dtype=np.float64).reshape(-1))
    tip = np.asarray(record["truth.pen_tip_m"], dtype=np.float64)[:, :2]
    end = len(force) if end is None else max(0, min(int(end), len(force)))
    contact = force[:end] > contact_force_min_n
    on = np.flatnonzero(contact)
    empty = np.zeros((0, 2))
    if on.size == 0:
        return Stroke(False, empty, 0.0, 0.0, 0.0, np.zeros(0))
    td = int(on[0])
    xy = tip[td:end]
    ok = np.all(np.isfinite(xy), axis=1)
    xy = xy[ok] if ok.any() else empty
    if len(xy) < 2:
        return Stroke(True, np.zeros((PATH_POINTS, 2)), 0.0, 1.0, 0.0, force[td:end][contact[td:end]])
    k = 50  # 50 ms moving average of the speed: the encoder-free truth still has tremor
    v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / CONTROL_PERIOD_S
    v = np.convolve(v, np.ones(k) / k, mode="same")
    inked = contact[td:end][ok][1:]  # the pen on the paper at the end of each step
    moving = np.flatnonzero((v > MOVING_M_S) & inked)  # writing: moving on the paper
    last = int(moving[-1]) + 1 if moving.size else 0
    xy = xy[: last + 1]
    t = np.linspace(0.0, len(xy) - 1, PATH_POINTS)
    path = np.stack([np.interp(t, np.arange(len(xy)), xy[:, j]) for j in range(2)], axis=-1) - xy[0]
    sl = slice(td, td + len(xy))
    seg_contact = contact[sl]
    return Stroke(
        True,
        path,
        (len(xy) - 1) * CONTROL_PERIOD_S,
        float(seg_contact.mean()) if seg_contact.size else 0.0,
        float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()),
        force[sl][seg_contact],
    )


def judge_letter(record: Mapping[str, np.ndarray], ref: Mapping[str, Any] | None, contact_force_min_n: float,
                 stop_reason: str | None = None, end: int | None = None) -> dict:  # fmt: skip
    """Strict (against ``ref``, a :func:`letter_reference`) and loose success, with figures."""
    st = stroke(record, contact_force_min_n, end)
    fig: dict[str, Any] = {
        "touched": st.touched,
        "duration_s": st.duration_s,
        "contact_fraction": st.contact_fraction,
        "ink_length_mm": 1e3 * st.length_m,
    }
    if ref is not None and st.touched and st.duration_s > 0:
        fig["frechet_mm"] = 1e3 * discrete_frechet(st.path_m, np.asarray(ref["path_m"]))
        fig["duration_ratio"] = st.duration_s / ref["duration_s"]
        fig["ink_length_ratio"] = st.length_m / ref["length_m"]
    stopped = f"stopped: {stop_reason}" if stop_reason else None
    if not st.touched:
        loose = (False, stopped or "the pen never touched the paper")
    elif st.contact_fraction < MIN_CONTACT:
        why = f"the pen left the paper: in contact {st.contact_fraction:.0%} of the stroke"
        loose = (False, stopped or f"{why} (needs {MIN_CONTACT:.0%})")
    elif ref is not None and st.length_m < 0.5 * ref["length_m"]:
        loose = (
            False,
            stopped or f"wrote {1e3 * st.length_m:.0f} mm of the {1e3 * ref['length_m']:.0f} mm letter",
        )
    else:
        loose = (stopped is None, stopped or f"wrote {1e3 * st.length_m:.0f} mm in contact")
    if ref is None:
        return {"loose": {"success": loose[0], "reason": loose[1]}, "strict": None, "fidelity": fig,
                "success": loose[0], "reason": loose[1]}  # fmt: skip
    lacking, failed = [], []
    if stopped:
        lacking.append(stopped)
        failed.append("safety_stop")
    if not st.touched or st.duration_s <= 0:
        lacking.append("no stroke was written" if st.touched else "the pen never touched the paper")
        failed.append("no_touchdown")
    else:
        if st.contact_fraction < MIN_CONTACT:
            lacking.append(f"in contact {st.contact_fraction:.0%} of the stroke (needs {MIN_CONTACT:.0%})")
            failed.append("contact")
        if fig["frechet_mm"] > MAX_FRECHET_MM:
            failed.append("path")
            lacking.append(f"path {fig['frechet_mm']:.1f} mm from the demonstrated letter (Fréchet; at most "
                           f"{MAX_FRECHET_MM:g} mm)")  # fmt: skip
        if abs(fig["duration_ratio"] - 1) > DURATION_TOLERANCE:
            failed.append("duration")
            took = f"stroke took {st.duration_s:.1f} s, {fig['duration_ratio']:.2f}x the demonstrations'"
            lacking.append(f"{took} {ref['duration_s']:.1f} s (within ±{DURATION_TOLERANCE:.0%})")
    ok = not lacking
    if ok:
        reason = (f"wrote the letter: {fig['frechet_mm']:.1f} mm from the demonstrations' (Fréchet), "
                  f"{st.duration_s:.1f} s, in contact {st.contact_fraction:.0%}")  # fmt: skip
    else:
        reason = "; ".join(lacking)
    strict = {"success": ok, "reason": reason, "failed": failed}
    return {"loose": {"success": loose[0], "reason": loose[1]}, "strict": strict, "fidelity": fig,
            "success": ok, "reason": reason}  # fmt: skip


def letter_reference(records: Sequence[Mapping[str, np.ndarray]], height_mm: float,
                     contact_force_min_n: float) -> dict:  # fmt: skip
    """What the demonstrations at one height wrote: their mean stroke, duration, length, force."""
    strokes = [s for s in (stroke(r, contact_force_min_n) for r in records) if s.touched and s.duration_s > 0]
    if not strokes:
        raise ValueError(f"no demonstration at {height_mm:g} mm touched the paper")
    force = np.concatenate([s.force_n for s in strokes])
    return {
        "height_mm": float(height_mm),
        "n_demos": len(strokes),
        "path_m": np.mean([s.path_m for s in strokes], axis=0).tolist(),
        "duration_s": float(np.mean([s.duration_s for s in strokes])),
        "length_m": float(np.mean([s.length_m for s in strokes])),
        "contact_fraction": float(np.mean([s.contact_fraction for s in strokes])),
        "force_mean_n": float(force.mean()) if force.size else None,
    }


@register_task
class LetterTask(Task):
    """A cursive "e" in one stroke on paper at an unknown height (module docstring)."""

    name = "letter"
    description = 'write a cursive "e" in one stroke'
    train_heights_mm = TRAIN_HEIGHTS_MM
    dev_heights_mm = DEV_HEIGHTS_MM
    test_heights_mm = TEST_HEIGHTS_MM
    sudden_schedules = ("45,31@4", "70,45@4")
    success_text = "write the letter in contact"
    summary_columns = (("fréchet", "frechet_mm"), ("dur", "duration_ratio"), ("ink", "ink_length_ratio"))
    rule_text = (
        f"Strict success: the run wrote the letter like the demonstrations (the discrete Fréchet "
        f"distance of its stroke from their mean ≤ {MAX_FRECHET_MM:g} mm, the stroke's duration within "
        f"±{DURATION_TOLERANCE:.0%}, in contact ≥ {MIN_CONTACT:.0%} of the stroke, no safety stop). "
        f"Loose success: the pen stayed on the paper ≥ {MIN_CONTACT:.0%} of the stroke and wrote at "
        "least half the demonstrated ink."
    )
    loose_text = "in contact, half the ink"
    fidelity_columns = (
        ("frechet_mm", "Fréchet distance (mm)", 1),
        ("duration_ratio", "duration ratio", 2),
        ("ink_length_ratio", "ink length ratio", 2),
        ("contact_fraction", "contact fraction", 2),
    )

    def operator_config(self) -> OperatorConfig:
        return LetterOperatorConfig()

    def references(self, episodes: Sequence[Any]) -> dict[str, dict] | None:
        thr = self.geometry().contact_force_min_n
        return self.references_per_height(episodes, lambda recs, h: letter_reference(recs, h, thr))

    def summarize(self, record: Mapping[str, Any]) -> dict:
        """The arcs' summary (the 4ch goals), with the letter's loose rule as its success."""
        return self.summary_with(
            record, judge_letter(record, None, self.geometry().contact_force_min_n), "letter"
        )

    def progress_text(self, summary: Mapping[str, Any]) -> str:
        f = summary["letter"]
        return f"ink {f['ink_length_mm']:.0f} mm in {f['duration_s']:.1f} s"

    def reference_from_dict(self, d: Mapping[str, Any]) -> dict:
        """A stored letter reference (``config.json``), checked (ValueError if unusable)."""
        path = np.asarray(d["path_m"], dtype=np.float64)
        if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.all(np.isfinite(path)):
            raise ValueError("path_m must be a list of finite (x, y) pairs")
        for k in ("duration_s", "length_m"):
            if not (isinstance(d[k], (int, float)) and np.isfinite(d[k]) and d[k] > 0):
                raise ValueError(f"{k} must be a positive number")
        return dict(d)

    def judge(self, result, references=None) -> dict:
        thr = self.geometry().contact_force_min_n
        return self.judged_run(
            result, references, lambda rec, ref, stop, end: judge_letter(rec, ref, thr, stop, end)
        )
