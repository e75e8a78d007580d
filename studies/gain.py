"""Where does the closed loop lose speed? Realised step per commanded lead, and the commanded force."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import harness

from bilateral_il.datasets import load_dataset
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.policies.policy import load_policy
from bilateral_il.task import HeightSchedule

ds = load_dataset(harness.DATA)
D = [e for e in ds.episodes if e.meta["paper_height_mm"] == 45]


def realise(S, lead_src):  # slope of the realised slave step S[t+1]-S[t] on the lead (cmd[t+1]-S[t]), 20 ms
    s = S[3000::20, 0]
    c = lead_src[3000::20, 0]
    step = s[1:] - s[:-1]
    lead = c[1:] - s[:-1]
    return float(np.dot(step, lead) / np.dot(lead, lead))


print(
    "demos: realised/lead",
    np.round([realise(e.columns["observation.state"], e.columns["action"]) for e in D], 3),
    "tau_m1 std",
    np.round(np.mean([e.columns["action"][3000:, 6].std() for e in D]), 4),
    "tau_s1 std",
    np.round(np.mean([e.columns["observation.state"][3000:, 6].std() for e in D]), 4),
)
for name in sys.argv[1:]:
    pol = load_policy(harness.OUT / name)
    for cmd in ("conv", "fb"):
        res = run_autonomous(
            pol,
            [HeightSchedule.constant(45.0)] * 3,
            [5000, 5001, 5002],
            RunSettings(command=cmd, duration_s=harness.RUN_S),
        )
        r = [
            realise(x.record["observation.state"], np.nan_to_num(x.record["prediction.master"])) for x in res
        ]
        tc = np.mean([x.record["command.state"][3000:, 6].std() for x in res])
        tm = np.mean([np.nanstd(x.record["prediction.master"][3000:, 6]) for x in res])
        ts = np.mean([x.record["observation.state"][3000:, 6].std() for x in res])
        print(
            name,
            cmd,
            "realised/commanded lead",
            np.round(r, 3),
            "tau_cmd1 std",
            round(tc, 4),
            "tau_hat_m1 std",
            round(tm, 4),
            "tau_s1 std",
            round(ts, 4),
            flush=True,
        )
