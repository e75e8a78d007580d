"""Tasks: the interface (:class:`Task`), the registry and the built-in tasks (docs/tasks.md)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bilateral_il.errors import UserError
from bilateral_il.tasks import arcs, letter, wipe  # noqa: E402,F401  (registers the built-in tasks)
from bilateral_il.tasks.base import (
    DEFAULT_TASK,
    ENTRY_POINT_GROUP,
    TASKS,
    Task,
    check_same_task,
    get_task,
    register_task,
    task_names,
    task_of_checkpoint,
)

__all__ = [
    "DEFAULT_TASK",
    "ENTRY_POINT_GROUP",
    "TASKS",
    "Task",
    "check_same_task",
    "get_task",
    "register_task",
    "task_for_episodes",
    "task_names",
    "task_of_checkpoint",
]


def task_for_episodes(episodes: Sequence[Any]) -> Task:
    """The task of a set of episodes (training data): the one their dataset records.

    Episodes read by :func:`bilateral_il.datasets.load_dataset` carry their dataset's task
    name (``task_name``); episodes without one (older datasets, LeRobot datasets recorded
    elsewhere, in-memory episodes) are matched by their task string against the registered
    tasks' descriptions, and are the arcs where none matches (the pipeline's task before the
    interface). Episodes of two tasks are one line (UserError).
    """
    names = {getattr(e, "task_name", None) for e in episodes} - {None}
    if not names:
        by_text = {cls.description: name for name in task_names() for cls in [TASKS.get(name)]}
        names = {by_text[e.task] for e in episodes if getattr(e, "task", None) in by_text}
    if len(names) > 1:
        raise UserError(f"the episodes are of several tasks ({', '.join(sorted(names))}); "
                        "train on the episodes of one task")  # fmt: skip
    return get_task(next(iter(names)) if names else DEFAULT_TASK)
