"""Evaluation: metrics (success, variances, amplitudes), the paper's numbers, the report.

``metrics`` and ``paper`` are pure numpy; ``report`` imports matplotlib only when it draws.
"""

from bilateral_il.evaluation.metrics import (
    AmplitudeDifference,
    StrokePasses,
    SuccessResult,
    VarianceRatios,
    amplitude_and_mean,
    amplitude_difference,
    bilateral_metrics,
    first_touchdown_index,
    stroke_passes,
    success,
    variance_ratios,
    variances,
)
from bilateral_il.evaluation.report import (
    AmplitudeRow,
    ReproductionResults,
    RobustnessRow,
    RunCell,
    TrainRow,
    write_report,
)

__all__ = [
    "AmplitudeDifference",
    "AmplitudeRow",
    "ReproductionResults",
    "RobustnessRow",
    "RunCell",
    "StrokePasses",
    "SuccessResult",
    "TrainRow",
    "VarianceRatios",
    "amplitude_and_mean",
    "amplitude_difference",
    "bilateral_metrics",
    "first_touchdown_index",
    "stroke_passes",
    "success",
    "variance_ratios",
    "variances",
    "write_report",
]
