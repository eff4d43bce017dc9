"""Matching costs for rectified pairs: cost volumes (H, W, D) where d is the left-to-right shift.

A left pixel ``(x, y)`` matches the right pixel ``(x - d, y)``. Costs:

- ``ad`` / ``sd``: absolute / squared grey difference;
- ``bt``: Birchfield & Tomasi's sampling-insensitive difference (against the linearly
  interpolated right scanline, both ways), robust to the half-pixel sampling of edges;
- ``census`` (Zabih & Woodfill 1994): Hamming distance of 7x7 census signatures, robust to
  gain and bias changes between the cameras; ``rank`` compares rank transforms;
- ``zncc``: 1 - zero-mean normalised cross-correlation over a window;
- ``ad-census`` (Mei et al. 2011): ``rho(census, 30) + rho(ad * 255, 10)`` with ``rho(c, l) = 1 - exp(-c / l)``.

Pixels whose match falls outside the right image get the cost ``invalid`` (the largest
value of the cost), so they never win against a real match.

The difference-of-boxes pre-filter (:func:`dob_prefilter`) removes the local mean, a band-pass
filter used by real-time systems to cancel brightness differences before AD/SD matching.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import InputError
from .aggregate import box_sum

COSTS = ("ad", "sd", "bt", "census", "rank", "zncc", "ad-census")


@njit(cache=True, inline="always")
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(cache=True, parallel=True)
def census_transform(img, ry, rx):
    """Census signature (H, W) uint64 over a (2ry+1) x (2rx+1) window (at most 64 neighbours)."""
    H, W = img.shape
    out = np.zeros((H, W), np.uint64)
    for y in prange(H):
        for x in range(W):
            c = img[y, x]
            s = np.uint64(0)
            for dy in range(-ry, ry + 1):
                yy = min(max(y + dy, 0), H - 1)
                for dx in range(-rx, rx + 1):
                    if dy == 0 and dx == 0:
                        continue
                    xx = min(max(x + dx, 0), W - 1)
                    s = (s << np.uint64(1)) | np.uint64(img[yy, xx] < c)
            out[y, x] = s
    return out


@njit(cache=True, parallel=True)
def rank_transform(img, r):
    """Rank transform: how many pixels of the (2r+1)^2 window are darker than the centre."""
    H, W = img.shape
    out = np.zeros((H, W), np.float32)
    for y in prange(H):
        for x in range(W):
            c = img[y, x]
            n = 0
            for dy in range(-r, r + 1):
                yy = min(max(y + dy, 0), H - 1)
                for dx in range(-r, r + 1):
                    xx = min(max(x + dx, 0), W - 1)
                    n += img[yy, xx] < c
            out[y, x] = n
    return out


@njit(cache=True)
def _half_sample_extrema(row):
    """Per pixel, min and max of the scanline's linear interpolation within half a pixel (Birchfield & Tomasi)."""
    W = row.shape[0]
    lo = np.empty(W, np.float32)
    hi = np.empty(W, np.float32)
    for x in range(W):
        a = row[x]
        mn = a
        mx = a
        if x > 0:
            m = 0.5 * (a + row[x - 1])
            mn = min(mn, m)
            mx = max(mx, m)
        if x < W - 1:
            m = 0.5 * (a + row[x + 1])
            mn = min(mn, m)
            mx = max(mx, m)
        lo[x], hi[x] = mn, mx
    return lo, hi


@njit(cache=True, parallel=True)
def _volume_pixelwise(L, R, D, kind, invalid, out):
    """AD (0), SD (1) or BT (2) of grey images into out (H, W, D)."""
    H, W = L.shape
    for y in prange(H):
        # O(W) per row, against O(W D) for the volume: computed for every cost so that no
        # variable exists on one branch only (numba mishandles those inside prange loops)
        rmin, rmax = _half_sample_extrema(R[y])
        lmin, lmax = _half_sample_extrema(L[y])
        for x in range(W):
            l = L[y, x]
            for d in range(D):
                xr = x - d
                if xr < 0:
                    out[y, x, d] = invalid
                    continue
                r = R[y, xr]
                if kind == 0:
                    out[y, x, d] = abs(l - r)
                elif kind == 1:
                    out[y, x, d] = (l - r) ** 2
                else:
                    a = max(0.0, l - rmax[xr], rmin[xr] - l)
                    b = max(0.0, r - lmax[x], lmin[x] - r)
                    out[y, x, d] = min(a, b)


@njit(cache=True, parallel=True)
def _volume_census(cL, cR, D, invalid, out):
    H, W = cL.shape
    for y in prange(H):
        for x in range(W):
            for d in range(D):
                xr = x - d
                out[y, x, d] = invalid if xr < 0 else _popcount(cL[y, x] ^ cR[y, xr])


@njit(cache=True, parallel=True)
def _volume_adcensus(cL, cR, L8, R8, D, lut_c, lut_a, invalid, out):
    """AD-census by lookup tables: census Hamming distance and quantised absolute difference."""
    H, W = cL.shape
    for y in prange(H):
        for x in range(W):
            for d in range(D):
                xr = x - d
                if xr < 0:
                    out[y, x, d] = invalid
                else:
                    out[y, x, d] = lut_c[_popcount(cL[y, x] ^ cR[y, xr])] + lut_a[abs(L8[y, x] - R8[y, xr])]


