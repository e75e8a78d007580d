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


def stage_diagnostics(
    out: Path, data: Path, data_hash: str, settings: Any, models: Sequence[str], task: str = "arcs"
) -> dict[str, Any]:
    """The replay baseline (``OUT/diagnostics/replay.json``, reused while the dataset, the run
    settings and the metrics are unchanged) and the step slopes of ``OUT/models/<name>``."""
    from bilateral_il.datasets import load_dataset
    from bilateral_il.execution.diagnostics import replay_baseline, step_slopes
    from bilateral_il.execution.outputs import METRICS_VERSION
    from bilateral_il.policies.policy import load_policy

    ds = load_dataset(data)
    key = content_key({"data": data_hash, "settings": asdict(settings), "metrics_version": METRICS_VERSION})
    path = out / "diagnostics" / "replay.json"
    old_key, payload = read_keyed_json(path)
    if old_key == key:
        replay = payload["rows"]
    else:
        from bilateral_il.tasks import get_task
        from bilateral_il.tasks.base import references_of

        t = get_task(task)
        refs = references_of({"references": t.references(ds.episodes), "task": t.to_dict()})
        replay = [r.to_dict() for r in replay_baseline(ds.episodes, refs, ("conv", "fb"), settings, t)]
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, {"key": key, "rows": replay})
    slopes = {}
    for name in models:
        policy = load_policy(out / "models" / name)
        if policy.kind in ("act", "lerobot_act"):  # step_slopes reads the LSTM models' forward
            continue
        val_ids = set((policy.checkpoint_config.get("dataset") or {}).get("val_episodes") or [])
        val = [e for e in ds.episodes if e.index in val_ids] or list(ds.episodes)
        slopes[name] = step_slopes(policy, val).to_dict()
    return {"replay": replay, "step_slopes": slopes}
