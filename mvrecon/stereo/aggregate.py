"""Cost aggregation of two-view cost volumes: shiftable windows and guided-filter windows.

The box windows themselves (running sums, the cost per pixel does not grow with the window) live in
:mod:`mvrecon.kernels.windows`, shared with the plane sweep and multi-baseline; they are re-exported
here.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..kernels.windows import box_filter, box_sum, box_volume_into, check_window16, strips_for

# box_filter, box_sum, box_volume_into and strips_for are re-exported from mvrecon.kernels.windows
__all__ = ["box_filter", "box_sum", "box_volume_into", "guided_windows", "shiftable_windows", "strips_for"]


@njit(cache=True, parallel=True)
def _min_filter_volume(S, r, tmp, out):
    H, W, D = S.shape
    for y in prange(H):
        for x in range(W):
            t = tmp[y, x]
            t[:] = S[y, max(x - r, 0)]
            for xx in range(max(x - r, 0) + 1, min(x + r, W - 1) + 1):
                s = S[y, xx]
                for d in range(D):
                    t[d] = min(t[d], s[d])
    for y in prange(H):
        o = out[y]
        o[:] = tmp[max(y - r, 0)]
        for yy in range(max(y - r, 0) + 1, min(y + r, H - 1) + 1):
            t = tmp[yy]
            for x in range(W):
                for d in range(D):
                    o[x, d] = min(o[x, d], t[x, d])
    return out


def shiftable_windows(S: np.ndarray, r: int, out: np.ndarray | None = None) -> np.ndarray:
    """Shiftable windows: each pixel takes, per disparity, the best of the (2r+1)^2 windows that contain it.

    ``S`` (H, W, D) holds window sums centred on each pixel (:func:`box_volume_into` with the same
    ``r``); a separable minimum filter of the same size moves each window off the pixel where
    that lowers the cost, so windows need not straddle a depth discontinuity (Bobick & Intille
    1999; Scharstein & Szeliski 2002). Near the image borders the clipped windows sum fewer
    pixels. Returns ``out`` (default: a new array of ``S``'s dtype); it must not be ``S``.
    """
    S = np.ascontiguousarray(S)
    out = np.empty_like(S) if out is None else out
    return _min_filter_volume(S, int(r), np.empty_like(S), out)


@njit(cache=True, parallel=True)
def _guided_volume(C, guide, r, eps, gain, out):
    H, W, D = C.shape
    tmp = np.empty((H, W), np.float32)
    n = np.empty((H, W), np.float32)
    mI = np.empty((H, W), np.float32)
    mII = np.empty((H, W), np.float32)
    box_sum(np.ones((H, W), np.float32), r, n, tmp)
    box_sum(guide, r, mI, tmp)
    box_sum(guide * guide, r, mII, tmp)
    mI /= n
    mII /= n
    for d in prange(D):
        p = np.empty((H, W), np.float32)
        t = np.empty((H, W), np.float32)
        mp = np.empty((H, W), np.float32)
        mIp = np.empty((H, W), np.float32)
        tp = np.empty((H, W), np.float32)  # per slice: the slices run in parallel
        for y in range(H):
            for x in range(W):
                p[y, x] = C[y, x, d]
                t[y, x] = p[y, x] * guide[y, x]
        box_sum(p, r, mp, tp)
        box_sum(t, r, mIp, tp)
        # a, b of the local linear model q = a I + b, then their window means
        for y in range(H):
            for x in range(W):
                m_p = mp[y, x] / n[y, x]
                a = (mIp[y, x] / n[y, x] - mI[y, x] * m_p) / (mII[y, x] - mI[y, x] * mI[y, x] + eps)
                p[y, x] = a
                t[y, x] = m_p - a * mI[y, x]
        box_sum(p, r, mp, tp)
        box_sum(t, r, mIp, tp)
        for y in range(H):
            for x in range(W):
                q = (mp[y, x] * guide[y, x] + mIp[y, x]) / n[y, x]
                out[y, x, d] = np.uint16(min(max(q * gain + 0.5, 0.0), 65535.0))
    return out


def guided_windows(C: np.ndarray, guide: np.ndarray, r: int, eps: float = 1e-4, out: np.ndarray | None = None):
    """Edge-aware aggregation: each disparity's cost slice filtered by a guided filter of the left image.

    The guided filter (He, Sun & Tang 2010) fits ``q = a I + b`` in every (2r+1)^2 window of the
    guide ``I`` and averages the fits, so costs are averaged within regions of similar grey and
    not across edges; cost-volume filtering with it (Rhemann et al. 2011) makes a local matcher
    respect depth discontinuities. ``eps`` (grey variance, guide in [0, 1]) sets how strong an
    edge must be to stop the averaging.

    Parameters
    ----------
    C : (H, W, D) uint8 or uint16
        Per-pixel costs.
    guide : (H, W) float32 in [0, 1]
    r : int
        Window radius.

    Returns
    -------
    (H, W, D) uint16: the filtered cost times ``(2r+1)^2``, in the units of a window sum, like
    :func:`box_volume_into` (``out`` if given).
    """
    check_window16(r)
    C = np.ascontiguousarray(C)
    out = np.empty(C.shape, np.uint16) if out is None else out
    g = np.ascontiguousarray(guide, np.float32)
    return _guided_volume(C, g, int(r), np.float32(eps), np.float32((2 * r + 1) ** 2), out)
