"""Fidelity of an autonomous run to the demonstrations, and the strict success rule (DESIGN.md §9).

"Loose" success (:func:`bilateral_il.evaluation.metrics.success`) asks that the pen touch A
and B a few times. That accepts a swing twice the demonstrated amplitude or a pen pressing
far harder than any person did. The strict rule here asks that the robot did what the
demonstrations did: it compares every run with the demonstrations at the nearest training
height (:class:`Reference`), from the simulator's ground truth only.

All signals are read from the first touchdown (normal force above
``task.contact_force_min_n``) to the end of the run (or to the safety stop):

- θ1 amplitude: ``(P95 − P5) / 2`` of ``truth.theta_s[:, 0]`` (as
  :func:`~bilateral_il.evaluation.metrics.amplitude_and_mean`);
- θ1 period: median interval between upward crossings of θ1's median, with a hysteresis of
  ``HYSTERESIS_FRACTION`` (20 %) of the amplitude so that tremor does not count as a crossing;
- strokes: changes between A and B in the alternating pass sequence
  (:func:`~bilateral_il.evaluation.metrics.stroke_passes`), compared with the demonstrations'
  stroke rate times the run's own drawing time;
- the longest gap between consecutive passes (and from the last pass to the end), against the
  demonstrated period: a run that stops swinging halfway has a gap as long as the rest of it;
- normal force of the paper on the pen in contact: mean, RMS, P99;
- cycle shape error: every whole cycle of ``(θ1, θ2, θ3)`` (upward crossing to upward
  crossing) resampled to ``CYCLE_POINTS`` phases and compared with the demonstrations' mean
  cycle; θ2 and θ3 are compared about their cycle means (their level follows the paper
  height, which differs between a test height and the nearest training height), θ1 as is.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.evaluation.metrics import (
    amplitude_and_mean,
    contact_mask,
    first_touchdown_index,
    stroke_passes,
)
from bilateral_il.signals import CONTROL_PERIOD_S
from bilateral_il.task import DrawingTask

__all__ = [
    "CYCLE_POINTS",
    "Fidelity",
    "Reference",
    "StrictCriteria",
    "StrictResult",
    "cycles",
    "fidelity",
    "nearest_reference",
    "period_s",
    "reference_from_records",
    "references_by_height",
    "strict_success",
    "upward_crossings",
]

#: Hysteresis of the crossing detector, as a fraction of the signal's amplitude.
HYSTERESIS_FRACTION = 0.2
#: Phases per cycle in the cycle-shape comparison.
CYCLE_POINTS = 50


# --------------------------------------------------------------------------- signal helpers


def upward_crossings(x: np.ndarray, hysteresis_fraction: float = HYSTERESIS_FRACTION) -> np.ndarray:
    """Indices where ``x`` rises through its median (with hysteresis), ``(K,)`` int.

    A crossing is counted when ``x`` goes from below ``median − h`` to above ``median + h``,
    ``h = hysteresis_fraction · (P95 − P5) / 2``; its index is the last sample at or below
    the median before the rise.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.size < 3 or not np.all(np.isfinite(x)):
        finite = np.isfinite(x)
        if finite.sum() < 3:
            return np.zeros(0, dtype=np.int64)
        x = np.where(finite, x, np.interp(np.arange(x.size), np.flatnonzero(finite), x[finite]))
    level = float(np.median(x))
    lo, hi = np.percentile(x, (5.0, 95.0))
    h = hysteresis_fraction * (hi - lo) / 2.0
    if hi - lo <= 0:
        return np.zeros(0, dtype=np.int64)
    state = np.where(x > level + h, 1, np.where(x < level - h, -1, 0))  # (T,)
    idx = np.where(state != 0, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    filled = state[idx]  # last definite state at each sample (0 before the first)
    rises = np.flatnonzero((filled[1:] == 1) & (filled[:-1] == -1)) + 1  # first sample above
    below = x <= level
    out = []
    for r in rises:
        j = r - 1
        while j > 0 and not below[j]:
            j -= 1
        out.append(j)
    return np.asarray(out, dtype=np.int64)


def period_s(x: np.ndarray, dt_s: float = CONTROL_PERIOD_S) -> float:
    """Median interval between upward crossings (s); NaN with fewer than two crossings."""
    c = upward_crossings(x)
    return float(np.median(np.diff(c)) * dt_s) if c.size >= 2 else float("nan")


def cycles(theta: np.ndarray, points: int = CYCLE_POINTS) -> np.ndarray:
    """Whole cycles of ``theta`` ``(T, 3)``, cut at θ1's upward crossings: ``(C, points, 3)``."""
    theta = np.asarray(theta, dtype=np.float64)
    c = upward_crossings(theta[:, 0])
    out = []
    for a, b in zip(c[:-1], c[1:], strict=True):
        seg = theta[a : b + 1]  # (L, 3)
        if len(seg) < 4 or not np.all(np.isfinite(seg)):
            continue
        u = np.linspace(0.0, 1.0, len(seg))
        v = np.linspace(0.0, 1.0, points)
        out.append(np.stack([np.interp(v, u, seg[:, j]) for j in range(seg.shape[1])], axis=1))
    return np.asarray(out).reshape(-1, points, theta.shape[1])


def _centre_pitch(cyc: np.ndarray) -> np.ndarray:
    """θ2, θ3 about each cycle's mean (θ1 as is): the shape, not the height's offset."""
    out = cyc.copy()
    out[..., 1:] -= out[..., 1:].mean(axis=-2, keepdims=True)
    return out


@dataclass
class _Drawing:
    """The drawing phase of one record: from touchdown to the end (or the stop)."""

    theta: np.ndarray  # (T, 3) ground-truth slave angles
    force: np.ndarray  # (T,) normal force
    contact: np.ndarray  # (T,) bool
    strokes: int
    pass_index: np.ndarray  # (P,) alternating pass frames (relative to touchdown)
    duration_s: float
    touched: bool


def _drawing(record: Mapping[str, np.ndarray], task: DrawingTask, end: int | None = None) -> _Drawing:
    theta = np.asarray(record["truth.theta_s"], dtype=np.float64)
    force = np.nan_to_num(np.asarray(record["truth.contact_force_n"], dtype=np.float64).reshape(-1))
    contact = contact_mask(record, task)
    tip = np.asarray(record["truth.pen_tip_m"], dtype=np.float64)
    end = len(force) if end is None else max(0, min(int(end), len(force)))
    td = first_touchdown_index(record, task)
    if td is None or td >= end:
        z = np.zeros(0)
        return _Drawing(theta[:0], z, z.astype(bool), 0, z.astype(np.int64), 0.0, False)
    sl = slice(td, end)
    seq_idx = [i for i, _ in stroke_passes(tip[sl, :2], contact[sl], task).alternating_passes()]
    return _Drawing(
        theta[sl],
        force[sl],
        contact[sl],
        max(0, len(seq_idx) - 1),
        np.asarray(seq_idx, dtype=np.int64),
        (end - td) * CONTROL_PERIOD_S,
        True,
    )


# --------------------------------------------------------------------------- reference


@dataclass(frozen=True)
class Reference:
    """What the demonstrations at one paper height did (from ground truth)."""

    height_mm: float
    n_demos: int
    theta1_amplitude_rad: float
    """Mean over the demonstrations of the θ1 amplitude."""
    theta1_period_s: float
    """Mean over the demonstrations of the θ1 period."""
    stroke_rate_hz: float
    """Mean over the demonstrations of strokes per second of drawing time."""
    force_mean_n: float
    force_rms_n: float
    force_p99_n: float
    """Largest per-demonstration P99 of the normal force in contact: the top of their range."""
    contact_fraction: float
    cycle: tuple[tuple[float, float, float], ...] = field(repr=False, default=())
    """Mean demonstrated cycle of (θ1, θ2, θ3), ``CYCLE_POINTS`` phases (θ2, θ3 centred)."""

    def to_dict(self) -> dict:
        d = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in asdict(self).items()}
        d["cycle"] = [list(map(float, p)) for p in self.cycle]
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> Reference:
        d = {k: (float("nan") if v is None else v) for k, v in d.items()}  # JSON null = undefined
        d["cycle"] = tuple(tuple(float(v) for v in p) for p in d.get("cycle", ()))
        return cls(**d)

    @property
    def cycle_array(self) -> np.ndarray:
        return np.asarray(self.cycle, dtype=np.float64).reshape(-1, 3)


