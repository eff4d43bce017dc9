"""Memory guard: refuse allocations that would not fit, before making them."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from .errors import InputError, MemoryLimitError
from .settings import env_number

#: Share of the currently available memory one request may take, unless
#: ``MVRECON_MEMORY_FRACTION`` says otherwise.
DEFAULT_FRACTION = 0.6


def available_memory() -> int:
    """Bytes of memory available to new allocations (``MemAvailable`` on Linux)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


def memory_limit() -> tuple[int, str]:
    """Bytes one request may allocate, and where that limit comes from (for messages).

    A share of the available memory, ``MVRECON_MEMORY_FRACTION`` (default 0.6, in (0, 1]);
    ``MVRECON_MEMORY_LIMIT`` (bytes) overrides the whole computation.
    """
    limit = env_number("MVRECON_MEMORY_LIMIT", 0, integer=True)
    if limit:
        return limit, "MVRECON_MEMORY_LIMIT"
    frac = env_number("MVRECON_MEMORY_FRACTION", DEFAULT_FRACTION, high=1.0)
    return int(available_memory() * frac), f"{frac:g} of the available memory"


def format_bytes(n: float) -> str:
    """Human-readable byte count (``'1.5 GiB'``)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def array_bytes(shape: Sequence[int], dtype) -> int:
    """Bytes of an array of ``shape`` and ``dtype``, computed without allocating it."""
    n = 1
    for s in shape:
        if s < 0:
            raise InputError(f"negative array dimension {s} in shape {tuple(shape)}")
        n *= int(s)
    return n * np.dtype(dtype).itemsize


def check_memory(nbytes: int, what: str, hint: str = "use a coarser resolution") -> None:
    """Raise :class:`MemoryLimitError` when ``nbytes`` exceeds :func:`memory_limit`.

    Parameters
    ----------
    nbytes : int
        Estimated bytes the request will allocate.
    what : str
        What is being allocated, for the message (``"voxel grid 2048^3"``).
    hint : str
        What the user can do instead.
    """
    limit, source = memory_limit()
    if nbytes > limit:
        raise MemoryLimitError(
            f"{what} needs an estimated {format_bytes(nbytes)}, more than the limit of "
            f"{format_bytes(limit)} ({source}); {hint}"
        )
