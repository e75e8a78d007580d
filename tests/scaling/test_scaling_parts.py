"""Executors, search spaces and the dev score, without Ray; and the one-line errors."""

from __future__ import annotations

import json
import math
import sys

import pytest

from bilateral_il.errors import UserError
from bilateral_il.evaluation.scores import closeness, dev_score
from bilateral_il.experiments.sweep import PRESETS, check_space, sample_trials
from bilateral_il.io import files_hash
from bilateral_il.scaling.executors import Job, LocalExecutor, pack_dir, unpack_dir


def _square(job: dict) -> dict:
    assert not any(k.startswith("_") for k in job)  # the executor's keys never reach the job
    return {"x": job["x"], "y": job["x"] ** 2}


def test_local_executor_keeps_job_order_and_reports_each_job_once():
    jobs = [Job({"x": x}) for x in (3, 1, 2)]
    seen = []
    out = LocalExecutor(2).map(_square, jobs, "test", lambda i, r: seen.append((i, r["y"])))
    assert [r["y"] for r in out] == [9, 1, 4]
    assert sorted(seen) == [(0, 9), (1, 1), (2, 4)]


def _stream_tasks(seen: list):
    """Trainings 3, 1, 2: each, as it ends, asks for two "runs" of its result."""
    from bilateral_il.scaling.executors import Task

    def run_done(r: dict) -> list:
        seen.append(("run", r["x"], r["y"]))
        return []

    def train_done(r: dict) -> list:
        seen.append(("train", r["x"], r["y"]))
        return [Task(_square, Job({"x": r["y"] + k}), then=run_done) for k in (0, 1)]

    return [Task(_square, Job({"x": x}), then=train_done) for x in (3, 1, 2)]


@pytest.mark.parametrize("workers", [1, 2])
def test_stream_runs_each_task_and_each_follow_up_once(workers):
    """``Executor.stream`` (reproduce's train + run): a task's follow-ups run as it ends."""
    seen: list = []
    LocalExecutor(workers).stream(_stream_tasks(seen), "test")
    trains = sorted(e for e in seen if e[0] == "train")
    runs = sorted(e for e in seen if e[0] == "run")
    assert trains == [("train", 1, 1), ("train", 2, 4), ("train", 3, 9)]
    assert runs == sorted(("run", y + k, (y + k) ** 2) for y in (1, 4, 9) for k in (0, 1))
    for t in trains:  # every run came after the training that asked for it
        for k in (0, 1):
            assert seen.index(t) < seen.index(("run", t[2] + k, (t[2] + k) ** 2))
    LocalExecutor(workers).stream([], "nothing")


def _threads(job: dict) -> int:
    import torch

    return torch.get_num_threads()