def reference_from_records(
    records: Sequence[Mapping[str, np.ndarray]], height_mm: float, task: DrawingTask | None = None
) -> Reference:
    """Summarise the demonstrations ``records`` (all at ``height_mm``) as a :class:`Reference`."""
    task = task or DrawingTask()
    if not records:
        raise ValueError("reference_from_records needs at least one demonstration")
    amps, periods, rates, fmean, frms, fp99, contact, cyc = [], [], [], [], [], [], [], []
    for rec in records:
        d = _drawing(rec, task)
        if not d.touched:
            continue
        amps.append(amplitude_and_mean(d.theta[:, 0])[0])
        periods.append(period_s(d.theta[:, 0]))
        rates.append(d.strokes / d.duration_s if d.duration_s > 0 else np.nan)
        f = d.force[d.contact]
        if f.size:
            fmean.append(float(f.mean()))
            frms.append(float(np.sqrt(np.mean(f**2))))
            fp99.append(float(np.percentile(f, 99)))
        contact.append(float(d.contact.mean()))
        c = cycles(d.theta)
        if len(c):
            cyc.append(_centre_pitch(c))
    if not amps:
        raise ValueError(f"no demonstration at {height_mm:g} mm touched the paper")
    mean_cycle = np.concatenate(cyc).mean(axis=0) if cyc else np.zeros((0, 3))
    nanmean = lambda v: float(np.nanmean(v)) if len(v) and np.any(np.isfinite(v)) else float("nan")  # noqa: E731
    return Reference(
        height_mm=float(height_mm),
        n_demos=len(amps),
        theta1_amplitude_rad=nanmean(amps),
        theta1_period_s=nanmean(periods),
        stroke_rate_hz=nanmean(rates),
        force_mean_n=nanmean(fmean),
        force_rms_n=nanmean(frms),
        force_p99_n=float(np.max(fp99)) if fp99 else float("nan"),
        contact_fraction=nanmean(contact),
        cycle=tuple(tuple(float(v) for v in p) for p in mean_cycle),
    )


