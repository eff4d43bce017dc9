"""Matching costs of the sweep family, with one vocabulary.

Names (every method accepts the ones that make sense for it, see each method's ``COSTS``):

- ``sad`` / ``ssd``: sum of absolute / squared differences over a window (per pixel: the mean
  over the colour channels); the old two-view names ``ad`` / ``sd`` are aliases;
- ``zncc``: ``1 - `` zero-mean normalised cross-correlation of grey windows;
- ``census`` (Zabih & Woodfill 1994): Hamming distance of 7x7 census signatures;
- ``bt``, ``rank``, ``ad-census``: two-view only (:mod:`mvrecon.stereo.cost`);
- ``variance``: plane sweep only (variance of all views around their mean colour).

The kernels here serve the multi-view sweeps (plane sweep, multi-baseline): a warped neighbour
(:mod:`mvrecon.kernels.sampling`) against the reference, aggregated over a window as the mean over
its valid pixels (:func:`view_cost`), and the best ``k`` of ``N`` views per pixel (:func:`best_k_mean`,
Kang, Szeliski & Chai 2001). Census signatures (:func:`census_transform`) and Hamming rows
(:func:`census_cost_row`) also serve two-view matching.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..errors import InputError
from .windows import box_sum

__all__ = [
    "COST_ALIASES",
    "COST_CODES",
    "COST_NAMES",
    "INVALID",
    "CostParams",
    "accepted_names",
    "best_k_mean",
    "canonical_cost",
    "cost_params",
    "reference_census",
    "census_cost_row",
    "census_transform",
    "cost_scratch",
    "popcount",
    "view_cost",
    "zncc_cost",
]

#: every cost name of the sweep family (canonical spelling)
COST_NAMES = ("sad", "ssd", "zncc", "census", "bt", "rank", "ad-census", "variance")
#: older spellings, accepted everywhere and mapped to the canonical name
COST_ALIASES = {"ad": "sad", "sd": "ssd"}
#: kernel codes of the multi-view costs
COST_CODES = {"sad": 0, "ssd": 1, "zncc": 2, "census": 3, "variance": 4}
SAD, SSD, ZNCC, CENSUS, VARIANCE = 0, 1, 2, 3, 4
#: cost of a hypothesis with no valid measurement (larger than any real cost; ``np.inf`` also counts)
INVALID = np.float32(1e30)
#: census window radii of the multi-view census cost: 7x7, 48 bits
CENSUS_R = 3


def accepted_names(canonical: tuple[str, ...]) -> tuple[str, ...]:
    """The names a method's ``cost=`` accepts: its canonical names, then their aliases."""
    return canonical + tuple(a for a, t in COST_ALIASES.items() if t in canonical)


def canonical_cost(name: str, allowed: tuple[str, ...], what: str) -> str:
    """The canonical name of cost ``name`` (aliases resolved), refused unless ``what`` supports it.

    ``allowed``: the canonical names the method supports; the error lists them and their aliases.
    """
    c = COST_ALIASES.get(name, name) if isinstance(name, str) else name
    if c not in allowed:
        names = list(allowed) + [a for a, t in COST_ALIASES.items() if t in allowed]
        raise InputError(f"unknown cost {name!r} for {what}; choose one of {', '.join(names)}")
    return c


#: options of :func:`view_cost`: kernel cost code, window radius, truncation of per-pixel
#: differences (``inf``: none), and the fewest valid pixels a window needs
CostParams = namedtuple("CostParams", ["cost", "radius", "trunc", "min_valid"])


