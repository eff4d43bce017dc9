"""Settings read from the environment (``MVRECON_*``), parsed with one-line errors.

A malformed value is a :class:`~mvrecon.errors.ConfigurationError` naming the variable, the
value and what is accepted, never a traceback from ``float()``.
"""

from __future__ import annotations

import math
import os

from .errors import ConfigurationError


def env_number(name: str, default: float, *, integer: bool = False, low: float = 0.0, high: float = math.inf):
    """The number in environment variable ``name`` (``default`` when unset), checked to lie in ``(low, high]``."""
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    accepted = f"{'an integer' if integer else 'a number'} in ({low:g}, {high:g}]"
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (low < value <= high) or (integer and value != int(value)):
        raise ConfigurationError(f"environment variable {name}={raw!r}: expected {accepted}; fix or unset it")
    return int(value) if integer else value