def test_each_local_worker_takes_its_share_of_the_cores_as_torch_threads():
    """Two workers on this machine's cores do not both take every core (issue 28)."""
    from bilateral_il.scaling.threads import available_cores, share

    out = LocalExecutor(2).map(_threads, [Job({}) for _ in range(2)], "test")
    assert out == [share(2)] * 2 == [max(1, available_cores() // 2)] * 2


def _children(pid: int) -> list[int]:
    from pathlib import Path

    kids = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line)
        except OSError:
            continue
        if fields.get("PPid", "").strip() == str(pid):
            kids.append(int(status.parent.name))
    return kids


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"  # a zombie has exited


SLEEPER = """
import time

from bilateral_il.scaling.executors import Job, LocalExecutor


def nap(job):
    time.sleep(120)


if __name__ == "__main__":
    LocalExecutor(2).map(nap, [Job({}), Job({})], "naps")
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_end_when_their_parent_is_killed(tmp_path):
    """SIGKILL (or a SIGTERM, which runs no clean-up) of a command leaves no idle pool worker
    behind: each worker watches its parent and ends itself (scaling/threads.py: worker_init),
    also one whose parent died while it was starting."""
    import subprocess
    import time
    from pathlib import Path

    script = tmp_path / "sleeper.py"
    script.write_text(SLEEPER)
    proc = subprocess.Popen([sys.executable, str(script)])
    try:
        deadline, workers = time.time() + 60, []
        while time.time() < deadline and len(workers) < 2:
            workers = [k for k in _children(proc.pid)
                       if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]  # fmt: skip
            time.sleep(0.2)
        assert len(workers) == 2, "the pool's two workers did not start"
        proc.kill()  # at once: a worker may still be starting (its parent gone before its initializer)
        proc.wait()
        deadline = time.time() + 60  # a starting worker first imports torch
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        proc.kill()


def test_train_threads_default_and_bad_values():
    import torch

    from bilateral_il.scaling.threads import TRAIN_THREADS, set_torch_threads

    before = torch.get_num_threads()
    try:
        assert set_torch_threads() == TRAIN_THREADS == torch.get_num_threads()
        assert set_torch_threads(2) == 2 == torch.get_num_threads()
        for bad in (0, -1, 1.5, True):
            with pytest.raises(UserError, match="threads must be an integer >= 1"):
                set_torch_threads(bad)
    finally:
        torch.set_num_threads(before)


def test_pack_and_unpack_give_the_same_folder_and_hash(tmp_path):
    src = tmp_path / "a"
    (src / "meta").mkdir(parents=True)
    (src / "meta" / "info.json").write_text('{"fps": 1000}')
    (src / "w.bin").write_bytes(bytes(range(256)))
    (src / ".w.bin.123.tmp").write_bytes(b"half-written")  # an atomic write in progress: skipped
    files = pack_dir(src)
    assert sorted(files) == ["meta/info.json", "w.bin"]
    unpack_dir(files, tmp_path / "b")
    assert pack_dir(tmp_path / "b") == files and files_hash(pack_dir(tmp_path / "b")) == files_hash(files)
    files["w.bin"] = files["w.bin"][:-1] + b"\x00"
    assert files_hash(files) != files_hash(pack_dir(src))


def test_trials_are_drawn_from_the_space_with_the_seed():
    space = {"hidden_size": {"choice": [8, 16, 32]}, "lr": {"loguniform": [1e-3, 1e-1]},
             "input_noise_std": {"uniform": [0.0, 0.1]}, "segment_steps": {"randint": [10, 12]},
             "num_layers": 2}  # fmt: skip
    a, b = sample_trials(space, 40, seed=1), sample_trials(space, 40, seed=1)
    assert a == b and a != sample_trials(space, 40, seed=2)
    assert sample_trials(space, 3, seed=1) == a[:3]  # more samples extend, never reshuffle
    assert {t["hidden_size"] for t in a} == {8, 16, 32} and {t["segment_steps"] for t in a} == {10, 11, 12}
    assert all(
        1e-3 <= t["lr"] <= 1e-1 and 0 <= t["input_noise_std"] <= 0.1 and t["num_layers"] == 2 for t in a
    )
    # log-uniform: about half of the draws below the geometric middle (1e-2)
    assert 10 <= sum(t["lr"] < 1e-2 for t in a) <= 30


@pytest.mark.parametrize(
    "space, words",
    [({"hiden_size": 8}, "hiden_size"), ({"lr": {"normal": [0, 1]}}, "lr"),
     ({"lr": {"loguniform": [0, 1]}}, "loguniform"), ({"epochs": {"uniform": [5, 1]}}, "epochs"),
     ([], "JSON")],
)  # fmt: skip
def test_a_bad_space_is_refused_naming_the_entry(space, words):
    with pytest.raises(UserError, match=words):
        check_space(space)


def _row(success: bool, amp: float | None, per: float | None = 1.0, strokes: float | None = 1.0, stop=False):
    fid = {"theta1_amplitude_ratio": amp, "theta1_period_ratio": per, "stroke_ratio": strokes}
    return {"success": success, "fidelity": fid, "strict": {"failed": ["safety_stop"] if stop else []}}


def test_dev_score_ranks_strict_success_first_then_fidelity():
    assert closeness(_row(True, 1.0)) == pytest.approx(1.0)
    assert closeness(_row(False, 2.0)) == pytest.approx((0.5 + 1 + 1) / 3)  # exp(-|ln 2|) = 1/2
    assert closeness(_row(False, 0.5)) == closeness(_row(False, 2.0))  # too small = too large
    assert closeness(_row(False, 1.0, per=None)) == pytest.approx(2 / 3)  # no period: that part 0
    assert closeness(_row(False, 1.0, stop=True)) == 0.0  # a safety stop earns nothing
    faithful_failures = dev_score([_row(False, 1.0), _row(False, 1.0), _row(False, 1.0)])
    one_success = dev_score([_row(True, 1.0), _row(False, None), _row(False, None, stop=True)])
    assert one_success["score"] > faithful_failures["score"]
    assert one_success["strict_successes"] == 1 and faithful_failures["closeness"] == pytest.approx(1.0)
    assert dev_score([_row(False, 1.2)])["score"] > dev_score([_row(False, 1.5)])["score"]
    assert math.isclose(dev_score([_row(True, 1.0)])["score"], 1 + 1 / 2)


def test_presets_draw_valid_training_configs():
    from bilateral_il.training.trainer import TrainConfig

    for p in PRESETS.values():
        for params in sample_trials(p.space, p.samples, p.seed):
            TrainConfig(**{**p.base, **params, "model": "s2sm", "autoregression": 5})


@pytest.fixture
def cli_without_ray(monkeypatch, capsys):
    """``bilateral-il ARGS`` in this process as if Ray were not installed: (code, stdout, stderr)."""
    from bilateral_il.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError

    def run(*args: str) -> tuple[int, str, str]:
        try:
            code = main(list(args))
        except SystemExit as exc:  # --help
            code = exc.code
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


@pytest.mark.parametrize("command", ["reproduce", "sweep"])
def test_executor_ray_without_ray_is_one_line_and_writes_nothing(command, cli_without_ray, tmp_path):
    out = tmp_path / "out"
    code, _, err = cli_without_ray(command, "--preset", "tiny", "--executor", "ray", "--out", str(out))
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Ray" in err and "[ray]" in err
    assert not out.exists()
    code, text, _ = cli_without_ray(command, "--help")  # everything else works without Ray
    assert code == 0 and "--executor" in text


@pytest.mark.parametrize(
    "args, words",
    [(["reproduce", "--ray-address", "127.0.0.1:6379"], "--executor ray"),
     (["sweep", "--executor", "ray", "--workers", "2"], "--workers"),
     (["sweep", "--model", "s2m", "--autoregression", "5"], "autoregression"),
     (["sweep", "--model", "s2m", "--command", "fb"], "fb")],
)  # fmt: skip
def test_contradictory_options_are_one_line(args, words, cli_without_ray, tmp_path):
    out = tmp_path / "out"
    code, _, err = cli_without_ray(*args, "--preset", "tiny", "--out", str(out))
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and words in err, err
    assert not (out / "trials.csv").exists() and not (out / "data").exists()


def test_a_bad_space_file_is_one_line_and_writes_nothing(cli_without_ray, tmp_path):
    space = tmp_path / "space.json"
    space.write_text(json.dumps({"space": {"lr": {"loguniform": [-1, 1]}}, "samples": 2}))
    code, _, err = cli_without_ray("sweep", "--space", str(space), "--out", str(tmp_path / "out"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and "lr" in err
    assert not (tmp_path / "out").exists()
    space.write_text("{not json")
    code, _, err = cli_without_ray("sweep", "--space", str(space), "--out", str(tmp_path / "out"))
    assert code == 2 and "not valid JSON" in err


def test_act_presets_draw_valid_act_training_configs():
    from bilateral_il.experiments.sweep import act_preset
    from bilateral_il.training.act_trainer import ACTTrainConfig

    for p in PRESETS.values():
        p = act_preset(p)
        assert {"chunk_size", "ensemble_coeff", "lr"} <= set(p.space)
        for params in sample_trials(p.space, p.samples, p.seed):
            ACTTrainConfig(**{**p.base, **params})


def test_sweep_model_act_trains_and_scores_a_trial_on_the_dev_protocol(cli_without_ray, tmp_path):
    out = tmp_path / "sweep"
    code, text, err = cli_without_ray("sweep", "--model", "act", "--preset", "tiny", "--samples", "1",
                                      "--workers", "1", "--out", str(out))  # fmt: skip
    assert code == 0, err
    best = json.loads((out / "best.json").read_text())
    assert best["config"]["model"] == "act" and best["config"]["chunk_size"] in (3, 5)
    assert "chunk_size=" in text and (out / "trials.csv").is_file()
    code, _, err = cli_without_ray(
        "sweep", "--model", "act", "--autoregression", "5", "--out", str(tmp_path / "x")
    )
    assert code == 2 and "no autoregression" in err


def test_a_job_names_only_folders_among_its_args():
    assert Job({"data": "d", "out": "o"}, inputs=("data",), output="out").inputs == ("data",)
    with pytest.raises(ValueError, match="model_dir"):
        Job({"data": "d"}, inputs=("model_dir",))


def _dead_port() -> int:
    """A local port nothing listens on (bound, then closed)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("command", ["reproduce", "sweep"])
def test_a_dead_ray_address_is_one_line_within_seconds(command, tmp_path):
    """Issue 26 probe 9: Ray retries a dead --ray-address for over a minute; a TCP connect of a
    few seconds answers first, before any work (in a child process: no Ray session there)."""
    import os
    import subprocess
    import time
    from pathlib import Path

    pytest.importorskip("ray")
    src = str(Path(__file__).resolve().parents[2] / "src")
    path = src + os.pathsep + os.environ.get("PYTHONPATH", "")
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "bilateral_il.cli", command, "--preset", "tiny", "--executor", "ray",
           "--ray-address", f"127.0.0.1:{_dead_port()}", "--out", str(out)]  # fmt: skip
    t0 = time.monotonic()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=45)
    took = time.monotonic() - t0
    assert p.returncode == 2, p.stderr
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "cannot connect to the Ray cluster" in err[0] and "Traceback" not in err[0], err
    assert took < 30, took  # Ray alone: over 60 s; here the interpreter and imports, then at most 5 s
    assert not (out / "trials.csv").exists() and not (out / "data").exists()


