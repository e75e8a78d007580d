"""Errors a user can cause. The CLI prints them as one line and exits with code 2."""

import math
from typing import Any


class UserError(Exception):
    """Bad input from the user (a path, a flag value, a damaged file).

    The message must say what was wrong and how to fix it, in one line: control characters
    that a quoted value brings in (a newline in a user's file) are shown escaped, so it stays one.
    """

    def __str__(self) -> str:
        text = super().__str__()
        if text.isprintable():
            return text
        return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def require(condition: bool, message: str) -> None:
    """Raise :class:`UserError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise UserError(message)


def is_finite_number(value: Any) -> bool:
    """Whether ``value`` (from a user's file) is a number a float holds finitely: an int or a
    float, not a bool, not NaN/inf, and not an int too large for a float (``10**400``, which
    ``np.isfinite`` and ``math.isfinite`` raise on instead of answering)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False
