"""Image sampling for the sweeps: bilinear samples of a view at a point of the reference's rays.

Pixel centres are at integer coordinates (the project's convention), so an image of width ``w``
covers ``[-0.5, w - 0.5]``; samples farther out than ``margin`` beyond the outer pixel centres are
invalid (the plane sweep allows half a pixel, multi-baseline stereo none). Within the margin the
nearest row / column is repeated. Both sweeps warp by homographies (a multi-baseline shift is the
homography ``x' = x - shift``), so :func:`homography_sample` serves both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["bilinear", "bilinear_pixel", "bilinear_taps", "homography_sample", "inside"]


@njit(cache=True, inline="always")
def bilinear_taps(w, h, x, y):
    """The four pixels and weights of a bilinear sample at (x, y): ``x0, x1, y0, y1, fx, fy``
    (rows / columns clamped to the image, so the outer half pixel repeats the border)."""
    x0 = int(np.floor(x))
    y0 = int(np.floor(y))
    fx = x - x0
    fy = y - y0
    x1 = min(max(x0 + 1, 0), w - 1)
    y1 = min(max(y0 + 1, 0), h - 1)
    return min(max(x0, 0), w - 1), x1, min(max(y0, 0), h - 1), y1, fx, fy


@njit(cache=True, inline="always")
def inside(w, h, x, y, margin):
    """Whether (x, y) lies within ``margin`` pixels of the outer pixel centres of a (h, w) image."""
    return not (x < -margin or y < -margin or x > w - 1 + margin or y > h - 1 + margin)


@njit(cache=True, inline="always")
def bilinear(img, w, h, x, y, c, margin=0.5):
    """Bilinear sample of channel ``c`` of ``img`` (H, W, C) at (x, y); NaN outside the image and margin.

    ``w``, ``h``: the image's valid size (``img`` may be zero-padded beyond it).
    """
    if not inside(w, h, x, y, margin):
        return np.nan
    x0, x1, y0, y1, fx, fy = bilinear_taps(w, h, x, y)
    top = img[y0, x0, c] * (1 - fx) + img[y0, x1, c] * fx
    bot = img[y1, x0, c] * (1 - fx) + img[y1, x1, c] * fx
    return top * (1 - fy) + bot * fy


@njit(cache=True, inline="always")
def bilinear_pixel(img, w, h, x, y, margin, out, i):
    """Every channel of ``img`` at (x, y) into ``out[i]`` (C channels, float64): :func:`bilinear` with the
    weights computed once. False (and ``out`` untouched) outside the image and margin."""
    if not inside(w, h, x, y, margin):
        return False
    x0, x1, y0, y1, fx, fy = bilinear_taps(w, h, x, y)
    for c in range(img.shape[2]):
        top = img[y0, x0, c] * (1 - fx) + img[y0, x1, c] * fx
        bot = img[y1, x0, c] * (1 - fx) + img[y1, x1, c] * fx
        out[i, c] = top * (1 - fy) + bot * fy
    return True


@njit(cache=True, inline="always")
def homography_sample(img, w, h, hom, margin, x, y, out, i):
    """``img`` at ``hom @ (x, y, 1)`` into ``out[i]`` (C channels, float64): False behind the camera or outside.

    ``hom`` (3, 3) takes reference pixels to ``img`` pixels (a plane's homography, or a shift).
    """
    zz = hom[2, 0] * x + hom[2, 1] * y + hom[2, 2]
    if not zz > 0:
        return False
    xn = (hom[0, 0] * x + hom[0, 1] * y + hom[0, 2]) / zz
    yn = (hom[1, 0] * x + hom[1, 1] * y + hom[1, 2]) / zz
    return bilinear_pixel(img, w, h, xn, yn, margin, out, i)