def test_ray_address_check_bounds_the_wait_and_reads_the_forms(monkeypatch):
    import socket

    from bilateral_il.scaling import executors

    asked = []

    def silent(addr, timeout):  # a host that drops the packets: the connect times out
        asked.append((addr, timeout))
        raise TimeoutError

    monkeypatch.setattr(socket, "create_connection", silent)
    with pytest.raises(UserError, match="no answer.*at most 5 s"):
        executors.check_ray_address("10.1.2.3:6379")
    with pytest.raises(UserError, match="no answer"):
        executors.check_ray_address("ray://[::1]:10001")
    assert asked == [(("10.1.2.3", 6379), 5.0), (("::1", 10001), 5.0)]
    for bad in ("10.1.2.3", "10.1.2.3:port", "ray://:6379", "h:70000"):
        with pytest.raises(UserError, match="HOST:PORT"):
            executors.check_ray_address(bad)
    for left_to_ray in (None, "", "auto", "local", "anyscale://c"):
        executors.check_ray_address(left_to_ray)
    assert len(asked) == 2


def test_overlapped_stages_give_the_tables_of_stage_by_stage(micro, tmp_path):
    """``reproduce`` starts a model's run batches as its training ends (and the replay baseline
    beside the trainings): the same tables as the stages one after the other, with 2 workers."""
    from scaling_helpers import tables

    from bilateral_il.experiments.reproduce import reproduce

    _, _, t_stages = reproduce(str(tmp_path / "stages"), micro, workers=2, video=False, overlap=False)
    _, _, t_overlap = reproduce(str(tmp_path / "overlap"), micro, workers=2, video=False)
    assert tables(tmp_path / "stages") == tables(tmp_path / "overlap")
    assert not t_overlap.reused["run"] and {"train", "run"} <= set(t_overlap.seconds)
    assert (tmp_path / "overlap" / "diagnostics" / "replay.json").read_text() == (
        tmp_path / "stages" / "diagnostics" / "replay.json"
    ).read_text()
    # run again: every stage is reused, nothing is recomputed
    _, _, again = reproduce(str(tmp_path / "overlap"), micro, workers=2, video=False)
    assert again.reused["train"] and again.reused["run"] and "run" not in again.seconds
