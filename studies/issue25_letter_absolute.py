"""Issue 25, the letter (dev only): does a run write where the demonstrations *wrote* (absolute
position) rather than relative to where it touched down (the judge's frame)?

For every run of a ``studies/issue25_letter.py diag`` file, the discrete Fréchet distance of
its stroke (approximated from the stored 20 ms ink samples, cut at the judged duration) from
the demonstrations' mean stroke at the nearest training height, as the judge measures it
(both relative to their touchdown) and shifted by the run's start point minus the mean
start point of those demonstrations (drawn from the run and episode seeds). Usage::

    PYTHONPATH=src python studies/issue25_letter_absolute.py runs/diag-act-s0/diag.json runs/letter
"""

import json
import sys

import numpy as np

from bilateral_il.datasets import load_dataset
from bilateral_il.operator.virtual_operator import draw_trials
from bilateral_il.tasks.letter import LetterOperatorConfig, discrete_frechet

cfg = LetterOperatorConfig()


def start_xy(seeds):
    t = draw_trials(cfg, seeds)
    r = 0.16 + t.radius_offset_m
    return np.stack([r * np.cos(t.center_rad), r * np.sin(t.center_rad)], -1)


def letter(xy):
    return np.stack([xy[:, 1], -xy[:, 0]], -1)


ds = load_dataset(sys.argv[2])
dstart = {}
for e in ds.episodes:
    dstart.setdefault(float(e.meta["paper_height_mm"]), []).append(start_xy([int(e.meta["seed"])])[0])
d = json.load(open(sys.argv[1]))
rs = start_xy([5000, 5001, 5002, 5003])
rel, ab = [], []
for r in d["rows"]:
    if not r["ink_xy"]:
        continue
    h = r["height_mm"]
    key = min(d["references"], key=lambda k: (abs(float(k) - h), float(k)))
    ref = letter(np.asarray(d["references"][key])) * 1e3
    xy = np.asarray(r["ink_xy"])
    n = max(2, int(round(r["fidelity"]["duration_s"] / 0.02))) + 1
    xy = xy[:n]
    t = np.linspace(0, len(xy) - 1, 120)
    p = np.stack([np.interp(t, np.arange(len(xy)), xy[:, j]) for j in range(2)], -1)
    shift = letter((rs[r["seed"] - 5000] - np.mean(dstart[float(key)], 0))[None])[0] * 1e3
    rel.append(discrete_frechet(p, ref))
    ab.append(discrete_frechet(p + shift, ref))
rel, ab = np.array(rel), np.array(ab)
print(
    f"{sys.argv[1]} n {len(rel)} median Fréchet relative to touchdown {np.median(rel):.2f} mm, "
    f"in absolute position {np.median(ab):.2f} mm; absolute smaller in {(ab < rel).sum()}/{len(rel)}; "
    f"<=4mm: rel {(rel <= 4).sum()} abs {(ab <= 4).sum()}"
)
