"""Videos: a real 3.2 s demonstration (touchdown near 1.2 s, strokes from 1.9 s) at low resolution."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bilateral_il.cli import main
from bilateral_il.render.clip import ClipSettings, frame_samples
from bilateral_il.render.source import replay_from_record

# CI installs PyAV (the video extra) and EGL (.ci/run): there these tests run, never skip
av = pytest.importorskip("av") if not os.environ.get("CI") else __import__("av")

W, H = 160, 120


def _gl_available() -> bool:
    try:
        from bilateral_il.render.clip import ClipRenderer

        ClipRenderer(16, 16).close()
    except Exception:
        return False
    return True


needs_gl = pytest.mark.skipif(
    not os.environ.get("CI") and not _gl_available(), reason="no OpenGL backend (MUJOCO_GL) opens here"
)


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> dict:
    """A 3.2 s dataset of one demonstration at 45 mm, and the same episode as a teleop folder."""
    from bilateral_il.datasets import load_dataset
    from bilateral_il.teleop.collect import collect

    root = tmp_path_factory.mktemp("render")
    data = root / "data"
    collect(str(data), [45.0], 1, 3.2, seed=0, quiet=True)
    ep = load_dataset(data).episodes[0]
    folder = root / "teleop"
    folder.mkdir()
    np.savez_compressed(folder / "record.npz", **ep.columns)
    (folder / "meta.json").write_text(json.dumps(ep.meta))
    (folder / "summary.json").write_text(json.dumps({"height_schedule_mm": "45", "seed": 0}))
    return {"data": data, "folder": folder, "record": ep.columns, "meta": ep.meta}


def _decode(path: Path) -> tuple[list[np.ndarray], object]:
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(stream)]
        return frames, (stream.codec_context.name, stream.average_rate)


def test_frame_samples_one_per_thirtieth_of_a_second():
    idx = frame_samples(1000, 30)
    assert len(idx) == 30 and idx[0] == 0 and idx[-1] == 967  # 29/30 s
    assert np.all(np.diff(idx) >= 33) and np.all(np.diff(idx) <= 34)
    assert len(frame_samples(13000, 30)) == 390
    window = frame_samples(13000, 30, 4.0, 10.0)
    assert len(window) == 180 and window[0] == 4000 and window[-1] < 10000


@needs_gl
def test_render_teleop_folder_decodes_with_expected_frames(demo, tmp_path):
    clip = tmp_path / "teleop.mp4"
    args = ["render", str(demo["folder"]), "--out", str(clip), "--width", str(W), "--height", str(H)]
    assert main([*args, "--start-s", "0.5", "--end-s", "1.5"]) == 0
    frames, (codec, rate) = _decode(clip)
    assert codec == "h264" and rate == 30
    assert len(frames) == 30  # 1 s at 30 fps
    assert frames[0].shape == (H, 2 * W, 3)  # master | slave
    # an existing clip is kept unless --overwrite
    before = clip.read_bytes()
    assert main([*args, "--end-s", "0.2"]) == 2
    assert clip.read_bytes() == before


@needs_gl
def test_render_dataset_episode(demo, tmp_path, capsys):
    clip = tmp_path / "ep.mp4"
    base = ["render", "--dataset", str(demo["data"]), "--out", str(clip), "--width", "64", "--height", "48"]
    assert main([*base, "--episode", "0", "--end-s", "0.5"]) == 0
    frames, _ = _decode(clip)
    assert len(frames) == 15
    assert main([*base, "--episode", "3", "--overwrite"]) == 2
    assert "episodes 0..0" in capsys.readouterr().err


def _slave_only(demo) -> dict:
    """The demonstration's columns as an autonomous run holds them (no master)."""
    rec = {k: v for k, v in demo["record"].items() if k not in ("action", "truth.theta_m")}
    return replay_from_record(rec, {"command": "fb", "paper_height_mm": 45.0}, "run")


def _frames_at(replay, times_s: list[float], w: int = W, h: int = H):
    """Uncompressed frames (no overlay) at the given times, with the pen's pixel in each."""
    from bilateral_il.render.clip import ClipRenderer
    from bilateral_il.render.scene import project

    settings = ClipSettings(width=w, height=h, overlay=False)
    wanted = {int(round(t * 30)) for t in times_s}
    out = {}
    with ClipRenderer(w, h) as r:
        for i, frame in enumerate(r.frames(replay, settings)):
            if i in wanted:
                k = frame_samples(replay.frames, 30)[i]
                arm = _arm_points(replay.theta_s[k])
                out[i / 30] = (frame.copy(), project(r._renderer.scene, arm, w, h), r.ink.inked().copy(), k)
    return out


def _arm_points(theta: np.ndarray) -> np.ndarray:
    """Points along the slave's upper arm and forearm (shoulder to pen tip), desk frame."""
    from bilateral_il import kinematics

    g = kinematics.GEOMETRY
    t1, t2, t3 = theta
    shoulder = np.array([0.0, 0.0, g.shoulder_height_m])
    d = lambda a: np.array([np.cos(t1) * np.cos(a), np.sin(t1) * np.cos(a), np.sin(a)])  # noqa: E731
    elbow = shoulder + g.link1_m * d(t2)
    tip = elbow + g.link2_m * d(t2 + t3)
    s = np.linspace(0, 1, 30)[:, None]
    return np.vstack([shoulder + s * (elbow - shoulder), elbow + s * (tip - elbow)])


