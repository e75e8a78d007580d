"""Wiping: rub a marked region of a surface with a held force, on surfaces of different
heights and stiffness (docs/tasks.md, "wipe").

Bilateral control earns its place where force matters: the pen presses on a hard board, a
foam or a sponge (:data:`~bilateral_il.task.SURFACES`: the sponge gives about 5 mm more at
1 N than the board), at an unknown height, and the force must stay in a band while the
pen rubs the region clean. The field's papers wipe and erase at variable speed (arXiv
2412.03252, 2509.04737, 2411.12255); robosuite's Wipe task judges markers cleared under a
contact and a pressure threshold.

**The demonstrator** (:class:`WipeOperator`): the arcs' operator (hand impedance, descent
until the felt force says contact, force regulation on what is felt, reaction delay,
tremor) rubbing side to side across the region (the yaw swing of ``period_s`` and
``amplitude_rad``, drawn per trial) while the rub's radius sweeps slowly in and out
(``sweep_m`` about the arc's radius, period ``sweep_period_s``), so the strokes cover the
region; it regulates the pressing force by feel on every surface.

**The judge** (ground truth, :func:`judge_wipe`): the region is :data:`REGION_YAW_RAD` ×
:data:`REGION_RADIAL_M` about the arc, in cells of :data:`CELL_M`; a cell is wiped when the
pen, pressing with at least :data:`WIPE_FORCE_N`, passes within :data:`CELL_M` / 2 · √2 of
its centre. Strict: no safety stop; coverage ≥ :data:`MIN_COVERAGE`; the normal force in
the band :data:`FORCE_BAND_N` for ≥ :data:`MIN_IN_BAND` of the contact time (from 0.5 s
after touchdown); strokes (the yaw's crossings of its centre) at ≥ 80 % of the
demonstrations' rate at the nearest training height. Loose: in contact ≥ 90 % of the time
after touchdown and coverage ≥ 50 %. The thresholds were set on the demonstrations
(docs/tasks.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
from bilateral_il.operator.virtual_operator import OperatorConfig, VirtualOperator
from bilateral_il.signals import CONTROL_PERIOD_S
from bilateral_il.task import TEST_HEIGHTS_MM, TRAIN_HEIGHTS_MM, DrawingTask
from bilateral_il.tasks.base import Task, register_task

#: The region's half-extent in yaw [rad] about the arc's centre, and in radius [m].
REGION_YAW_RAD = 0.15
REGION_RADIAL_M = 0.008
#: Side of a region cell [m].
CELL_M = 0.004
#: Normal force [N] from which the pen wipes a cell it passes over.
WIPE_FORCE_N = 0.5
#: The force band [N] the contact force must stay in, and for what share of the contact time.
FORCE_BAND_N = (0.6, 1.8)
MIN_IN_BAND = 0.8
#: Share of the region's cells a successful run wipes.
MIN_COVERAGE = 0.9
#: Strokes per second at least this share of the demonstrations' rate.
MIN_STROKE_RATIO = 0.8
#: Settling after touchdown [s] that the force band does not judge (the landing's transient).
SETTLE_S = 0.5


@dataclass(frozen=True)
class WipeOperatorConfig(OperatorConfig):
    """The arcs' operator ranges with a faster, narrower rub and a slow radial sweep."""

    period_s: tuple[float, float] = (1.0, 1.3)
    """Period of one rub (side to side and back) [s]."""
    amplitude_rad: tuple[float, float] = (0.17, 0.19)
    """Yaw amplitude of the rub (the region spans ±0.15 rad)."""
    sweep_m: float = 0.0085
    """Amplitude of the radial sweep about the arc's radius [m] (the region spans ±8 mm)."""
    sweep_period_s: float = 4.0
    """Period of the radial sweep (in and out) [s]."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sweep_m) and 0 <= self.sweep_m <= 0.03):
            raise ValueError(f"sweep_m must be between 0 and 0.03 m, got {self.sweep_m}")
        if not (np.isfinite(self.sweep_period_s) and 0.5 <= self.sweep_period_s <= 60):
            raise ValueError(f"sweep_period_s must be between 0.5 and 60 s, got {self.sweep_period_s}")

    @staticmethod
    def operator_class() -> type:
        return WipeOperator

    def radial_sweep(self) -> tuple[float, float]:
        """The sweep :class:`WipeOperator` adds: the compiled loop runs this operator too."""
        return (self.sweep_m, self.sweep_period_s)


class WipeOperator(VirtualOperator):
    """The virtual operator rubbing the region: the arcs' swing with a radial sweep."""

    def __init__(self, trials, paper_height_m, config=None, task=None, period_s: float = 0.001) -> None:
        config = config if config is not None else WipeOperatorConfig()
        super().__init__(trials, paper_height_m, config, task, period_s)
        self._radius0 = self.radius.copy()

    def _write_intended_xy(self, p_int, t, tau, tip_m, pen_tip_m) -> None:
        cfg = self.config
        ramp = np.minimum(tau / cfg.sweep_period_s, 1.0)  # the sweep grows in over its first period
        self.radius = self._radius0 + ramp * cfg.sweep_m * np.sin(2 * np.pi * tau / cfg.sweep_period_s)
        super()._write_intended_xy(p_int, t, tau, tip_m, pen_tip_m)


