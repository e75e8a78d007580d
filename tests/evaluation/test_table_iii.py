"""Table III from the runs: one computation (experiments.tallies.table_iii) for reproduce and the report."""

from __future__ import annotations

import math

import numpy as np

from bilateral_il.experiments.report import ReproductionResults, RunCell
from bilateral_il.experiments.tallies import _table_iii, table_iii


def _cell(cmd: str, v, seed: int = 0, protocol: str = "test", h: float = 45.0, model: str = "s2sm"):
    return RunCell(model, 5, cmd, h, seed, True, "ok", {"variances": v}, protocol=protocol)


def test_ratios_are_of_the_mean_variances_over_the_runs():
    conv = [[4.0] * 9, [2.0] * 9]  # mean 3
    fb = [[1.0] * 9, [2.0] * 9]  # mean 1.5
    cells = [_cell("conv", v, s) for s, v in enumerate(conv)] + [_cell("fb", v, s) for s, v in enumerate(fb)]
    r = table_iii(cells)[(5, 45.0)]
    assert math.isclose(r.theta, 2.0) and math.isclose(r.mean, 2.0)


def test_a_run_without_a_prediction_does_not_erase_the_cell():
    """A channel NaN in one run (no finite Ŝ–S_res pair) is skipped, as within a run."""
    nan_run = [np.nan] * 9
    cells = [_cell("conv", [4.0] * 9, 0), _cell("conv", nan_run, 1), _cell("fb", [2.0] * 9, 0)]
    r = table_iii(cells)[(5, 45.0)]
    assert math.isclose(r.mean, 2.0)
    only_nan = [_cell("conv", nan_run, 0), _cell("fb", [2.0] * 9, 0)]
    assert math.isnan(table_iii(only_nan)[(5, 45.0)].mean)  # no run has it: NaN, not a number


def test_only_s2sm_test_runs_with_both_commands_count():
    cells = [
        _cell("conv", [4.0] * 9),
        _cell("fb", [2.0] * 9),
        _cell("conv", [9.0] * 9, protocol="dev"),  # dev runs never enter Table III
        _cell("conv", [1.0] * 9, model="sm2sm"),
        _cell("conv", [1.0] * 9, h=19.0),  # no fb at 19 mm: no cell
        _cell("fb", None, h=19.0),
    ]
    table = table_iii(cells)
    assert list(table) == [(5, 45.0)] and math.isclose(table[(5, 45.0)].mean, 2.0)
    # the report computes the same table when reproduce did not store one
    assert _table_iii(ReproductionResults(run_cells=cells)) == table


def test_order_is_by_n_then_height_from_high_to_low():
    cells = [_cell(cmd, [1.0] * 9, h=h) for h in (19.0, 70.0, 45.0) for cmd in ("conv", "fb")]
    assert [h for _, h in table_iii(cells)] == [70.0, 45.0, 19.0]
