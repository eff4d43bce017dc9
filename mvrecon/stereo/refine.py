"""Disparity refinement: winner-take-all of both images with sub-pixel parabola, left-right check,
uniqueness, speckle removal, hole filling that favours the background, median filter.

The winner-take-all, the parabola and the runner-up behind the uniqueness test are the shared
kernels of :mod:`mvrecon.kernels.wta`; this module adds what only two views have (the right
image's disparities from the left winners' claims).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..kernels.wta import parabola, runner_up_inplace, subpixel_at, winner

__all__ = [
    "fill_background",
    "lr_check",
    "median3",
    "remove_speckles",
    "right_claims",
    "WtaParams",
    "subpixel_disparity",
    "wta_params",
    "wta_row",
    "wta_sum",
]


#: the two-view winner-take-all's options, packed for the kernels: uniqueness ratio (float32),
#: smallest curvature at the minimum (float32, cost units) and whether to refine by the parabola
WtaParams = namedtuple("WtaParams", ["uniqueness", "min_curv", "subpixel"])


def wta_params(uniqueness: float, subpixel: bool = True, min_curv: float = 0.0) -> WtaParams:
    """:class:`WtaParams` in the kernels' types (one compiled specialisation whatever the caller passes)."""
    return WtaParams(np.float32(uniqueness), np.float32(min_curv), bool(subpixel))


@njit(cache=True)
def wta_row(row, p, dl, dr):
    """Winner-take-all over one row of aggregated uint16 costs ``row`` (W, D), both ways; ``p``: :class:`WtaParams`.

    ``dl[x]``: the left pixel's best disparity, ``inf`` when its confidence is below ``1 - uniqueness``
    (its cost exceeds ``uniqueness`` times the runner-up, the best at a disparity more than one
    away; see :mod:`mvrecon.kernels.wta`; ``uniqueness`` >= 1 disables the test), or when the cost
    curve is too flat at its minimum: ``c(d - 1) + c(d + 1) - 2 c(d) < min_curv`` (the
    peak-sharpness check; at the ends of the range the one neighbour counts twice; 0 disables).
    ``dr[x]``: the right pixel's disparity from the same costs: every left pixel's winner ``d``
    claims the right pixel ``x - d`` and the cheapest claim wins (OpenCV's check; ``inf`` where no
    left pixel lands, i.e. pixels occluded in the left view). With ``subpixel`` a parabola
    through the costs at ``d - 1, d, d + 1`` refines both. Ties go to the smaller disparity.

    The shared kernels (:func:`~mvrecon.kernels.wta.winner`, :func:`~mvrecon.kernels.wta.runner_up_inplace`)
    run as 16-bit reductions over d, which vectorise at full width; ``row`` must be writable (the
    runner-up masks three costs and restores them).
    """
    uniqueness, min_curv, subpixel = p
    W, D = row.shape
    top = np.uint16(65535)
    rcost = np.full(W, top, np.uint16)  # cheapest claim on each right pixel, and its disparity
    rdisp = np.full(W, np.uint16(D), np.uint16)
    for x in range(W):
        c = row[x]
        b, cb = winner(c)
        t = x - b
        if t >= 0 and (cb < rcost[t] or (cb == rcost[t] and b < rdisp[t])):
            rcost[t] = cb
            rdisp[t] = b
        if uniqueness < 1.0 and cb > uniqueness * runner_up_inplace(c, b, top):
            dl[x] = np.inf
            continue
        if min_curv > 0 and D > 1:
            lo = float(c[b - 1] if b > 0 else c[b + 1])
            hi = float(c[b + 1] if b < D - 1 else c[b - 1])
            if lo + hi - 2.0 * float(cb) < min_curv:
                dl[x] = np.inf
                continue
        dl[x] = b + subpixel_at(c, b) if subpixel else b
    for x in range(W):
        b = np.int64(rdisp[x])
        if b == D:
            dr[x] = np.inf
            continue
        v = float(b)
        if subpixel and 0 < b < D - 1 and x + b + 1 < W:
            v += parabola(float(row[x + b - 1, b - 1]), float(rcost[x]), float(row[x + b + 1, b + 1]))
        dr[x] = v


