"""Cost of one ACT policy step at run time, with and without the cached query prefix (prints numbers).

The runner calls the ACT policy once per 20 ms policy period; its cost is most of a run's
time for ACT (a selection race runs 132 of them per `train` call). Since 2026-12-25 the
policy computes the first decoder layer's self-attention over the learned queries once per run
(``ACTModel.query_prefix``: it reads no input). Baseline in the same run: the same policy
without it (the plain ``predict_chunk``), on the same inputs. The model has ACT's default
sizes (``ACTConfig()``), with weights drawn from a seed (speed does not depend on them). One
torch thread.

    python benchmarks/act_step.py [--batch-sizes 3 21 62] [--steps 400]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from bilateral_il.experiments.provenance import print_provenance_at_exit
from bilateral_il.policies.act.configuration_act import ACTConfig
from bilateral_il.policies.act.modeling_act import ACTModel
from bilateral_il.policies.act.policy_act import ACTPolicy


class _Plain(ACTModel):
    """ACT's own forward, without the prefix (the policy then calls predict_chunk(x))."""

    def predict_chunk(self, x, z=None):  # type: ignore[override]
        return super().predict_chunk(x, z)


def _per_step_ms(policy: ACTPolicy, inputs: np.ndarray) -> float:
    policy.reset(inputs.shape[1])
    for s in inputs[:20]:  # warm-up
        policy.step(s)
    policy.reset(inputs.shape[1])
    t = time.perf_counter()
    for s in inputs:
        policy.step(s)
    return (time.perf_counter() - t) / len(inputs) * 1e3


def main() -> None:
    print_provenance_at_exit()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[3, 21, 62])
    ap.add_argument("--steps", type=int, default=400)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{os.cpu_count()} CPU cores, 1 torch thread; load average before {os.getloadavg()[0]:.2f}")
    cfg = ACTConfig()
    model = ACTModel(cfg)
    model.init_weights(torch.Generator().manual_seed(0))
    plain = _Plain(cfg)
    plain.load_state_dict(model.state_dict())
    fast, slow = ACTPolicy(model), ACTPolicy(plain)
    print(f"ACT defaults: chunk {cfg.chunk_size}, history {cfg.history}, width {cfg.dim_model}, "
          f"{cfg.n_encoder_layers} encoder / {cfg.n_decoder_layers} decoder layers")  # fmt: skip
    for b in args.batch_sizes:
        rng = np.random.default_rng(b)
        inputs = rng.normal(0.0, 0.1, (args.steps, b, 9))
        t_slow = min(_per_step_ms(slow, inputs) for _ in range(3))
        t_fast = min(_per_step_ms(fast, inputs) for _ in range(3))
        # the same commands: the prefix changes no number
        fast.reset(b), slow.reset(b)
        same = all(np.array_equal(fast.step(s)[1], slow.step(s)[1]) for s in inputs[:50])
        print(f"batch {b:3d}: plain {t_slow:.3f} ms/step, with the prefix {t_fast:.3f} ms/step "
              f"({t_slow / t_fast:.2f}x faster); outputs equal: {same}")  # fmt: skip
    print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