# --------------------------------------------------------------------------- the judge


def region_cells(geometry: DrawingTask) -> np.ndarray:
    """Centres ``(n, 2)`` [m] of the region's cells (desk frame)."""
    r0 = geometry.arc_radius_m
    nr = int(round(2 * REGION_RADIAL_M / CELL_M))
    nt = int(round(2 * REGION_YAW_RAD * r0 / CELL_M))
    radii = r0 - REGION_RADIAL_M + CELL_M * (np.arange(nr) + 0.5)
    yaws = -REGION_YAW_RAD + (CELL_M / r0) * (np.arange(nt) + 0.5)
    rr, yy = np.meshgrid(radii, yaws, indexing="ij")
    return np.stack([rr * np.cos(yy), rr * np.sin(yy)], axis=-1).reshape(-1, 2)


@dataclass(frozen=True)
class Wipe:
    """What a record did to the region, from ground truth."""

    touched: bool
    coverage: float
    contact_fraction: float
    """Share of the frames after touchdown in contact."""
    in_band: float
    """Share of the contact frames (from :data:`SETTLE_S` after touchdown) with the force in band."""
    stroke_rate_hz: float
    force_mean_n: float
    force_p5_n: float
    force_p95_n: float


def wipe_of(record: Mapping[str, np.ndarray], geometry: DrawingTask, end: int | None = None) -> Wipe:
    """The wipe a record did (module docstring)."""
    force = np.nan_to_num(np.asarray(record["truth.contact_force_n"], dtype=np.float64).reshape(-1))
    tip = np.asarray(record["truth.pen_tip_m"], dtype=np.float64)[:, :2]
    end = len(force) if end is None else max(0, min(int(end), len(force)))
    force, tip = force[:end], tip[:end]
    contact = force > geometry.contact_force_min_n
    on = np.flatnonzero(contact)
    if on.size == 0:
        nan = float("nan")
        return Wipe(False, 0.0, 0.0, 0.0, 0.0, nan, nan, nan)
    td = int(on[0])
    cells = region_cells(geometry)
    pressing = (force > WIPE_FORCE_N) & np.all(np.isfinite(tip), axis=1)
    reach = CELL_M / np.sqrt(2)
    wiped = np.zeros(len(cells), dtype=bool)
    pts = tip[pressing][::5]  # every 5 ms: the pen moves < 1 mm between samples
    for k in range(0, len(pts), 2000):  # (cells, samples) distances in blocks
        d = np.linalg.norm(cells[:, None, :] - pts[None, k : k + 2000, :], axis=-1)
        wiped |= (d < reach).any(axis=1)
    judged = contact.copy()
    judged[: td + int(round(SETTLE_S / CONTROL_PERIOD_S))] = False
    f = force[judged]
    in_band = float(np.mean((f >= FORCE_BAND_N[0]) & (f <= FORCE_BAND_N[1]))) if f.size else 0.0
    yaw = np.arctan2(tip[td:, 1], tip[td:, 0])
    yaw = yaw[np.isfinite(yaw)]
    duration = max((end - td) * CONTROL_PERIOD_S, CONTROL_PERIOD_S)
    if yaw.size > 1:
        c = yaw - np.median(yaw)
        band = 0.02  # hysteresis [rad] against tremor at the centre
        state = np.where(c > band, 1, np.where(c < -band, -1, 0))
        state = state[state != 0]
        crossings = int(np.count_nonzero(np.diff(state) != 0)) if state.size else 0
    else:
        crossings = 0
    fc = force[contact]
    return Wipe(True, float(wiped.mean()), float(contact[td:].mean()), in_band, crossings / 2 / duration,
                float(fc.mean()), float(np.percentile(fc, 5)), float(np.percentile(fc, 95)))  # fmt: skip


