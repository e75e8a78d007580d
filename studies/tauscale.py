"""Diagnostic only: scale the predicted master torque τ̂_m (M̂'s τ channels) by g at run time."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import harness

from bilateral_il.policies.policy import load_policy


class TauScale:
    def __init__(self, pol, g):
        self.pol, self.g, self.kind, self.references = pol, g, pol.kind, pol.references

    def reset(self, b):
        self.pol.reset(b)

    def step(self, s_res, m_prev=None):
        s_hat, m_hat = self.pol.step(s_res, m_prev)
        m_hat = m_hat.copy()
        m_hat[:, 6:9] *= self.g
        return s_hat, m_hat


name = sys.argv[1]
pol = load_policy(harness.OUT / name)
for g in [float(x) for x in sys.argv[2].split(",")]:
    d = harness.dev_score(TauScale(pol, g), 2)
    print(
        name,
        "tau gain",
        g,
        {c: (v["strict"], v["n"], v["period"], v["amp"], v["loose"]) for c, v in d.items()},
        flush=True,
    )
