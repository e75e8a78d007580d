"""The ``bilateral`` LeRobot policy and our runtime Policy are the same model both ways: a checkpoint of
ours exported (``export-lerobot``) loads in LeRobot, one LeRobot saves loads in ours, and in both the
actions LeRobot's ``select_action`` gives equal our ``Policy.step``'s M̂ step by step (SM2SM fed its
own M̂, S2SM, our ACT as ``bilateral_act``, whose loss also trains), and a fresh policy starts from the
weights our trainer draws for the same seed. Runs in ``.venv-lerobot-act`` (``make lerobot-act``)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from lerobot_helpers import VENV_BIN, lerobot_env, require_lerobot_venv

#: Models and checkpoints only: nothing ticks in real time, so these run in the parallel part.
pytestmark = pytest.mark.no_realtime

CODE = r"""
import sys, numpy as np, torch
torch.set_num_threads(1)
from pathlib import Path
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
from lerobot_policy_bilateral import BilateralConfig, BilateralPolicy
from lerobot.configs.types import FeatureType, PolicyFeature
from bilateral_il.policies import make_config, make_model
from bilateral_il.policies.checkpoint import save_checkpoint
from bilateral_il.policies.normalization import NormStats
from bilateral_il.policies.lerobot_bilateral import export_to_lerobot
from bilateral_il.policies.policy import load_policy

tmp = Path(sys.argv[1])
rng = np.random.default_rng(0)
s_seq = rng.normal(size=(6, 2, 9)) * 0.1  # 6 policy steps of S_res, B = 2

def same_actions(lerobot_policy, ours):
    lerobot_policy.eval(); lerobot_policy.reset(); ours.reset(2)
    m_prev = None
    for s in s_seq:
        a = lerobot_policy.select_action({"observation.state": torch.tensor(s, dtype=torch.float32)})
        s_hat, m_hat = ours.step(s, m_prev)
        m_prev = m_hat
        assert np.allclose(a.double().numpy(), m_hat, atol=1e-6), (a, m_hat)
    return True

for kind in ("sm2sm", "s2sm"):
    # ours -> LeRobot
    g = torch.Generator().manual_seed(1)
    model = make_model(make_config(kind, hidden_size=8, autoregression=2), g)
    with torch.no_grad():
        for p in model.backbone.head.parameters():
            p.normal_(0, 0.1, generator=g)  # not the zero start: the test must see the weights
    norm = NormStats(*(rng.normal(size=9) * 0.1 if i % 2 == 0 else rng.uniform(0.5, 2, size=9)
                       for i in range(4)))
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    save_checkpoint(tmp / f"ours-{kind}", model, norm, {"policy_period_steps": 20})
    export_to_lerobot(tmp / f"ours-{kind}", tmp / f"exported-{kind}")
    lp = BilateralPolicy.from_pretrained(str(tmp / f"exported-{kind}"))
    assert lp.config.model == kind and lp.config.autoregression == 2
    same_actions(lp, load_policy(tmp / f"ours-{kind}"))
    # LeRobot -> ours
    cfg = BilateralConfig(model=kind, hidden_size=8, device="cpu",
                          input_features={"observation.state": PolicyFeature(FeatureType.STATE, (9,))},
                          output_features={"action": PolicyFeature(FeatureType.ACTION, (9,))})
    stats = {"observation.state": {"mean": np.full(9, 0.1), "std": np.full(9, 2.0)},
             "action": {"mean": np.full(9, -0.1), "std": np.full(9, 0.5)}}
    lp = BilateralPolicy(cfg, dataset_stats=stats)
    with torch.no_grad():
        for p in lp.model.backbone.head.parameters():
            p.normal_(0, 0.1, generator=g)
    lp.save_pretrained(tmp / f"lerobot-{kind}")
    ours = load_policy(tmp / f"lerobot-{kind}")
    assert ours.kind == kind and ours.period_steps == 20 and float(ours.model.m_std[0]) == 0.5
    same_actions(lp, ours)