def references_by_height(
    records: Sequence[Mapping[str, np.ndarray]],
    heights_mm: Sequence[float],
    task: DrawingTask | None = None,
) -> dict[float, Reference]:
    """One :class:`Reference` per distinct height, from demonstrations and their heights."""
    groups: dict[float, list] = {}
    for rec, h in zip(records, heights_mm, strict=True):
        groups.setdefault(round(float(h), 6), []).append(rec)
    return {h: reference_from_records(recs, h, task) for h, recs in sorted(groups.items())}


def nearest_reference(references: Mapping[float, Reference], height_mm: float) -> Reference:
    """The reference of the training height nearest to ``height_mm`` (ties: the lower one)."""
    if not references:
        raise ValueError("no demonstration references")
    h = min(references, key=lambda k: (abs(float(k) - height_mm), float(k)))
    return references[h]


# --------------------------------------------------------------------------- fidelity


@dataclass(frozen=True)
class Fidelity:
    """How one run compares with the demonstrations at the nearest training height."""

    reference_height_mm: float
    theta1_amplitude_rad: float
    theta1_amplitude_ratio: float
    """Run amplitude / demonstrations' mean amplitude (1 = as demonstrated)."""
    theta1_period_s: float
    theta1_period_ratio: float
    strokes: int
    strokes_expected: float
    """Demonstrated stroke rate times this run's drawing time."""
    stroke_ratio: float
    max_gap_periods: float
    """Longest time between consecutive passes (or from the last pass to the end), in
    demonstrated periods; about 0.5 for a steady swing through A and B."""
    contact_fraction: float
    force_mean_n: float
    force_rms_n: float
    force_p99_n: float
    force_p99_ratio: float
    """Run P99 force / the top of the demonstrations' range (their largest P99)."""
    cycle_rms_rad: float
    """RMS difference between the run's cycles and the demonstrations' mean cycle."""
    cycles: int
    drawing_time_s: float

    def to_dict(self) -> dict:
        return {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in asdict(self).items()
        }


def _nan_div(a: float, b: float) -> float:
    return float(a / b) if np.isfinite(a) and np.isfinite(b) and b != 0 else float("nan")


