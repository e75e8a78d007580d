"""K training seeds in one batched training against one training alone (issue 28, item 1).

Usage::

    .venv/bin/python benchmarks/train_candidates.py [--k 5] [--epochs 60] [--model s2sm] [--n 5]

Collects the default demonstrations into a temporary folder, then with one torch thread:

- trains seeds ``0 … K−1`` of the configuration's default recipe (S2SM N = 5: whole
  sequences, TBPTT 100, 60 epochs) each alone with ``fit`` (the baseline, in this run; after
  a one-epoch warm-up, so that one-time costs fall on neither side);
- trains the same K seeds as one batched model with ``fit_many``;
- prints the wall times, the ratio batched / one (the mean of the K alone; the goal: <= 1.5)
  and batched / K alone,
  and per candidate the largest weight difference from its seed alone, whether the best
  epochs agree and the validation losses' relative difference;
- and, to say where a step's time goes, profiles one 100-step TBPTT chunk (forward and
  backward) alone and stacked: the share of matrix products (the part that grows with K).

ACT's trainer is not batched (its K seeds train one after the other). ``--model act`` instead
measures the floor a batched ACT could not go below: one AdamW step of ACT's default recipe
on its 128 windows, against one step of the same model on K x 128 windows (the same operator
calls with K times the rows: at least the arithmetic of K stacked candidates, without the cost
of stacking their weights), and the share of that step in operators whose work grows with
the rows (matrix products, dropout masks, softmax, layer norm).
Time a benchmark only on a quiet machine; the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch
from safetensors.torch import load_file

from bilateral_il.experiments.provenance import print_provenance_at_exit

GOAL = 1.5
#: Operators whose cost grows with the FLOPs (K times for K candidates).
MATMUL_OPS = ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm", "aten::mkldnn_rnn_layer",
              "aten::mkldnn_rnn_layer_backward")  # fmt: skip


def _profile_chunk(cfg, episodes, k: int) -> tuple[float, float, float, float]:
    """Seconds of one TBPTT chunk (forward + backward) alone and stacked, and their matmul shares."""
    from bilateral_il.training.stacked import StackedLSTM
    from bilateral_il.training.trainer import _setup

    setups = [_setup(c, episodes, torch.device("cpu"), None) for c in cfg]
    steps = cfg[0].tbptt_steps or 100
    x = torch.stack([su.train_batch.x[:, :steps] for su in setups])  # (K, B, T, d_in)
    n = cfg[0].autoregression

    def alone():
        y, _ = setups[0].model.rollout(x[0], n)
        y.sum().backward()

    stack = StackedLSTM([su.model for su in setups])

    def stacked():
        y, _ = stack.rollout(x, n)
        y.sum().backward()

    out = []
    for fn in (alone, stacked):
        fn()  # warm-up
        t = time.perf_counter()
        fn()
        wall = time.perf_counter() - t
        with torch.profiler.profile() as prof:
            fn()
        events = prof.key_averages()
        total = sum(e.self_cpu_time_total for e in events)
        mm = sum(e.self_cpu_time_total for e in events if e.key in MATMUL_OPS)
        out += [wall, mm / total]
    return out[0], out[1], out[2], out[3]


#: Operators of an ACT step whose work grows with the number of windows (K times for K candidates).
ACT_SCALING_OPS = MATMUL_OPS + ("aten::bernoulli_", "aten::mul", "aten::_softmax",
                                "aten::_softmax_backward_data", "aten::native_layer_norm",
                                "aten::native_layer_norm_backward")  # fmt: skip


def _act_floor(episodes, k: int) -> None:
    """Print one ACT step on 128 windows against one on k x 128 windows (see the module docstring)."""
    from torch.profiler import ProfilerActivity, profile

    from bilateral_il.policies.act.modeling_act import ACTModel
    from bilateral_il.training.act_trainer import ACTTrainConfig, _train_epoch, make_windows
    from bilateral_il.training.normalization import compute_norm_stats
    from bilateral_il.training.sequences import make_sequences

    cfg = ACTTrainConfig(progress=False, device="cpu")
    seq = make_sequences(episodes, cfg.stride)
    g = torch.Generator().manual_seed(0)
    model = ACTModel(cfg.policy_config())
    model.init_weights(g)
    model.set_normalization(
        {n: torch.as_tensor(v) for n, v in compute_norm_stats(seq, cfg.std_floor).to_dict().items()}
    )
    w = make_windows(model, seq, torch.device("cpu"))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)

    def step_ms(batch: int, steps: int = 40) -> float:
        c = replace(cfg, batch_size=batch, steps_per_epoch=steps)
        _train_epoch(model, w, replace(c, steps_per_epoch=5), opt, g, None)  # warm-up
        t = time.perf_counter()
        _train_epoch(model, w, c, opt, g, None)
        return 1e3 * (time.perf_counter() - t) / steps

    one, many = step_ms(cfg.batch_size), step_ms(k * cfg.batch_size)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        _train_epoch(model, w, replace(cfg, steps_per_epoch=10), opt, g, None)
    ka = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in ka)
    grows = sum(e.self_cpu_time_total for e in ka if e.key in ACT_SCALING_OPS) / total
    print(f"act: one AdamW step on {cfg.batch_size} windows {one:.1f} ms ({100 * grows:.0f} % in operators "
          f"that grow with the windows); on {k} x {cfg.batch_size} windows {many:.1f} ms = "
          f"{many / one:.2f}x")  # fmt: skip
    mark = "within" if many / one <= GOAL else "OVER"
    print(f"  {k} ACT candidates batched could not cost less than {many / one:.2f}x one "
          f"({mark} the {GOAL}x goal)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--k", type=int, default=5, help="candidates (training seeds 0 … K-1)")
    ap.add_argument("--model", default="s2sm")
    ap.add_argument("--n", type=int, default=5, help="autoregression N")
    ap.add_argument("--epochs", type=int, default=None, help="epochs (default: the recipe's)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from bilateral_il.datasets import load_dataset
    from bilateral_il.training.candidates import fit_many, seed_configs
    from bilateral_il.training.trainer import TrainConfig, fit

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        subprocess.run([sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(root / "data"),
                        "--no-progress"], check=True, capture_output=True)  # fmt: skip
        episodes = load_dataset(root / "data").episodes
        if args.model == "act":
            print(f"{os.cpu_count()} CPU cores, {torch.get_num_threads()} torch thread; load average before "
                  f"{os.getloadavg()[0]:.2f}")  # fmt: skip
            _act_floor(episodes, args.k)
            print(f"load average after {os.getloadavg()[0]:.2f}")
            return
        extra = {} if args.epochs is None else {"epochs": args.epochs}
        base = TrainConfig(model=args.model, autoregression=args.n, progress=False, device="cpu", **extra)
        cfgs = seed_configs(base, args.k)
        print(f"{os.cpu_count()} CPU cores, {torch.get_num_threads()} torch thread; load average before "
              f"{os.getloadavg()[0]:.2f}")  # fmt: skip
        print(
            f"{args.model} N={args.n}: {base.max_epochs} epochs, segment_steps {base.segment_steps}, "
            f"tbptt_steps {base.tbptt_steps}, {len(episodes)} episodes; seeds 0..{args.k - 1}"
        )
        fit(replace(cfgs[0], epochs=1), episodes, root / "warm-up")  # one-time costs out of the timings
        alone_s, alone = [], []
        for k, c in enumerate(cfgs):
            t = time.perf_counter()
            alone.append(fit(c, episodes, root / f"alone{k}"))
            alone_s.append(time.perf_counter() - t)
        print(f"load average after the trainings alone {os.getloadavg()[0]:.2f}")
        t = time.perf_counter()
        many = fit_many(cfgs, episodes, [root / f"many{k}" for k in range(args.k)])
        many_s = time.perf_counter() - t
        one = sum(alone_s) / len(alone_s)
        mark = "within" if many_s <= GOAL * one else "OVER"
        print(f"one training alone: {one:.1f} s (mean of the {args.k}: {min(alone_s):.1f}-"
              f"{max(alone_s):.1f} s; {sum(alone_s):.1f} s one after the other)")  # fmt: skip
        print(f"{args.k} candidates batched: {many_s:.1f} s = {many_s / one:.2f}x one ({mark} the {GOAL}x "
              f"goal), {many_s / sum(alone_s):.2f}x the {args.k} one after the other")  # fmt: skip
        worst = 0.0
        for k in range(args.k):
            a = load_file(str(root / f"alone{k}" / "checkpoint" / "model.safetensors"))
            b = load_file(str(root / f"many{k}" / "checkpoint" / "model.safetensors"))
            diff = max(float((a[n] - b[n]).abs().max()) for n in a)
            worst = max(worst, diff)
            rel = abs(many[k].best_val_loss - alone[k].best_val_loss) / alone[k].best_val_loss
            print(f"  seed {k}: max |w_batched - w_alone| {diff:.2e}; best epoch {many[k].best_epoch} "
                  f"(alone {alone[k].best_epoch}); val loss rel. diff {rel:.1e}")  # fmt: skip
        print(f"largest weight difference over the candidates: {worst:.2e}")
        t1, mm1, tk, mmk = _profile_chunk(cfgs, episodes, args.k)
        print(f"one {base.tbptt_steps or 100}-step chunk, forward + backward: alone {1e3 * t1:.0f} ms "
              f"({100 * mm1:.0f} % in matrix products and the LSTM kernel), {args.k} stacked "
              f"{1e3 * tk:.0f} ms ({100 * mmk:.0f} % in matrix products): {tk / t1:.2f}x")  # fmt: skip
        print(f"  the {args.k} candidates' matrix products alone take {1e3 * tk * mmk:.0f} ms = "
              f"{tk * mmk / t1:.2f}x the whole chunk alone (a floor that batching cannot lower)")  # fmt: skip
        print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    print_provenance_at_exit()
    main()
