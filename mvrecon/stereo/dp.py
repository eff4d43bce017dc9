"""Scanline dynamic programming with occlusion costs (after Bobick & Intille 1999).

Each scanline is optimised independently over the disparity-space image: staying on a
disparity costs the matching cost; changing disparity by ``k`` costs ``occlusion * k`` —
the ``k`` pixels that one camera sees and the other does not (a left- or right-occluded
move in Bobick & Intille's terms). The minimum over all paths is found by a forward pass
with a distance transform (linear penalties in O(D) per pixel) and a backtrack.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def scanline_dp(C, occlusion):
    """Disparity (H, W) int32 minimising matching cost plus ``occlusion`` per unit of disparity change."""
    H, W, D = C.shape
    out = np.zeros((H, W), np.int32)
    for y in prange(H):
        acc = np.empty((W, D), np.float32)
        back = np.empty((W, D), np.int32)
        for d in range(D):
            acc[0, d] = C[y, 0, d]
        for x in range(1, W):
            # distance transform of the previous column with slope `occlusion`
            best = np.empty(D, np.float32)
            arg = np.empty(D, np.int32)
            for d in range(D):
                best[d] = acc[x - 1, d]
                arg[d] = d
            for d in range(1, D):
                v = best[d - 1] + occlusion
                if v < best[d]:
                    best[d] = v
                    arg[d] = arg[d - 1]
            for d in range(D - 2, -1, -1):
                v = best[d + 1] + occlusion
                if v < best[d]:
                    best[d] = v
                    arg[d] = arg[d + 1]
            for d in range(D):
                acc[x, d] = C[y, x, d] + best[d]
                back[x, d] = arg[d]
        b = 0
        for d in range(1, D):
            if acc[W - 1, d] < acc[W - 1, b]:
                b = d
        for x in range(W - 1, -1, -1):
            out[y, x] = b
            if x > 0:
                b = back[x, b]
    return out