# our ACT as bilateral_act: its loss trains (LeRobot's batch layout, a padded chunk end), and a
# checkpoint LeRobot saves runs in ours with the same actions (history, temporal ensembling)
from lerobot_policy_bilateral import BilateralACTConfig, BilateralACTPolicy
torch.manual_seed(0)
acfg = BilateralACTConfig(chunk_size=3, history=2, dim_model=16, n_heads=2, dim_feedforward=16, device="cpu",
                          input_features={"observation.state": PolicyFeature(FeatureType.STATE, (9,))},
                          output_features={"action": PolicyFeature(FeatureType.ACTION, (9,))})
assert acfg.observation_delta_indices == [-20, 0, 20, 40, 60]
ap = BilateralACTPolicy(acfg, dataset_stats=stats)
opt = torch.optim.AdamW(ap.parameters(), lr=3e-3)
batch = {"observation.state": torch.randn(16, 5, 9) * 0.3, "action": torch.randn(16, 5, 9) * 0.3}
batch["action_is_pad"] = torch.zeros(16, 5, dtype=torch.bool)
batch["action_is_pad"][:4, -1] = True
ap.train()
losses = []
for _ in range(30):
    loss, _ = ap.forward(batch)
    opt.zero_grad(); loss.backward(); opt.step(); losses.append(float(loss.detach()))
assert np.isfinite(losses).all() and losses[-1] < 0.9 * losses[0], losses
ap.save_pretrained(tmp / "lerobot-act")
ours = load_policy(tmp / "lerobot-act")
assert ours.kind == "act" and ours.period_steps == 20 and ours.chunk_size == 3
same_actions(BilateralACTPolicy.from_pretrained(str(tmp / "lerobot-act")), ours)
# a fresh policy starts from the weights our trainer draws for the same seed (lerobot-train's --seed:
# set_seed -> torch.manual_seed), ACT and LSTM alike
from dataclasses import asdict
from bilateral_il.policies.lerobot_bilateral import act_model, build_model
firsts = []
for seed in (0, 3):
    torch.manual_seed(seed)
    fresh = BilateralACTPolicy(acfg, dataset_stats=stats)
    mine = act_model(asdict(acfg), 20)
    mine.init_weights(torch.Generator().manual_seed(seed))
    assert all(torch.equal(a, b) for a, b in zip(fresh.model.parameters(), mine.parameters(), strict=True))
    firsts.append(next(fresh.model.parameters()).detach().clone())
    torch.manual_seed(seed)
    fresh = BilateralPolicy(cfg, dataset_stats=stats)
    mine = build_model(cfg.model, cfg.hidden_size, cfg.num_layers, cfg.autoregression, cfg.lower)
    mine.init_weights(torch.Generator().manual_seed(seed))
    assert all(torch.equal(a, b) for a, b in zip(fresh.model.parameters(), mine.parameters(), strict=True))
assert not torch.equal(*firsts)
# our ACT's --relative-yaw is ours only: the plugin's loop trains absolute yaw and says so
try:
    BilateralACTConfig(relative_yaw=True, device="cpu")
    raise SystemExit("relative_yaw accepted by bilateral_act")
except ValueError as exc:
    assert "relative_yaw" in str(exc), exc
print("ok")
"""


def test_select_action_equals_our_policy_step_both_ways(tmp_path) -> None:
    require_lerobot_venv()
    r = subprocess.run([str(VENV_BIN / "python"), "-c", CODE, str(tmp_path)], capture_output=True, text=True,
                       env=lerobot_env(tmp_path), timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-4000:]
    assert r.stdout.strip().endswith("ok")


def test_export_of_a_missing_checkpoint_is_one_line_and_exit_2(tmp_path) -> None:
    cmd = [sys.executable, "-m", "bilateral_il.cli", "export-lerobot", "--model", str(tmp_path / "no"),
           "--out", str(tmp_path / "x")]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no checkpoint" in r.stderr
