"""What a checkpoint records about its data: the dataset fingerprint, task and demonstrations' references."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any

from bilateral_il.errors import UserError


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
    arcs': :func:`arc_references`), keyed by the height as a string; None when no episode
    has ground truth. Stored in the checkpoint so that ``bilateral-il run`` can judge a run
    without the dataset.
    """
    from bilateral_il.tasks import task_for_episodes

    return task_for_episodes(episodes).references(episodes)


def arc_references(episodes: Sequence[Any], geometry: Any = None) -> dict[str, dict] | None:
    """The arcs' references: :class:`~bilateral_il.evaluation.fidelity.Reference` per height
    of every episode with ground truth (``truth.*``) and ``paper_height_mm`` in its meta
    (train and validation episodes alike: both are demonstrations of the task); None when
    no episode has them (e.g. synthetic data). A height where no demonstration touched the
    paper is a :class:`UserError` naming it (never a silent None: runs would then be judged
    by the loose rule).
    """
    from bilateral_il.evaluation.fidelity import references_by_height

    need = ("truth.theta_s", "truth.contact_force_n", "truth.pen_tip_m")
    usable = [
        e
        for e in episodes
        if all(c in e.columns for c in need) and "paper_height_mm" in getattr(e, "meta", {})
    ]
    if not usable:
        return None
    try:
        refs = references_by_height(
            [e.columns for e in usable], [e.meta["paper_height_mm"] for e in usable], task=geometry
        )
    except ValueError as exc:  # a height where no demonstration touched the paper
        raise UserError(
            f"{exc}: the strict success rule has no reference there; collect longer or more "
            "demonstrations at that height (or leave it out of the dataset)"
        ) from None
    return {f"{h:g}": r.to_dict() for h, r in refs.items()}
