"""Scores of a reconstructed mesh against what a dataset knows: its ground-truth mesh, its masks."""

from __future__ import annotations

import numpy as np
import trimesh

from ..dataset import Dataset
from ..scenes import ground_truth_mesh
from .surface import surface_metrics
from .volume import silhouette_iou


def mesh_metrics(ds: Dataset, mesh: trimesh.Trimesh) -> dict:
    """Surface metrics against the ground-truth mesh (synthetic scenes) and the mean silhouette IoU.

    Returns
    -------
    dict
        ``accuracy``, ``completeness``, ``chamfer``, ``fscore``, ... (see
        :func:`~mvrecon.evaluate.surface.surface_metrics`) when the dataset has a ground-truth
        mesh; ``silhouette_iou`` (mean over the views with reliable masks) when it has masks.
    """
    out = {}
    gt = ground_truth_mesh(ds)
    if gt is not None:
        out.update(surface_metrics(mesh, gt, ds.views, region=ds.bbox))
    sil = ds.silhouette_views()
    if sil:
        out["silhouette_iou"] = float(np.mean(silhouette_iou(mesh, sil)))
    return out
