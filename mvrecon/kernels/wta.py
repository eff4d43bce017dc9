"""Winner-take-all over a cost curve, the sub-pixel parabola, and the confidence of the winner.

One routine serves every matcher of the sweep family: two-view block matching and SGM (uint16
rows, :func:`mvrecon.stereo.refine.wta_row`), the plane sweep and multi-baseline stereo (float32
volumes, :func:`wta_volume`) and the scanline DP's refinement (:func:`subpixel_at`). numba compiles
it once per cost type: on contiguous uint16 rows the three reductions over the hypotheses run as
16-bit SIMD, on float32 volumes the same code reads one pixel's curve through a strided view.

**Confidence** (one definition): ``1 - c1 / c2`` clipped to [0, 1], where ``c1`` is the winning cost
and ``c2`` the *runner-up*: the lowest cost more than one hypothesis away from the winner. The
uniqueness test of two-view matching (reject ``c1 > uniqueness * c2``) is the same quantity
thresholded: it keeps the pixels whose confidence is at least ``1 - uniqueness``. With
``peaks=True`` (the sweeps) only local minima of the curve compete, because a finely sampled curve
(128 planes, quarter-pixel steps) still descends towards the winner two steps away, which is no
rival; a curve with no competing minimum has confidence 1, unless its winner lies at either end of
the range (the true minimum may lie outside it: confidence 0). The multi-view outputs add 1e-6 to
both costs, so a perfect match against a zero runner-up is not 0 / 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from .costs import INVALID

__all__ = ["confidence", "parabola", "runner_up", "runner_up_inplace", "subpixel_at", "winner", "winners", "wta_volume"]


@njit(cache=True, inline="always")
def parabola(c0, c1, c2):
    """Offset in [-0.5, 0.5] of the minimum of the parabola through the costs at ``d - 1, d, d + 1``.

    0 where the three costs are not convex (``c0 - 2 c1 + c2 <= 0``).
    """
    den = c0 - 2.0 * c1 + c2
    return min(max(0.5 * (c0 - c2) / den, -0.5), 0.5) if den > 0 else 0.0


@njit(cache=True, inline="always")
def winner(c):
    """Smallest cost of the curve ``c`` (D,) and its first index (int64). Ties go to the smaller index.

    Written as two reductions (the minimum, then the smallest index that reaches it) rather than a
    compare-and-branch scan, so that numba vectorises both; the index is carried in the costs' own
    type (uint16 lanes for 16-bit rows: full SIMD width; float32 is exact up to 2^24 hypotheses).
    """
    T = c.dtype.type
    D = c.shape[0]
    cb = c[0]
    for d in range(1, D):
        cb = min(cb, c[d])
    nd = T(D)
    bu = nd
    for d in range(D):
        bu = min(bu, T(d) if c[d] == cb else nd)
    return np.int64(bu), cb


@njit(cache=True, inline="always")
def runner_up(c, b, top, peaks):
    """Lowest cost of ``c`` more than one index from ``b`` (``top`` when there is none).

    ``peaks``: only local minima count (``c[d] <= c[d - 1]`` and ``c[d] <= c[d + 1]``).
    """
    D = c.shape[0]
    c2 = top
    if peaks:
        for d in range(D):
            v = c[d]
            if abs(d - b) > 1 and v < c2 and (d == 0 or v <= c[d - 1]) and (d == D - 1 or v <= c[d + 1]):
                c2 = v
    else:
        for d in range(D):
            c2 = min(c2, c[d] if abs(d - b) > 1 else top)
    return c2


@njit(cache=True, inline="always")
def runner_up_inplace(c, b, top):
    """:func:`runner_up` without ``peaks`` for a writable ``c``: the three costs at ``b - 1 .. b + 1`` are
    set to ``top`` for one plain minimum over the whole curve, then restored.

    The same value, four times faster on 64 disparities: a reduction over the full, fixed range
    vectorises at full width, where a per-index condition or two loops of varying length do not.
    """
    D = c.shape[0]
    lo, hi = max(b - 1, 0), min(b + 1, D - 1)
    k0, k1, k2 = c[lo], c[b], c[hi]
    c[lo] = c[b] = c[hi] = top
    c2 = top
    for d in range(D):
        c2 = min(c2, c[d])
    c[lo], c[b], c[hi] = k0, k1, k2
    return c2


@njit(cache=True, inline="always")
def confidence(c1, c2):
    """``1 - (c1 + 1e-6) / (c2 + 1e-6)`` in [0, 1] (see the module docstring)."""
    return min(max(1.0 - (c1 + 1e-6) / (c2 + 1e-6), 0.0), 1.0)


def _exact(x):
    """A cost as the parabola needs it: floats as they are, integers as float64 (unsigned differences wrap)."""
    return float(x)


@overload(_exact, inline="always")
def _exact_numba(x):
    if isinstance(x, types.Integer):
        return lambda x: np.float64(x)
    return lambda x: x


@njit(cache=True, inline="always")
def subpixel_at(c, b):
    """Parabola offset at index ``b`` of the curve ``c``: 0 at the ends of the range or next to an invalid cost."""
    D = c.shape[0]
    if b <= 0 or b >= D - 1:
        return 0.0
    c0, c2 = _exact(c[b - 1]), _exact(c[b + 1])
    if c0 >= INVALID or c2 >= INVALID:
        return 0.0
    return parabola(c0, _exact(c[b]), c2)


@njit(cache=True, parallel=True)
def wta_volume(vol, best, offset, conf):
    """Winner-take-all over the first axis of a float cost volume (D, H, W).

    Writes per pixel the winning index ``best`` (H, W) int32 (-1 where every cost is invalid,
    >= :data:`~mvrecon.kernels.costs.INVALID`), its parabola offset ``offset`` (H, W) float64 and the
    confidence ``conf`` (H, W) float32 with competing local minima (``peaks``; the module docstring).
    The caller maps ``best + offset`` to its unknown (inverse depth, disparity).
    """
    D, H, W = vol.shape
    for y in prange(H):
        for x in range(W):
            c = vol[:, y, x]
            b, cb = winner(c)
            if cb >= INVALID:
                best[y, x] = -1
                offset[y, x] = 0.0
                conf[y, x] = 0.0
                continue
            best[y, x] = b
            offset[y, x] = subpixel_at(c, b)
            c2 = runner_up(c, b, INVALID, True)
            if c2 >= INVALID:
                conf[y, x] = 1.0 if 0 < b < D - 1 else 0.0
            else:
                conf[y, x] = confidence(cb, c2)


def winners(vol: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`wta_volume` of a (D, H, W) float32 cost volume: new ``best``, ``offset`` and ``conf`` arrays."""
    H, W = vol.shape[1:]
    best = np.empty((H, W), np.int32)
    offset = np.empty((H, W), np.float64)
    conf = np.empty((H, W), np.float32)
    wta_volume(vol, best, offset, conf)
    return best, offset, conf
