"""Candidates scored together (issue 28): a PolicyGroup's runs are its members' runs alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bilateral_il.errors import UserError
from bilateral_il.execution.group import PolicyGroup
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.experiments.selection import Selection, closed_loop_rows, closed_loop_rows_many
from bilateral_il.policies import Policy, make_config, make_model
from bilateral_il.task import HeightSchedule


def _policy(seed: int, kind: str = "s2sm") -> Policy:
    model = make_model(make_config(kind, hidden_size=6), torch.Generator().manual_seed(seed))
    for p in model.backbone.head.parameters():  # away from the "next = current" start
        torch.nn.init.normal_(p, std=0.05, generator=torch.Generator().manual_seed(seed))
    return Policy(model)


class _Broken:
    kind = "s2sm"

    def reset(self, b: int) -> None:
        pass

    def step(self, s_res, m_prev=None):
        raise RuntimeError("broken candidate")


ENVS = [(45.0, 7), (31.0, 8)]
SETTINGS = RunSettings(duration_s=1.5, command="fb")


def _run(policy, envs):
    return run_autonomous(
        policy, [HeightSchedule.constant(h) for h, _ in envs], [s for _, s in envs], SETTINGS
    )


def test_a_group_runs_each_member_as_it_runs_alone_bit_for_bit() -> None:
    a, b = _policy(1), _policy(2)
    alone = _run(a, ENVS) + _run(b, ENVS)
    together = _run(PolicyGroup([_policy(1), _policy(2)], [2, 2]), ENVS * 2)
    assert len(together) == 4
    for x, y in zip(alone, together, strict=True):
        assert x.stop_reason == y.stop_reason
        assert x.record.keys() == y.record.keys()
        for k in x.record:
            np.testing.assert_array_equal(x.record[k], y.record[k], err_msg=k)
    # the two members differ, so the equality above is not that of identical policies
    assert not np.array_equal(alone[0].record["prediction.slave"], alone[2].record["prediction.slave"])


def test_a_raising_member_stops_only_its_own_runs() -> None:
    good = _run(_policy(1), ENVS)
    mixed = _run(PolicyGroup([_Broken(), _policy(1)], [2, 2]), ENVS * 2)
    assert all("non-finite" in r.stop_reason or "prediction" in r.stop_reason for r in mixed[:2]), [
        r.stop_reason for r in mixed[:2]
    ]  # the broken member's envs end through the watchdog
    for x, y in zip(good, mixed[2:], strict=True):
        assert x.stop_reason == y.stop_reason
        np.testing.assert_array_equal(x.record["prediction.slave"], y.record["prediction.slave"])


def test_rows_of_many_candidates_equal_their_rows_alone_and_groups_are_checked() -> None:
    sel = Selection(heights_mm=(45.0,), runs_per_height=1, duration_s=1.0)
    pols = [_policy(1), _policy(2), _policy(3, "s2m")]  # two kinds: two groups
    many = closed_loop_rows_many(pols, sel, {}, [5500])
    for p, rows in zip([_policy(1), _policy(2), _policy(3, "s2m")], many, strict=True):
        alone = closed_loop_rows(p, sel, {}, [5500])
        assert [(r["command"], r["success"], r["fidelity"]) for r in rows] == [
            (r["command"], r["success"], r["fidelity"]) for r in alone
        ]
    with pytest.raises(UserError, match="one model kind"):
        PolicyGroup([_policy(1), _policy(3, "s2m")], [1, 1])
    with pytest.raises(UserError, match="reset to 3"):
        PolicyGroup([_policy(1)], [2]).reset(3)


def test_a_group_on_two_surfaces_runs_each_member_as_alone() -> None:
    """Envs on different surfaces run as a batch per surface (a world each): the group splits
    into each member's envs on that surface, and every run is still the member's alone."""
    envs = [HeightSchedule.constant(45.0, "board"), HeightSchedule.constant(31.0, "sponge"),
            HeightSchedule.constant(31.0, "board")]  # fmt: skip
    seeds = [7, 8, 9]
    alone = [r for k in (1, 2) for r in run_autonomous(_policy(k), envs, seeds, SETTINGS)]
    together = run_autonomous(PolicyGroup([_policy(1), _policy(2)], [3, 3]), envs * 2, seeds * 2, SETTINGS)
    for x, y in zip(alone, together, strict=True):
        assert x.meta["surface"] == y.meta["surface"]
        for k in x.record:
            np.testing.assert_array_equal(x.record[k], y.record[k], err_msg=k)
    sub = PolicyGroup([_policy(1), _policy(2), _policy(3)], [2, 2, 2]).subset([1, 4, 5])
    assert sub.sizes == [1, 2] and len(sub.policies) == 2
    with pytest.raises(UserError, match="ascending"):
        PolicyGroup([_policy(1)], [2]).subset([1, 0])


def test_rows_of_candidates_on_surfaces_equal_their_rows_alone() -> None:
    sel = Selection(heights_mm=(45.0,), runs_per_height=1, duration_s=1.0, surfaces=("board", "sponge"))
    many = closed_loop_rows_many([_policy(1), _policy(2)], sel, {}, [5500])
    for k, rows in zip((1, 2), many, strict=True):
        alone = closed_loop_rows(_policy(k), sel, {}, [5500])
        assert [(r["command"], r["fidelity"]) for r in rows] == [(r["command"], r["fidelity"]) for r in alone]
        assert len(rows) == 4  # two surfaces × conv and fb