def fidelity(
    record: Mapping[str, np.ndarray],
    reference: Reference,
    task: DrawingTask | None = None,
    end_index: int | None = None,
) -> Fidelity:
    """Fidelity figures of one run against ``reference``; ``end_index`` cuts at a safety stop."""
    task = task or DrawingTask()
    d = _drawing(record, task, end_index)
    nan = float("nan")
    if not d.touched:
        return Fidelity(
            reference.height_mm, nan, nan, nan, nan, 0, nan, nan, nan, 0.0, nan, nan, nan, nan, nan, 0, 0.0
        )
    amp = amplitude_and_mean(d.theta[:, 0])[0]
    per = period_s(d.theta[:, 0])
    expected = reference.stroke_rate_hz * d.duration_s
    # gaps: between consecutive alternating passes and from the last one to the end
    ends = np.concatenate([d.pass_index, [len(d.force)]]) if d.pass_index.size else np.zeros(0)
    gap = float(np.max(np.diff(ends))) * CONTROL_PERIOD_S if ends.size >= 2 else d.duration_s
    f = d.force[d.contact]
    f_mean = float(f.mean()) if f.size else nan
    f_rms = float(np.sqrt(np.mean(f**2))) if f.size else nan
    f_p99 = float(np.percentile(f, 99)) if f.size else nan
    cyc = cycles(d.theta)
    ref_cycle = reference.cycle_array
    if len(cyc) and len(ref_cycle) == cyc.shape[1]:
        cycle_rms = float(np.sqrt(np.mean((_centre_pitch(cyc) - ref_cycle[None]) ** 2)))
    else:
        cycle_rms = nan
    return Fidelity(
        reference_height_mm=reference.height_mm,
        theta1_amplitude_rad=amp,
        theta1_amplitude_ratio=_nan_div(amp, reference.theta1_amplitude_rad),
        theta1_period_s=per,
        theta1_period_ratio=_nan_div(per, reference.theta1_period_s),
        strokes=d.strokes,
        strokes_expected=float(expected),
        stroke_ratio=_nan_div(d.strokes, expected),
        max_gap_periods=_nan_div(gap, reference.theta1_period_s),
        contact_fraction=float(d.contact.mean()),
        force_mean_n=f_mean,
        force_rms_n=f_rms,
        force_p99_n=f_p99,
        force_p99_ratio=_nan_div(f_p99, reference.force_p99_n),
        cycle_rms_rad=cycle_rms,
        cycles=len(cyc),
        drawing_time_s=d.duration_s,
    )


# --------------------------------------------------------------------------- strict success


@dataclass(frozen=True)
class StrictCriteria:
    """Thresholds of the strict success rule (DESIGN.md §9); each is a tolerance on a ratio."""

    min_stroke_ratio: float = 0.8
    """Strokes drawn ≥ this × the demonstrated rate over the same drawing time."""
    max_gap_periods: float = 0.75
    """No pause between passes (or after the last) longer than this many demonstrated
    periods; a steady swing passes every half period."""
    amplitude_tolerance: float = 0.15
    """θ1 amplitude within ± this fraction of the demonstrations'."""
    period_tolerance: float = 0.10
    """θ1 period within ± this fraction of the demonstrations'."""
    min_contact_fraction: float = 0.9
    """In contact for at least this fraction of the frames after touchdown."""
    max_force_ratio: float = 1.5
    """P99 normal force at most this × the top of the demonstrations' range."""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class StrictResult:
    """The strict verdict of one run: success, the failed criteria in words, the figures."""

    success: bool
    reason: str
    failed: tuple[str, ...]
    """Short names of the failed criteria: ``safety_stop``, ``no_touchdown``, ``contact``,
    ``strokes``, ``gap``, ``amplitude``, ``period``, ``force``."""
    fidelity: Fidelity

    def to_dict(self) -> dict:
        return {"success": self.success, "reason": self.reason, "failed": list(self.failed)}


