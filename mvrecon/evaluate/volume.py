"""Volume and silhouette comparisons: grid IoU, silhouette IoU of a reconstruction in each view."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh

from ..dataset import View
from .raycast import MeshCaster


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean arrays of the same shape."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def silhouette_iou(mesh: trimesh.Trimesh, views: Sequence[View]) -> list[float]:
    """IoU of the mesh's silhouette (rays through pixel centres) against each view's mask."""
    caster = MeshCaster(mesh)
    return [iou(caster.silhouette(v.camera), v.mask) for v in views]
