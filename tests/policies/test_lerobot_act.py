"""LeRobot 0.4.4's own ACT as a baseline: the torchvision stand-in raises on any use, and (in
``.venv-lerobot-act``, ``make lerobot-act``) the state-only ACT trains and runs through our
runner with the stand-in, so it never uses torchvision. ``make test`` builds that venv; without
it the second test skips with one line, and fails under CI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
STANDINS = ROOT / "tests" / "policies" / "lerobot_act_standins"
VENV_PY = ROOT / ".venv-lerobot-act" / "bin" / "python"


def _run(python: str | Path, code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=f"{ROOT / 'src'}{os.pathsep}{STANDINS}", OMP_NUM_THREADS="1")
    return subprocess.run([str(python), "-c", code], capture_output=True, text=True, env=env, timeout=600)


def test_the_torchvision_standin_imports_every_name_and_raises_on_any_use() -> None:
    r = _run(
        sys.executable,
        """
import torchvision
from torchvision.models._utils import IntermediateLayerGetter
from torchvision.ops.misc import FrozenBatchNorm2d
import torchvision.transforms.v2.functional as F
from torchvision.transforms import v2
class Mine(v2.Transform):  # LeRobot subclasses its transforms at import: that must work
    pass
for use in (lambda: FrozenBatchNorm2d(3), lambda: IntermediateLayerGetter(None, {}), lambda: F.resize(1, 2),
            lambda: Mine(), lambda: torchvision.models.resnet18(), lambda: v2.Compose([])):
    try:
        use()
    except torchvision.StandInUsed:
        continue
    raise SystemExit("a use did not raise")
print(len(torchvision.USES))
""",
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["6"]


def test_lerobot_act_trains_state_only_and_runs_through_our_runner_without_torchvision(tmp_path) -> None:
    if not VENV_PY.is_file():  # make test builds it: under CI a missing venv fails (issue 27)
        if os.environ.get("CI"):
            pytest.fail(f"{VENV_PY} is missing: make test builds it (make lerobot-act)")
        pytest.skip("no .venv-lerobot-act (make lerobot-act; make test builds it)")
    r = _run(
        VENV_PY,
        f"""
import numpy as np, torch, torchvision
torch.set_num_threads(1)
from bilateral_il.training.synthetic import synthetic_episodes
from bilateral_il.training.lerobot_act import LeRobotACTTrainConfig, train_lerobot_act
from bilateral_il.policies.lerobot_act import load_lerobot_act
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.task import HeightSchedule
eps = synthetic_episodes(3, duration_s=1.0, seed=2)
cfg = LeRobotACTTrainConfig(chunk_size=3, dim_model=16, n_heads=2, dim_feedforward=16, latent_dim=4,
                            epochs=4, steps_per_epoch=5, batch_size=16)
rec = train_lerobot_act(cfg, eps, {str(tmp_path / "lr")!r})
assert rec["final_loss"] < rec["first_loss"], rec
p = load_lerobot_act({str(tmp_path / "lr")!r})
assert p.kind == "lerobot_act" and p.period_steps == 20
for command in ("conv", "fb"):
    s = RunSettings(duration_s=0.2, command=command)
    res = run_autonomous(p, [HeightSchedule.parse("45")] * 2, [1, 2], s)
    m = res[0].record["prediction.master"]
    assert np.isfinite(m[19:]).all() and res[0].meta["policy_period_steps"] == 20
print("uses", len(torchvision.USES))
""",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "uses 0" in r.stdout
