"""How many torch threads a training or a worker process takes (issue 28).

At this project's sizes (an LSTM 32 wide, an ACT 64 wide) a training step costs mostly the
interpreter and the per-operator overhead, not arithmetic, so a second intra-op thread buys
little and two processes with two threads each fight for a 2-core machine
(``benchmarks/train_threads.py`` measures both). The rule: a process takes the cores it is
given (its CPU affinity) shared among the jobs that run at once (a worker process starts so,
:func:`worker_init`; ``reproduce``'s jobs then set 1 thread, so its tables do not depend on
the number of workers), and a training that runs alone takes :data:`TRAIN_THREADS` unless
told otherwise (``train --threads``).
"""

from __future__ import annotations

import os

from bilateral_il.errors import UserError

#: Threads of one ``train`` by default (``--threads`` overrides; docs/training.md, "Threads").
TRAIN_THREADS = 1


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def share(jobs: int) -> int:
    """Threads per job when ``jobs`` run at once on :func:`available_cores` (at least 1)."""
    return max(1, available_cores() // max(1, jobs))


def set_torch_threads(threads: int | None = None) -> int:
    """Set torch's intra-op threads to ``threads`` (None: :data:`TRAIN_THREADS`) and return it."""
    import torch

    n = TRAIN_THREADS if threads is None else threads
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise UserError(f"threads must be an integer >= 1, got {n!r}")
    torch.set_num_threads(n)
    return n


def worker_init(threads: int, parent: int | None = None) -> None:
    """``ProcessPoolExecutor`` initializer: the worker's share of the cores, as torch threads.

    The worker also ends itself when the process that started it is gone (killed by SIGTERM or
    SIGKILL, which run no clean-up): a pool's idle workers would otherwise wait on their queue
    for ever. What a killed job had written stays as its atomic writes left it. ``parent`` is
    the pool owner's pid (``os.getpid()`` where the pool is made): a parent that died while this
    worker was still starting is then seen too (None: this process's parent now).
    """
    set_torch_threads(threads)
    import threading

    parent = os.getppid() if parent is None else parent
    if os.getppid() != parent:  # gone before this worker got here
        os._exit(1)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True,
                     name="exit-with-parent").start()  # fmt: skip


#: How often a worker looks whether its parent is still there [s].
PARENT_POLL_S = 1.0


def _exit_with_parent(parent: int) -> None:
    import time

    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent:  # re-parented: the pool's owner has died
            os._exit(1)
