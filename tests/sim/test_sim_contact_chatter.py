"""Pen-paper contact (docs/simulation.md): the pen slides on the paper without chatter at every
training height, with the 4ch figures met; the pyramidal friction cone, the cause of the
chatter the earlier model had, brings it back."""

from __future__ import annotations

import numpy as np

from bilateral_il.evaluation.metrics import bilateral_metrics, first_touchdown_index
from bilateral_il.sim.world import SimConfig
from bilateral_il.task import DrawingTask, HeightSchedule
from bilateral_il.teleop.episode import GOALS
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

HEIGHTS_MM = (19, 45, 70)


def hf_fraction(rec: dict[str, np.ndarray]) -> float:
    """Share of the normal force's variance above 25 Hz after the first touchdown."""
    f = rec["truth.contact_force_n"][:, 0]
    td = int(np.flatnonzero(f > 0.05)[0])
    g = f[td:] - f[td:].mean()
    p = np.abs(np.fft.rfft(g)) ** 2
    hz = np.fft.rfftfreq(len(g), 1e-3)
    return float(p[hz > 25].sum() / p[1:].sum())


def _indentation_mm(rec: dict[str, np.ndarray]) -> float:
    f = rec["truth.contact_force_n"][:, 0]
    td = int(np.flatnonzero(f > 0.05)[0])
    # the pen tip site is the centre of a 1 mm sphere
    depth_m = rec["truth.paper_height_m"][td:, 0] + 0.001 - rec["truth.pen_tip_m"][td:, 2]
    return float(np.median(1e3 * depth_m))


def _run(sim: SimConfig, heights: tuple[int, ...]) -> list[dict[str, np.ndarray]]:
    recs, _ = run_teleop(
        [HeightSchedule.constant(h) for h in heights], [1, 2, 3][: len(heights)],
        TeleopSettings(duration_s=6.0, sim=sim),
    )  # fmt: skip
    return recs


def test_the_sliding_pen_does_not_chatter_and_the_4ch_figures_hold_at_every_height():
    task = DrawingTask()
    for h, rec in zip(HEIGHTS_MM, _run(SimConfig(), HEIGHTS_MM), strict=True):
        # measured (seeds 1-3, 6 s): 0.03-0.07 above 25 Hz, 0.13-0.15 mm indentation at ~1 N
        assert hf_fraction(rec) < 0.3, h
        assert 0.05 < _indentation_mm(rec) < 0.3, h
        m = bilateral_metrics(rec, first_touchdown_index(rec, task), task)
        for name, (op, limit) in GOALS.items():
            assert (m[name] < limit) if op == "<" else (m[name] > limit), (h, name, m[name])


def test_the_pyramidal_friction_cone_makes_the_normal_force_chatter():
    # the cause: the pyramid's edges mix the sliding velocity into the normal direction;
    # the same contact on that cone had 0.72-0.84 of its variance above 25 Hz (13 s)
    (rec,) = _run(SimConfig(cone="pyramidal"), (45,))
    assert hf_fraction(rec) > 0.5
