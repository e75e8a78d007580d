"""The results of a reproduction: what :func:`~bilateral_il.experiments.reproduce.reproduce`
and the sweep compute and :func:`~bilateral_il.experiments.report.write_report` renders.

Plain frozen dataclasses (heights in mm, times in s); :meth:`ReproductionResults.to_dict`
is the JSON form written to ``report/results.json``.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

from bilateral_il.evaluation.metrics import VarianceRatios

__all__ = [
    "AmplitudeRow",
    "Config",
    "ReproductionResults",
    "RobustnessRow",
    "RunCell",
    "SuddenChangeRow",
    "TrainRow",
    "table_n",
]


def table_n(model: str, n: int | None) -> int | None:
    """N as the tables key a configuration: None for S2M, which has no autoregression."""
    return None if model == "s2m" else n


class Config(NamedTuple):
    """One trained configuration of Table I: the model and its N (1 for S2M)."""

    model: str
    n: int

    @property
    def table_n(self) -> int | None:
        """N in the tables (:func:`table_n`)."""
        return table_n(self.model, self.n)

    @property
    def name(self) -> str:
        """Folder name: ``s2m``, ``sm2sm-n5``, ..., ``act-k10`` (ACT's n is its chunk size)."""
        if self.model in ("act", "lerobot_act"):
            return f"{self.model.replace('_', '-')}-k{self.n}"
        return self.model if self.model == "s2m" else f"{self.model}-n{self.n}"


@dataclass(frozen=True)
class TrainRow:
    """One trained policy (Table I)."""

    model: str
    n: int | None
    """Autoregression number; None for S2M."""
    epochs: int
    wall_time_s: float
    best_val_loss: float
    trivial_val_loss: float
    """Validation loss of the trivial predictor matched to N (hold the window's first state)."""
    val_loss_teacher_forced: float | None = None
    """Teacher-forced (one-step) validation loss of the best checkpoint."""
    trivial_val_loss_one_step: float | None = None
    """"next = current" on the same targets (compare with the teacher-forced loss)."""
    train_seed: int = 0
    """Training seed (weights, split, input noise); a configuration has several."""


@dataclass(frozen=True)
class RunCell:
    """One autonomous episode (a run of a Table II cell)."""

    model: str
    n: int | None
    command: str
    height_mm: float
    seed: int
    success: bool
    """Strict success (:func:`bilateral_il.evaluation.fidelity.strict_success`)."""
    reason: str
    metrics: dict[str, Any] = field(default_factory=dict)
    """Everything :func:`bilateral_il.execution.outputs.run_metrics` returns: ``loose``,
    ``strict``, ``fidelity`` (dicts), ``variances`` (9 floats, aligned Ŝ[t]–S_res[t]), ..."""
    train_seed: int = 0
    """Training seed of the policy that ran."""
    protocol: str = "test"
    """"test" (Table II heights, fresh seeds) or "dev" (dev heights and seeds)."""
    loose: bool | None = None
    """The paper's looser reading: passes A and B alternately (metrics.success)."""


@dataclass(frozen=True)
class AmplitudeRow:
    """|amplitude difference| autonomous − training at 45 mm, N = 5 (figure ``fig:integ``)."""

    model: str
    command: str
    theta1_rad: float
    tau1_nm: float


@dataclass(frozen=True)
class SuddenChangeRow:
    """Runs with the paper height changed during the run (the paper's motivation for S2SM)."""

    model: str
    n: int | None
    command: str
    schedule: str
    """E.g. ``"45,31@6"``: 45 mm, then 31 mm from t = 6 s."""
    successes: int
    """Strict successes."""
    runs: int
    reasons: tuple[str, ...] = ()
    """Failure reasons, one per failed run."""
    loose_successes: int | None = None
    """Successes by the loose rule."""


@dataclass(frozen=True)
class RobustnessRow:
    """One (configuration, command) under one robustness condition (``reproduce --robustness``)."""

    model: str
    n: int | None
    command: str
    condition: str
    """Key of :data:`bilateral_il.experiments.reproduce.ROBUSTNESS_CONDITIONS`."""
    label: str
    successes: int
    """Strict successes (all training seeds, heights and run seeds)."""
    runs: int
    loose_successes: int | None = None
    amplitude_ratio: float | None = None
    """Median θ1 amplitude ratio against the demonstrations (1 = as demonstrated)."""
    period_ratio: float | None = None
    cycle_rms_rad: float | None = None


@dataclass
class ReproductionResults:
    """Everything the report shows. Heights in mm, times in s."""

    train_rows: list[TrainRow] = field(default_factory=list)
    run_cells: list[RunCell] = field(default_factory=list)
    variance_ratios: dict[tuple[int, float], VarianceRatios] = field(default_factory=dict)
    """S2SM variance ratios conv/fb per (N, height_mm) (Table III)."""
    amplitude_differences: list[AmplitudeRow] = field(default_factory=list)
    figure_paths: dict[str, str | os.PathLike[str]] = field(default_factory=dict)
    """Caption → PNG path of trajectory figures to embed."""
    sudden_changes: list[SuddenChangeRow] = field(default_factory=list)
    """Success under a sudden change of the paper height (no table in the paper)."""
    robustness: list[RobustnessRow] = field(default_factory=list)
    """Success and fidelity under model error, link delay, softer and stiffer paper."""
    clips: list[Any] = field(default_factory=list)
    """:class:`~bilateral_il.render.report_clips.ClipRow` s: videos linked from Table II
    (45 mm) and the sudden-change table, paths relative to the report folder."""
    settings: dict[str, Any] = field(default_factory=dict)
    """Preset, seeds, machine, ..."""
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """``"replay"``: the replay baseline rows (one per command,
    :class:`~bilateral_il.execution.diagnostics.ReplayRow` as dicts); ``"step_slopes"``:
    per trained model (``<config>-s<seed>``) its open-loop step slopes
    (:class:`~bilateral_il.execution.diagnostics.StepSlopes` as a dict)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (tuple keys become ``"N=5,h=45"`` strings)."""
        return {
            "train_rows": [asdict(r) for r in self.train_rows],
            "run_cells": [asdict(r) for r in self.run_cells],
            "variance_ratios": {f"N={n},h={h:g}": r.to_dict() for (n, h), r in self.variance_ratios.items()},
            "amplitude_differences": [asdict(r) for r in self.amplitude_differences],
            "figure_paths": {k: str(v) for k, v in self.figure_paths.items()},
            "sudden_changes": [asdict(r) for r in self.sudden_changes],
            "robustness": [asdict(r) for r in self.robustness],
            "clips": [asdict(c) for c in self.clips],
            "settings": self.settings,
            "diagnostics": self.diagnostics,
        }
