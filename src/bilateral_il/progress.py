"""Progress bars (tqdm) that ``--no-progress`` turns off, also in worker processes.

The command line sets :data:`ENV` for the duration of a command given ``--no-progress``;
:func:`bar` reads it each time a bar is made, so processes started by the command (local
workers) inherit it. (tqdm's own ``TQDM_DISABLE`` is read once, when tqdm is imported.)
"""

from __future__ import annotations

import os
from typing import Any

from tqdm import tqdm

#: Set (to any non-empty value) to hide every progress bar.
ENV = "BILATERAL_IL_NO_PROGRESS"


def bar(*args: Any, **kwargs: Any) -> tqdm:
    """``tqdm(*args, **kwargs)``, disabled while :data:`ENV` is set."""
    if os.environ.get(ENV):
        kwargs["disable"] = True
    return tqdm(*args, **kwargs)