@njit(cache=True, parallel=True)
def _wta_sum(S, p):
    n, H, W, D = S.shape
    dl = np.empty((H, W), np.float32)
    dr = np.empty((H, W), np.float32)
    for y in prange(H):
        row = np.zeros((W, D), np.uint16)
        for k in range(n):
            for x in range(W):
                for d in range(D):
                    row[x, d] = np.uint16(row[x, d] + S[k, y, x, d])
        wta_row(row, p, dl[y], dr[y])
    return dl, dr


def wta_sum(
    S: np.ndarray, uniqueness: float, subpixel: bool = True, min_curv: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right disparities (H, W) float32 from the sum over the first axis of ``S`` (n, H, W, D).

    ``S`` holds uint16 costs whose sum over the parts stays below 2^16 (e.g. the two SGM passes,
    see :func:`mvrecon.stereo.sgm.sgm_aggregate`); the parts are added per row, so the summed
    volume is never stored. See :func:`wta_row`.
    """
    if S.dtype != np.uint16 or S.ndim != 4:
        raise InputError(f"winner-take-all needs (n, H, W, D) uint16 costs (got {S.dtype} {S.shape})")
    return _wta_sum(np.ascontiguousarray(S), wta_params(uniqueness, subpixel, min_curv))


@njit(cache=True, parallel=True)
def subpixel_disparity(C, d_int):
    """Integer disparities ``d_int`` (H, W) refined by the parabola through the costs ``C`` (H, W, D) around them.

    For optimisers that choose the disparity themselves (scanline DP): the offset is the shared
    :func:`mvrecon.kernels.wta.subpixel_at`, 0 at the ends of the range. Returns float32 (H, W).
    """
    H, W = d_int.shape
    out = np.empty((H, W), np.float32)
    for y in prange(H):
        for x in range(W):
            b = d_int[y, x]
            out[y, x] = b + subpixel_at(C[y, x], b)
    return out


@njit(cache=True, parallel=True)
def right_claims(labels, score, offset):
    """The right image's disparities (H, W) float32 from left labels (H, W) int: per right pixel, the claim
    of the left pixel ``x`` with ``x - labels = x_r`` whose ``score`` (belief, cost) is lowest, plus that
    pixel's sub-pixel ``offset``; ``inf`` where no left pixel lands (occluded in the left view).

    The right view of the global optimisers, which label only the left image: a left pixel that
    loses its right pixel to a better claim fails the left-right check (uniqueness of matches).
    """
    H, W = labels.shape
    dr = np.full((H, W), np.inf, np.float32)
    for y in prange(H):
        best = np.full(W, np.inf, np.float32)
        for x in range(W):
            t = x - labels[y, x]
            if 0 <= t < W and score[y, x] < best[t]:
                best[t] = score[y, x]
                dr[y, t] = labels[y, x] + offset[y, x]
    return dr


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


@njit(cache=True, inline="always")
def _sort2(a, b):
    return min(a, b), max(a, b)


@njit(cache=True, parallel=True)
def _median3(a):
    H, W = a.shape
    out = np.empty((H, W), np.float32)
    for y in prange(H):
        y0, y2 = max(y - 1, 0), min(y + 1, H - 1)
        for x in range(W):
            x0, x2 = max(x - 1, 0), min(x + 1, W - 1)
            p0, p1, p2 = a[y0, x0], a[y0, x], a[y0, x2]
            p3, p4, p5 = a[y, x0], a[y, x], a[y, x2]
            p6, p7, p8 = a[y2, x0], a[y2, x], a[y2, x2]
            # Paeth's 19-exchange median-of-nine network
            p1, p2 = _sort2(p1, p2)
            p4, p5 = _sort2(p4, p5)
            p7, p8 = _sort2(p7, p8)
            p0, p1 = _sort2(p0, p1)
            p3, p4 = _sort2(p3, p4)
            p6, p7 = _sort2(p6, p7)
            p1, p2 = _sort2(p1, p2)
            p4, p5 = _sort2(p4, p5)
            p7, p8 = _sort2(p7, p8)
            p3 = max(p0, p3)
            p5, p8 = _sort2(p5, p8)
            p4, p7 = _sort2(p4, p7)
            p6 = max(p3, p6)
            p4 = max(p1, p4)
            p2 = min(p2, p5)
            p4 = min(p4, p7)
            p4, p2 = _sort2(p4, p2)
            p4 = max(p6, p4)
            out[y, x] = min(p4, p2)
    return out


def median3(disp: np.ndarray) -> np.ndarray:
    """3x3 median (borders replicated) of a dense disparity map, float32."""
    return _median3(np.ascontiguousarray(disp, np.float32))
