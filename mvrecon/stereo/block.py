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

from ..errors import InputError
from .aggregate import add_row, row_window_sums, strips_for, sub_row, window_row, window_rows_init
from .cost import census_cost_row
from .refine import wta_row


def block_match(
    C: np.ndarray, r: int, uniqueness: float, subpixel: bool = True, min_curv: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right disparities (H, W) float32 of (2r+1)^2 box sums of the uint8 costs ``C`` (H, W, D).

    Windows are clipped at the image borders (every disparity of a pixel sums the same pixels).
    Sums are uint16 (exact for r <= 7).
    """
    if 255 * (2 * r + 1) ** 2 >= 2**16:
        raise InputError(f"window radius {r} overflows 16-bit window sums (at most 7)")
    C = np.ascontiguousarray(C, np.uint8)
    return _block_match(C, int(r), np.float32(uniqueness), np.float32(min_curv), bool(subpixel), strips_for(C.shape[0]))


@njit(cache=True, parallel=True)
def _block_match(C, r, uniqueness, min_curv, subpixel, n):
    H, W, D = C.shape
    dl = np.empty((H, W), np.float32)
    dr = np.empty((H, W), np.float32)
    for k in prange(n):
        y0 = k * H // n
        y1 = (k + 1) * H // n
        col = np.zeros((W, D), np.uint16)
        row = np.empty((W, D), np.uint16)
        window_rows_init(C, r, y0, col)
        for y in range(y0, y1):
            window_row(C, r, y, y0, col, row)
            wta_row(row, uniqueness, min_curv, subpixel, dl[y], dr[y])
    return dl, dr


def block_match_census(
    cL: np.ndarray,
    cR: np.ndarray,
    max_disp: int,
    r: int,
    uniqueness: float,
    subpixel: bool = True,
    min_curv: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`block_match` of census Hamming costs computed row by row from the signatures (H, W) uint64.

    No cost volume: each strip keeps the Hamming rows of its window (2r+1 rows) in a ring, so the
    row leaving the window is subtracted without being recomputed.
    """
    strips = min(cL.shape[0], 2 * numba.get_num_threads())  # each strip recomputes 2r rows
    return _block_match_census(
        cL, cR, int(max_disp), int(r), np.float32(uniqueness), np.float32(min_curv), bool(subpixel), strips
    )


@njit(cache=True, parallel=True)
def _block_match_census(cL, cR, D, r, uniqueness, min_curv, subpixel, n):
    H, W = cL.shape
    m = 2 * r + 1
    invalid = np.uint8(48)  # as in the census cost volume: every bit differs
    dl = np.empty((H, W), np.float32)
    dr = np.empty((H, W), np.float32)
    for k in prange(n):
        y0 = k * H // n
        y1 = (k + 1) * H // n
        ring = np.empty((m, W, D), np.uint8)
        col = np.zeros((W, D), np.uint16)
        row = np.empty((W, D), np.uint16)
        for yy in range(max(y0 - r, 0), min(y0 + r + 1, H)):
            census_cost_row(cL[yy], cR[yy], invalid, ring[yy % m])
            add_row(col, ring[yy % m])
        for y in range(y0, y1):
            if y > y0:
                # the leaving row y - r - 1 and the entering row y + r share a ring slot
                if y - r - 1 >= 0:
                    sub_row(col, ring[(y - r - 1) % m])
                if y + r < H:
                    census_cost_row(cL[y + r], cR[y + r], invalid, ring[(y + r) % m])
                    add_row(col, ring[(y + r) % m])
            row_window_sums(col, r, row)
            wta_row(row, uniqueness, min_curv, subpixel, dl[y], dr[y])
    return dl, dr
