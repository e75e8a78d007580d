import sys

import numpy as np

sys.path.insert(0, "studies")
import harness

from bilateral_il.datasets import load_dataset
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.policies.policy import load_policy
from bilateral_il.task import HeightSchedule

ds = load_dataset(harness.DATA)
name = sys.argv[1]
cmd = sys.argv[2] if len(sys.argv) > 2 else "conv"
pol = load_policy(f"runs/study/{name}")
m = pol.model
sm, ss = m.s_mean.numpy(), m.s_std.numpy()
names = ["th1", "th2", "th3", "w1", "w2", "w3", "t1", "t2", "t3"]
# demos at 45 mm vs closed loop at 45 mm (a training height, so the reference is exact)
demo = [
    np.asarray(e.columns["observation.state"])[3000:] for e in ds.episodes if e.meta["paper_height_mm"] == 45
]
D = np.concatenate(demo)
res = run_autonomous(pol, [HeightSchedule.constant(45.0)] * 3, [5000, 5001, 5002], RunSettings(command=cmd))
C = np.concatenate([r.record["observation.state"][3000:] for r in res])
print("channel   demo mean/std (norm)   closed-loop mean/std (norm)")
for j in range(9):
    print(
        f"{names[j]:4s} {((D[:, j].mean() - sm[j]) / ss[j]):+.2f} {D[:, j].std() / ss[j]:.2f}   "
        f"{((C[:, j].mean() - sm[j]) / ss[j]):+.2f} {C[:, j].std() / ss[j]:.2f}"
    )
# the relation between theta1 speed and tau1 / omega in demos vs closed loop: regress tau1 on omega1
for lab, X in (("demo", D), ("closed", C)):
    w1, t1 = X[:, 3], X[:, 6]
    print(
        lab,
        "corr(w1,t1)",
        np.corrcoef(w1, t1)[0, 1].round(3),
        "slope t1~w1",
        (np.dot(w1 - w1.mean(), t1 - t1.mean()) / np.dot(w1 - w1.mean(), w1 - w1.mean())).round(4),
        "rms w1",
        w1.std().round(3),
        "rms t1",
        t1.std().round(4),
    )
