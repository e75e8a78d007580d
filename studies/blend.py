"""Ablation: feed the model S_res + α (Ŝ − S_res) instead of S_res (dev protocol, no training).

α = 0 is the normal closed loop; α = 1 feeds the model its own prediction for now (its own
free run, the slave merely following). If re-anchoring on the measured slave state is what
slows the loop, the period falls as α grows.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import harness

from bilateral_il.policies.policy import load_policy


class Blend:
    def __init__(self, pol, alpha):
        self.pol, self.alpha, self.kind = pol, alpha, pol.kind
        self.references = pol.references

    def reset(self, b):
        self.pol.reset(b)
        self.prev = None

    def step(self, s_res, m_prev=None):
        x = s_res if self.prev is None else s_res + self.alpha * (self.prev - s_res)
        s_hat, m_hat = self.pol.step(x, m_prev)
        self.prev = s_hat
        return s_hat, m_hat


for name in sys.argv[2:]:
    pol = load_policy(harness.OUT / name)
    for a in [float(x) for x in sys.argv[1].split(",")]:
        d = harness.dev_score(Blend(pol, a), 3)
        print(
            name,
            f"alpha {a}",
            " | ".join(f"{c}: {v['strict']}/{v['n']} per {v['period']} amp {v['amp']}" for c, v in d.items()),
            flush=True,
        )
