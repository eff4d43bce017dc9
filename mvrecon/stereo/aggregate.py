"""Cost aggregation: box windows by running sums (the cost per pixel does not grow with the window)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def box_sum(a, r, out, tmp):
    """Sum of ``a`` (H, W) over (2r+1)^2 windows, clipped at the borders, into ``out``.

    Two passes of running sums (rows then columns): O(H W) whatever ``r``.
    """
    h, w = a.shape
    for y in range(h):
        s = 0.0
        for x in range(min(r, w - 1) + 1):
            s += a[y, x]
        for x in range(w):
            tmp[y, x] = s
            xa = x + r + 1
            xr = x - r
            if xa < w:
                s += a[y, xa]
            if xr >= 0:
                s -= a[y, xr]
    for x in range(w):
        s = 0.0
        for y in range(min(r, h - 1) + 1):
            s += tmp[y, x]
        for y in range(h):
            out[y, x] = s
            ya = y + r + 1
            yr = y - r
            if ya < h:
                s += tmp[ya, x]
            if yr >= 0:
                s -= tmp[yr, x]


def box_filter(a: np.ndarray, radius: int) -> np.ndarray:
    """Window sums of a 2-D array over (2 radius + 1)^2 windows (clipped at the borders)."""
    a = np.ascontiguousarray(a, np.float32)
    out = np.empty_like(a)
    box_sum(a, int(radius), out, np.empty_like(a))
    return out
