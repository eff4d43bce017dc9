"""Packing a dataset's views into plain arrays for the numba kernels."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..dataset import View
from ..memory import array_bytes, check_memory


def projection_stack(views: Sequence[View]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projection matrices (V, 3, 4), focal lengths (V,) (geometric mean of fx, fy), sizes (V, 2) as (W, H)."""
    P = np.stack([v.camera.P for v in views]).astype(np.float64)
    f = np.array([np.sqrt(v.camera.K[0, 0] * v.camera.K[1, 1]) for v in views])
    wh = np.array([(v.camera.width, v.camera.height) for v in views], dtype=np.int64)
    return P, f, wh


def image_stack(views: Sequence[View], what: str = "image") -> np.ndarray:
    """Images (V, Hmax, Wmax, 3) float32 or masks (V, Hmax, Wmax) bool, zero-padded to the largest size."""
    H = max(v.camera.height for v in views)
    W = max(v.camera.width for v in views)
    if what == "image":
        check_memory(array_bytes((len(views), H, W, 3), np.float32), f"{len(views)} images of {W}x{H}")
        out = np.zeros((len(views), H, W, 3), np.float32)
    else:
        out = np.zeros((len(views), H, W), bool)
    for i, v in enumerate(views):
        a = v.image if what == "image" else v.mask
        out[i, : a.shape[0], : a.shape[1]] = a
    return out
