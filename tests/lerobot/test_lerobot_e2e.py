"""LeRobot 0.4.4's own tools on our plugins, end to end, offline (issue 27):

``lerobot-record`` of 2 episodes on the simulated pair (touch_slave + touch_master,
sim-realtime) → our ``info`` and ``train`` open and train on it → ``lerobot-train
--policy.type=bilateral`` a few steps → our ``run`` and ``evaluate`` on its checkpoint.
On the way: every recorded frame is the state of one 1 kHz tick of the pair's record, and that
record (and so its 4ch figures) is our teleop's for the same seed, bit for bit.

Runs in ``.venv-lerobot-act`` with the plugins installed (``make lerobot-act``, which
``make test`` builds).
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from lerobot_helpers import VENV_BIN, lerobot_env, require_lerobot_venv

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (VENV_BIN / "lerobot-record").is_file(), reason="no .venv-lerobot-act (make lerobot-act)"
    ),
]


def _run(cmd: list[str], env: dict[str, str], timeout: int = 300) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    assert r.returncode == 0, f"{cmd[0]} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


def _ours(capsys, monkeypatch):
    """Our commands in this process (``bilateral_il.cli.main``): what is under test here are
    LeRobot's tools and our plugins, which do run as subprocesses; our own CLI's entry point is
    tested in subprocesses elsewhere (tests/e2e). Returns ``ours(*args) -> stdout``."""
    from bilateral_il import progress
    from bilateral_il.cli import main

    monkeypatch.setenv(progress.ENV, "1")  # main() sets it for --no-progress; undone after the test

    def ours(*args: str) -> str:
        capsys.readouterr()
        code = main(list(args))
        out, err = capsys.readouterr()
        assert code == 0, f"bilateral-il {args[0]} exited {code}:\n{out[-2000:]}\n{err[-4000:]}"
        return out

    return ours


def test_lerobot_record_train_then_our_run_and_evaluate(tmp_path, capsys, monkeypatch) -> None:
    require_lerobot_venv()
    env = lerobot_env(tmp_path)
    ours = _ours(capsys, monkeypatch)
    data, session = tmp_path / "touch-ds", tmp_path / "session"
    _run([str(VENV_BIN / "lerobot-record"), "--robot.type=touch_slave", "--robot.device=sim-realtime",
          "--robot.seed=3", "--robot.height_mm=45", "--robot.duration_s=30", f"--robot.record_dir={session}",
          "--teleop.type=touch_master", "--teleop.device=sim-realtime", "--dataset.repo_id=local/touch",
          f"--dataset.root={data}", "--dataset.single_task=draw arcs through A and B", "--dataset.fps=50",
          "--dataset.episode_time_s=2", "--dataset.reset_time_s=0", "--dataset.num_episodes=2",
          "--dataset.push_to_hub=false", "--dataset.video=false", "--play_sounds=false"], env)  # fmt: skip

    # the pair's 1 kHz record is our teleop's for the same seed, so are its 4ch figures
    from bilateral_il.datasets import load_dataset
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.episode import summarize
    from bilateral_il.teleop.loop import TeleopSettings, run_teleop

    rec = dict(np.load(session / "record.npz"))
    n = len(rec["action"])
    summary = json.loads((session / "summary.json").read_text())
    assert summary["ended_by"] == "stopped" and n == summary["ticks"] >= 4000  # 2 episodes of 2 s and more
    ref = run_teleop([HeightSchedule.parse("45")], [3], TeleopSettings(duration_s=n / 1000))[0][0]
    for c, v in ref.items():
        assert np.array_equal(rec[c], v), c
    figures = summarize(ref, TeleopSettings().task)["metrics"]
    for k in ("sync_position_rms_rad", "force_sum_ratio", "force_sum_rms_nm"):
        assert summary["metrics"][k] == figures[k], k
    assert figures["sync_position_rms_rad"] < 0.01  # and it is a good demonstration

    # our info and reader: 2 episodes at 50 fps; every frame is the state of one tick of that record
    info = ours("info", str(data))
    assert "50 fps" in info and "episodes: 2" in info
    ds = load_dataset(data)
    s32, m32 = rec["observation.state"].astype(np.float32), rec["action"].astype(np.float32)
    last = -1
    for ep in ds.episodes:
        assert 50 <= ep.length <= 101, ep.length  # 2 s at 50 fps (fewer if the loop fell behind)
        for s, m in zip(ep.columns["observation.state"], ep.columns["action"], strict=True):
            (ticks,) = np.nonzero((s32 == s.astype(np.float32)).all(axis=1))
            assert len(ticks) >= 1 and ticks[-1] > last
            last = ticks[-1]
            assert ((m32[last:] == m.astype(np.float32)).all(axis=1)).any()  # M read at that tick or after
    ours("train", "--data", str(data), "--model", "s2sm", "--epochs", "2", "--out", str(tmp_path / "ours"),
         "--no-progress")  # fmt: skip

    # LeRobot trains our S2SM N = 2 a few steps; its checkpoint runs through our run and evaluate
    refs = tmp_path / "refs"  # demonstrations with ground truth, for the strict rule's references
    ours("collect", "--heights-mm", "45", "--trials-per-height", "1", "--duration-s", "8", "--out", str(refs),
         "--no-progress")  # fmt: skip
    out = tmp_path / "lerobot-train"
    _run([str(VENV_BIN / "lerobot-train"), "--policy.type=bilateral", "--policy.model=s2sm",
          "--policy.autoregression=2", "--policy.dataset_fps=50", "--policy.sequence_steps=20",
          f"--policy.references_from={refs}", "--policy.device=cpu", "--policy.push_to_hub=false",
          "--dataset.repo_id=local/touch", f"--dataset.root={data}", f"--output_dir={out}", "--steps=20",
          "--batch_size=8", "--save_freq=20", "--log_freq=10", "--eval_freq=0", "--wandb.enable=false",
          "--num_workers=0", "--seed=1"], env)  # fmt: skip
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    cfg = json.loads((ckpt / "config.json").read_text())
    assert (
        cfg["type"] == "bilateral" and cfg["model"] == "s2sm" and "45" in json.loads(cfg["references_json"])
    )
    assert not list(ckpt.glob("*.bin")) and not list(ckpt.glob("*.pt"))  # safetensors + JSON only

    ours("run", "--model", str(ckpt), "--height-mm", "45", "--command", "fb", "--duration-s", "1",
         "--out", str(tmp_path / "run"))  # fmt: skip
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["policy_kind"] == "s2sm" and meta["policy_period_steps"] == 20
    pred = np.load(tmp_path / "run" / "record.npz")["prediction.master"]
    assert np.isfinite(pred[19:]).all()
    ours("evaluate", "--model", str(ckpt), "--seeds", "1", "--duration-s", "2", "--command", "fb",
         "--no-diagnostics", "--out", str(tmp_path / "eval"), "--no-progress")  # fmt: skip
    rows = json.loads((tmp_path / "eval" / "results.json").read_text())["rows"]
    assert len(rows) == 3 and all(
        r["command"] == "fb" and r["strict"]["failed"] for r in rows
    )  # 3 dev heights
    assert all(r["fidelity"]["reference_height_mm"] == 45.0 for r in rows)  # judged against the references
