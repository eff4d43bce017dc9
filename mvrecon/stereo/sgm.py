"""Semi-global matching (Hirschmüller 2008): 8 (or 16) paths of 1-D smoothness over a cost volume.

Along each path ``r`` the cost ``L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d +- 1) + P1,
min_k L_r(p-r, k) + P2) - min_k L_r(p-r, k)`` penalises small disparity changes by ``P1`` and jumps
by ``P2``; ``P2`` is lowered across intensity edges (``P2 / (1 + |I(p) - I(p-r)| / edge)``, at least
``P1``), where depth discontinuities are likely. The aggregated cost is the sum over paths.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _step(c, lp, minp, p1, p2, out):
    D = c.shape[0]
    best = np.inf
    for d in range(D):
        v = lp[d]
        if d > 0:
            v = min(v, lp[d - 1] + p1)
        if d < D - 1:
            v = min(v, lp[d + 1] + p1)
        v = min(v, minp + p2)
        v = c[d] + v - minp
        out[d] = v
        if v < best:
            best = v
    return best


@njit(cache=True, parallel=True)
def sgm_aggregate(C, guide, P1, P2, edge, paths):
    """Sum over ``paths`` (8 or 16) of the SGM path costs of ``C`` (H, W, D); ``guide`` (H, W) in [0, 1]."""
    H, W, D = C.shape
    S = np.zeros((H, W, D), np.float32)
    # horizontal paths: rows are independent
    for y in prange(H):
        lp = np.empty(D, np.float32)
        lc = np.empty(D, np.float32)
        for direction in (1, -1):
            x0 = 0 if direction > 0 else W - 1
            for d in range(D):
                lp[d] = C[y, x0, d]
                S[y, x0, d] += lp[d]
            minp = lp.min()
            for i in range(1, W):
                x = i if direction > 0 else W - 1 - i
                g = abs(guide[y, x] - guide[y, x - direction])
                p2 = max(P2 / (1.0 + g / edge), P1)
                minp = _step(C[y, x], lp, minp, P1, p2, lc)
                for d in range(D):
                    S[y, x, d] += lc[d]
                    lp[d] = lc[d]
    # paths with a vertical component: row after row, pixels of a row in parallel
    dirs = [(1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)]
    if paths == 16:
        dirs += [(1, 2), (1, -2), (-1, 2), (-1, -2), (2, 1), (2, -1), (-2, 1), (-2, -1)]
    for dy, dx in dirs:
        # rows processed in order; a path step of dy rows keeps dy previous rows
        ady = abs(dy)
        Lbuf = np.zeros((ady + 1, W, D), np.float32)
        mbuf = np.zeros((ady + 1, W), np.float32)
        for i in range(H):
            y = i if dy > 0 else H - 1 - i
            cur = i % (ady + 1)
            prv = (i - ady) % (ady + 1)
            yp = y - dy
            for x in prange(W):
                xp = x - dx
                if i < ady or xp < 0 or xp >= W or yp < 0 or yp >= H:
                    m = np.inf
                    for d in range(D):
                        v = C[y, x, d]
                        Lbuf[cur, x, d] = v
                        S[y, x, d] += v
                        m = min(m, v)
                    mbuf[cur, x] = m
                    continue
                g = abs(guide[y, x] - guide[yp, xp])
                p2 = max(P2 / (1.0 + g / edge), P1)
                m = _step(C[y, x], Lbuf[prv, xp], mbuf[prv, xp], P1, p2, Lbuf[cur, x])
                mbuf[cur, x] = m
                for d in range(D):
                    S[y, x, d] += Lbuf[cur, x, d]
    return S
