"""Issue 27: a recording by LeRobot 0.4.4's own ``lerobot-record`` through our plugins, against our teleop.

``lerobot-record`` (touch_slave + touch_master, ``sim-realtime``, seed 0, 45 mm) records EPISODES
episodes of EPISODE_S s at 50 fps into a LeRobot dataset, while the pair keeps its own 1 kHz
record (``--robot.record_dir``). The row stored in docs/results/issue27-lerobot-record.json holds:
whether that 1 kHz record equals the batch teleop's for the same seed bit for bit, the 4ch
figures of its first 13 s beside those of ``bilateral-il teleop --seed 0`` (13 s), the same
figures computed from the 50 fps frames of each LeRobot episode, and the C tick's timing.
Usage (from the repository root; ``make lerobot-act`` first)::

    python studies/issue27_lerobot_record.py [EPISODES] [EPISODE_S]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "lerobot"))
from lerobot_helpers import VENV_BIN, lerobot_env  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.task import HeightSchedule  # noqa: E402
from bilateral_il.teleop.episode import summarize  # noqa: E402
from bilateral_il.teleop.loop import TeleopSettings, run_teleop  # noqa: E402

OUT = ROOT / "docs" / "results" / "issue27-lerobot-record.json"
FIGURES = (
    "sync_position_rms_rad",
    "force_sum_ratio",
    "force_sum_rms_nm",
    "rfob_rel_error",
    "contact_fraction",
)


def frame_figures(s: np.ndarray, m: np.ndarray) -> dict[str, float]:
    """θ_m − θ_s RMS and τ_m + τ_s RMS (eqs. 1, 2) over the frames of one LeRobot episode."""
    return {"sync_position_rms_rad": float(np.sqrt(np.mean((m[:, :3] - s[:, :3]) ** 2))),
            "force_sum_rms_nm": float(np.sqrt(np.mean((m[:, 6:] + s[:, 6:]) ** 2)))}  # fmt: skip


def main(episodes: int = 2, episode_s: float = 13.0) -> dict:
    started, load0 = time.time(), os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="issue27-"))
    data, session = tmp / "ds", tmp / "session"
    cmd = [str(VENV_BIN / "lerobot-record"), "--robot.type=touch_slave", "--robot.device=sim-realtime",
           "--robot.seed=0", "--robot.height_mm=45", f"--robot.duration_s={episodes * episode_s + 30:g}",
           f"--robot.record_dir={session}", "--teleop.type=touch_master", "--teleop.device=sim-realtime",
           "--dataset.repo_id=local/touch", f"--dataset.root={data}",
           "--dataset.single_task=draw arcs through A and B", "--dataset.fps=50",
           f"--dataset.episode_time_s={episode_s:g}", "--dataset.reset_time_s=0",
           f"--dataset.num_episodes={episodes}", "--dataset.push_to_hub=false", "--dataset.video=false",
           "--play_sounds=false"]  # fmt: skip
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=lerobot_env(tmp))
    record_s = time.perf_counter() - t
    if r.returncode:
        raise SystemExit(f"lerobot-record failed:\n{r.stderr[-3000:]}")
    rec = dict(np.load(session / "record.npz"))
    summary = json.loads((session / "summary.json").read_text())
    n = len(rec["action"])
    task = TeleopSettings().task
    batch = run_teleop([HeightSchedule.parse("45")], [0], TeleopSettings(duration_s=n / 1000))[0][0]
    teleop13 = run_teleop([HeightSchedule.parse("45")], [0], TeleopSettings(duration_s=13.0))[0][0]
    plugin13 = summarize({c: v[:13000] for c, v in rec.items()}, task)["metrics"]
    ours13 = summarize(teleop13, task)["metrics"]
    ds = load_dataset(data)
    row = {
        "what": "lerobot-record with lerobot_robot_touch + lerobot_teleoperator_touch (sim-realtime, seed 0, "
        f"45 mm), {episodes} episodes of {episode_s:g} s at 50 fps, against bilateral-il teleop, seed 0",
        "session_ticks": n,
        "session_equals_batch_teleop_bit_for_bit": all(np.array_equal(rec[c], v) for c, v in batch.items()),
        "first_13_s": {"through_lerobot": {k: plugin13[k] for k in FIGURES},
                       "bilateral_il_teleop": {k: ours13[k] for k in FIGURES}},  # fmt: skip
        "lerobot_episodes": [{"frames": e.length, **frame_figures(e.columns["observation.state"],
                                                                  e.columns["action"])}
                             for e in ds.episodes],  # fmt: skip
        "tick_timing": {k: summary["realtime"].get(k) for k in ("ticks", "period_p50_us", "period_p99_us",
                        "period_max_us", "deadline_misses", "scheduling")},
        "lerobot_record_wall_s": round(record_s, 1),
        "load_average_1min_at_start": load0,
        "provenance": provenance(["python", "studies/issue27_lerobot_record.py", *sys.argv[1:]], started),
    }  # fmt: skip
    OUT.write_text(json.dumps(row, indent=1) + "\n")
    return row


if __name__ == "__main__":
    args = sys.argv[1:]
    print(json.dumps(main(int(args[0]) if args else 2, float(args[1]) if len(args) > 1 else 13.0), indent=1))
