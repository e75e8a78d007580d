import json, sys, numpy as np
from bilateral_il.operator.virtual_operator import draw_trials
from bilateral_il.tasks.letter import LetterOperatorConfig, discrete_frechet
from bilateral_il.datasets import load_dataset
cfg = LetterOperatorConfig()
def start_xy(seeds):
    t = draw_trials(cfg, seeds); r = 0.16 + t.radius_offset_m
    return np.stack([r*np.cos(t.center_rad), r*np.sin(t.center_rad)], -1)
def letter(xy): return np.stack([xy[:,1], -xy[:,0]], -1)
ds = load_dataset(sys.argv[2])
dstart = {}
for e in ds.episodes:
    dstart.setdefault(float(e.meta["paper_height_mm"]), []).append(start_xy([int(e.meta["seed"])])[0])
d = json.load(open(sys.argv[1]))
rs = start_xy([5000,5001,5002,5003])
rel, ab = [], []
for r in d["rows"]:
    if not r["ink_xy"]: continue
    h = r["height_mm"]; key = min(d["references"], key=lambda k: (abs(float(k)-h), float(k)))
    ref = letter(np.asarray(d["references"][key]))*1e3
    xy = np.asarray(r["ink_xy"]); n = max(2, int(round(r["fidelity"]["duration_s"]/0.02)))+1; xy = xy[:n]
    t = np.linspace(0, len(xy)-1, 120); p = np.stack([np.interp(t, np.arange(len(xy)), xy[:,j]) for j in range(2)], -1)
    shift = letter((rs[r["seed"]-5000] - np.mean(dstart[float(key)], 0))[None])[0]*1e3
    rel.append(discrete_frechet(p, ref)); ab.append(discrete_frechet(p + shift, ref))
rel, ab = np.array(rel), np.array(ab)
print(sys.argv[1], "n", len(rel), "median Fréchet relative to touchdown %.2f mm, in absolute position %.2f mm; absolute smaller in %d/%d; <=4mm: rel %d abs %d" % (np.median(rel), np.median(ab), (ab<rel).sum(), len(rel), (rel<=4).sum(), (ab<=4).sum()))
