"""Semi-global matching (Hirschmüller 2008): 8 (or 16) paths of 1-D smoothness over a cost volume.

Along each path ``r`` the cost ``L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d +- 1) + P1,
min_k L_r(p-r, k) + P2) - min_k L_r(p-r, k)`` penalises small disparity changes by ``P1`` and jumps
by ``P2``; ``P2`` is lowered across intensity edges (``P2 / (1 + |I(p) - I(p-r)| / edge)``, at least
``P1``), where depth discontinuities are likely.

Costs and path costs are unsigned 16-bit integers, as in Hirschmüller's implementation: every
``L_r`` is at most ``max C + P2``, so the sum over all paths fits when ``paths * (max C + P2) < 2^16``
(:func:`sgm_aggregate` checks). The paths run in two passes: one down the image (left to right)
for the paths that come from above or from the left, one up the image for the others, each pass
keeping only the last three rows of its path costs; the two passes run in parallel and
return their partial sums.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..errors import InputError

__all__ = ["SgmPenalties", "SgmWork", "guide_levels", "p2_table", "pass_work", "path_directions", "sgm_aggregate"]

#: the path-cost penalties, packed for the kernels: ``p1`` (int) and ``P2`` by grey step (256,) uint16
SgmPenalties = namedtuple("SgmPenalties", ["p1", "p2_lut"])
#: the passes' arrays: the sums (2, H, W, D), the last three rows of path costs (2, K, 3, W, D + 2)
#: and their minima (2, K, 3, W), all uint16
SgmWork = namedtuple("SgmWork", ["sums", "rows", "row_minima"])

_DOWN8 = [(0, 1), (1, 1), (1, 0), (1, -1)]
_DOWN16 = _DOWN8 + [(1, 2), (2, 1), (2, -1), (1, -2)]


def path_directions(paths: int) -> tuple[np.ndarray, np.ndarray]:
    """(dy, dx) steps of the paths of the downward and the upward pass, each (paths / 2, 2) int64."""
    if paths not in (8, 16):
        raise InputError(f"paths must be 8 or 16 (got {paths})")
    down = np.array(_DOWN8 if paths == 8 else _DOWN16, np.int64)
    return down, -down


@njit(cache=True, inline="always")
def _path_step(c, prev, mprev, p1, p2, cur):
    """One step of a path: ``cur = c + min(prev, prev(d +- 1) + p1, mprev + p2) - mprev``; returns min(cur).

    ``prev`` and ``cur`` (D + 2,) hold the path costs at 1..D between two sentinels of
    ``0xFFFF - p1`` (set by :func:`pass_work` on every call), so that one loop over all D disparities has no
    boundary case: its trip count is D, a multiple of the vector width for the usual disparity
    ranges, where the interior of 1..D-2 left a scalar remainder at every step. The casts keep
    the arithmetic in the array's 16-bit type, so the loop vectorises at full width.
    """
    T = c.dtype.type
    D = c.shape[0]
    lo = T(mprev + p2)
    best = T(0xFFFF)
    for d in range(D):
        v = min(min(prev[d + 1], lo), T(min(prev[d], prev[d + 2]) + p1))
        v = T(T(c[d] + v) - mprev)
        cur[d + 1] = v
        best = min(best, v)
    return best


@njit(cache=True)
def _sgm_pass(C, guide, pen, dirs, down, S, buf, mbuf):
    """Sum into ``S`` (H, W, D) of the path costs along ``dirs``; rows top-down (``down``) or bottom-up.

    ``pen``: :class:`SgmPenalties`.
    ``buf`` (K, 3, W, D + 2) and ``mbuf`` (K, 3, W): the path costs of the last three rows (steps
    are at most two rows long; the costs at 1..D between sentinels) and their minima; entries
    1..D and the minima are written before they are read, the sentinel columns 0 and D + 1 are
    set by :func:`pass_work` on every call and never written here.
    """
    H, W, D = C.shape
    K = dirs.shape[0]
    T = C.dtype.type
    p1 = T(pen.p1)
    p2_lut = pen.p2_lut
    for i in range(H):
        y = i if down else H - 1 - i
        s = y % 3
        for j in range(W):
            x = j if down else W - 1 - j
            c = C[y, x]
            acc = S[y, x]
            for k in range(K):
                yp = y - dirs[k, 0]
                xp = x - dirs[k, 1]
                cur = buf[k, s, x]
                if yp < 0 or yp >= H or xp < 0 or xp >= W:
                    m = c[0]
                    for d in range(D):
                        cur[d + 1] = c[d]
                        m = min(m, c[d])
                    mbuf[k, s, x] = m
                else:
                    sp = yp % 3
                    p2 = p2_lut[abs(guide[y, x] - guide[yp, xp])]
                    mbuf[k, s, x] = _path_step(c, buf[k, sp, xp], mbuf[k, sp, xp], p1, p2, cur)
                if k == 0:  # the first path's costs start the sum: no zeroing pass over it
                    for d in range(D):
                        acc[d] = cur[d + 1]
                else:
                    for d in range(D):
                        acc[d] = T(acc[d] + cur[d + 1])


@njit(cache=True, parallel=True)
def _sgm_two_passes(C, guide, pen, down_dirs, up_dirs, work):
    S, bufs, mbufs = work
    for p in prange(2):
        _sgm_pass(C, guide, pen, down_dirs if p == 0 else up_dirs, p == 0, S[p], bufs[p], mbufs[p])
    return S


def p2_table(P1: int, P2: int, edge: float) -> np.ndarray:
    """``P2`` by absolute grey difference 0..255 (8-bit guide): ``max(P2 / (1 + g / (255 edge)), P1)``."""
    g = np.arange(256, dtype=np.float64)
    return np.maximum(np.round(P2 / (1.0 + g / (255.0 * edge))), P1).astype(np.uint16)


def sgm_aggregate(
    C: np.ndarray,
    guide: np.ndarray,
    P1: int,
    P2: int,
    edge: float = 0.05,
    paths: int = 8,
    out: np.ndarray | None = None,
    alloc=None,
) -> np.ndarray:
    """SGM path costs of an integer cost volume, as the partial sums of the two passes.

    Parameters
    ----------
    C : (H, W, D) uint16
        Matching costs (e.g. window sums of :func:`mvrecon.stereo.cost.quantized_cost_volume`).
    guide : (H, W) array
        Grey image in [0, 1] (the left image) where ``P2`` adapts to the intensity steps.
    P1, P2 : int
        Penalties in the units of ``C``.
    edge : float
        Grey step (in [0, 1]) that halves ``P2``.
    paths : {8, 16}
    out : (2, H, W, D) uint16 array, optional
        Where to write the result (a reused buffer saves the page faults of a fresh one).
    alloc : callable, optional
        ``alloc(name, shape, dtype)`` for the passes' scratch rows (default: new arrays).

    Returns
    -------
    (2, H, W, D) uint16: the sums over the downward and over the upward paths; the aggregated
    cost is their sum, which also fits in 16 bits (:func:`mvrecon.stereo.refine.wta_sum` adds them).
    """
    down, up = path_directions(paths)
    if C.dtype != np.uint16 or C.ndim != 3:
        raise InputError(f"SGM needs a (H, W, D) uint16 cost volume (got {C.dtype} {C.shape})")
    P1, P2 = int(P1), max(int(P2), int(P1))
    bound = paths * (int(C.max(initial=0)) + P2)
    if P1 < 0 or bound >= 2**16:
        raise InputError(
            f"SGM costs and penalties (P1={P1}, P2={P2}) overflow 16-bit path sums ({bound} >= 65536);"
            " lower P2 or the cost scale"
        )
    if C.shape[2] == 1:  # one disparity: every path cost is the matching cost
        return np.stack([C * len(down), C * len(up)])
    g8 = guide_levels(guide)
    if out is None:
        out = np.empty((2, *C.shape), np.uint16)
    elif out.shape != (2, *C.shape) or out.dtype != np.uint16 or not out.flags.c_contiguous:
        raise InputError(f"SGM buffer must be a contiguous {(2, *C.shape)} uint16 array")
    work = pass_work(C.shape, len(down), P1, out, alloc)
    pen = SgmPenalties(P1, p2_table(P1, P2, edge))
    return _sgm_two_passes(np.ascontiguousarray(C), g8, pen, down, up, work)


def guide_levels(guide: np.ndarray) -> np.ndarray:
    """The guide's 8-bit grey levels (int32), as :data:`SgmPenalties`' ``P2`` table is indexed."""
    return np.rint(np.clip(guide, 0, 1) * 255).astype(np.int32)


def pass_work(shape: tuple[int, int, int], K: int, P1: int, out: np.ndarray, alloc=None) -> SgmWork:
    """The passes' arrays for ``K`` paths a pass on an (H, W, D) volume, the sums written to ``out``;
    the rows' sentinel columns set for ``P1``."""
    alloc = alloc or (lambda name, shape, dtype: np.empty(shape, dtype))
    H, W, D = shape
    rows = alloc("sgm rows", (2, K, 3, W, D + 2), np.uint16)
    # the sentinels around each row of path costs: adding P1 to them gives 0xFFFF, never a minimum
    rows[..., 0] = rows[..., D + 1] = 0xFFFF - P1
    return SgmWork(out, rows, alloc("sgm row minima", (2, K, 3, W), np.uint16))
