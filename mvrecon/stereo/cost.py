"""Matching costs for rectified pairs: cost volumes (H, W, D) where d is the left-to-right shift.

A left pixel ``(x, y)`` matches the right pixel ``(x - d, y)``. Costs:

- ``sad`` / ``ssd`` (aliases ``ad`` / ``sd``): absolute / squared grey difference, summed over the
  window by the aggregation;
- ``bt``: Birchfield & Tomasi's sampling-insensitive difference (against the linearly
  interpolated right scanline, both ways), robust to the half-pixel sampling of edges;
- ``census`` (Zabih & Woodfill 1994): Hamming distance of 7x7 census signatures, robust to
  gain and bias changes between the cameras; ``rank`` compares rank transforms;
- ``zncc``: 1 - zero-mean normalised cross-correlation over a window;
- ``ad-census`` (Mei et al. 2011): ``rho(census, 30) + rho(ad * 255, 10)`` with ``rho(c, l) = 1 - exp(-c / l)``.

The names are the sweep family's one vocabulary (:mod:`mvrecon.kernels.costs`); census
signatures and their Hamming rows are the shared kernels of that module.

Pixels whose match falls outside the right image get the cost ``invalid`` (the largest
value of the cost), so they never win against a real match.

The difference-of-boxes pre-filter (:func:`dob_prefilter`) removes the local mean, a band-pass
filter used by real-time systems to cancel brightness differences before AD/SD matching.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..kernels.arrays import read_only
from ..kernels.costs import accepted_names, canonical_cost, census_cost_row, census_transform, popcount, zncc_cost
from ..kernels.windows import box_sum

__all__ = [
    "COSTS",
    "COST_MAX",
    "STEREO_COSTS",
    "census_cost_row",
    "census_transform",
    "cost_volume",
    "dob_prefilter",
    "quantization_steps",
    "quantized_cost_volume",
    "rank_transform",
    "resolve_cost",
    "to_gray",
]

#: the costs of two-view matching (canonical names)
STEREO_COSTS = ("sad", "ssd", "bt", "census", "rank", "zncc", "ad-census")
#: every name ``cost=`` accepts: the canonical ones and the old aliases (``ad``, ``sd``)
COSTS = accepted_names(STEREO_COSTS)


def resolve_cost(cost: str) -> str:
    """Canonical name of a two-view cost (``ad`` -> ``sad``, ``sd`` -> ``ssd``); refuses unknown names."""
    return canonical_cost(cost, STEREO_COSTS, "two-view matching")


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
    """SAD (0), SSD (1) or BT (2) per-pixel costs of grey images into out (H, W, D)."""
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
    for y in prange(cL.shape[0]):
        census_cost_row(cL[y], cR[y, ::-1].copy(), invalid, out[y])


@njit(cache=True, parallel=True)
def _volume_adcensus(cL, cR, L8, R8, D, lut_c, lut_a, invalid, out):
    """AD-census by lookup tables: census Hamming distance and quantised absolute difference."""
    H, W = cL.shape
    for y in prange(H):
        # right rows reversed, read forwards with unsigned indices (see census_cost_row)
        crr = cR[y, ::-1].copy()
        rr = R8[y, ::-1].copy()
        for x in range(W):
            c = cL[y, x]
            l8 = L8[y, x]
            base = np.uint64(W - 1 - x)
            n = min(D, x + 1)
            o = out[y, x]
            for d in range(n):
                i = base + np.uint64(d)
                o[d] = lut_c[popcount(c ^ crr[i])] + lut_a[abs(l8 - rr[i])]
            for d in range(n, D):
                o[d] = invalid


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
                out[y, x, d] = zncc_cost(sl[y, x], sr[y, x], sll[y, x], srr[y, x], slr[y, x], area)


@njit(cache=True, parallel=True)
def _luma(a, scale):
    """Rec. 601 luma of an (H, W, C >= 3) image, times ``scale``, as float32."""
    H, W = a.shape[0], a.shape[1]
    out = np.empty((H, W), np.float32)
    w0, w1, w2 = np.float32(0.2989 * scale), np.float32(0.5870 * scale), np.float32(0.1140 * scale)
    for y in prange(H):
        for x in range(W):
            out[y, x] = w0 * np.float32(a[y, x, 0]) + w1 * np.float32(a[y, x, 1]) + w2 * np.float32(a[y, x, 2])
    return out


def to_gray(img: np.ndarray) -> np.ndarray:
    """float32 grey image in [0, 1] from (H, W) or (H, W, 3), uint8/uint16/float input (float in [0, 255] rescaled).

    A float32 grey input in [0, 1] is returned as is (not copied).
    """
    a = np.asarray(img)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] < 3):
        raise InputError(f"images must be (H, W) or (H, W, 3), got shape {a.shape}")
    if a.dtype == np.uint8 or a.dtype == np.uint16:
        scale = 1.0 / np.iinfo(a.dtype).max
    else:
        a = np.asarray(a, np.float32)
        scale = 1.0 / 255 if a.size and a.max() > 1.5 else 1.0
    if a.ndim == 3:
        return _luma(read_only(a), scale)
    if a.dtype == np.float32 and scale == 1.0:
        return np.ascontiguousarray(a)
    return np.ascontiguousarray(a * np.float32(scale), np.float32)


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


#: largest value of each cost (the cost of a match outside the right image)
#: (rank: that of the default 5x5 window)
COST_MAX = {"sad": 1.0, "ssd": 1.0, "bt": 1.0, "census": 48.0, "rank": 25.0, "zncc": 2.0, "ad-census": 2.0}


def _adcensus_luts(unit: float, dtype) -> tuple[np.ndarray, np.ndarray]:
    """Lookup tables of ``rho(census, 30)`` (by Hamming distance) and ``rho(ad, 10)`` (by quarter grey level)."""
    lut_c = unit * (1 - np.exp(-np.arange(65) / 30.0))
    # grey levels in quarter steps of 1/255: the LUT keeps the weighted grey's fractions
    lut_a = unit * (1 - np.exp(-np.arange(1021) / 40.0))
    if np.dtype(dtype).kind == "u":
        lut_c, lut_a = np.round(lut_c), np.round(lut_a)
    return lut_c.astype(dtype), lut_a.astype(dtype)


def _fill(L: np.ndarray, R: np.ndarray, cost: str, window: int, out: np.ndarray, unit: float) -> None:
    """Cost volume of grey images into ``out`` (float32 in cost units, or uint8 in ``1 / unit`` steps)."""
    D = out.shape[2]
    if cost == "census":
        _volume_census(census_transform(L, 3, 3), census_transform(R, 3, 3), D, out.dtype.type(48), out)
    elif cost == "ad-census":
        lut_c, lut_a = _adcensus_luts(unit, out.dtype)
        L8 = np.round(L * 1020).astype(np.int32)
        R8 = np.round(R * 1020).astype(np.int32)
        cl, cr = census_transform(L, 3, 4), census_transform(R, 3, 4)
        _volume_adcensus(cl, cr, L8, R8, D, lut_c, lut_a, lut_c[62] + lut_a[1020], out)
    elif out.dtype != np.float32:
        f = np.empty(out.shape, np.float32)
        _fill(L, R, cost, window, f, 1.0)
        np.multiply(f, unit, out=f)
        np.rint(f, out=f)
        out[...] = np.clip(f, 0, 255)
    elif cost in ("sad", "ssd", "bt"):
        _volume_pixelwise(L, R, D, ("sad", "ssd", "bt").index(cost), np.float32(1.0), out)
    elif cost == "rank":
        r = window // 2
        rl, rr = rank_transform(L, r), rank_transform(R, r)
        _volume_pixelwise(rl, rr, D, 0, np.float32((2 * r + 1) ** 2), out)
    else:
        _volume_zncc(L, R, D, window // 2, out)


def cost_volume(
    left: np.ndarray, right: np.ndarray, max_disp: int, cost: str = "ad-census", *, window: int = 5
) -> np.ndarray:
    """Matching cost volume (H, W, max_disp) float32 of a rectified pair of grey images in [0, 1]."""
    cost = resolve_cost(cost)
    L, R = to_gray(left), to_gray(right)
    out = np.empty((*L.shape, max_disp), np.float32)
    _fill(L, R, cost, window, out, 1.0)
    return out


def quantization_steps(cost: str, window: int = 5) -> float:
    """Steps of :func:`quantized_cost_volume` per cost unit: the largest cost maps to 254, census to itself."""
    cost = resolve_cost(cost)
    if cost == "census":
        return 1.0
    cmax = float((window // 2 * 2 + 1) ** 2) if cost == "rank" else COST_MAX[cost]
    return 254.0 / cmax


def quantized_cost_volume(
    left: np.ndarray,
    right: np.ndarray,
    max_disp: int,
    cost: str = "ad-census",
    *,
    window: int = 5,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Cost volume (H, W, max_disp) as uint8, and the number of steps per cost unit.

    The compact form the matchers aggregate in 16-bit integers (a quarter of the float volume's
    memory, twice the SIMD lanes): the largest cost maps to 254 (census: its Hamming distance as is),
    so a step is under 0.4 % of the cost range. ``out``: a (H, W, max_disp) uint8 array to fill.
    """
    cost = resolve_cost(cost)
    L, R = to_gray(left), to_gray(right)
    if out is None:
        out = np.empty((*L.shape, max_disp), np.uint8)
    elif out.shape != (*L.shape, max_disp) or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise InputError(f"cost volume buffer must be a contiguous {(*L.shape, max_disp)} uint8 array")
    unit = quantization_steps(cost, window)
    _fill(L, R, cost, window, out, unit)
    return out, unit
