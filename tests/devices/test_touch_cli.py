"""The commands on two Touch devices through the stand-in, in subprocesses: libHD.so found by
name on LD_LIBRARY_PATH, outputs written, force off after Ctrl-C (SIGINT) and SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fake_hd_helpers import DEVICES, HAND, read_state, wait_for_force_on

ROOT = Path(__file__).resolve().parents[2]


def _env(fake_hd_dir: Path, state: Path, **extra: str) -> dict:
    env = dict(os.environ)
    env.pop("BILATERAL_IL_LIBHD", None)
    env.update(LD_LIBRARY_PATH=str(fake_hd_dir), FAKE_HD_DEVICES=DEVICES, FAKE_HD_HAND=HAND,
               FAKE_HD_STATE=str(state), PYTHONPATH=str(ROOT / "src"), **extra)  # fmt: skip
    return env


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "bilateral_il.cli", *args]


def test_teleop_on_two_touch_devices_writes_the_outputs(fake_hd_dir, tmp_path):
    state = tmp_path / "state.txt"
    out = tmp_path / "teleop"
    cmd = _cli("teleop", "--device", "touch", "--master", "master", "--slave", "slave",
               "--duration-s", "1.5", "--out", str(out))  # fmt: skip
    p = subprocess.run(cmd, env=_env(fake_hd_dir, state), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert {"record.npz", "summary.json", "meta.json", "timing.png", "joints.png"} <= {
        f.name for f in out.iterdir()
    }
    summary = json.loads((out / "summary.json").read_text())
    rt = summary["realtime"]
    assert set(rt) >= {"ticks", "period_p50_us", "period_p99_us", "period_max_us", "deadline_misses",
                       "policy_latency_p50_ms", "policy_latency_p99_ms"}  # fmt: skip
    assert summary["metrics"]["sync_position_rms_rad"] < 0.02 and summary["success"] is None
    assert rt["servo"] == "C"  # the tick ran in the C servo shim, inside the HD servo loop
    rec = np.load(out / "record.npz")
    assert not [k for k in rec.files if k.startswith("truth.")]
    dev = read_state(state)
    assert all(d["force"] == 0 and d["torque_mnm"] == [0, 0, 0] for d in dev.values()), dev


def test_missing_device_exits_2_with_one_line(fake_hd, tmp_path, capsys):
    from bilateral_il.cli import main

    code = main(["teleop", "--device", "touch", "--master", "master", "--slave", "nope",
                 "--libhd", fake_hd.path, "--out", str(tmp_path / "o")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "'nope' not found" in err
    assert main(["teleop", "--device", "touch", "--master", "master", "--out", str(tmp_path / "o")]) == 2
    assert "--master NAME --slave NAME" in capsys.readouterr().err


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_ends_the_run_with_force_off_and_the_record_kept(fake_hd_dir, tmp_path, sig, code):
    state = tmp_path / "state.txt"
    out = tmp_path / "teleop"
    cmd = _cli("teleop", "--device", "touch", "--master", "master", "--slave", "slave",
               "--duration-s", "30", "--out", str(out))  # fmt: skip
    p = subprocess.Popen(
        cmd, env=_env(fake_hd_dir, state), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # not ignored, as in a shell's
    )  # fmt: skip
    # signal once the session is running (primed, force on), so the test is of the running
    # loop's exit path whatever the machine's speed
    wait_for_force_on(p, state)
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert p.returncode == code, err
    dev = read_state(state)
    assert set(dev) == {"master", "slave"}
    assert all(d["force"] == 0 and d["torque_mnm"] == [0, 0, 0] for d in dev.values()), dev
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ended_by"] == sig.name and summary["realtime"]["servo"] == "C"


def test_run_on_the_touch_slave_keeps_run_metrics_without_success(fake_hd, tmp_path, capsys):
    import torch

    from bilateral_il.cli import main
    from bilateral_il.policies import make_config, make_model
    from bilateral_il.policies.checkpoint import save_checkpoint
    from bilateral_il.policies.normalization import NormStats

    torch.manual_seed(0)
    # a residual model starts with a zero head: it predicts that the slave stays where it is
    model = make_model(make_config("s2sm", hidden_size=8, num_layers=1, autoregression=1))
    norm = NormStats(np.zeros(9), np.ones(9), np.zeros(9), np.ones(9))
    model.set_normalization({k: torch.as_tensor(v) for k, v in norm.to_dict().items()})
    ckpt = save_checkpoint(tmp_path / "ckpt", model, norm, {"results": {"epochs": 0}})
    out = tmp_path / "run"
    code = main(["run", "--model", str(ckpt), "--device", "touch", "--slave", "slave",
                 "--libhd", fake_hd.path, "--command", "fb", "--duration-s", "1",
                 "--out", str(out)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] is None and summary["loose"] is None and "success_note" in summary
    assert summary["device"] == "touch" and summary["ended_by"] == "completed"
    assert summary["variances"] is not None and summary["realtime"]["policy_requests"] == 50
    assert {"timing.png", "joints.png", "record.npz"} <= {p.name for p in out.iterdir()}
    fake_hd.assert_off("slave")


@pytest.mark.parametrize("servo", ["python", "c"])
def test_sigint_ends_the_run_with_force_off_when_started_with_sigint_ignored(fake_hd_dir, tmp_path, servo):
    """A script's background job inherits SIGINT ignored (Python then installs no handler of its
    own): a run on the devices takes Ctrl-C all the same, on either tick (docs/hardware.md)."""
    state = tmp_path / "state.txt"
    out = tmp_path / "teleop"
    cmd = _cli("teleop", "--device", "touch", "--master", "master", "--slave", "slave", "--servo", servo,
               "--duration-s", "30", "--out", str(out))  # fmt: skip
    p = subprocess.Popen(
        cmd, env=_env(fake_hd_dir, state), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),  # as `cmd &` in a script
    )  # fmt: skip
    wait_for_force_on(p, state)
    t_sig = time.monotonic()
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=20)  # the run is 30 s long: an ignored SIGINT times out
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, err
    assert time.monotonic() - t_sig < 20
    dev = read_state(state)
    assert all(d["force"] == 0 and d["torque_mnm"] == [0, 0, 0] for d in dev.values()), dev
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ended_by"] == "SIGINT"