@needs_gl
def test_pixels_change_where_the_pen_moves_and_nowhere_else(demo):
    replay = _slave_only(demo)
    f = _frames_at(replay, [2.8, 3.1])  # mid-stroke
    (a, arm_a, _, ka), (b, arm_b, _, kb) = f[min(f)], f[max(f)]
    tip_a, tip_b = replay.pen_xy_m[ka], replay.pen_xy_m[kb]
    assert np.linalg.norm(tip_b - tip_a) > 0.005  # the pen moved more than 5 mm on the paper
    changed = np.abs(a.astype(int) - b.astype(int)).sum(axis=-1) > 24
    rows, cols = np.mgrid[0:H, 0:W]
    # near the arm in either frame, or the ink laid between them
    between = np.flatnonzero(replay.contact[ka : kb + 1]) + ka
    ink = np.c_[replay.pen_xy_m[between], replay.paper_height_m[between]]
    near = np.zeros((H, W), bool)
    for pts in (arm_a, arm_b, _project_like(ink)):
        for c, r in pts:
            near |= (cols - c) ** 2 + (rows - r) ** 2 <= 8**2
    assert changed.sum() > 20  # the pen and arm moved on screen
    tip_px = arm_b[-1]
    assert changed[(cols - tip_px[0]) ** 2 + (rows - tip_px[1]) ** 2 <= 6**2].any()
    assert not (changed & ~near).any(), "pixels changed away from the arm and the new ink"
    # the desk, the base and the paper far from the pen are identical
    assert np.array_equal(a[~near], b[~near])


def _project_like(points: np.ndarray, w: int = W, h: int = H) -> np.ndarray:
    """Ink points (N, 3) projected with the fixed slave camera (the same for every frame)."""
    from bilateral_il.render.clip import ClipRenderer
    from bilateral_il.render.scene import project

    with ClipRenderer(w, h) as r:
        r.view("slave")
        return project(r._renderer.scene, points, w, h)


@needs_gl
def test_ink_trail_appears_after_contact(demo):
    replay = _slave_only(demo)
    first = int(np.argmax(replay.contact))
    assert 0.9 < first / 1000 < 1.5  # the demonstration touches down near 1.3 s
    t_before = (first - 100) / 1000
    f = _frames_at(replay, [round(t_before * 30) / 30, 3.15], 320, 240)
    (before, _, ink_before, _), (after, arm_after, ink_after, k_after) = f[min(f)], f[max(f)]
    assert not ink_before.any()
    assert ink_after.sum() > 100  # texture pixels inked
    # rendered: the paper is darker and bluer where the pen drew, away from where the arm is now
    touched = np.flatnonzero(replay.contact[: k_after + 1])
    pts = np.c_[replay.pen_xy_m[touched], replay.paper_height_m[touched]]
    px = np.round(_project_like(pts, 320, 240)).astype(int)
    far = np.min(np.linalg.norm(px[:, None, :] - arm_after[None, :, :], axis=-1), axis=1) > 10
    assert far.sum() > 10
    c, r = px[far].T
    lum_before = before[r, c].astype(float).mean(axis=-1)
    lum_after = after[r, c].astype(float).mean(axis=-1)
    assert np.median(lum_before - lum_after) > 25  # measured 39 (paper ~170, inked ~130)
    assert np.median(after[r, c, 2].astype(int) - after[r, c, 0].astype(int)) > 20  # blue ink


def test_no_gl_backend_exits_2_with_one_line(demo, tmp_path):
    env = {**os.environ, "MUJOCO_GL": "disable"}
    out = tmp_path / "x.mp4"
    cmd = [sys.executable, "-m", "bilateral_il.cli", "render", str(demo["folder"]), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "MUJOCO_GL=disable" in lines[0]
    assert "libegl1" in lines[0] and "libosmesa6" in lines[0]
    assert not out.exists() and not list(tmp_path.glob(".x.mp4*"))


def test_bad_mujoco_gl_is_refused_before_any_command(tmp_path):
    env = {**os.environ, "MUJOCO_GL": "nonsense"}
    r = subprocess.run([sys.executable, "-m", "bilateral_il.cli", "info", str(tmp_path)],
                       capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "MUJOCO_GL" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_viewer_without_a_display_exits_2_before_running(tmp_path):
    # the live viewer itself needs a display and is not tested here (docs/videos.md)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "tele"
    cmd = [sys.executable, "-m", "bilateral_il.cli", "teleop", "--viewer", "--duration-s", "0.1"]
    cmd += ["--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 2 and "display" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_on_step_hook_sees_every_step_and_changes_nothing():
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.loop import TeleopSettings, run_teleop

    args = ([HeightSchedule.constant(45.0)], [3], TeleopSettings(duration_s=0.2))
    seen = []
    hooked, _ = run_teleop(*args, on_step=lambda world, k: seen.append((k, world.time_s)))
    plain, _ = run_teleop(*args)
    assert [k for k, _ in seen] == list(range(200))
    assert np.allclose([t for _, t in seen], 0.001 * np.arange(1, 201))  # after each step
    assert all(np.array_equal(hooked[0][c], plain[0][c]) for c in plain[0])


def test_a_record_without_ground_truth_replays_encoder_angles(demo):
    """Hardware records hold no truth.*: encoder angles, and contact from the kinematics."""
    rec = {k: v for k, v in demo["record"].items() if not k.startswith("truth.")}
    replay = replay_from_record(rec, {"paper_height_mm": 45.0}, "touch")
    truth = replay_from_record(demo["record"], demo["meta"], "sim")
    assert replay.angles == "encoder" and replay.command == "teleop"
    assert np.max(np.abs(replay.theta_s - truth.theta_s)) < 2e-3  # quantised, noisy encoders
    assert np.allclose(replay.paper_height_m, 0.045)
    agree = np.mean(replay.contact == truth.contact)
    assert agree > 0.9 and replay.contact[-1] and not replay.contact[0]
