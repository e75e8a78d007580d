"""Pen-paper contact chatter (docs/demonstrations.md): the rigid default paper makes the normal
force chatter while the pen slides; a compliant paper stack (SimConfig contact options) does not."""

from __future__ import annotations

import numpy as np

from bilateral_il.sim.world import SimConfig
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

SOFT = SimConfig(contact_solref=(0.1, 1.0), contact_solimp=(0.3, 0.95, 0.001))


def _hf_fraction(sim: SimConfig) -> tuple[float, float]:
    """Share of the normal force's variance above 25 Hz after touchdown; median indentation [mm]."""
    (rec,), _ = run_teleop([HeightSchedule.constant(45)], [1], TeleopSettings(duration_s=6.0, sim=sim))
    f = rec["truth.contact_force_n"][:, 0]
    td = int(np.flatnonzero(f > 0.05)[0])
    g = f[td:] - f[td:].mean()
    p = np.abs(np.fft.rfft(g)) ** 2
    hz = np.fft.rfftfreq(len(g), 1e-3)
    depth = 1e3 * (rec["truth.paper_height_m"][td:, 0] + 0.001 - rec["truth.pen_tip_m"][td:, 2])
    return float(p[hz > 25].sum() / p[1:].sum()), float(np.median(depth))


def test_a_compliant_paper_stack_removes_the_sliding_chatter():
    hf_rigid, depth_rigid = _hf_fraction(SimConfig())
    hf_soft, depth_soft = _hf_fraction(SOFT)
    # measured (seed 1, 6 s): rigid 0.70 of the variance above 25 Hz at 0.008 mm indentation,
    # soft 0.06 at 0.47 mm (a pad of paper under ~1 N)
    assert hf_rigid > 0.5
    assert hf_soft < 0.3
    assert depth_rigid < 0.05 < 0.2 < depth_soft < 1.0