@njit(cache=True, parallel=True)
def _volume_zncc(L, R, D, r, out):
    H, W = L.shape
    area = (2 * r + 1) ** 2
    tmp = np.empty((H, W), np.float32)
    sl = np.empty((H, W), np.float32)
    sll = np.empty((H, W), np.float32)
    box_sum(L, r, sl, tmp)
    box_sum(L * L, r, sll, tmp)
    for d in prange(D):
        sh = np.zeros((H, W), np.float32)
        valid = np.zeros((H, W), np.float32)
        for y in range(H):
            for x in range(d, W):
                sh[y, x] = R[y, x - d]
                valid[y, x] = 1.0
        t2 = np.empty((H, W), np.float32)
        sr = np.empty((H, W), np.float32)
        srr = np.empty((H, W), np.float32)
        slr = np.empty((H, W), np.float32)
        sv = np.empty((H, W), np.float32)
        box_sum(sh, r, sr, t2)
        box_sum(sh * sh, r, srr, t2)
        box_sum(L * sh, r, slr, t2)
        box_sum(valid, r, sv, t2)
        for y in range(H):
            for x in range(W):
                if sv[y, x] < area:
                    out[y, x, d] = 2.0
                    continue
                ml = sl[y, x] / area
                mr = sr[y, x] / area
                vl = max(sll[y, x] / area - ml * ml, 1e-6)
                vr = max(srr[y, x] / area - mr * mr, 1e-6)
                out[y, x, d] = 1.0 - (slr[y, x] / area - ml * mr) / np.sqrt(vl * vr)


def to_gray(img: np.ndarray) -> np.ndarray:
    """float32 grey image in [0, 1] from (H, W) or (H, W, 3), uint8/uint16/float input."""
    a = np.asarray(img)
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255
    elif a.dtype == np.uint16:
        a = a.astype(np.float32) / 65535
    else:
        a = a.astype(np.float32)
        if a.size and a.max() > 1.5:
            a = a / 255
    if a.ndim == 3:
        a = a[..., :3] @ np.array([0.2989, 0.5870, 0.1140], np.float32)
    if a.ndim != 2:
        raise InputError(f"images must be (H, W) or (H, W, 3), got shape {np.asarray(img).shape}")
    return np.ascontiguousarray(a, np.float32)


def dob_prefilter(gray: np.ndarray, small: int = 1, large: int = 4) -> np.ndarray:
    """Difference of boxes: mean over a (2 small + 1)^2 box minus the mean over a (2 large + 1)^2 box."""
    g = np.ascontiguousarray(gray, np.float32)
    one = np.ones_like(g)
    out = np.zeros_like(g)
    tmp = np.empty_like(g)
    for r, sign in ((small, 1.0), (large, -1.0)):
        s = np.empty_like(g)
        n = np.empty_like(g)
        box_sum(g, r, s, tmp)
        box_sum(one, r, n, tmp)  # windows are clipped at the borders: divide by their real size
        out += sign * s / n
    return out


def cost_volume(
    left: np.ndarray, right: np.ndarray, max_disp: int, cost: str = "ad-census", *, window: int = 5
) -> np.ndarray:
    """Matching cost volume (H, W, max_disp) float32 of a rectified pair of grey images in [0, 1]."""
    if cost not in COSTS:
        raise InputError(f"unknown cost {cost!r}; choose one of {', '.join(COSTS)}")
    L, R = to_gray(left), to_gray(right)
    H, W = L.shape
    out = np.empty((H, W, max_disp), np.float32)
    if cost in ("ad", "sd", "bt"):
        _volume_pixelwise(L, R, max_disp, ("ad", "sd", "bt").index(cost), np.float32(1.0), out)
    elif cost == "census":
        _volume_census(census_transform(L, 3, 3), census_transform(R, 3, 3), max_disp, np.float32(48), out)
    elif cost == "rank":
        r = window // 2
        rl, rr = rank_transform(L, r), rank_transform(R, r)
        _volume_pixelwise(rl, rr, max_disp, 0, np.float32((2 * r + 1) ** 2), out)
    elif cost == "zncc":
        _volume_zncc(L, R, max_disp, window // 2, out)
    else:
        lut_c = (1 - np.exp(-np.arange(65) / 30.0)).astype(np.float32)
        # grey levels in quarter steps of 1/255: the LUT keeps the weighted grey's fractions
        lut_a = (1 - np.exp(-np.arange(1021) / 40.0)).astype(np.float32)
        L8 = np.round(L * 1020).astype(np.int32)
        R8 = np.round(R * 1020).astype(np.int32)
        _volume_adcensus(
            census_transform(L, 3, 4),
            census_transform(R, 3, 4),
            L8,
            R8,
            max_disp,
            lut_c,
            lut_a,
            np.float32(lut_c[62] + lut_a[1020]),
            out,
        )
    return out