def strict_success(
    record: Mapping[str, np.ndarray],
    reference: Reference,
    task: DrawingTask | None = None,
    stopped_reason: str = "",
    end_index: int | None = None,
    criteria: StrictCriteria | None = None,
) -> StrictResult:
    """Did the run draw like the demonstrations? Every criterion of :class:`StrictCriteria`.

    Parameters
    ----------
    record : episode record with ``truth.theta_s``, ``truth.pen_tip_m``,
        ``truth.contact_force_n`` at 1 kHz.
    reference : the demonstrations at the nearest training height.
    task : points A, B and the contact threshold.
    stopped_reason : the watchdog's reason (``""`` if not stopped); a stop fails the run.
    end_index : frame at which the run ended (the stop), None for its whole length.
    criteria : thresholds; default :class:`StrictCriteria`.
    """
    c = criteria or StrictCriteria()
    fid = fidelity(record, reference, task, end_index)
    fails: list[tuple[str, str]] = []
    if stopped_reason:
        fails.append(("safety_stop", f"safety stop: {stopped_reason}"))
    if fid.drawing_time_s == 0:
        fails.append(("no_touchdown", "the pen never touched the paper"))
        return StrictResult(False, "; ".join(t for _, t in fails), tuple(k for k, _ in fails), fid)

    def bad(x: float, ok: bool) -> bool:
        return not (np.isfinite(x) and ok)

    def lacking(run: float, demos: float, of_demos: str) -> str | None:
        """Why a ratio run/demos is undefined, in words (None: it is defined)."""
        if not np.isfinite(run):
            return "not measurable in this run"
        if not np.isfinite(demos):
            return f"nothing to compare with, {of_demos} is undefined"
        if demos == 0:
            return f"nothing to compare with, {of_demos} is zero"
        return None

    if fid.contact_fraction < c.min_contact_fraction:
        fails.append(
            (
                "contact",
                f"in contact {fid.contact_fraction:.0%} after touchdown (needs {c.min_contact_fraction:.0%})",
            )
        )
    # Each ratio's reason says in words where the run or the demonstrations lack the figure
    # (a short demonstration: no stroke rate, no period), never "nan".
    if bad(fid.stroke_ratio, fid.stroke_ratio >= c.min_stroke_ratio):
        why = lacking(float(fid.strokes), fid.strokes_expected, "the demonstrated stroke count")
        of = why or f"{fid.stroke_ratio:.0%} of the demonstrated {fid.strokes_expected:.1f}"
        fails.append(("strokes", f"{fid.strokes} strokes, {of} (needs {c.min_stroke_ratio:.0%})"))
    if bad(fid.max_gap_periods, fid.max_gap_periods <= c.max_gap_periods):
        # the run's longest pause is always measured (in s); the demonstrations' period may lack
        why = lacking(1.0, reference.theta1_period_s, "the demonstrations' θ1 period")
        gap = f"stopped drawing through A and B for {fid.max_gap_periods:.2f} periods"
        gap = f"longest pause in drawing through A and B: {why}" if why else gap
        fails.append(("gap", f"{gap} (at most {c.max_gap_periods:g})"))
    r = fid.theta1_amplitude_ratio
    if bad(r, abs(r - 1.0) <= c.amplitude_tolerance):
        why = lacking(
            fid.theta1_amplitude_rad, reference.theta1_amplitude_rad, "the demonstrations' amplitude"
        )
        what = f"θ1 amplitude: {why}" if why else f"θ1 amplitude {r:.2f}× the demonstrations'"
        fails.append(("amplitude", f"{what} (within ±{c.amplitude_tolerance:.0%})"))
    r = fid.theta1_period_ratio
    if bad(r, abs(r - 1.0) <= c.period_tolerance):
        why = lacking(fid.theta1_period_s, reference.theta1_period_s, "the demonstrations' period")
        what = f"θ1 period: {why}" if why else f"θ1 period {r:.2f}× the demonstrations'"
        fails.append(("period", f"{what} (within ±{c.period_tolerance:.0%})"))
    r = fid.force_p99_ratio
    if bad(r, r <= c.max_force_ratio):
        why = lacking(fid.force_p99_n, reference.force_p99_n, "the top of the demonstrations' range")
        what = (
            f"P99 force: {why}"
            if why
            else (f"P99 force {fid.force_p99_n:.2f} N, {r:.2f}× the top of the demonstrations' range")
        )
        fails.append(("force", f"{what} (at most {c.max_force_ratio:g}×)"))
    if fails:
        return StrictResult(False, "; ".join(t for _, t in fails), tuple(k for k, _ in fails), fid)
    return StrictResult(
        True,
        f"drew like the demonstrations: {fid.strokes} strokes ({fid.stroke_ratio:.0%}), θ1 "
        f"amplitude {fid.theta1_amplitude_ratio:.2f}×, period {fid.theta1_period_ratio:.2f}×, "
        f"contact {fid.contact_fraction:.0%}, P99 force {fid.force_p99_ratio:.2f}×",
        (),
        fid,
    )


def arc_references(episodes: Sequence[Any], geometry: DrawingTask | None = None) -> dict[str, dict] | None:
    """The arcs' references: :class:`~bilateral_il.evaluation.fidelity.Reference` per height
    of every episode with ground truth (``truth.*``) and ``paper_height_mm`` in its meta
    (train and validation episodes alike: both are demonstrations of the task); None when
    no episode has them (e.g. synthetic data). A height where no demonstration touched the
    paper is a :class:`UserError` naming it (never a silent None: runs would then be judged
    by the loose rule).
    """
    need = ("truth.theta_s", "truth.contact_force_n", "truth.pen_tip_m")
    usable = [
        e
        for e in episodes
        if all(c in e.columns for c in need) and "paper_height_mm" in getattr(e, "meta", {})
    ]
    if not usable:
        return None
    try:
        refs = references_by_height(
            [e.columns for e in usable], [e.meta["paper_height_mm"] for e in usable], task=geometry
        )
    except ValueError as exc:  # a height where no demonstration touched the paper
        raise UserError(
            f"{exc}: the strict success rule has no reference there; collect longer or more "
            "demonstrations at that height (or leave it out of the dataset)"
        ) from None
    return {f"{h:g}": r.to_dict() for h, r in refs.items()}
