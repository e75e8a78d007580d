"""Ray executor and Ray Tune sweep on a local Ray instance (num_cpus=2): equal results, resumes."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from scaling_helpers import MICRO_SRC, kill_session, tables, wait_for

from bilateral_il.experiments.reproduce import reproduce
from bilateral_il.scaling.executors import Job

pytestmark = [pytest.mark.ray, pytest.mark.slow]
SRC = str(Path(__file__).resolve().parents[2] / "src")


@pytest.fixture(scope="module")
def local_reference(micro, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "rep"
    reproduce(str(out), micro, workers=1)
    return out


def test_killed_ray_reproduce_resumes_and_gives_the_local_tables_bit_for_bit(
    ray_session, micro, local_reference, tmp_path
):
    """A Ray reproduce killed after its first training (driver and Ray instance, SIGKILL),
    resumed on Ray: finished trainings are kept, and every table equals the local run's."""
    from bilateral_il.scaling import RayExecutor

    out = tmp_path / "rep"
    script = (
        "from bilateral_il.experiments.reproduce import Preset, reproduce\n"
        "from bilateral_il.scaling import RayExecutor\n"
        f"reproduce({str(out)!r}, {MICRO_SRC}, executor=RayExecutor())\n"
    )
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        wait_for(lambda: any((out / "models").glob("*/result.json")), 120, proc)
        kill_session(proc.pid)  # the driver and the Ray instance it started
    finally:
        proc.kill()
        proc.wait()
    finished = {f.parent.name: f.read_text() for f in (out / "models").glob("*/result.json")}
    assert finished
    ex = RayExecutor()
    _, _, times = reproduce(str(out), micro, executor=ex)
    ex.close()  # the session's Ray stays up: the executor did not start it
    assert ray_session.is_initialized()
    assert times.reused["collect"] and not times.reused["run"]
    for name, text in finished.items():  # not retrained: the same result (its wall time too)
        assert (out / "models" / name / "result.json").read_text() == text
    ref = tables(local_reference)
    assert tables(out) == ref
    assert len(ref["run_cells"]) == 3 * 2 and ref["variance_ratios"]  # 3 (model, command) x 2 heights
    # the driver wrote every job's folder: checkpoints, run records, per-batch results
    for name in ("s2m-s0", "s2sm-n2-s0"):
        assert (out / "models" / name / "checkpoint" / "model.safetensors").is_file()
    assert (out / "runs" / "s2sm-n2-s0-fb" / "test-h45-seed7000" / "record.npz").is_file()
    cfg = json.loads((out / "models" / "s2sm-n2-s0" / "checkpoint" / "config.json").read_text())
    assert cfg["dataset"]["root"] == str(out / "data")  # the driver's path, not a node's copy
    assert json.loads((out / "report" / "results.json").read_text())["settings"]["executor"] == "ray"


def test_killed_ray_tune_sweep_resumes_from_tune_storage_and_matches_local_trials(ray_session, tmp_path):
    """``sweep --executor ray`` killed after its first scored trial, resumed by Tune.restore."""
    from bilateral_il.experiments.sweep import PRESETS, sweep

    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "bilateral_il.cli", "sweep", "--preset", "tiny", "--samples", "3",
           "--executor", "ray", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": SRC}, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    def scored() -> list[Path]:
        return [f for f in (out / "tune" / "sweep").glob("*/result.json") if '"score"' in f.read_text()]

    try:
        wait_for(lambda: (out / "tune" / "sweep").is_dir() and scored(), 150, proc)
        kill_session(proc.pid)
    finally:
        proc.kill()
        proc.wait()
    before = {json.loads(f.read_text().splitlines()[-1])["trial"]: json.loads(f.read_text().splitlines()[-1])
              for f in scored()}  # fmt: skip
    preset = replace(PRESETS["tiny"], samples=3)
    res = sweep(str(out), preset, executor="ray")
    assert ray_session.is_initialized()
    assert res.resumed >= 1
    for t, m in before.items():  # finished before the kill: kept, not run again
        assert res.rows[t]["time_s"] == m["time_s"]
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert [int(r["trial"]) for r in rows] == [0, 1, 2] and all(r["status"] == "ok" for r in rows)
    for r in rows:  # parameters drawn from the preset's space; score from strict runs and fidelity
        assert r["hidden_size"] in ("8", "16") and 3e-3 <= float(r["lr"]) <= 3e-2
        k, n, c = int(r["strict_successes"]), int(r["runs"]), float(r["closeness"])
        assert n == 1 and 0.0 <= c <= 1.0
        assert float(r["score"]) == pytest.approx(k / n + c / (n + 1))
    best = json.loads((out / "best.json").read_text())
    assert best["score"] == max(float(r["score"]) for r in rows)
    assert best["config"]["model"] == "s2sm" and best["config"]["autoregression"] == 5
    assert (out / "score_vs_params.png").stat().st_size > 1000
    # run again: Tune restores the finished experiment and trains nothing
    again = sweep(str(out), preset, executor="ray")
    assert again.resumed == 3 and [r["time_s"] for r in again.rows] == [r["time_s"] for r in res.rows]
    # the first trial under the local executor: the same configuration, the same score
    local = sweep(str(tmp_path / "local"), replace(preset, samples=1), executor="local", workers=1)
    keys = ("hidden_size", "lr", "epochs", "input_noise_std", "score")
    assert {k: local.rows[0][k] for k in keys} == {k: res.rows[0][k] for k in keys}


def _copy_and_count(job: dict) -> dict:
    """Reads its input folder, writes its output folder; a bad value is the user's error."""
    from bilateral_il.errors import UserError

    if job["x"] < 0:
        raise UserError(f"x must be >= 0, got {job['x']}")
    text = (Path(job["src"]) / "in.txt").read_text()
    Path(job["dst"]).mkdir(parents=True, exist_ok=True)
    (Path(job["dst"]) / "out.txt").write_text(text * job["x"])
    return {"n": len(text) * job["x"], "src_was": job["src"]}


@pytest.mark.parametrize("shared_fs", [False, True])
def test_ray_executor_ships_folders_or_uses_the_shared_disk(ray_session, tmp_path, shared_fs):
    from ray import cloudpickle

    from bilateral_il.errors import UserError
    from bilateral_il.scaling import RayExecutor

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "in.txt").write_text("ab")
    jobs = [Job({"x": x, "src": str(tmp_path / "in"), "dst": str(tmp_path / f"out{x}")},
                inputs=("src",), output="dst") for x in (1, 3)]  # fmt: skip
    done = []
    ex = RayExecutor(shared_fs=shared_fs)
    res = ex.map(_copy_and_count, jobs, "test", lambda i, r: done.append(i))
    assert [r["n"] for r in res] == [2, 6] and sorted(done) == [0, 1]
    assert (tmp_path / "out3" / "out.txt").read_text() == "ababab"  # written by the driver, or the task
    # a shipped input is read from the node's cache, keyed by its content; a shared one in place
    assert (res[0]["src_was"] == str(tmp_path / "in")) == shared_fs
    with pytest.raises(UserError, match="x must be >= 0, got -1"):
        ex.map(_copy_and_count, [replace(jobs[0], args={**jobs[0].args, "x": -1})], "test")
    ex.close()
