"""Cost aggregation: box windows by running sums (the cost per pixel does not grow with the window)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange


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


@njit(cache=True, parallel=True)
def box_volume(C, r):
    """Window sums of a cost volume (H, W, D) over (2r+1)^2 windows in x and y, for every d at once."""
    H, W, D = C.shape
    tmp = np.empty((H, W, D), np.float32)
    out = np.empty((H, W, D), np.float32)
    for y in prange(H):
        s = np.zeros(D, np.float32)
        for x in range(min(r, W - 1) + 1):
            s += C[y, x]
        for x in range(W):
            tmp[y, x] = s
            if x + r + 1 < W:
                s += C[y, x + r + 1]
            if x - r >= 0:
                s -= C[y, x - r]
    for x in prange(W):
        s = np.zeros(D, np.float32)
        for y in range(min(r, H - 1) + 1):
            s += tmp[y, x]
        for y in range(H):
            out[y, x] = s
            if y + r + 1 < H:
                s += tmp[y + r + 1, x]
            if y - r >= 0:
                s -= tmp[y - r, x]
    return out
