"""Option fields and checks of their values, shared by the sweep family's options dataclasses.

Each raises :class:`mvrecon.errors.InputError` naming the option and the accepted values, so that
the Python API, the command line and ``--config`` files report a bad value the same way.
"""

from __future__ import annotations

import numbers
from dataclasses import field

from ..errors import InputError

__all__ = ["check_choice", "check_odd_window", "check_positive_int", "check_range", "option"]


def option(default, help: str, **meta):
    """A dataclass field whose ``metadata`` holds its help text (and ``choices``), for the command line."""
    return field(default=default, metadata={"help": help, **meta})


def check_choice(name: str, value, choices) -> None:
    """``value`` must be one of ``choices``."""
    if value not in choices:
        raise InputError(f"unknown {name} {value!r}; choose one of {', '.join(map(str, choices))}")


def check_positive_int(name: str, value, minimum: int = 1) -> None:
    """``value`` must be an integer (not a bool) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise InputError(f"{name} must be {what} (got {value!r})")


def check_odd_window(name: str, value, largest: int | None = None) -> None:
    """``value`` must be an odd positive number of pixels, at most ``largest``."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 1 and value % 2 == 1
    if not ok or (largest is not None and value > largest):
        limit = f" and at most {largest}" if largest is not None else ""
        raise InputError(f"{name} must be an odd positive number of pixels{limit} (got {value!r})")


def check_range(name: str, value, lo: float | None = None, hi: float | None = None, *, open_lo: bool = False) -> None:
    """``value`` must be a number in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``); ``None`` bounds are open."""
    bad = not isinstance(value, numbers.Real) or isinstance(value, bool) or value != value
    if not bad and lo is not None:
        bad = value <= lo if open_lo else value < lo
    if not bad and hi is not None:
        bad = value > hi
    if bad:
        left = "(" if open_lo else "["
        bounds = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise InputError(f"{name} must be a number in {bounds} (got {value!r})")
