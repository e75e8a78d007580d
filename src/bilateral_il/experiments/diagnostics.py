"""``reproduce``'s diagnostics stage: the replay baseline and every model's step slopes.

What :mod:`bilateral_il.execution.diagnostics` measures, for the report's "Diagnostics"
section: how far each trained model is from what the execution path allows (docs/evaluation.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from bilateral_il.io import content_key, read_keyed_json, write_json_atomic


def replay_key(data_hash: str, settings: Any) -> str:
    """The content key of the replay baseline of a dataset under ``settings``."""
    from bilateral_il.execution.outputs import METRICS_VERSION

    return content_key({"data": data_hash, "settings": asdict(settings), "metrics_version": METRICS_VERSION})


def replay_path(out: Path) -> Path:
    return out / "diagnostics" / "replay.json"


def replay_rows(episodes: Sequence[Any], settings: Any, task: str = "arcs") -> list[dict]:
    """The replay baseline's rows: every demonstration's own S and M through the runner, conv and fb."""
    from bilateral_il.execution.diagnostics import replay_baseline
    from bilateral_il.tasks import get_task
    from bilateral_il.tasks.base import references_of

    t = get_task(task)
    refs = references_of({"references": t.references(episodes), "task": t.to_dict()})
    return [r.to_dict() for r in replay_baseline(episodes, refs, ("conv", "fb"), settings, t)]


def write_replay(out: Path, key: str, rows: list[dict]) -> None:
    path = replay_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"key": key, "rows": rows})


def stage_diagnostics(
    out: Path, data: Path, data_hash: str, settings: Any, models: Sequence[str], task: str = "arcs",
    episodes: Sequence[Any] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The replay baseline (``OUT/diagnostics/replay.json``, reused while the dataset, the run
    settings and the metrics are unchanged) and the step slopes of ``OUT/models/<name>``
    (``episodes``: the dataset's, when the caller has read them)."""
    from bilateral_il.execution.diagnostics import step_slopes
    from bilateral_il.policies.policy import load_policy

    if episodes is None:
        from bilateral_il.datasets import load_dataset

        episodes = load_dataset(data).episodes
    key = replay_key(data_hash, settings)
    old_key, payload = read_keyed_json(replay_path(out))
    if old_key == key:
        replay = payload["rows"]
    else:
        replay = replay_rows(episodes, settings, task)
        write_replay(out, key, replay)
    slopes = {}
    for name in models:
        policy = load_policy(out / "models" / name)
        if policy.kind in ("act", "lerobot_act"):  # step_slopes reads the LSTM models' forward
            continue
        val_ids = set((policy.checkpoint_config.get("dataset") or {}).get("val_episodes") or [])
        val = [e for e in episodes if e.index in val_ids] or list(episodes)
        slopes[name] = step_slopes(policy, val).to_dict()
    return {"replay": replay, "step_slopes": slopes}
