"""Cost aggregation: box windows by running sums (the cost per pixel does not grow with the window)."""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from ..errors import InputError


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


@njit(cache=True)
def add_row(col, costs):
    """``col += costs`` for (W, D) arrays (a row entering the window), in ``col``'s type."""
    T = col.dtype.type
    W, D = col.shape
    for x in range(W):
        for d in range(D):
            col[x, d] = T(col[x, d] + costs[x, d])


@njit(cache=True)
def sub_row(col, costs):
    """``col -= costs`` for (W, D) arrays (a row leaving the window), in ``col``'s type."""
    T = col.dtype.type
    W, D = col.shape
    for x in range(W):
        for d in range(D):
            col[x, d] = T(col[x, d] - costs[x, d])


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


def box_volume_into(C: np.ndarray, r: int, out: np.ndarray) -> np.ndarray:
    """Window sums of a cost volume (H, W, D) over (2r+1)^2 windows, every d at once, into ``out``.

    Row strips in parallel (:func:`window_row`), sums kept in ``out``'s dtype: uint16 for uint8
    costs is exact while ``255 (2r+1)^2 < 2^16`` (r <= 7).
    """
    if out.dtype == np.uint16 and 255 * (2 * r + 1) ** 2 >= 2**16:
        raise InputError(f"window radius {r} overflows 16-bit window sums (at most 7)")
    return _box_volume(np.ascontiguousarray(C), int(r), out, strips_for(C.shape[0]))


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
    if 255 * (2 * r + 1) ** 2 >= 2**16:
        raise InputError(f"window radius {r} overflows 16-bit window sums (at most 7)")
    C = np.ascontiguousarray(C)
    out = np.empty(C.shape, np.uint16) if out is None else out
    g = np.ascontiguousarray(guide, np.float32)
    return _guided_volume(C, g, int(r), np.float32(eps), np.float32((2 * r + 1) ** 2), out)
