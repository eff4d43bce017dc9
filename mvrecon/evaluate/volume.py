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


def volume_errors(occupied: np.ndarray, inside: np.ndarray, cell_volume: float) -> dict[str, float]:
    """Volumes of a reconstruction against the ground truth sampled at the same points.

    Parameters
    ----------
    occupied, inside : bool arrays
        Reconstruction occupancy and ground-truth inside test at the same sample points.
    cell_volume : float
        Volume each sample stands for.

    Returns
    -------
    dict with ``object`` (ground-truth volume), ``excess`` (reconstructed outside the object),
    ``missing`` (object not reconstructed), and ``iou``.
    """
    occupied, inside = np.asarray(occupied, bool), np.asarray(inside, bool)
    return {
        "object": float(inside.sum() * cell_volume),
        "excess": float((occupied & ~inside).sum() * cell_volume),
        "missing": float((~occupied & inside).sum() * cell_volume),
        "iou": iou(occupied, inside),
    }