def judge_wipe(record: Mapping[str, np.ndarray], ref: Mapping[str, Any] | None, geometry: DrawingTask,
               stop_reason: str | None = None, end: int | None = None) -> dict:  # fmt: skip
    """Strict (against ``ref``, a :func:`wipe_reference`) and loose success, with figures."""
    w = wipe_of(record, geometry, end)
    fig: dict[str, Any] = {
        "touched": w.touched,
        "coverage": w.coverage,
        "contact_fraction": w.contact_fraction,
        "force_in_band": w.in_band,
        "stroke_rate_hz": w.stroke_rate_hz,
        "force_mean_n": w.force_mean_n if np.isfinite(w.force_mean_n) else None,  # None: never touched
    }
    if ref is not None and w.touched:
        fig["stroke_ratio"] = w.stroke_rate_hz / ref["stroke_rate_hz"]
    stopped = f"stopped: {stop_reason}" if stop_reason else None
    if not w.touched:
        loose = (False, stopped or "the pen never touched the surface")
    elif w.contact_fraction < 0.9 or w.coverage < 0.5:
        loose = (False, stopped or f"in contact {w.contact_fraction:.0%} of the time, wiped {w.coverage:.0%}")
    else:
        loose = (stopped is None, stopped or f"wiped {w.coverage:.0%} of the region in contact")
    if ref is None:
        return {"loose": {"success": loose[0], "reason": loose[1]}, "strict": None, "fidelity": fig,
                "success": loose[0], "reason": loose[1]}  # fmt: skip
    lacking, failed = [], []
    if stopped:
        lacking.append(stopped)
        failed.append("safety_stop")
    if not w.touched:
        lacking.append("the pen never touched the surface")
        failed.append("no_touchdown")
    else:
        if w.coverage < MIN_COVERAGE:
            lacking.append(f"wiped {w.coverage:.0%} of the region (needs {MIN_COVERAGE:.0%})")
            failed.append("coverage")
        if w.in_band < MIN_IN_BAND:
            lo, hi = FORCE_BAND_N
            lacking.append(
                f"force in {lo:g}-{hi:g} N {w.in_band:.0%} of the contact time (needs {MIN_IN_BAND:.0%})"
            )
            failed.append("force")
        if fig["stroke_ratio"] < MIN_STROKE_RATIO:
            lacking.append(f"{fig['stroke_ratio']:.2f}x the demonstrations' stroke rate (needs "
                           f"{MIN_STROKE_RATIO:g})")  # fmt: skip
            failed.append("strokes")
    ok = not lacking
    if ok:
        reason = (f"wiped {w.coverage:.0%} of the region, force in band {w.in_band:.0%} of the contact time, "
                  f"{fig['stroke_ratio']:.2f}x the demonstrated stroke rate")  # fmt: skip
    else:
        reason = "; ".join(lacking)
    strict = {"success": ok, "reason": reason, "failed": failed}
    return {"loose": {"success": loose[0], "reason": loose[1]}, "strict": strict, "fidelity": fig,
            "success": ok, "reason": reason}  # fmt: skip


