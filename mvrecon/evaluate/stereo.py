"""Stereo evaluation (Scharstein & Szeliski 2002): bad-pixel rates and RMS against ground truth.

Ground-truth readers for the Middlebury formats: 2001/2003 PGM/PNG disparities with a
scale factor and 0 = unknown, 2014 PFM (``inf`` = unknown), and scikit-image's Motorcycle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from ..errors import InputError
from ..io.images import read_pfm, read_raw


def read_ground_truth(path: str | Path, scale: float | None = None) -> np.ndarray:
    """Ground-truth disparity (H, W) float32, ``nan`` where unknown.

    PGM/PNG (2001 nine-view sets: scale 8, Tsukuba's truedisp 16, 2003: 4 at quarter size; 0 = unknown)
    need ``scale``; PFM (2014) is read as it is (``inf`` = unknown).
    """
    p = Path(path)
    if p.suffix.lower() == ".pfm":
        d = read_pfm(p)
        return np.where(np.isfinite(d), d, np.nan).astype(np.float32)
    if scale is None:
        raise InputError(
            f"{p}: give the disparity scale of this ground truth (8 for the 2001 nine-view sets, "
            "16 for Tsukuba's truedisp, 4 for 2003 at quarter size)"
        )
    raw = read_raw(p).astype(np.float32)
    if raw.ndim == 3:
        raw = raw[..., 0]
    return np.where(raw > 0, raw / scale, np.nan).astype(np.float32)


@njit(cache=True)
def nonoccluded_mask(gt):
    """Left pixels visible in the right view, by a z-buffer on ``x - d`` of the left ground truth.

    A left pixel is occluded when another left pixel with a larger disparity lands on
    the same right pixel (more than half a pixel nearer).
    """
    H, W = gt.shape
    out = np.zeros((H, W), np.bool_)
    for y in range(H):
        zb = np.full(W, -1.0)
        for x in range(W):
            d = gt[y, x]
            if d > 0:
                xr = int(np.floor(x - d + 0.5))
                if 0 <= xr < W and d > zb[xr]:
                    zb[xr] = d
        for x in range(W):
            d = gt[y, x]
            if d > 0:
                xr = int(np.floor(x - d + 0.5))
                out[y, x] = 0 <= xr < W and d >= zb[xr] - 0.5
    return out


def stereo_metrics(
    disp: np.ndarray, gt: np.ndarray, nonocc: np.ndarray | None = None, thresholds=(0.5, 1.0, 2.0)
) -> dict[str, float]:
    """Bad-pixel percentages (|d - gt| > t) over non-occluded and all pixels with ground truth, and RMS.

    Invalid (non-finite) disparities count as bad. ``nonocc`` defaults to :func:`nonoccluded_mask`.
    """
    d = np.asarray(disp, np.float32)
    g = np.asarray(gt, np.float32)
    if d.shape != g.shape:
        raise InputError(f"disparity map is {d.shape[1]}x{d.shape[0]}, ground truth {g.shape[1]}x{g.shape[0]}")
    known = np.isfinite(g) & (g > 0)
    if nonocc is None:
        nonocc = nonoccluded_mask(np.where(known, g, 0).astype(np.float32))
    nonocc = nonocc & known
    err = np.where(np.isfinite(d), np.abs(d - np.where(known, g, 0)), np.inf)
    out = {}
    for t in thresholds:
        out[f"bad{t:g}_nonocc"] = float(100 * (err[nonocc] > t).mean()) if nonocc.any() else float("nan")
        out[f"bad{t:g}_all"] = float(100 * (err[known] > t).mean()) if known.any() else float("nan")
    fin = known & np.isfinite(d)
    out["rms_all"] = float(np.sqrt(np.mean((d[fin] - g[fin]) ** 2))) if fin.any() else float("nan")
    out["invalid_pct"] = float(100 * (~np.isfinite(d[known])).mean()) if known.any() else 0.0
    return out
