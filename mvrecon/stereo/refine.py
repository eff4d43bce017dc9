"""Disparity refinement: winner-take-all with sub-pixel parabola, left-right check, uniqueness,
speckle removal, hole filling that favours the background, median filter."""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from scipy.ndimage import median_filter


@njit(cache=True, parallel=True)
def wta(S, uniqueness, subpixel):
    """Left disparity (H, W) float32 from costs (H, W, D); inf where the minimum is not unique enough.

    ``uniqueness`` u rejects pixels whose best cost exceeds ``u`` times the best cost at a
    disparity more than one away (u = 1 disables the test).
    """
    H, W, D = S.shape
    out = np.empty((H, W), np.float32)
    for y in prange(H):
        for x in range(W):
            b = 0
            cb = S[y, x, 0]
            for d in range(1, D):
                if S[y, x, d] < cb:
                    cb = S[y, x, d]
                    b = d
            if uniqueness < 1.0:
                c2 = np.inf
                for d in range(D):
                    if abs(d - b) > 1 and S[y, x, d] < c2:
                        c2 = S[y, x, d]
                if cb > uniqueness * c2:
                    out[y, x] = np.inf
                    continue
            v = float(b)
            if subpixel and 0 < b < D - 1:
                c0 = S[y, x, b - 1]
                c2 = S[y, x, b + 1]
                den = c0 - 2 * cb + c2
                if den > 0:
                    v += min(max(0.5 * (c0 - c2) / den, -0.5), 0.5)
            out[y, x] = v
    return out


@njit(cache=True, parallel=True)
def wta_right(S, subpixel):
    """Right-image disparity from the left cost volume: right pixel x matches left x + d."""
    H, W, D = S.shape
    out = np.empty((H, W), np.float32)
    for y in prange(H):
        for x in range(W):
            b = -1
            cb = np.inf
            for d in range(D):
                xl = x + d
                if xl >= W:
                    break
                if S[y, xl, d] < cb:
                    cb = S[y, xl, d]
                    b = d
            if b < 0:
                out[y, x] = np.inf
                continue
            v = float(b)
            if subpixel and 0 < b < D - 1 and x + b + 1 < W:
                c0 = S[y, x + b - 1, b - 1]
                c2 = S[y, x + b + 1, b + 1]
                den = c0 - 2 * cb + c2
                if den > 0:
                    v += min(max(0.5 * (c0 - c2) / den, -0.5), 0.5)
            out[y, x] = v
    return out


@njit(cache=True, parallel=True)
def lr_check(dl, dr, tol):
    """Invalidate left disparities whose right match does not point back within ``tol`` pixels."""
    H, W = dl.shape
    out = dl.copy()
    for y in prange(H):
        for x in range(W):
            d = dl[y, x]
            if not np.isfinite(d):
                continue
            xr = int(np.floor(x - d + 0.5))
            if xr < 0 or xr >= W or not np.isfinite(dr[y, xr]) or abs(dr[y, xr] - d) > tol:
                out[y, x] = np.inf
    return out


@njit(cache=True)
def remove_speckles(disp, max_size=100, max_diff=1.0):
    """Invalidate connected regions (4-neighbours differing by at most ``max_diff``) under ``max_size`` pixels.

    Flood fill with an explicit stack, as OpenCV's ``filterSpeckles``: O(H W).
    """
    H, W = disp.shape
    out = disp.copy()
    label = np.zeros((H, W), np.int32)
    stack = np.empty((H * W, 2), np.int32)
    members = np.empty((H * W, 2), np.int32)
    cur = 0
    for y0 in range(H):
        for x0 in range(W):
            if label[y0, x0] or not np.isfinite(disp[y0, x0]):
                continue
            cur += 1
            label[y0, x0] = cur
            top = 0
            stack[0, 0], stack[0, 1] = y0, x0
            top = 1
            n = 0
            while top > 0:
                top -= 1
                y, x = stack[top, 0], stack[top, 1]
                members[n, 0], members[n, 1] = y, x
                n += 1
                d = disp[y, x]
                for k in range(4):
                    yy = y + (1 if k == 0 else -1 if k == 1 else 0)
                    xx = x + (1 if k == 2 else -1 if k == 3 else 0)
                    if yy < 0 or xx < 0 or yy >= H or xx >= W or label[yy, xx]:
                        continue
                    dn = disp[yy, xx]
                    if np.isfinite(dn) and abs(dn - d) <= max_diff:
                        label[yy, xx] = cur
                        stack[top, 0], stack[top, 1] = yy, xx
                        top += 1
            if n < max_size:
                for i in range(n):
                    out[members[i, 0], members[i, 1]] = np.inf
    return out


@njit(cache=True, parallel=True)
def fill_background(disp):
    """Fill invalid pixels with the smaller (farther) of the nearest valid disparities left and right."""
    H, W = disp.shape
    out = disp.copy()
    for y in prange(H):
        left = np.full(W, np.inf, np.float32)
        right = np.full(W, np.inf, np.float32)
        last = np.inf
        for x in range(W):
            if np.isfinite(disp[y, x]):
                last = disp[y, x]
            left[x] = last
        last = np.inf
        for x in range(W - 1, -1, -1):
            if np.isfinite(disp[y, x]):
                last = disp[y, x]
            right[x] = last
        for x in range(W):
            if not np.isfinite(disp[y, x]):
                a, b = left[x], right[x]
                v = min(a, b)
                if not np.isfinite(v):
                    v = 0.0
                out[y, x] = v
    return out


def median3(disp: np.ndarray) -> np.ndarray:
    """3x3 median of a dense disparity map."""
    return median_filter(disp, size=3, mode="nearest").astype(np.float32)