def wipe_reference(
    records: Sequence[Mapping[str, np.ndarray]], height_mm: float, geometry: DrawingTask
) -> dict:
    """What the demonstrations at one height did: stroke rate, coverage, force."""
    ws = [w for w in (wipe_of(r, geometry) for r in records) if w.touched]
    if not ws:
        raise ValueError(f"no demonstration at {height_mm:g} mm touched the surface")
    return {
        "height_mm": float(height_mm),
        "n_demos": len(ws),
        "stroke_rate_hz": float(np.mean([w.stroke_rate_hz for w in ws])),
        "coverage": float(np.mean([w.coverage for w in ws])),
        "force_in_band": float(np.mean([w.in_band for w in ws])),
        "force_mean_n": float(np.mean([w.force_mean_n for w in ws])),
        "force_p5_n": float(np.min([w.force_p5_n for w in ws])),
        "force_p95_n": float(np.max([w.force_p95_n for w in ws])),
    }


@register_task
class WipeTask(Task):
    """Rub a marked region clean with a held force, on surfaces of different stiffness."""

    name = "wipe"
    description = "wipe the marked region with a steady force"
    train_heights_mm = TRAIN_HEIGHTS_MM
    dev_heights_mm = DEV_HEIGHTS_MM
    test_heights_mm = TEST_HEIGHTS_MM
    train_surfaces = ("board", "sponge")
    dev_surfaces = ("board", "sponge")
    test_surfaces = ("board", "foam", "sponge")
    sudden_schedules = ()
    success_text = "wipe the region in the force band"
    summary_columns = (("cover", "coverage"), ("inband", "force_in_band"), ("strokes", "stroke_ratio"))
    rule_text = (
        f"Strict success: the run wiped ≥ {MIN_COVERAGE:.0%} of the marked region (a cell is wiped when the "
        f"pen passes over it pressing ≥ {WIPE_FORCE_N:g} N), held the normal force in "
        f"{FORCE_BAND_N[0]:g}–{FORCE_BAND_N[1]:g} N for ≥ {MIN_IN_BAND:.0%} of the contact time and "
        f"rubbed at ≥ {MIN_STROKE_RATIO:.0%} of the demonstrated stroke rate, without a safety stop. "
        "Loose success: in contact ≥ 90 % of the time after touchdown and half the region wiped."
    )
    loose_text = "in contact, half the region wiped"
    fidelity_columns = (
        ("coverage", "coverage", 2),
        ("force_in_band", "force in band", 2),
        ("stroke_ratio", "stroke ratio", 2),
        ("force_mean_n", "mean force (N)", 2),
        ("contact_fraction", "contact fraction", 2),
    )

    def operator_config(self) -> OperatorConfig:
        return WipeOperatorConfig()

    def progress_text(self, summary: Mapping[str, Any]) -> str:
        f = summary["wipe"]
        return f"wiped {f['coverage']:.0%}, force in band {f['force_in_band']:.0%}"

    def references(self, episodes: Sequence[Any]) -> dict[str, dict] | None:
        geo = self.geometry()
        return self.references_per_height(episodes, lambda recs, h: wipe_reference(recs, h, geo))

    def reference_from_dict(self, d: Mapping[str, Any]) -> dict:
        for k in ("stroke_rate_hz", "coverage"):
            if not (isinstance(d[k], (int, float)) and np.isfinite(d[k]) and d[k] > 0):
                raise ValueError(f"{k} must be a positive number")
        return dict(d)

    def summarize(self, record: Mapping[str, Any]) -> dict:
        """The arcs' summary (the 4ch goals), with the wipe's loose rule as its success."""
        return self.summary_with(record, judge_wipe(record, None, self.geometry()), "wipe")

    def judge(self, result, references=None) -> dict:
        geo = self.geometry()
        return self.judged_run(
            result, references, lambda rec, ref, stop, end: judge_wipe(rec, ref, geo, stop, end)
        )
