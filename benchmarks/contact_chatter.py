"""Chatter of the pen's normal force: share of its variance above 25 Hz (prints numbers).

Issue 11's goal: at most 0.30 of the normal force's variance above 25 Hz after the first
touchdown, at 19, 45 and 70 mm, with the 4ch figures met. It runs the default world and,
as the baseline in the same run, the former contact (pyramidal friction cone, solimp
(0.9, 0.95, 0.001), exact model), with the same seeds, and prints per height the share,
the median indentation and the 4ch figures of ``teleop/episode.py::GOALS``.
Run: ``.venv/bin/python benchmarks/contact_chatter.py [--duration-s 13] [--seeds 1 2 3]``.
"""

from __future__ import annotations

import argparse

import numpy as np

from bilateral_il.evaluation.metrics import bilateral_metrics, first_touchdown_index
from bilateral_il.sim.world import SimConfig
from bilateral_il.task import DrawingTask, HeightSchedule
from bilateral_il.teleop.episode import GOALS
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

HEIGHTS_MM = (19.0, 45.0, 70.0)
WORLDS = {
    "former (pyramidal, solimp 0.9, exact model)": SimConfig(
        cone="pyramidal", contact_solimp=(0.9, 0.95, 0.001), mismatch=0.0
    ),
    "default": SimConfig(),
}


def hf_share(force_n: np.ndarray, cutoff_hz: float = 25.0) -> float:
    """Power above ``cutoff_hz`` over all power but DC, from the first touchdown (0.05 N)."""
    td = int(np.flatnonzero(force_n > 0.05)[0])
    g = force_n[td:] - force_n[td:].mean()
    p = np.abs(np.fft.rfft(g)) ** 2
    hz = np.fft.rfftfreq(len(g), 1e-3)
    return float(p[hz > cutoff_hz].sum() / p[1:].sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=13.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="one per height")
    args = ap.parse_args()
    task = DrawingTask()
    for name, sim in WORLDS.items():
        recs, _ = run_teleop(
            [HeightSchedule.constant(h) for h in HEIGHTS_MM], args.seeds[: len(HEIGHTS_MM)],
            TeleopSettings(duration_s=args.duration_s, sim=sim),
        )  # fmt: skip
        print(name)
        for h, rec in zip(HEIGHTS_MM, recs, strict=True):
            f = rec["truth.contact_force_n"][:, 0]
            td = first_touchdown_index(rec, task)
            depth = rec["truth.paper_height_m"][td:, 0] + 0.001 - rec["truth.pen_tip_m"][td:, 2]
            m = bilateral_metrics(rec, td, task)
            met = all((m[k] < v) if op == "<" else (m[k] > v) for k, (op, v) in GOALS.items())
            print(f"  {h:4.0f} mm: above 25 Hz {hf_share(f):.2f} (goal <= 0.30), indentation "
                  f"{1e3 * np.median(depth):.3f} mm, sync {m['sync_position_rms_rad']:.4f} rad, "
                  f"force-sum {m['force_sum_ratio']:.3f}, RFOB {m['rfob_rel_error']:.3f}, contact "
                  f"{m['contact_fraction']:.2f}, 4ch goals {'met' if met else 'MISSED'}")  # fmt: skip


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
