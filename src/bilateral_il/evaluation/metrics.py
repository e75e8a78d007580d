"""Evaluation metrics (DESIGN.md §9): task success, variances, amplitudes, 4ch figures.

All functions read episode records, ``dict[str, np.ndarray]`` with the column names of
:data:`bilateral_il.signals.COLUMNS`, each ``(T, k)`` at 1 kHz. Success is decided from the
simulator's ground truth (``truth.*``) only, never from the robot's estimates.

Equation numbers are the paper's, counted in print order: (1)–(2) 4ch goals, (3)–(5)
conventional command, (6)–(8) error relations, (9)–(11) their rearrangement, (12)–(14)
command feedback, (15) LPF, (16)–(18) variances ``V_θ, V_ω, V_τ``, (19)–(21) variance
ratios, (22) total ratio.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from bilateral_il.signals import CONTROL_PERIOD_S, OMEGA, STATE_NAMES, TAU, THETA
from bilateral_il.task import DrawingTask

__all__ = [
    "AmplitudeDifference",
    "MIN_CONTACT_FRACTION",
    "StrokePasses",
    "SuccessResult",
    "VarianceRatios",
    "amplitude_and_mean",
    "amplitude_difference",
    "bilateral_metrics",
    "contact_mask",
    "first_touchdown_index",
    "stroke_passes",
    "success",
    "variance_ratios",
    "variances",
]

#: Fraction of the time after first touchdown the pen must stay on the paper.
MIN_CONTACT_FRACTION = 0.8
#: Percentiles used for the amplitude (see :func:`amplitude_and_mean`).
AMPLITUDE_PERCENTILES = (5.0, 95.0)


# --------------------------------------------------------------------------- contact


def contact_mask(record: dict[str, np.ndarray], task: DrawingTask) -> np.ndarray:
    """``(T,)`` bool: pen on the paper (``truth.contact_force_n > task.contact_force_min_n``)."""
    force = np.asarray(record["truth.contact_force_n"], dtype=np.float64).reshape(-1)  # (T,)
    return np.nan_to_num(force, nan=0.0) > task.contact_force_min_n


def first_touchdown_index(record: dict[str, np.ndarray], task: DrawingTask) -> int | None:
    """Index of the first frame in contact with the paper, or None if it never touches."""
    idx = np.flatnonzero(contact_mask(record, task))
    return int(idx[0]) if idx.size else None


# --------------------------------------------------------------------------- success


@dataclass(frozen=True)
class StrokePasses:
    """When the pen, in contact, passed A and B.

    A *pass* is a maximal run of consecutive frames in which the pen is in contact and its
    tip is within ``task.pass_tolerance_m`` (horizontal distance) of the point; its time is
    the frame of closest approach in that run.
    """

    a_index: np.ndarray
    """Frame indices of the passes through A, increasing."""
    b_index: np.ndarray
    """Frame indices of the passes through B, increasing."""
    dt_s: float = CONTROL_PERIOD_S

    @property
    def a_s(self) -> np.ndarray:
        """Times of the passes through A (s)."""
        return self.a_index * self.dt_s

    @property
    def b_s(self) -> np.ndarray:
        """Times of the passes through B (s)."""
        return self.b_index * self.dt_s

    def alternating_passes(self) -> list[tuple[int, str]]:
        """``(frame, "A" | "B")`` in time order, repeats of the same point merged (first kept)."""
        events = sorted([(int(i), "A") for i in self.a_index] + [(int(i), "B") for i in self.b_index])
        seq: list[tuple[int, str]] = []
        for i, label in events:
            if not seq or seq[-1][1] != label:
                seq.append((i, label))
        return seq

    def alternating(self) -> str:
        """Pass sequence in time order with repeats of the same point merged, e.g. ``"ABAB"``."""
        return "".join(label for _, label in self.alternating_passes())


def _passes(near: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Closest-approach index of every maximal run of True in ``near``."""
    edges = np.diff(np.concatenate([[0], near.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return np.array([s + int(np.argmin(dist[s:e])) for s, e in zip(starts, stops, strict=True)],
                    dtype=np.int64)  # fmt: skip


def stroke_passes(
    pen_tip_xy: np.ndarray,
    in_contact: np.ndarray,
    task: DrawingTask,
    dt_s: float = CONTROL_PERIOD_S,
) -> StrokePasses:
    """Find when the pen, touching the paper, passes within tolerance of A and of B.

    Parameters
    ----------
    pen_tip_xy : ndarray, shape (T, 2)
        Pen tip position in the desk frame (m), ground truth.
    in_contact : ndarray of bool, shape (T,)
        Whether the pen touches the paper in each frame.
    task : DrawingTask
        Points A, B and ``pass_tolerance_m``.
    dt_s : float
        Frame period (s).

    Returns
    -------
    StrokePasses
        Indices (and times) of the passes through A and through B.
    """
    xy = np.asarray(pen_tip_xy, dtype=np.float64)  # (T, 2)
    contact = np.asarray(in_contact, dtype=bool).reshape(-1)  # (T,)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] != contact.shape[0]:
        raise ValueError(f"pen_tip_xy must be (T, 2) with T = len(in_contact), got {xy.shape}")
    out = []
    for point in (task.point_a_m, task.point_b_m):
        dist = np.linalg.norm(xy - point, axis=1)  # (T,)
        dist = np.where(np.isfinite(dist), dist, np.inf)
        out.append(_passes(contact & (dist <= task.pass_tolerance_m), dist))
    return StrokePasses(a_index=out[0], b_index=out[1], dt_s=dt_s)


@dataclass(frozen=True)
class SuccessResult:
    """Whether an episode drew the task, and why not if it did not."""

    success: bool
    reason: str
    """One sentence: what succeeded, or which criterion failed."""
    passes_a: int
    """Passes through A counted alternately (repeats without B in between count once)."""
    passes_b: int
    """Passes through B counted alternately."""
    contact_fraction: float
    """Fraction of the frames after first touchdown in contact (0 if it never touches)."""
    strokes: int
    """Strokes drawn: changes between A and B in the alternating pass sequence."""
    passes: StrokePasses | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {
            "success": self.success,
            "reason": self.reason,
            "passes_a": self.passes_a,
            "passes_b": self.passes_b,
            "contact_fraction": self.contact_fraction,
            "strokes": self.strokes,
        }


def success(
    record: dict[str, np.ndarray],
    task: DrawingTask,
    stopped_reason: str = "",
    min_contact_fraction: float = MIN_CONTACT_FRACTION,
) -> SuccessResult:
    """Decide task success from ground truth (DESIGN.md §9).

    An episode succeeds when all of these hold:

    1. no safety stop (``stopped_reason == ""``);
    2. the pen touches the paper, and is in contact for at least ``min_contact_fraction``
       (80 %) of the frames from the first touchdown to the end;
    3. in contact, it passes A and B alternately, each at least ``task.min_strokes`` times
       (the sequence of passes with repeats merged, e.g. ``ABABAB``, holds at least
       ``min_strokes`` A's and as many B's).

    Parameters
    ----------
    record : dict of str to ndarray
        Episode record with ``truth.pen_tip_m`` (T, 3) and ``truth.contact_force_n`` (T, 1).
    task : DrawingTask
        Points, tolerances, contact threshold and the stroke count.
    stopped_reason : str
        The watchdog's reason, ``""`` if the episode was not stopped.
    min_contact_fraction : float
        Required contact fraction after first touchdown.

    Returns
    -------
    SuccessResult
    """
    contact = contact_mask(record, task)  # (T,)
    tip = np.asarray(record["truth.pen_tip_m"], dtype=np.float64)  # (T, 3)
    passes = stroke_passes(tip[:, :2], contact, task)
    seq = passes.alternating()
    n_a, n_b = seq.count("A"), seq.count("B")
    strokes = max(0, len(seq) - 1)
    td = first_touchdown_index(record, task)
    frac = float(contact[td:].mean()) if td is not None else 0.0

    def result(ok: bool, reason: str) -> SuccessResult:
        return SuccessResult(ok, reason, n_a, n_b, frac, strokes, passes)

    if stopped_reason:
        return result(False, f"safety stop: {stopped_reason}")
    if td is None:
        return result(False, "the pen never touched the paper")
    if frac < min_contact_fraction:
        return result(
            False,
            f"the pen left the paper: in contact {frac:.0%} of the time after touchdown "
            f"(needs {min_contact_fraction:.0%})",
        )
    if n_a < task.min_strokes or n_b < task.min_strokes:
        return result(
            False,
            f"too few alternating passes: A {n_a}, B {n_b} (needs {task.min_strokes} each, "
            f"within {task.pass_tolerance_m * 1e3:g} mm, in contact)",
        )
    return result(
        True,
        f"drew {strokes} strokes through A and B ({n_a} A, {n_b} B), "
        f"in contact {frac:.0%} of the time after touchdown",
    )


# --------------------------------------------------------------------------- variances


def variances(s_res: np.ndarray, s_hat: np.ndarray) -> np.ndarray:
    """Mean squared difference between the measured and predicted slave state, eqs. 16–18.

    ``V_c = (1/T) Σ_t (S_res[t, c] − Ŝ[t, c])²`` for every channel ``c`` of
    ``[θ1 θ2 θ3 ω1 ω2 ω3 τ1 τ2 τ3]`` (the paper calls it a variance; it is the mean square
    of the prediction error, not centred).

    Parameters
    ----------
    s_res : ndarray, shape (T, 9)
        Measured slave state ``S_res[t]``, up to the step the autonomous operation ended.
    s_hat : ndarray, shape (T, 9)
        Prediction ``Ŝ[t]`` for the same times (made one policy step earlier). Give one
        sample per policy step (20 ms), e.g. the frames at which a prediction applies.

    Returns
    -------
    ndarray, shape (9,)
        ``V`` per channel, averaged over the frames where both values are finite (NaN
        before the first prediction is skipped); NaN for a channel with no such frame.
    """
    s_res = np.asarray(s_res, dtype=np.float64)
    s_hat = np.asarray(s_hat, dtype=np.float64)
    if s_res.shape != s_hat.shape or s_res.ndim != 2 or s_res.shape[1] != len(STATE_NAMES):
        raise ValueError(f"s_res and s_hat must both be (T, 9), got {s_res.shape}, {s_hat.shape}")
    sq = (s_res - s_hat) ** 2  # (T, 9)
    valid = np.isfinite(sq)
    n = valid.sum(axis=0)
    total = np.where(valid, sq, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


@dataclass(frozen=True)
class VarianceRatios:
    """Variance ratios conv/fb of the paper's Table III, eqs. 19–22.

    A ratio above 1 means command feedback reduced the difference between ``Ŝ`` and
    ``S_res``.
    """

    theta: float
    """``V_θ^ratio``, eq. 19."""
    omega: float
    """``V_ω^ratio``, eq. 20."""
    tau: float
    """``V_τ^ratio``, eq. 21."""
    total: float
    """``V_total^ratio = V_θ^ratio + V_ω^ratio + V_τ^ratio``, eq. 22 (a sum, as printed)."""

    @property
    def mean(self) -> float:
        """Mean of the three ratios, ``total / 3``: the value Table III prints as V_total.

        Every row of the paper's Table III has ``V_total`` equal to the mean, not the sum
        of eq. 22, of its three ratios (e.g. N = 1, 70 mm: (2.03 + 1.20 + 2.08) / 3 = 1.77).
        """
        return self.total / 3.0

    def to_dict(self) -> dict:
        return {"theta": self.theta, "omega": self.omega, "tau": self.tau, "total": self.total,
                "mean": self.mean}  # fmt: skip


def variance_ratios(v_conv: np.ndarray, v_fb: np.ndarray) -> VarianceRatios:
    """Variance ratios conv/fb, eqs. 19–22.

    ``V_θ^ratio = (1/3) Σ_i V_θi^conv / V_θi^fb`` (likewise ω, τ), and
    ``V_total^ratio = V_θ^ratio + V_ω^ratio + V_τ^ratio``.

    Parameters
    ----------
    v_conv, v_fb : ndarray, shape (9,)
        :func:`variances` of the conventional and the feedback run.

    Returns
    -------
    VarianceRatios
    """
    v_conv = np.asarray(v_conv, dtype=np.float64).reshape(-1)
    v_fb = np.asarray(v_fb, dtype=np.float64).reshape(-1)
    if v_conv.shape != (9,) or v_fb.shape != (9,):
        raise ValueError(f"v_conv and v_fb must be (9,), got {v_conv.shape}, {v_fb.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        r = v_conv / v_fb  # (9,)
    theta, omega, tau = (float(np.mean(r[s])) for s in (THETA, OMEGA, TAU))
    return VarianceRatios(theta=theta, omega=omega, tau=tau, total=theta + omega + tau)


# --------------------------------------------------------------------------- amplitude


def amplitude_and_mean(x: np.ndarray) -> tuple[float, float]:
    """Amplitude and mean of a periodic signal such as θ1 or τ1 (paper Sec. IV-E).

    ``amplitude = (P95(x) − P5(x)) / 2``, half the spread between the 5th and 95th
    percentiles: half the peak-to-peak value, made robust to spikes and to the noise on
    the peaks. For a sine ``A sin(ωt) + c`` over whole periods this is
    ``A · sin(0.45 π) = 0.98769 A``; for a square wave it is exactly ``A``. The same
    estimator is used for the training and the autonomous data, so their difference is
    what it measures. ``mean`` is the plain mean. Non-finite samples are ignored.

    Parameters
    ----------
    x : ndarray, shape (T,)

    Returns
    -------
    (float, float)
        ``(amplitude, mean)`` in the unit of ``x``; NaNs if ``x`` has no finite sample.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan")
    lo, hi = np.percentile(x, AMPLITUDE_PERCENTILES)
    return float((hi - lo) / 2.0), float(np.mean(x))


@dataclass(frozen=True)
class AmplitudeDifference:
    """Amplitude and mean of one channel, autonomous run vs. training data (fig. ``fig:integ``)."""

    channel: str
    amplitude_run: float
    amplitude_train: float
    """Mean of the training records' amplitudes."""
    mean_run: float
    mean_train: float
    """Mean of the training records' means."""

    @property
    def amplitude_abs_diff(self) -> float:
        """``|amplitude_run − amplitude_train|``: the bar of the paper's amplitude figure."""
        return abs(self.amplitude_run - self.amplitude_train)

    @property
    def mean_abs_diff(self) -> float:
        """``|mean_run − mean_train|``."""
        return abs(self.mean_run - self.mean_train)


def _channel_index(channel: str | int) -> int:
    if isinstance(channel, int | np.integer):
        return int(channel)
    aliases = {n.split("_")[0]: i for i, n in enumerate(STATE_NAMES)}  # "theta1" → 0
    if channel in STATE_NAMES:
        return STATE_NAMES.index(channel)
    if channel in aliases:
        return aliases[channel]
    raise ValueError(f"unknown channel {channel!r}; use one of {', '.join(STATE_NAMES)}")


def _slave_channel(record: dict[str, np.ndarray], c: int, task: DrawingTask | None) -> np.ndarray:
    x = np.asarray(record["observation.state"], dtype=np.float64)[:, c]  # (T,)
    if task is not None:
        td = first_touchdown_index(record, task)
        if td is not None:
            x = x[td:]
    return x


def amplitude_difference(
    train_records: Sequence[dict[str, np.ndarray]],
    run_record: dict[str, np.ndarray],
    channel: str | int,
    task: DrawingTask | None = None,
    from_touchdown: bool = True,
) -> AmplitudeDifference:
    """Compare a channel's amplitude and mean in an autonomous run with the training data.

    The paper computes the amplitude and mean of θ1 and τ1 of the slave (``observation.state``)
    in the training data and in the autonomous run at 45 mm, and plots the absolute
    difference of the amplitudes (figure ``fig:integ``).

    Parameters
    ----------
    train_records : sequence of records
        Training demonstrations (e.g. those at the same paper height).
    run_record : record
        The autonomous episode.
    channel : str or int
        ``"theta1_rad"`` / ``"theta1"``, ``"tau1_nm"`` / ``"tau1"``, any state name, or index.
    task : DrawingTask, optional
        Contact threshold for the touchdown; default ``DrawingTask()``.
    from_touchdown : bool
        Use only the frames from each record's first touchdown (the drawing phase, without
        the approach); the whole record if it never touches or if False.

    Returns
    -------
    AmplitudeDifference
    """
    if not train_records:
        raise ValueError("amplitude_difference needs at least one training record")
    c = _channel_index(channel)
    task_used = (task or DrawingTask()) if from_touchdown else None
    train = [amplitude_and_mean(_slave_channel(r, c, task_used)) for r in train_records]
    amp_run, mean_run = amplitude_and_mean(_slave_channel(run_record, c, task_used))
    return AmplitudeDifference(
        channel=STATE_NAMES[c],
        amplitude_run=amp_run,
        amplitude_train=float(np.mean([a for a, _ in train])),
        mean_run=mean_run,
        mean_train=float(np.mean([m for _, m in train])),
    )


# --------------------------------------------------------------------------- 4ch figures


def _rms(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def bilateral_metrics(
    record: dict[str, np.ndarray],
    touchdown_index: int | None,
    task: DrawingTask | None = None,
) -> dict[str, float | None]:
    """Figures of merit of a 4ch bilateral (teleoperated) episode, goals eqs. 1–2.

    Parameters
    ----------
    record : record
        Needs ``observation.state``, ``action``, ``truth.tau_paper_s``,
        ``truth.contact_force_n``.
    touchdown_index : int or None
        First frame in contact (:func:`first_touchdown_index`); None if it never touched.
    task : DrawingTask, optional
        Contact threshold; default ``DrawingTask()``.

    Returns
    -------
    dict
        ``sync_position_rms_rad``: RMS of ``θ_m − θ_s`` over all joints and the frames
        from touchdown (eq. 1); ``force_sum_rms_nm``: RMS of ``τ_m + τ_s`` over all joints
        during contact (eq. 2); ``force_sum_ratio``: that over the RMS of ``τ_s`` during
        contact; ``rfob_rel_error``: RMS of ``τ_res_s − truth.tau_paper_s`` over the RMS of
        ``truth.tau_paper_s``, joints 2–3, during contact; ``contact_fraction``: frames in
        contact from touchdown on; ``touchdown_time_s``. A value that is undefined (no
        touchdown, no contact) is None, so the dict is JSON-safe.
    """
    task = task or DrawingTask()
    s = np.asarray(record["observation.state"], dtype=np.float64)  # (T, 9)
    m = np.asarray(record["action"], dtype=np.float64)  # (T, 9)
    tau_paper = np.asarray(record["truth.tau_paper_s"], dtype=np.float64)  # (T, 3)
    contact = contact_mask(record, task)  # (T,)
    out: dict[str, float | None] = dict.fromkeys(
        ("sync_position_rms_rad", "force_sum_rms_nm", "force_sum_ratio", "rfob_rel_error",
         "contact_fraction", "touchdown_time_s"))  # fmt: skip
    if touchdown_index is None:
        return out
    td = int(touchdown_index)
    out["touchdown_time_s"] = td * CONTROL_PERIOD_S
    out["sync_position_rms_rad"] = _rms(m[td:, THETA] - s[td:, THETA])
    out["contact_fraction"] = float(contact[td:].mean()) if contact[td:].size else None
    if contact.any():
        tau_m, tau_s = m[contact, TAU], s[contact, TAU]  # (Tc, 3)
        out["force_sum_rms_nm"] = _rms(tau_m + tau_s)
        rms_s = _rms(tau_s)
        if out["force_sum_rms_nm"] is not None and rms_s:
            out["force_sum_ratio"] = out["force_sum_rms_nm"] / rms_s
        err = _rms(tau_s[:, 1:] - tau_paper[contact, 1:])
        ref = _rms(tau_paper[contact, 1:])
        if err is not None and ref:
            out["rfob_rel_error"] = err / ref
    return out
