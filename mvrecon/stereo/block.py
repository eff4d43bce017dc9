"""Block matching: box-window sums of a compact cost volume fused with winner-take-all.

The window sums are the "incremental computation" of real-time block matchers: per image row,
column sums over the window's height are updated by adding the row entering the window and
subtracting the row leaving it, and a running sum along the row gives each pixel's window total,
so the cost per pixel does not depend on the window. The totals of one row go straight to the
winner-take-all of both images (:func:`mvrecon.stereo.refine.wta_row`); the aggregated volume is
never stored. Row strips run in parallel; integer sums make the result independent of the split.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from ..kernels.costs import census_cost_row
from ..kernels.windows import (
    add_row,
    check_window16,
    row_window_sums,
    strips_for,
    sub_row,
    window_row,
    window_rows_init,
)
from .refine import wta_params, wta_row

__all__ = ["block_match", "block_match_census"]


def block_match(
    C: np.ndarray, r: int, uniqueness: float, subpixel: bool = True, min_curv: float = 0.0, alloc=None
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right disparities (H, W) float32 of (2r+1)^2 box sums of the uint8 costs ``C`` (H, W, D).

    Windows are clipped at the image borders (every disparity of a pixel sums the same pixels).
    Sums are uint16 (exact for r <= 7). ``alloc`` as in :func:`block_match_census`.
    """
    check_window16(r)
    C = np.ascontiguousarray(C, np.uint8)
    H, W, D = C.shape
    sums = (alloc or _new)("bm sums", (strips_for(H), 2, W, D), np.uint16)
    return _block_match(C, int(r), wta_params(uniqueness, subpixel, min_curv), sums)


@njit(cache=True, parallel=True)
def _block_match(C, r, p, sums):
    H, W, D = C.shape
    n = sums.shape[0]
    dl = np.empty((H, W), np.float32)
    dr = np.empty((H, W), np.float32)
    for k in prange(n):
        y0 = k * H // n
        y1 = (k + 1) * H // n
        col = sums[k, 0]
        row = sums[k, 1]
        window_rows_init(C, r, y0, col)
        for y in range(y0, y1):
            window_row(C, r, y, y0, col, row)
            wta_row(row, p, dl[y], dr[y])
    return dl, dr


def block_match_census(
    cL: np.ndarray,
    cR: np.ndarray,
    max_disp: int,
    r: int,
    uniqueness: float,
    subpixel: bool = True,
    min_curv: float = 0.0,
    alloc=None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`block_match` of census Hamming costs computed row by row from the signatures (H, W) uint64.

    No cost volume: each strip keeps the Hamming rows of its window (2r+1 rows) in a ring, so the
    row leaving the window is subtracted without being recomputed. ``alloc(name, shape, dtype)``
    supplies the strips' scratch arrays (default: new ones), so a caller can reuse them.
    """
    alloc = alloc or _new
    H, W = cL.shape
    strips = min(H, 2 * numba.get_num_threads())  # each strip recomputes 2r rows
    ring = alloc("bm ring", (strips, 2 * r + 1, W, max_disp), np.uint8)
    sums = alloc("bm sums", (strips, 2, W, max_disp), np.uint16)
    cR_rev = np.ascontiguousarray(cR[:, ::-1])  # see census_cost_row
    return _block_match_census(cL, cR_rev, int(r), wta_params(uniqueness, subpixel, min_curv), ring, sums)


def _new(name: str, shape: tuple, dtype) -> np.ndarray:
    return np.empty(shape, dtype)


@njit(cache=True, parallel=True)
def _block_match_census(cL, cR_rev, r, p, rings, sums):
    H, W = cL.shape
    n, m = rings.shape[0], rings.shape[1]
    invalid = np.uint8(48)  # as in the census cost volume: every bit differs
    dl = np.empty((H, W), np.float32)
    dr = np.empty((H, W), np.float32)
    for k in prange(n):
        y0 = k * H // n
        y1 = (k + 1) * H // n
        ring = rings[k]
        col = sums[k, 0]
        row = sums[k, 1]
        col[:] = 0
        for yy in range(max(y0 - r, 0), min(y0 + r + 1, H)):
            census_cost_row(cL[yy], cR_rev[yy], invalid, ring[yy % m])
            add_row(col, ring[yy % m])
        for y in range(y0, y1):
            if y > y0:
                # the leaving row y - r - 1 and the entering row y + r share a ring slot
                if y - r - 1 >= 0:
                    sub_row(col, ring[(y - r - 1) % m])
                if y + r < H:
                    census_cost_row(cL[y + r], cR_rev[y + r], invalid, ring[(y + r) % m])
                    add_row(col, ring[(y + r) % m])
            row_window_sums(col, r, row)
            wta_row(row, p, dl[y], dr[y])
    return dl, dr
