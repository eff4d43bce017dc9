"""Matching costs of the sweep family, with one vocabulary.

Names (every method accepts the ones that make sense for it, see each method's ``COSTS``):

- ``sad`` / ``ssd``: sum of absolute / squared differences over a window (per pixel: the mean
  over the colour channels); the old two-view names ``ad`` / ``sd`` are aliases;
- ``zncc``: ``1 - `` zero-mean normalised cross-correlation of grey windows;
- ``census`` (Zabih & Woodfill 1994): Hamming distance of 7x7 census signatures;
- ``bt``, ``rank``, ``ad-census``: two-view only (:mod:`mvrecon.stereo.cost`);
- ``variance``: plane sweep only (variance of all views around their mean colour).

Here: the vocabulary, census signatures (:func:`census_transform`) and their Hamming rows
(:func:`census_cost_row`, two-view matching), ZNCC from window sums (:func:`zncc_cost`), and the
best ``k`` of ``N`` views per pixel (:func:`best_k_mean`, Kang, Szeliski & Chai 2001). The
multi-view sweep that combines them is :mod:`mvrecon.kernels.sweep`.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from ..errors import InputError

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
    "census_serial",
    "census_transform",
    "popcount",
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


#: options of :func:`mvrecon.kernels.sweep.view_cost`: kernel cost code, window radius, truncation of per-pixel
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
def census_serial(img, ry, rx, out):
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
def _best_two_mean(per, kk, out):
    """:func:`best_k_mean` for ``kk`` 1 or 2 (the sweeps' usual 2 of 4) with the two smallest costs in
    scalars: the same sums, without the scratch array's loads and stores per view."""
    N, H, W = per.shape
    for y in range(H):
        for x in range(W):
            b0 = INVALID
            b1 = INVALID
            for n in range(N):
                v = per[n, y, x]
                if v < b1:
                    if v < b0:
                        b1 = b0
                        b0 = v
                    else:
                        b1 = v
            if kk == 2 and b1 < INVALID:
                out[y, x] = (np.float64(b0) + b1) / 2
            else:
                out[y, x] = b0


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
    if kk <= 2:
        _best_two_mean(per, kk, out)
        return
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
