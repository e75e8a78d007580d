"""Issue 24: the gain of the force loop that a policy closes on joint 2 (diagnostic only).

In autonomous execution the slave's reaction torque follows the commanded one (4ch force
control: τ_s ≈ −τ_cmd), and with the conventional command τ_cmd = τ̂_m. So the pen's pressure
is a loop through the model: τ_s2[t+1] ≈ −τ̂_m2[t+1](…, τ_s2[t]). Its one-step gain is
g = ∂τ̂_m2/∂τ_s2. The residual head's "next = current" guess τ̂_m = −τ_s has g = −1, an integrator
(τ_s2[t+1] = τ_s2[t]); the learned residual must pull |g| below 1 for the pressure to settle,
and |g| > 1 makes it run away.

For each checkpoint this script steps the model teacher-forced along every demonstration (phase
0 of each episode, 20 ms steps, its own LSTM state). At each step in contact (|τ_s2| above
0.02 N m) it measures g by a central difference of ±1 % of τ_s2's std on that step's input
alone, from the same incoming state, and the gain to a change held for 0.5 s (through the
LSTM's state: ``g_held``). One JSON row per checkpoint goes to
studies/issue24_force_gain.jsonl, with the median and quantiles of g. Usage::

    python studies/issue24_force_gain.py runs/study24/s2sm_base4_s0 [more checkpoints ...]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DATA, ROWS  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402
from bilateral_il.training.sequences import make_sequences  # noqa: E402

LOG = ROWS / "issue24_force_gain.jsonl"
TAU2 = 7  # τ2 in the state vector [θ1 θ2 θ3, ω1 ω2 ω3, τ1 τ2 τ3]
CONTACT_NM = 0.02
#: Steps (20 ms) a change of τ_s2 is held for the sustained gain: 0.5 s.
SUSTAIN = 25
ARGV = ["python", "studies/issue24_force_gain.py"]


def gains(model, s: np.ndarray, k: int = 1, every: int = 1) -> np.ndarray:
    """The gain of τ̂_m2 to a change of τ_s2 held for ``k`` steps, along ``s`` (T, 9).

    From every ``every``-th step in contact, τ_s2 is moved by ±1 % of its std on ``k`` steps,
    from the same incoming LSTM state, and the change of τ̂_m2 at the last of them is taken per
    unit of that move. ``k = 1``: the one-step gain g = ∂τ̂_m2/∂τ_s2 at every step in contact;
    ``k = SUSTAIN``: the held gain (through the LSTM's state). A recurrent model can have a
    one-step gain below 1 and a held one above it: then a slow drift of the pressure runs away.
    """
    i_in = model.input_parts.index("s") * 9 + TAU2
    i_out = model.output_parts.index("m") * 9 + TAU2
    eps = 0.01 * float(model.s_std[TAU2])
    m_std = float(model.m_std[TAU2])
    out = []
    with torch.no_grad():
        x = model.normalize_inputs(torch.as_tensor(s, dtype=torch.float32)[None], None)
        states, state = [], None
        for t in range(len(s)):
            states.append(state)
            _, state = model.predict(x[:, t : t + 1], state)
        starts = [t for t in range(len(s) - k + 1) if abs(s[t, TAU2]) > CONTACT_NM][::every]
        for t0 in starts:
            d = torch.zeros_like(x[:, t0 : t0 + k])
            d[..., i_in] = eps / float(model.s_std[TAU2])
            hi, _ = model.predict(x[:, t0 : t0 + k] + d, states[t0])
            lo, _ = model.predict(x[:, t0 : t0 + k] - d, states[t0])
            out.append(float(hi[0, -1, i_out] - lo[0, -1, i_out]) * m_std / (2 * eps))
    return np.array(out)


def main(models: list[str]) -> None:
    started = time.time()
    torch.set_num_threads(1)
    episodes = load_dataset(DATA).episodes
    seqs = [q for q in make_sequences(episodes) if q.phase == 0]
    for path in models:
        model = load_policy(path).model
        if "s" not in model.input_parts or "m" in model.input_parts:
            raise SystemExit(f"{path}: needs a model with S alone as input (S2M, S2SM)")
        g = np.concatenate([gains(model, q.s) for q in seqs])
        q = np.quantile(g, [0.1, 0.5, 0.9])
        gs = np.concatenate([gains(model, q_.s, SUSTAIN, every=25) for q_ in seqs])
        qs = np.quantile(gs, [0.1, 0.5, 0.9])
        row = {"model": path, "steps_in_contact": int(len(g)), "g_median": round(float(q[1]), 4),
               "g_q10": round(float(q[0]), 4), "g_q90": round(float(q[2]), 4),
               "share_abs_g_above_1": round(float(np.mean(np.abs(g) > 1.0)), 4),
               "held_steps": SUSTAIN, "held_starts": int(len(gs)), "g_held_median": round(float(qs[1]), 4),
               "g_held_q10": round(float(qs[0]), 4), "g_held_q90": round(float(qs[2]), 4),
               "share_abs_g_held_above_1": round(float(np.mean(np.abs(gs) > 1.0)), 4),
               "provenance": provenance(ARGV + sys.argv[1:], started)}  # fmt: skip
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(path, {k: v for k, v in row.items() if k not in ("provenance", "model")}, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
