"""Depth-map scores against ground-truth depth (synthetic scenes, sensor depth)."""

from __future__ import annotations

import numpy as np


def depth_metrics(est: np.ndarray, gt: np.ndarray, rel_tol: float = 0.01) -> dict[str, float]:
    """Median absolute error, share within ``rel_tol`` of the true depth, and coverage.

    Parameters
    ----------
    est, gt : (H, W) float
        Estimated and true depth (camera z, scene units); 0 or non-finite = none.

    Returns
    -------
    dict
        ``median_abs_error`` (scene units, over pixels where both are known), ``within_1pct``
        (share of those within ``rel_tol`` relative error) and ``coverage`` (share of the known
        ground truth that has an estimate).
    """
    est = np.nan_to_num(np.asarray(est, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    gt = np.asarray(gt, np.float64)
    ok = np.isfinite(gt) & (gt > 0)
    both = ok & (est > 0)
    e = np.abs(est - gt)[both]
    return {
        "median_abs_error": float(np.median(e)) if e.size else float("nan"),
        "within_1pct": float((e / gt[both] < rel_tol).mean()) if e.size else 0.0,
        "coverage": float((est[ok] > 0).mean()) if ok.any() else 0.0,
    }
