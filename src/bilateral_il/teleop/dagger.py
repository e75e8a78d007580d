"""Closed-loop data (DAgger, Ross et al. 2011): the operator takes over from states the policy visits.

A trained policy runs autonomously in the simulator at the training heights; at a random
instant of each run the virtual operator takes the stylus over (:class:`~bilateral_il.
teleop.loop.TeleopStart`: both devices start at the slave's pose and velocity, the person
goes on drawing from the pen's swing phase at their own period and amplitude) and
demonstrates for a few seconds under 4ch control. Those segments show what the
demonstrator does from the states the *policy* leads the robot into (a swing that has
become too slow, too small, off its centre) — states the original demonstrations never
visit. They are added to the training split (never to validation), and the model is
trained again from scratch on the aggregate (:func:`train_dagger`). See docs/training.md,
"Closed-loop data".

The takeover's first :data:`SETTLE_S` are cut from each segment: the estimators restart
there (ω from the pseudo-derivative, the DOB), which a real takeover would not show.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bilateral_il.errors import require
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.policies.policy import load_policy
from bilateral_il.signals import CONTROL_PERIOD_S
from bilateral_il.task import TRAIN_HEIGHTS_MM, HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, TeleopStart, run_teleop
from bilateral_il.training.trainer import TrainConfig, TrainResult, fit

#: Seconds cut from the start of every takeover segment (the estimators' restart).
SETTLE_S = 0.1
#: First seed of the autonomous runs and the takeover operators (no protocol uses these).
DAGGER_SEED0 = 9000


@dataclass(frozen=True)
class DaggerConfig:
    """How much closed-loop data a DAgger round collects, and from where."""

    #: Rounds of collect-and-retrain after the first training (0 = plain training).
    rounds: int = 1
    #: Autonomous runs per training height and command in each round.
    runs_per_height: int = 4
    #: Takeover instants are drawn uniformly in this window of the autonomous run [s].
    switch_s: tuple[float, float] = (3.0, 9.0)
    #: Length of each takeover demonstration [s] (before :data:`SETTLE_S` is cut).
    takeover_s: float = 3.0
    #: Commands the policy runs with before the takeover ("conv", "fb" or both).
    commands: tuple[str, ...] = ("conv", "fb")

    def __post_init__(self) -> None:
        require(
            isinstance(self.rounds, int) and self.rounds >= 0,
            f"dagger rounds must be >= 0, got {self.rounds!r}",
        )
        require(isinstance(self.runs_per_height, int) and self.runs_per_height >= 1,
                f"dagger runs_per_height must be >= 1, got {self.runs_per_height!r}")  # fmt: skip
        lo, hi = self.switch_s
        require(0.5 <= lo <= hi, f"dagger switch_s must satisfy 0.5 <= lo <= hi, got {self.switch_s!r}")
        require(self.takeover_s > SETTLE_S + 0.2, f"dagger takeover_s must be > {SETTLE_S + 0.2} s")
        require(
            set(self.commands) <= {"conv", "fb"} and self.commands, f"bad dagger commands {self.commands!r}"
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TakeoverEpisode:
    """One takeover segment, shaped like a dataset episode (``.index``, ``.columns``, ``.meta``)."""

    index: int
    columns: dict[str, np.ndarray]
    meta: dict[str, Any]


def takeover_episodes(policy: Any, cfg: DaggerConfig, round_index: int, first_index: int,
                      heights_mm: Sequence[float] = TRAIN_HEIGHTS_MM,
                      teleop: TeleopSettings | None = None) -> list[TakeoverEpisode]:  # fmt: skip
    """Run ``policy`` autonomously and let the operator take over in each run (one round).

    Runs that the watchdog stopped, or whose pen is off the paper at the takeover, give no
    segment. Seeds are drawn from ``DAGGER_SEED0 + round`` and are the same for equal
    arguments (deterministic).
    """
    teleop = teleop or TeleopSettings()
    rng = np.random.default_rng([DAGGER_SEED0, round_index])
    out: list[TakeoverEpisode] = []
    for c_i, command in enumerate(cfg.commands):
        if command == "fb" and policy.kind == "s2m":
            continue
        heights = [h for h in heights_mm for _ in range(cfg.runs_per_height)]
        seeds = [DAGGER_SEED0 + 1000 * round_index + 100 * c_i + i for i in range(len(heights))]
        switch = rng.uniform(*cfg.switch_s, size=len(heights))
        k_sw = np.round(switch / CONTROL_PERIOD_S).astype(int)
        st = RunSettings(duration_s=float(k_sw.max() + 1) * CONTROL_PERIOD_S, command=command)
        runs = run_autonomous(policy, [HeightSchedule.constant(h) for h in heights], seeds, st)
        keep = []
        for i, r in enumerate(runs):
            stopped = (
                r.stop_reason and r.meta.get("stop_time_s") is not None and r.meta["stop_time_s"] <= switch[i]
            )
            in_contact = float(r.record["truth.contact_force_n"][k_sw[i], 0]) > 0.05
            if not stopped and in_contact:
                keep.append(i)
        if not keep:
            continue
        th = np.stack([runs[i].record["truth.theta_s"][k_sw[i]] for i in keep])
        th_prev = np.stack([runs[i].record["truth.theta_s"][k_sw[i] - 1] for i in keep])
        qvel = (th - th_prev) / CONTROL_PERIOD_S
        op_seeds = [s + 50 for s in (seeds[i] for i in keep)]
        recs, metas = run_teleop([HeightSchedule.constant(heights[i]) for i in keep], op_seeds,
                                 replace(teleop, duration_s=cfg.takeover_s), engine="python",
                                 start=TeleopStart(th, qvel))  # fmt: skip
        cut = int(round(SETTLE_S / CONTROL_PERIOD_S))
        for j, (rec, meta) in enumerate(zip(recs, metas, strict=True)):
            i = keep[j]
            meta = {**meta, "dagger": {"round": round_index, "command": command, "policy_seed": seeds[i],
                                       "switch_s": float(k_sw[i] * CONTROL_PERIOD_S)}}  # fmt: skip
            cols = {k: np.ascontiguousarray(v[cut:]) for k, v in rec.items()}
            out.append(TakeoverEpisode(first_index + len(out), cols, meta))
    return out


def train_dagger(config: TrainConfig, episodes: Sequence[Any], out_dir: str | Path, dagger: DaggerConfig,
                 *, overwrite: bool = False, fingerprint: str | None = None,
                 dataset_root: str | None = None) -> TrainResult:  # fmt: skip
    """Train, then ``dagger.rounds`` times: collect takeovers with the latest model and
    retrain from scratch on the demonstrations plus every takeover so far (aggregated).

    The checkpoint of round r is ``out_dir/dagger/round_r/``; the final one is
    ``out_dir/checkpoint/`` as from :func:`~bilateral_il.training.trainer.fit`, its
    ``config.json`` holding the DAgger settings and how many segments it was trained on.
    The returned result's ``wall_time_s`` counts every round's training and collection.
    """
    import time

    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR

    out = Path(out_dir)
    require(overwrite or not (out / RUN_CHECKPOINT_DIR).exists(),
            f"checkpoint {out / RUN_CHECKPOINT_DIR} already exists; pass --overwrite to replace it "
            "or choose another --out")  # fmt: skip
    t0 = time.perf_counter()
    cfg = config
    if dagger.rounds == 0:
        return fit(
            cfg, episodes, out, overwrite=overwrite, fingerprint=fingerprint, dataset_root=dataset_root
        )
    first = max(int(e.index) for e in episodes) + 1
    extra: list[TakeoverEpisode] = []
    ckpt_dir = out / "dagger" / "round_0"
    res = fit(cfg, episodes, ckpt_dir, overwrite=True, fingerprint=fingerprint, dataset_root=dataset_root)
    for r in range(dagger.rounds):
        policy = load_policy(ckpt_dir)
        extra += takeover_episodes(policy, dagger, r, first + len(extra))
        last = r == dagger.rounds - 1
        ckpt_dir = out if last else out / "dagger" / f"round_{r + 1}"
        res = fit(
            cfg,
            episodes,
            ckpt_dir,
            overwrite=True,
            fingerprint=fingerprint,
            dataset_root=dataset_root,
            extra_train=extra,
        )
    _annotate(out, dagger, extra)
    return replace(res, wall_time_s=time.perf_counter() - t0)


def _annotate(out: Path, dagger: DaggerConfig, extra: Sequence[TakeoverEpisode]) -> None:
    """Record the DAgger settings and segments in the final checkpoint's config.json (atomically)."""
    import json

    from bilateral_il.io import write_json_atomic
    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR

    path = out / RUN_CHECKPOINT_DIR / "config.json"
    cfg = json.loads(path.read_text())
    cfg["dagger"] = {**dagger.to_dict(), "segments": len(extra),
                     "segments_by_command": {c: sum(e.meta["dagger"]["command"] == c for e in extra)
                                             for c in dagger.commands}}  # fmt: skip
    write_json_atomic(path, cfg)
