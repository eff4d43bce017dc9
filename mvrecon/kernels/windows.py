"""Window sums by running sums: the cost per pixel does not grow with the window.

Two forms: :func:`box_sum` for one 2-D float image (plane sweep, multi-baseline, ZNCC statistics,
guided filter), and the incremental row-by-row sums of an (H, W, D) integer cost volume that
real-time block matchers use (:func:`window_rows_init`, :func:`window_row`, :func:`box_volume_into`).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from ..errors import InputError

__all__ = [
    "add_row",
    "box_filter",
    "box_sum",
    "box_volume_into",
    "check_window16",
    "row_window_sums",
    "strips_for",
    "sub_row",
    "window_row",
    "window_rows_init",
]


@njit(cache=True, inline="always")
def _running_sum(src, r, dst):
    """``dst[i]`` = sum of ``src`` over ``i - r .. i + r`` (clipped), by one running sum along the line."""
    n = src.shape[0]
    s = 0.0
    for i in range(min(r, n - 1) + 1):
        s += src[i]
    for i in range(n):
        dst[i] = s
        if i + r + 1 < n:
            s += src[i + r + 1]
        if i - r >= 0:
            s -= src[i - r]


@njit(cache=True)
def box_sum(a, r, out, tmp):
    """Sum of ``a`` (H, W) over (2r+1)^2 windows, clipped at the borders, into ``out`` (may be ``a``).

    Two passes of running sums (rows into ``tmp``, then its columns): O(H W) whatever ``r``. The
    column pass runs row by row, one running sum per column held in a float64 row: the same
    additions in the same order as a running sum down each column, but over contiguous rows.
    """
    h, w = a.shape
    for y in range(h):
        _running_sum(a[y], r, tmp[y])
    acc = np.zeros(w, np.float64)
    for y in range(min(r, h - 1) + 1):
        for x in range(w):
            acc[x] += tmp[y, x]
    for y in range(h):
        for x in range(w):
            out[y, x] = acc[x]
        if y + r + 1 < h:
            for x in range(w):
                acc[x] += tmp[y + r + 1, x]
        if y - r >= 0:
            for x in range(w):
                acc[x] -= tmp[y - r, x]


def box_filter(a: np.ndarray, radius: int) -> np.ndarray:
    """Window sums of a 2-D array over (2 radius + 1)^2 windows (clipped at the borders)."""
    a = np.ascontiguousarray(a, np.float32)
    out = np.empty_like(a)
    box_sum(a, int(radius), out, np.empty_like(a))
    return out


@njit(cache=True, inline="always")
def _update_row(col, costs, sub):
    # inlined with a constant ``sub``: LLVM folds the branch, so each caller keeps a plain SIMD loop
    T = col.dtype.type
    W, D = col.shape
    for x in range(W):
        for d in range(D):
            col[x, d] = T(col[x, d] - costs[x, d]) if sub else T(col[x, d] + costs[x, d])


@njit(cache=True)
def add_row(col, costs):
    """``col += costs`` for (W, D) arrays (a row entering the window), in ``col``'s type."""
    _update_row(col, costs, False)


@njit(cache=True)
def sub_row(col, costs):
    """``col -= costs`` for (W, D) arrays (a row leaving the window), in ``col``'s type."""
    _update_row(col, costs, True)


@njit(cache=True)
def row_window_sums(col, r, out):
    """Sums of the column sums ``col`` (W, D) over 2r+1 neighbours along the row (clipped), into ``out``.

    A running sum in ``col``'s type: the column entering the window is added, the one leaving it
    subtracted (unsigned wrap-around in between cancels).
    """
    T = col.dtype.type
    W, D = col.shape
    s = np.zeros(D, col.dtype)
    for x in range(min(r, W - 1) + 1):
        for d in range(D):
            s[d] = T(s[d] + col[x, d])
    for x in range(W):
        for d in range(D):
            out[x, d] = s[d]
        if x + r + 1 < W:
            for d in range(D):
                s[d] = T(s[d] + col[x + r + 1, d])
        if x - r >= 0:
            for d in range(D):
                s[d] = T(s[d] - col[x - r, d])


@njit(cache=True)
def window_rows_init(C, r, y0, col):
    """Column sums ``col`` (W, D) of ``C`` (H, W, D) over the rows of the window centred on row ``y0``."""
    H = C.shape[0]
    col[:] = 0
    for yy in range(max(y0 - r, 0), min(y0 + r + 1, H)):
        add_row(col, C[yy])


@njit(cache=True)
def window_row(C, r, y, y0, col, out):
    """Window sums of row ``y`` into ``out`` (W, D), moving the column sums ``col`` from row ``y - 1``.

    The incremental computation of real-time matchers: the row entering the window is added, the
    row leaving it subtracted, then a running sum along the row: O(1) per pixel and disparity,
    whatever ``r``. ``y0`` is the row ``col`` was initialised for (:func:`window_rows_init`).
    Windows are clipped at the borders.
    """
    H = C.shape[0]
    if y > y0:
        if y + r < H:
            add_row(col, C[y + r])
        if y - r - 1 >= 0:
            sub_row(col, C[y - r - 1])
    row_window_sums(col, r, out)


@njit(cache=True, parallel=True)
def _box_volume(C, r, out, strips):
    H, W, D = C.shape
    for k in prange(strips):
        y0 = k * H // strips
        y1 = (k + 1) * H // strips
        col = np.zeros((W, D), out.dtype)
        window_rows_init(C, r, y0, col)
        for y in range(y0, y1):
            window_row(C, r, y, y0, col, out[y])
    return out


def strips_for(height: int) -> int:
    """Row strips for the parallel window sums: a few per thread, for load balance."""
    return max(1, min(height, 4 * numba.get_num_threads()))


def check_window16(r: int) -> None:
    """Refuse a window radius whose sums of uint8 costs overflow 16 bits: ``255 (2r+1)^2 < 2^16`` (r <= 7)."""
    if 255 * (2 * r + 1) ** 2 >= 2**16:
        raise InputError(f"window radius {r} overflows 16-bit window sums (at most 7)")


def box_volume_into(C: np.ndarray, r: int, out: np.ndarray) -> np.ndarray:
    """Window sums of a cost volume (H, W, D) over (2r+1)^2 windows, every d at once, into ``out``.

    Row strips in parallel (:func:`window_row`), sums kept in ``out``'s dtype: uint16 for uint8
    costs is exact while ``255 (2r+1)^2 < 2^16`` (r <= 7).
    """
    if out.dtype == np.uint16:
        check_window16(r)
    return _box_volume(np.ascontiguousarray(C), int(r), out, strips_for(C.shape[0]))
