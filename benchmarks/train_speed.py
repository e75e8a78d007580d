"""Training time of the paper's seven configurations beside its Table I, ACT beside them, plus step latency.

Usage::

    .venv/bin/python benchmarks/train_speed.py                 # synthetic 15-episode set
    .venv/bin/python benchmarks/train_speed.py --data runs/demos --device auto

Prints, per configuration (S2M; SM2SM and S2SM with N = 1, 5, 10), the wall time and the
epochs it took with the default ``TrainConfig``, the best validation loss (autoregressive,
normalised MSE), the trivial "next = current" loss, the paper's epochs and time (RTX 2080),
and the policy's step latency p50/p99 at B = 1 on the CPU. Goal: each under 3 minutes on
a 2-core CPU (docs/training.md). ACT (``act:K``, K the chunk size; default ``act:10`` with
the dev-chosen ``ACTTrainConfig``) runs beside them; its goal is 5 minutes (issue 18).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from bilateral_il.policies import load_policy
from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act
from bilateral_il.training.synthetic import synthetic_episodes
from bilateral_il.training.trainer import TrainConfig, dataset_fingerprint, fit

#: The paper's Table I (tab:traintime): (model, N) → (epochs, time in seconds), RTX 2080.
PAPER_TABLE_I = {
    ("s2m", 1): (1000, 6 * 60 + 34),
    ("sm2sm", 1): (1000, 6 * 60 + 45),
    ("sm2sm", 5): (3000, 19 * 60 + 53),
    ("sm2sm", 10): (4000, 26 * 60 + 30),
    ("s2sm", 1): (1000, 7 * 60 + 1),
    ("s2sm", 5): (3000, 20 * 60 + 9),
    ("s2sm", 10): (4000, 26 * 60 + 25),
}


def mmss(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m}min{s:02d}s"


def step_latency_us(checkpoint: Path, n_steps: int = 2000) -> tuple[float, float]:
    """p50, p99 of one ``policy.step`` at B = 1 in microseconds."""
    policy = load_policy(checkpoint)
    policy.reset(1)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(n_steps, 1, 9)) * 0.1
    m_prev = None
    times = []
    for i in range(n_steps):
        t0 = time.perf_counter()
        _, m_hat = policy.step(s[i], m_prev)
        times.append(time.perf_counter() - t0)
        m_prev = m_hat
    us = np.asarray(times[100:]) * 1e6
    return float(np.percentile(us, 50)), float(np.percentile(us, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="dataset folder; default: 15 synthetic 13 s episodes")
    ap.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1 on a shared CPU)")
    ap.add_argument("--epochs", type=int, default=None, help="override every default epochs")
    ap.add_argument("--only", nargs="*", help="subset, e.g. s2m s2sm:5")
    ap.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    if args.data:
        from bilateral_il.datasets import load_dataset

        episodes = load_dataset(args.data).episodes
        source = args.data
    else:
        episodes = synthetic_episodes(15, 13.0, seed=0)
        source = "synthetic, 15 episodes x 13 s"
    print(f"data: {source}; device {args.device}; torch threads {args.threads}")
    configs = [*PAPER_TABLE_I, ("act", 10)]
    if args.only:
        want = {(o.split(":")[0], int(o.split(":")[1]) if ":" in o else 1) for o in args.only}
        configs = [c for c in configs if c in want] + sorted(c for c in want - set(configs) if c[0] == "act")

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out_root = Path(args.out or tmp)
        fp = dataset_fingerprint(episodes)
        for kind, n in configs:
            if kind == "act":  # n is the chunk size
                act = ACTTrainConfig(chunk_size=n, device=args.device, progress=False)
                act = act if args.epochs is None else replace(act, epochs=args.epochs)
                res = fit_act(act, episodes, out_root / f"act_k{n}", overwrite=True, fingerprint=fp)
            else:
                cfg = TrainConfig(
                    model=kind,
                    autoregression=n,
                    epochs="auto" if args.epochs is None else args.epochs,
                    device=args.device,
                    progress=False,
                )
                res = fit(cfg, episodes, out_root / f"{kind}_n{n}", overwrite=True, fingerprint=fp)
            p50, p99 = step_latency_us(res.checkpoint_path)
            paper_epochs, paper_s = PAPER_TABLE_I.get((kind, n), (0, float("nan")))
            rows.append((kind, n, res, p50, p99, paper_epochs, paper_s))
            print(
                f"  {kind:5s} N={n:<2d} {mmss(res.wall_time_s)} {res.epochs} epochs "
                f"best {res.best_val_loss:.5f} trivial {res.trivial_val_loss:.5f}",
                flush=True,
            )

    head = (
        f"{'model':6s} {'N':>3s} | {'epochs':>6s} {'time':>10s} {'best val':>9s} "
        f"{'trivial':>9s} {'val TF':>9s} | {'paper ep':>8s} {'paper time':>12s} | "
        f"{'step p50':>9s} {'p99':>8s}"
    )
    print("\n" + head + "\n" + "-" * len(head))
    for kind, n, res, p50, p99, paper_epochs, paper_s in rows:
        print(
            f"{kind:6s} {n if kind != 's2m' else '-':>3} | {res.epochs:6d} "
            f"{mmss(res.wall_time_s):>10s} {res.best_val_loss:9.5f} {res.trivial_val_loss:9.5f} "
            f"{res.best_val_loss_teacher_forced:9.5f} | {paper_epochs or '-':>8} "
            f"{mmss(paper_s) if paper_epochs else '-':>12s} | "
            f"{p50:7.0f}us {p99:6.0f}us"
        )
    print("losses: normalised MSE on validation episodes (best val: autoregressive with N;")
    print("val TF: teacher-forced); paper: RTX 2080, its own network and data (Table I).")
    print("act: N column = chunk size k; losses L1 over the chunk / its first step, normalised units.")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
