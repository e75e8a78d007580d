"""Where the jobs of ``reproduce`` and ``sweep`` run: local worker processes or a Ray cluster.

See docs/scaling.md. Ray is an optional dependency (``pip install -e '.[ray]'``); nothing
here imports it until a Ray executor is asked for.
"""

from bilateral_il.scaling.executors import (
    Executor,
    LocalExecutor,
    RayExecutor,
    Task,
    make_executor,
    require_ray,
)

__all__ = ["Executor", "LocalExecutor", "RayExecutor", "Task", "make_executor", "require_ray"]
