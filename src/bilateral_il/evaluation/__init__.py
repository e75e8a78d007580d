"""Evaluation: metrics (success, variances, amplitudes, fidelity), statistics, protocols, the paper's numbers.

Everything here is pure numpy and sits below teleop and execution, which use the metrics.
The experiment that uses them (reproduce, report) is :mod:`bilateral_il.experiments`.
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

__all__ = [
    "AmplitudeDifference",
    "StrokePasses",
    "SuccessResult",
    "VarianceRatios",
    "amplitude_and_mean",
    "amplitude_difference",
    "bilateral_metrics",
    "first_touchdown_index",
    "stroke_passes",
    "success",
    "variance_ratios",
    "variances",
]
