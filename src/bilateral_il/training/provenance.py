"""What a checkpoint records about its data: the dataset fingerprint, task and demonstrations' references."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any


def dataset_fingerprint(episodes: Sequence[Any], info_bytes: bytes = b"") -> str:
    """sha256 of ``meta/info.json`` bytes and every episode's index and metadata."""
    h = hashlib.sha256(info_bytes)
    for ep in episodes:
        meta = getattr(ep, "meta", {})
        h.update(json.dumps([int(ep.index), meta], sort_keys=True, default=str).encode())
    return h.hexdigest()


def task_block(episodes: Sequence[Any]) -> dict[str, Any]:
    """The checkpoint's ``task`` block: the name and description of the episodes' task.

    The name is the registered task whose description the episodes carry (their LeRobot
    task string); episodes of several tasks, or of a task no installed package registers,
    are one line (UserError).
    """
    from bilateral_il.tasks import task_for_episodes

    task = task_for_episodes(episodes)
    return task.to_dict()


def demonstration_references(episodes: Sequence[Any]) -> dict[str, dict] | None:
    """What the demonstrations did, per paper height, for the strict success rule of runs.

    The references of the episodes' task (:meth:`bilateral_il.tasks.Task.references`; the
    arcs': :func:`~bilateral_il.evaluation.fidelity.arc_references`), keyed by the height as
    a string; None when no episode has ground truth. Stored in the checkpoint so that
    ``bilateral-il run`` can judge a run without the dataset.
    """
    from bilateral_il.tasks import task_for_episodes

    return task_for_episodes(episodes).references(episodes)
