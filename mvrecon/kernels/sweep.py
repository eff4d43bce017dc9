"""The multi-view sweep: cost volumes over depth hypotheses, shared by the plane sweep and multi-baseline.

For every hypothesis ``d`` (a plane, or a disparity per baseline step) and every other view ``n``,
the view is sampled along the reference's pixels through the homography ``H[d, n]``
(:mod:`mvrecon.kernels.sampling`; for rectified views on a baseline the homography is a shift),
scored against the reference per pixel, aggregated over a window as the mean over the window's
valid pixels (:func:`view_cost`), and the views are combined by the best ``k`` of ``N``
(:func:`mvrecon.kernels.costs.best_k_mean`). ``variance`` instead scores all views at once: the
variance of the reference and the sampled views around their mean colour (the sweep's mean
composite / variance error image). Hypotheses run in parallel, each with its own work arrays;
the sampling is fused with the per-pixel cost, one row at a time, so nothing but the costs is
written per view.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from .costs import CENSUS, CENSUS_R, INVALID, SAD, VARIANCE, ZNCC, best_k_mean, census_serial, popcount, zncc_cost
from .sampling import bilinear_pixel, bilinear_taps, inside
from .windows import box_sum

__all__ = ["SweepInputs", "sweep_volume", "view_cost"]

#: the sweep's inputs: reference (H, W, C) float32, census of its grey (H, W) uint64 (``census``;
#: any array otherwise), the other views zero-padded to one size (N, Hn, Wn, C) float32, their sizes
#: (N, 2) int64 (W, H), the homographies (D, N, 3, 3) float64 taking reference pixels to view pixels,
#: and how far (pixels) beyond the outer pixel centres a sample stays valid
SweepInputs = namedtuple("SweepInputs", ["ref", "ref_census", "views", "view_wh", "homographies", "margin"])


@njit(cache=True)
def _scratch(H, W, C, cost):
    """Work arrays of one hypothesis: sampled row, validity, per-pixel cost, 7 window sums (the last is
    box_sum's scratch), warped grey and census (``census``), colour moments and counts (``variance``)."""
    g = (H, W) if cost == CENSUS else (1, 1)
    m = (H, W) if cost == VARIANCE else (1, 1)
    f = np.float32
    return (
        np.empty((W, C), np.float64),
        np.empty((H, W), f),
        np.empty((H, W), f),
        np.empty((7, H, W), f),
        np.empty(g, f),
        np.empty(g, np.uint64),
        np.zeros((m[0], m[1], C), f),
        np.zeros((m[0], m[1], C), f),
        np.zeros(m, f),
    )


@njit(cache=True, inline="always")
def _mean(row, x):
    """Mean of the channels of pixel ``x`` of a (W, C) row, summed in the row's own type (float32
    reference, float64 samples)."""
    C = row.shape[1]
    g = row[x, 0]
    for c in range(1, C):
        g += row[x, c]
    return g / C


@njit(cache=True, inline="always")
def _sample(img, wh, hom, margin, x, y, row):
    """Reference pixel (x, y) sampled in ``img`` through ``hom`` into ``row[x]``; False when invalid."""
    zz = hom[2, 0] * x + hom[2, 1] * y + hom[2, 2]
    xn = (hom[0, 0] * x + hom[0, 1] * y + hom[0, 2]) / zz
    yn = (hom[1, 0] * x + hom[1, 1] * y + hom[1, 2]) / zz
    return zz > 0 and bilinear_pixel(img, wh[0], wh[1], xn, yn, margin, row, x)


@njit(cache=True, inline="always")
def _difference_row(img, w, h, hom, margin, y, ref_row, sad, t, v, c_row):
    """Row ``y``: channel-mean absolute (``sad``) or squared differences between the reference row and
    its samples in ``img``, truncated at ``t``, into ``c_row``, validity into ``v`` (0 and 0 where
    invalid), computed from the bilinear taps without storing the samples. The homography's
    coefficients are held in scalars: LLVM cannot tell that the rows written here do not alias
    ``hom``, and would reload it at every pixel."""
    W, C = ref_row.shape
    h00, h01, h02 = hom[0, 0], hom[0, 1], hom[0, 2]
    h10, h11, h12 = hom[1, 0], hom[1, 1], hom[1, 2]
    h20, h21, h22 = hom[2, 0], hom[2, 1], hom[2, 2]
    nx, ny, nz = h01 * y + h02, h11 * y + h12, h21 * y + h22
    for x in range(W):
        zz = h20 * x + nz
        xn = (h00 * x + nx) / zz
        yn = (h10 * x + ny) / zz
        if not (zz > 0 and inside(w, h, xn, yn, margin)):
            v[x] = 0.0
            c_row[x] = 0.0
            continue
        x0, x1, y0, y1, fx, fy = bilinear_taps(w, h, xn, yn)
        e = 0.0
        for ch in range(C):
            top = img[y0, x0, ch] * (1 - fx) + img[y0, x1, ch] * fx
            bot = img[y1, x0, ch] * (1 - fx) + img[y1, x1, ch] * fx
            diff = ref_row[x, ch] - (top * (1 - fy) + bot * fy)
            e += abs(diff) if sad else diff * diff
        v[x] = 1.0
        c_row[x] = min(e / C, t)


@njit(cache=True, inline="always")
def _row_terms(ref, img, wh, hom, margin, y, p, scratch):
    """Row ``y`` sampled and scored: the per-pixel cost (``sad`` / ``ssd``, truncated), or what the
    window statistics need (ZNCC products, census grey, variance moments); 0 where the sample is
    invalid. One loop per cost with the sampling fused in, so that each stays tight."""
    row, valid, c, sums, grey, _, m1, m2, cnt = scratch
    W, C = row.shape
    v = valid[y]
    if p.cost == ZNCC:
        for x in range(W):
            ok = _sample(img, wh, hom, margin, x, y, row)
            v[x] = 1.0 if ok else 0.0
            gr = _mean(ref[y], x) if ok else 0.0
            gw = _mean(row, x) if ok else 0.0
            sums[0, y, x], sums[1, y, x] = gr, gw
            sums[2, y, x], sums[3, y, x], sums[4, y, x] = gr * gr, gw * gw, gr * gw
    elif p.cost == CENSUS:
        for x in range(W):
            ok = _sample(img, wh, hom, margin, x, y, row)
            v[x] = 1.0 if ok else 0.0
            grey[y, x] = _mean(row, x) if ok else 0.0
    elif p.cost == VARIANCE:
        for x in range(W):
            ok = _sample(img, wh, hom, margin, x, y, row)
            v[x] = 1.0 if ok else 0.0
            if ok:
                for ch in range(C):
                    m1[y, x, ch] += row[x, ch]
                    m2[y, x, ch] += row[x, ch] * row[x, ch]
                cnt[y, x] += 1.0
    else:
        sad = p.cost == SAD
        t = p.trunc if sad else p.trunc * p.trunc
        _difference_row(img, wh[0], wh[1], hom, margin, y, ref[y], sad, t, v, c[y])


@njit(cache=True)
def _window_means(c, valid, p, sums, out):
    """``out`` = window sum of ``c`` / valid pixels of the window, :data:`INVALID` below ``min_valid``."""
    H, W = c.shape
    sc, sv, tmp = sums[0], sums[5], sums[6]
    box_sum(c, p.radius, sc, tmp)
    box_sum(valid, p.radius, sv, tmp)
    for y in range(H):
        for x in range(W):
            nv = sv[y, x]
            out[y, x] = sc[y, x] / nv if nv >= p.min_valid else INVALID


@njit(cache=True)
def _zncc_means(valid, p, sums, out):
    H, W = valid.shape
    s1, s2, s11, s22, s12, sv, tmp = sums[0], sums[1], sums[2], sums[3], sums[4], sums[5], sums[6]
    for k in range(5):
        box_sum(sums[k], p.radius, sums[k], tmp)
    box_sum(valid, p.radius, sv, tmp)
    for y in range(H):
        for x in range(W):
            nv = sv[y, x]
            if nv < p.min_valid:
                out[y, x] = INVALID
            else:
                out[y, x] = zncc_cost(s1[y, x], s2[y, x], s11[y, x], s22[y, x], s12[y, x], nv)


@njit(cache=True)
def view_cost(ref, ref_census, img, wh, hom, margin, scratch, p, out):
    """Window cost (H, W) of one view, sampled through ``hom``, against the reference, into ``out``.

    Parameters
    ----------
    ref : (H, W, C) float32
    ref_census : (H, W) uint64, census of the reference grey (``census`` only)
    img : (Hn, Wn, C) float32, the view; ``wh``: its valid size (W, H)
    hom : (3, 3) float64, reference pixel -> view pixel
    scratch : the hypothesis's work arrays (``_scratch``)
    p : mvrecon.kernels.costs.CostParams
        ``sad`` / ``ssd``: channel-mean differences truncated at ``trunc`` (``ssd``: ``trunc^2``);
        ``zncc``: ``1 - ZNCC`` of grey windows; ``census``: Hamming distance of 7x7 signatures / 48.

    ``out`` gets the mean over the window's valid pixels, :data:`INVALID` where fewer than
    ``min_valid`` are valid. ``variance`` only accumulates the moments (``out`` untouched).
    """
    row, valid, c, sums, grey, wcensus, m1, m2, cnt = scratch
    H, W = valid.shape
    for y in range(H):
        _row_terms(ref, img, wh, hom, margin, y, p, scratch)
    if p.cost == VARIANCE:
        return
    if p.cost == ZNCC:
        _zncc_means(valid, p, sums, out)
        return
    if p.cost == CENSUS:
        census_serial(grey, CENSUS_R, CENSUS_R, wcensus)
        for y in range(H):
            for x in range(W):
                c[y, x] = popcount(ref_census[y, x] ^ wcensus[y, x]) / 48.0 if valid[y, x] else 0.0
    _window_means(c, valid, p, sums, out)


@njit(cache=True)
def _variance_cost(ref, scratch, radius, out):
    """Window mean of the variance of the reference and the sampled views around their mean colour."""
    c, sums, m1, m2, cnt = scratch[2], scratch[3], scratch[6], scratch[7], scratch[8]
    H, W, C = ref.shape
    for y in range(H):
        for x in range(W):
            if cnt[y, x] < 1:
                c[y, x] = 1.0
                continue
            n1 = cnt[y, x] + 1.0
            v = 0.0
            for ch in range(C):
                mu = (m1[y, x, ch] + ref[y, x, ch]) / n1
                v += (m2[y, x, ch] + ref[y, x, ch] ** 2) / n1 - mu * mu
            c[y, x] = max(v / C, 0.0)
    box_sum(c, radius, sums[0], sums[6])
    area = (2 * radius + 1) ** 2
    for y in range(H):
        for x in range(W):
            out[y, x] = sums[0, y, x] / area


@njit(cache=True, parallel=True)
def sweep_volume(inp, p, k_best, out):
    """Cost of every hypothesis at every reference pixel into ``out`` (D, H, W) float32.

    ``inp``: :data:`SweepInputs`; ``p``: :class:`mvrecon.kernels.costs.CostParams`; ``k_best``: views
    combined per pixel (best k of N; ``variance`` uses all).
    """
    ref, ref_census, views, wh, homs, margin = inp
    H, W, C = ref.shape
    D, N = homs.shape[0], homs.shape[1]
    for d in prange(D):
        scratch = _scratch(H, W, C, p.cost)
        # ``variance`` keeps moments, not per-view costs
        per = np.empty((N if p.cost != VARIANCE else 1, H, W), np.float32)
        for n in range(N):
            cost_n = per[n] if p.cost != VARIANCE else per[0]
            view_cost(ref, ref_census, views[n], wh[n], homs[d, n], margin, scratch, p, cost_n)
        if p.cost == VARIANCE:
            _variance_cost(ref, scratch, p.radius, out[d])
        else:
            best_k_mean(per, k_best, np.empty(max(k_best, 1), np.float32), out[d])
