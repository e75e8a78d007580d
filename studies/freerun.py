import sys

import numpy as np
import torch

sys.path.insert(0, "studies")
import harness

from bilateral_il.datasets import load_dataset
from bilateral_il.evaluation.fidelity import period_s
from bilateral_il.policies.policy import load_policy

ds = load_dataset(harness.DATA)
for name in sys.argv[1:]:
    pol = load_policy(f"runs/study/{name}")
    model = pol.model
    res = []
    for ep in ds.episodes:
        s = torch.as_tensor(np.asarray(ep.columns["observation.state"])[::20], dtype=torch.float32)[None]
        W = 100  # 2 s of teacher-forced warm-up
        with torch.no_grad():
            s_hat, m_hat, h = model(s[:, :W])
            cur = s_hat[:, -1:]
            traj = []
            for _ in range(s.shape[1] - W):
                traj.append(cur[0, 0, 0].item())
                s_hat, m_hat, h = model(cur, state=h)
                cur = s_hat
        traj = np.array(traj)
        true = s[0, W:, 0].numpy()
        pr = period_s(np.repeat(traj, 20)) / period_s(np.repeat(true, 20))
        amp = (np.percentile(traj, 95) - np.percentile(traj, 5)) / (
            np.percentile(true, 95) - np.percentile(true, 5)
        )
        res.append((ep.meta.get("paper_height_mm"), pr, amp))
    r = np.array([x[1:] for x in res])
    print(
        name,
        "model-only free run: period",
        np.round(np.median(r[:, 0]), 3),
        "amp",
        np.round(np.median(r[:, 1]), 3),
        "per-episode periods",
        np.round(r[:, 0], 2).tolist(),
    )
