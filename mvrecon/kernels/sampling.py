"""Image sampling for the sweeps: bilinear samples and whole-image warps into the reference view.

Pixel centres are at integer coordinates (the project's convention), so an image of width ``w``
covers ``[-0.5, w - 0.5]``; samples outside are invalid. The plane sweep warps by homographies
(:func:`warp_homography`), multi-baseline stereo by horizontal shifts (:func:`warp_shift`); both
write the warped image and a validity mask that the cost kernels (:mod:`mvrecon.kernels.costs`) read.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["bilinear", "warp_homography", "warp_shift"]


@njit(cache=True, inline="always")
def bilinear(img, w, h, x, y, c):
    """Bilinear sample of channel ``c`` of ``img`` (H, W, C) at (x, y); NaN outside the pixel extents.

    ``w``, ``h``: the image's valid size (``img`` may be zero-padded beyond it). Within half a pixel
    of the border the nearest row / column is repeated.
    """
    if x < -0.5 or y < -0.5 or x > w - 0.5 or y > h - 0.5:
        return np.nan
    x0 = int(np.floor(x))
    y0 = int(np.floor(y))
    fx = x - x0
    fy = y - y0
    x1 = min(max(x0 + 1, 0), w - 1)
    y1 = min(max(y0 + 1, 0), h - 1)
    x0 = min(max(x0, 0), w - 1)
    y0 = min(max(y0, 0), h - 1)
    top = img[y0, x0, c] * (1 - fx) + img[y0, x1, c] * fx
    bot = img[y1, x0, c] * (1 - fx) + img[y1, x1, c] * fx
    return top * (1 - fy) + bot * fy


@njit(cache=True)
def warp_homography(img, w, h, hom, out, valid):
    """Warp ``img`` (Hn, Wn, C) into ``out`` (H, W, C): ``out[y, x] = img(hom @ (x, y, 1))``, bilinear.

    ``hom`` (3, 3) takes reference pixels to ``img`` pixels (a plane's homography). ``valid``
    (H, W) float32 gets 1 where the point lies in front of the camera and inside the image, else 0
    (and ``out`` 0 there). ``out`` float64 keeps the samples exact for the costs.
    """
    H, W, C = out.shape
    for y in range(H):
        for x in range(W):
            zz = hom[2, 0] * x + hom[2, 1] * y + hom[2, 2]
            ok = zz > 0
            if ok:
                xn = (hom[0, 0] * x + hom[0, 1] * y + hom[0, 2]) / zz
                yn = (hom[1, 0] * x + hom[1, 1] * y + hom[1, 2]) / zz
                s0 = bilinear(img, w, h, xn, yn, 0)
                ok = not np.isnan(s0)
            if not ok:
                valid[y, x] = 0.0
                out[y, x] = 0.0
                continue
            valid[y, x] = 1.0
            out[y, x, 0] = s0
            for c in range(1, C):
                out[y, x, c] = bilinear(img, w, h, xn, yn, c)


@njit(cache=True)
def warp_shift(img, shift, out, valid):
    """Warp ``img`` (H, W, C) by a horizontal shift: ``out[y, x] = img(x - shift, y)``, linear along the row.

    Rectified views along a baseline see a point ``shift`` pixels apart. Samples must lie within
    the pixel centres ``[0, W - 1]``; ``valid`` (H, W) float32 is 0 elsewhere (and ``out`` 0).
    """
    H, W, C = img.shape
    for y in range(H):
        for x in range(W):
            xs = x - shift
            if xs < 0 or xs > W - 1:
                valid[y, x] = 0.0
                out[y, x] = 0.0
                continue
            x0 = int(np.floor(xs))
            f = xs - x0
            x1 = min(x0 + 1, W - 1)
            valid[y, x] = 1.0
            for ch in range(C):
                out[y, x, ch] = img[y, x0, ch] * (1 - f) + img[y, x1, ch] * f