def cost_params(cost: str, window: int, trunc: float, min_valid: float) -> CostParams:
    """:class:`CostParams` of a canonical multi-view cost name and a window side (odd, pixels)."""
    return CostParams(COST_CODES[cost], window // 2, float(trunc), float(min_valid))


def reference_census(image: np.ndarray, cost: str) -> np.ndarray:
    """Census signatures (H, W) uint64 of the grey (channel mean) of ``image`` (H, W, C) for ``census``;
    a dummy (1, 1) array for the other costs (the kernels take it unused)."""
    if cost != "census":
        return np.zeros((1, 1), np.uint64)
    grey = np.ascontiguousarray(image.mean(axis=2, dtype=np.float64), np.float32)
    return census_transform(grey, CENSUS_R, CENSUS_R)


@njit(cache=True, inline="always")
def popcount(x):
    """Set bits of a uint64 (SWAR: a few shifts and masks, no table)."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(cache=True)
def _census_pad(img, ry, rx):
    H, W = img.shape
    pad = np.empty((H + 2 * ry, W + 2 * rx), img.dtype)
    for y in range(H + 2 * ry):
        ys = min(max(y - ry, 0), H - 1)
        for x in range(W + 2 * rx):
            pad[y, x] = img[ys, min(max(x - rx, 0), W - 1)]
    return pad


@njit(cache=True, inline="always")
def _census_row(pad, c, y, ry, rx, acc):
    """Census signatures of row ``y`` (centre values ``c``) into ``acc`` (W,) from the padded image."""
    W = acc.shape[0]
    acc[:] = 0
    for dy in range(-ry, ry + 1):
        row = pad[y + ry + dy]
        for dx in range(-rx, rx + 1):
            if dy == 0 and dx == 0:
                continue
            # a view, indexed by the loop counter: no negative-index check, contiguous loads
            seg = row[rx + dx : rx + dx + W]
            for x in range(W):
                acc[x] = (acc[x] << np.uint64(1)) | np.uint64(seg[x] < c[x])


@njit(cache=True, parallel=True)
def census_transform(img, ry, rx):
    """Census signature (H, W) uint64 over a (2ry+1) x (2rx+1) window (at most 64 neighbours).

    Bits in row-major window order, first neighbour most significant; the image is extended by
    its border pixels. One window offset at a time over a whole row, so the loop over x vectorises.
    """
    H, W = img.shape
    pad = _census_pad(img, ry, rx)
    out = np.empty((H, W), np.uint64)
    for y in prange(H):
        _census_row(pad, img[y], y, ry, rx, out[y])
    return out


@njit(cache=True)
def _census_serial(img, ry, rx, out):
    """:func:`census_transform` into ``out``, one thread (for callers already inside a parallel loop)."""
    pad = _census_pad(img, ry, rx)
    for y in range(img.shape[0]):
        _census_row(pad, img[y], y, ry, rx, out[y])


@njit(cache=True)
def census_cost_row(cl, cr_rev, invalid, out):
    """Hamming distances ``out[x, d]`` (W, D) between the census signatures of a left and a right row.

    ``cr_rev`` is the right row reversed, so that the loop over d reads it forwards; its unsigned
    index spares numba's negative-index check, which would turn the loads into gathers.
    """
    W, D = out.shape
    for x in range(W):
        c = cl[x]
        base = np.uint64(W - 1 - x)  # right pixel x - d sits at cr_rev[W - 1 - x + d]
        n = min(D, x + 1)  # disparities whose match lies inside the right image
        o = out[x]
        for d in range(n):
            o[d] = popcount(c ^ cr_rev[base + np.uint64(d)])
        for d in range(n, D):
            o[d] = invalid


@njit(cache=True, inline="always")
def zncc_cost(s1, s2, s11, s22, s12, n):
    """``1 - ZNCC`` from window sums of ``a``, ``b``, ``a^2``, ``b^2``, ``a b`` over ``n`` pixels.

    Variances are floored at 1e-6 (grey in [0, 1]), so flat windows give a finite cost near 1.
    """
    m1 = s1 / n
    m2 = s2 / n
    v1 = max(s11 / n - m1 * m1, 1e-6)
    v2 = max(s22 / n - m2 * m2, 1e-6)
    return 1.0 - (s12 / n - m1 * m2) / np.sqrt(v1 * v2)


@njit(cache=True)
def cost_scratch(H, W, C):
    """Work arrays of :func:`view_cost` for (H, W) images with C channels (one set per thread)."""
    f = np.float32
    return (
        np.empty((H, W, C), np.float64),  # warped image
        np.empty((H, W), f),  # validity
        np.empty((H, W), f),  # per-pixel cost
        np.empty((7, H, W), f),  # window sums, the last one box_sum's scratch
        np.empty((H, W), f),  # warped grey (census)
        np.empty((H, W), np.uint64),  # warped census
    )


@njit(cache=True, inline="always")
def _grey(img, y, x):
    """Mean of the channels, summed in the image's own type (float32 reference, float64 warped samples)."""
    C = img.shape[2]
    g = img[y, x, 0]
    for ch in range(1, C):
        g += img[y, x, ch]
    return g / C


@njit(cache=True)
def _zncc_view(ref, warped, valid, p, sums, out):
    H, W = valid.shape
    s1, s2, s11, s22, s12, sv, tmp = sums[0], sums[1], sums[2], sums[3], sums[4], sums[5], sums[6]
    for y in range(H):
        for x in range(W):
            if valid[y, x] == 0:
                s1[y, x] = s2[y, x] = s11[y, x] = s22[y, x] = s12[y, x] = 0.0
                continue
            gr = _grey(ref, y, x)
            gw = _grey(warped, y, x)
            s1[y, x] = gr
            s2[y, x] = gw
            s11[y, x] = gr * gr
            s22[y, x] = gw * gw
            s12[y, x] = gr * gw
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
def view_cost(ref, ref_census, scratch, p, out):
    """Window cost (H, W) of one warped view against the reference, into ``out``.

    Parameters
    ----------
    ref : (H, W, C) float32
        Reference image.
    ref_census : (H, W) uint64
        Census signatures of the reference grey (``census`` only; any array otherwise).
    scratch : tuple from :func:`cost_scratch`
        Its first two arrays hold the warped view (H, W, C) float64 and its validity (H, W).
    p : CostParams
        ``sad`` / ``ssd`` per-pixel differences (channel mean) are truncated at ``trunc`` (``ssd``:
        ``trunc^2``); ``census`` is the Hamming distance over 48, in [0, 1].

    Returns (in ``out``) the mean over the window's valid pixels, or :data:`INVALID` where fewer than
    ``min_valid`` are valid.
    """
    warped, valid, c, sums, grey, wcensus = scratch
    if p.cost == ZNCC:
        _zncc_view(ref, warped, valid, p, sums, out)
        return
    H, W, C = ref.shape
    if p.cost == CENSUS:
        for y in range(H):
            for x in range(W):
                grey[y, x] = _grey(warped, y, x)
        _census_serial(grey, CENSUS_R, CENSUS_R, wcensus)
    trunc2 = p.trunc * p.trunc
    for y in range(H):
        for x in range(W):
            if valid[y, x] == 0:
                c[y, x] = 0.0
                continue
            if p.cost == CENSUS:
                c[y, x] = popcount(ref_census[y, x] ^ wcensus[y, x]) / 48.0
                continue
            e = 0.0
            for ch in range(C):
                diff = ref[y, x, ch] - warped[y, x, ch]
                e += abs(diff) if p.cost == SAD else diff * diff
            c[y, x] = min(e / C, p.trunc if p.cost == SAD else trunc2)
    sc, sv, tmp = sums[0], sums[5], sums[6]
    box_sum(c, p.radius, sc, tmp)
    box_sum(valid, p.radius, sv, tmp)
    for y in range(H):
        for x in range(W):
            nv = sv[y, x]
            out[y, x] = sc[y, x] / nv if nv >= p.min_valid else INVALID


@njit(cache=True)
def best_k_mean(per, k, best, out):
    """Per pixel, the mean of the ``k`` smallest valid costs of ``per`` (N, H, W) into ``out`` (H, W).

    Kang, Szeliski & Chai's occlusion-robust combination: a view where the point is occluded has a
    high cost and drops out. Costs >= :data:`INVALID` do not count; with fewer than ``k`` valid
    views the valid ones are averaged, with none the result is :data:`INVALID`. ``best``: (k,) scratch.
    ``k >= N`` gives the plain mean.
    """
    N, H, W = per.shape
    kk = min(k, N)
    for y in range(H):
        for x in range(W):
            for t in range(kk):
                best[t] = INVALID
            for n in range(N):
                v = per[n, y, x]
                if v < best[kk - 1]:
                    t = kk - 1
                    while t > 0 and best[t - 1] > v:
                        best[t] = best[t - 1]
                        t -= 1
                    best[t] = v
            s = 0.0
            m = 0
            for t in range(kk):
                if best[t] < INVALID:
                    s += best[t]
                    m += 1
            out[y, x] = s / m if m > 0 else INVALID
