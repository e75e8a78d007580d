"""What ``reproduce`` runs: the configurations, the presets, the robustness conditions and the
run settings, and the names of the folders it writes (shared with the sweep)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM, DEV_SEED0, SUDDEN_SEED0, TEST_SEED0
from bilateral_il.experiments.results import Config
from bilateral_il.task import TEST_HEIGHTS_MM, TRAIN_HEIGHTS_MM

#: The paper's seven configurations (Table I): (model, N).
CONFIGS = tuple(Config(m, n) for m, n in (("s2m", 1), ("sm2sm", 1), ("sm2sm", 5), ("sm2sm", 10),
                                           ("s2sm", 1), ("s2sm", 5), ("s2sm", 10)))  # fmt: skip
#: The ACT configurations beside them: ("act", chunk size k), the other settings ACT's defaults
#: (chosen on the dev protocol, docs/training.md "ACT").
ACT_CONFIGS = (Config("act", 10),)
#: LeRobot 0.4.4's own ACT as a row (``reproduce --lerobot-act``, where lerobot is importable):
#: ("lerobot_act", k), its sizes and budget our ACT's (``LeRobotACTTrainConfig``).
LEROBOT_ACT_CONFIGS = (Config("lerobot_act", 10),)

#: The conditions of the robustness table: name -> (label, changes to the default run
#: settings: SimConfig fields, ``delay_ms`` for the policy-slave link and ``policy_latency_ms``
#: for the policy's own computation time, RunSettings.policy_latency_ms). The policies
#: were trained on the default world (mismatch 1, no delay, default paper). See
#: docs/simulation.md for what each one models.
ROBUSTNESS_CONDITIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "default": ("default (mismatch 1, no delay)", {}),
    "mismatch0": ("mismatch 0 (exact model)", {"mismatch": 0.0}),
    "mismatch2": ("mismatch 2", {"mismatch": 2.0}),
    "delay2ms": ("delay 2 ms", {"delay_ms": 2.0}),
    "delay5ms": ("delay 5 ms", {"delay_ms": 5.0}),
    "latency2ms": ("policy latency 2 ms", {"policy_latency_ms": 2}),
    "latency5ms": ("policy latency 5 ms", {"policy_latency_ms": 5}),
    "softer": ("softer paper", {"contact_solimp": (0.3, 0.95, 0.0005)}),
    "stiffer": ("stiffer paper", {"contact_solimp": (0.9, 0.95, 0.0002)}),
}


def run_settings(duration_s: float, command: str, condition: dict[str, Any] | None = None,
                 task: str = "arcs"):  # fmt: skip
    """The reproduction's :class:`RunSettings` of ``task`` for ``command``, changed by a
    robustness condition."""
    from bilateral_il.control import LinkConfig
    from bilateral_il.execution.runner import RunSettings
    from bilateral_il.tasks import get_task

    s = RunSettings.for_task(get_task(task), duration_s=duration_s, command=command)
    if not condition:
        return s
    run_keys = ("delay_ms", "policy_latency_ms")
    sim_fields = {k: tuple(v) if isinstance(v, list) else v for k, v in condition.items()
                  if k not in run_keys}  # fmt: skip
    link = LinkConfig(delay_ms=condition.get("delay_ms", 0.0))
    latency = int(condition.get("policy_latency_ms", 0))
    return replace(s, sim=replace(s.sim, **sim_fields), link=link, policy_latency_ms=latency)


@dataclass(frozen=True)
class Preset:
    """Settings of one reproduction. ``epochs`` None = the trainer's defaults for N."""

    name: str
    train_heights_mm: tuple[float, ...] = TRAIN_HEIGHTS_MM
    trials_per_height: int = 5
    demo_duration_s: float = 13.0
    test_heights_mm: tuple[float, ...] = TEST_HEIGHTS_MM
    test_seeds: int = 10
    """Run seeds per Table II cell and training seed (test protocol)."""
    dev_heights_mm: tuple[float, ...] = DEV_HEIGHTS_MM
    dev_seeds: int = 2
    """Run seeds per dev height and training seed."""
    train_seeds: int = 3
    """Training seeds per configuration (weights, split, input noise)."""
    run_duration_s: float = 13.0
    epochs: dict[int, int] | None = None
    hidden_size: int | None = None
    configs: tuple[Config, ...] = CONFIGS + ACT_CONFIGS
    """(model, N) per configuration; for ``"act"`` the second number is the chunk size k."""
    act_epochs: int | None = None
    """Epochs of the ACT configurations (None = ``ACTTrainConfig``'s default)."""
    act_candidates: int = 1
    """Training seeds each ACT row races, as ``train --model act`` does (its ``--candidates``):
    row ``s`` is the call ``train --seed s*K`` (seeds ``s*K … s*K + K - 1``), so the rows' pools
    are disjoint. LeRobot's ACT rows (``--lerobot-act``) race the same seeds (issue 24, item 3).
    Needs ``select_runs`` > 0."""
    seed: int = 0
    """Seed of the demonstrations."""
    sudden_schedules: tuple[str, ...] = ("45,31@6", "70,45@6")
    """Height schedules of the sudden-change runs (all configurations, both commands)."""
    sudden_seeds: int = 3
    keep_records: str = "first"
    """Which runs keep their 1 kHz record.npz: "first" (the first seed of every cell and
    protocol, for figures; the others keep metrics only) or "all"."""
    robustness_heights_mm: tuple[float, ...] = TEST_HEIGHTS_MM
    """Heights of the robustness runs (``--robustness``), with the first test seeds."""
    robustness_seeds: int = 2
    """Run seeds per robustness height, condition and training seed."""
    robustness_conditions: tuple[str, ...] = tuple(ROBUSTNESS_CONDITIONS)
    """Which of :data:`ROBUSTNESS_CONDITIONS` the robustness stage runs."""
    clip_size: tuple[int, int] = (320, 240)
    """Width and height [px] of the report's clips."""
    select_runs: int = 0
    """Closed-loop checkpoint selection of the LSTM models (:mod:`bilateral_il.experiments.
    selection`): selection runs per dev height and command (0 = keep the lowest validation
    loss); every LSTM configuration gets the same selection."""
    select_snapshots: int = 6
    """Snapshots spread over each training: the selection's candidates, with the val-best weights."""
    select_rounds: int = 1
    """Racing rounds of the selection (successive halving, :class:`~bilateral_il.experiments.
    selection.Selection`); each round runs ``select_runs`` seeds per dev height and command."""
    task: str = "arcs"
    """The task (:mod:`bilateral_il.tasks`); :meth:`for_task` sets its heights and schedules."""
    task_configs: tuple[Config, ...] | None = None
    """The configurations on a task other than the arcs (None: ``configs``). The arcs' eight are
    the paper's Table II (its N sweep); another task has no such table."""
    train_surfaces: tuple[str | None, ...] = (None,)
    dev_surfaces: tuple[str | None, ...] = (None,)
    test_surfaces: tuple[str | None, ...] = (None,)
    """Surfaces under the pen per split, each at every height (the task's; None: the paper)."""

    def for_task(self, name: str | None) -> Preset:
        """This preset on task ``name`` (the arcs, or None, change nothing).

        Each split takes the task's heights: all of them where the preset uses all of the
        arcs' (the paper and quick presets), else as many as the preset uses, spread over
        the task's (the tiny preset's two test heights become two of the task's); the
        robustness runs take the test heights the same way. The sudden-change schedules are
        the task's where the preset has the arcs' own, else the preset's (a shortened run's).
        """
        from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
        from bilateral_il.tasks import get_task

        task = get_task(name)
        if task.name == self.task:
            return self

        def pick(mine: tuple[float, ...], arcs: tuple[float, ...], split: str) -> tuple[float, ...]:
            theirs = task.heights_mm(split)
            if tuple(mine) == tuple(arcs) or len(mine) >= len(theirs):
                return theirs
            idx = np.round(np.linspace(0, len(theirs) - 1, len(mine))).astype(int)
            return tuple(theirs[i] for i in idx)

        arcs_own = set(self.sudden_schedules) <= set(get_task().sudden_schedules)
        sudden = tuple(task.sudden_schedules) if arcs_own else self.sudden_schedules
        return replace(
            self, task=task.name, configs=self.configs if self.task_configs is None else self.task_configs,
            train_heights_mm=pick(self.train_heights_mm, TRAIN_HEIGHTS_MM, "train"),
            dev_heights_mm=pick(self.dev_heights_mm, DEV_HEIGHTS_MM, "dev"),
            test_heights_mm=pick(self.test_heights_mm, TEST_HEIGHTS_MM, "test"),
            robustness_heights_mm=pick(self.robustness_heights_mm, TEST_HEIGHTS_MM, "test"),
            train_surfaces=task.surfaces("train"), dev_surfaces=task.surfaces("dev"),
            test_surfaces=task.surfaces("test"),
            sudden_schedules=sudden[: max(1, len(self.sudden_schedules))] if sudden else (),
        )  # fmt: skip

    def __post_init__(self) -> None:
        object.__setattr__(self, "configs", tuple(Config(*c) for c in self.configs))
        if self.task_configs is not None:
            object.__setattr__(self, "task_configs", tuple(Config(*c) for c in self.task_configs))
        unknown = set(self.robustness_conditions) - set(ROBUSTNESS_CONDITIONS)
        if unknown:
            known = list(ROBUSTNESS_CONDITIONS)
            raise ValueError(f"unknown robustness conditions {sorted(unknown)}; known: {known}")
        if self.keep_records not in ("first", "all"):
            raise ValueError(f"keep_records must be 'first' or 'all', got {self.keep_records!r}")
        if self.act_candidates > 1 and self.select_runs <= 0:
            raise ValueError("act_candidates > 1 races seeds: it needs select_runs > 0")
        for name in ("trials_per_height", "test_seeds", "train_seeds", "act_candidates", "select_rounds"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["epochs"] = None if self.epochs is None else {str(k): v for k, v in self.epochs.items()}
        return d

    def protocol(self) -> dict[str, list]:
        """The seeds and heights of the dev and test protocols (DESIGN.md §9)."""
        return {
            "train_heights_mm": list(self.train_heights_mm),
            "test_heights_mm": list(self.test_heights_mm),
            "test_seeds": [TEST_SEED0 + k for k in range(self.test_seeds)],
            "dev_heights_mm": list(self.dev_heights_mm),
            "dev_seeds": [DEV_SEED0 + k for k in range(self.dev_seeds)],
            "sudden_seeds": [SUDDEN_SEED0 + k for k in range(self.sudden_seeds)],
            "train_seeds": list(range(self.train_seeds)),
        } | {f"{k}_surfaces": list(getattr(self, f"{k}_surfaces")) for k in ("train", "dev", "test")
             if getattr(self, f"{k}_surfaces") != (None,)}  # fmt: skip


PRESETS = {
    # paper: the selection `train` makes by default (docs/training.md "Selection with power",
    # dev: two rounds of 12 runs kept 229/288 against 196/288 for one), each ACT row a
    # `train --model act` call racing three training seeds (dev: 86/96 against 69/96)
    "paper": Preset("paper", select_runs=2, select_rounds=2, act_candidates=3),
    # quick (make demo): the paper's 15 demonstrations (the default `collect`, the data of the
    # dev studies), 1 training seed, budgets aimed at 3 minutes on 2 cores (`make demo` measured
    # 195.4 s with clips, docs/results/benchmarks-2026-12-25/make_demo.txt): ACT 30 epochs
    # (dev: 91/120 strict over 5 training seeds against 80/120 at its default 60,
    # studies/issue24_ensemble.jsonl), the LSTMs 60 epochs at N = 1 and 40 at N = 5, 10
    # (S2SM: 20 epochs drew as 60 on dev, studies/issue24.jsonl "ep20"); docs/execution.md.
    "quick": Preset(
        "quick",
        test_seeds=2,
        dev_seeds=1,
        train_seeds=1,
        epochs={1: 60, 5: 40, 10: 40},
        act_epochs=30,
        sudden_schedules=("45,31@6",),
        sudden_seeds=1,
        robustness_seeds=1,
        select_runs=1,
        select_rounds=3,  # dev: three rounds of 6 runs kept 219/288 against 186/288 for one
        # another task (wipe, letter): one configuration per family, the N of their test rows
        # (docs/tasks.md), so that the wipe's two surfaces and twice the demonstrations fit
        # the quick budget: docs/tasks.md, "The quick preset on another task"
        task_configs=(("s2m", 1), ("sm2sm", 5), ("s2sm", 5), ("act", 10)),
    ),
    "tiny": Preset(
        "tiny",
        trials_per_height=1,
        demo_duration_s=3.0,
        test_heights_mm=(45.0, 19.0),
        test_seeds=1,
        dev_heights_mm=(38.0,),
        dev_seeds=1,
        train_seeds=1,
        run_duration_s=3.0,
        epochs={1: 3, 5: 2, 10: 2},
        hidden_size=16,
        configs=(("s2m", 1), ("sm2sm", 5), ("s2sm", 5), ("act", 3)),
        act_epochs=2,
        sudden_schedules=("45,31@1.5",),
        sudden_seeds=1,
        robustness_heights_mm=(45.0,),
        robustness_seeds=1,
        clip_size=(96, 72),
    ),
}


def config_name(model: str, n: int) -> str:
    if model in ("act", "lerobot_act"):
        return f"{model.replace('_', '-')}-k{n}"  # n is ACT's chunk size
    return model if model == "s2m" else f"{model}-n{n}"


def model_name(model: str, n: int, train_seed: int) -> str:
    return f"{config_name(model, n)}-s{train_seed}"


def run_jobs(p: Preset) -> list[tuple[str, int, str]]:
    """(model, N, command) of every configuration and command the preset runs (S2M: conv only)."""
    jobs = []
    for model, n in p.configs:
        for command in ("conv",) if model == "s2m" else ("conv", "fb"):
            jobs.append((model, n, command))
    return jobs


def env_dir(env: dict) -> str:
    """Folder name of one environment (protocol, height schedule, seed) of a run batch."""
    return f"{env['protocol']}-h{env['schedule'].replace(',', '_').replace('@', 'at')}-seed{env['seed']}"
