"""Surface accuracy and completeness (Seitz, Curless, Diebel, Scharstein & Szeliski, CVPR 2006).

Accuracy: the distance ``d`` such that 90 % of the reconstruction lies within ``d`` of
the ground truth. Completeness: the share of the ground truth within a threshold
(default 1.25 % of the object's size) of the reconstruction, counted over ground-truth
points seen by at least two views. Also the symmetric Chamfer distance and the
F-score at the completeness threshold.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import open3d as o3d
import trimesh

from ..dataset import View


def _distance_to(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32))
    )
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float64)


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points uniformly on the mesh surface (seeded)."""
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts)


def seen_by(points: np.ndarray, views: Sequence[View], min_views: int = 2, tol: float | None = None) -> np.ndarray:
    """Whether each point is seen (in the image, not occluded per the view's depth) by ``min_views`` views.

    Views without depth maps count a point as seen when it projects inside the image.
    """
    pts = np.asarray(points, float)
    count = np.zeros(len(pts), np.int32)
    if tol is None:
        lo, hi = pts.min(0), pts.max(0)
        tol = 0.005 * float(np.max(hi - lo))
    for v in views:
        uv, z = v.camera.project(pts)
        ok = v.camera.in_image(uv) & (z > 0)
        if v.has_depth:
            d = v.depth
            ui = np.clip(np.round(uv[ok, 0]).astype(int), 0, v.camera.width - 1)
            vi = np.clip(np.round(uv[ok, 1]).astype(int), 0, v.camera.height - 1)
            dd = d[vi, ui]
            vis = (dd > 0) & (np.abs(dd - z[ok]) < tol)
            idx = np.flatnonzero(ok)
            ok = np.zeros(len(pts), bool)
            ok[idx[vis]] = True
        count += ok
    return count >= min_views


def surface_metrics(
    recon: trimesh.Trimesh,
    truth: trimesh.Trimesh,
    views: Sequence[View] | None = None,
    *,
    threshold: float | None = None,
    n_points: int = 200_000,
    seed: int = 0,
    region=None,
) -> dict[str, float]:
    """Accuracy, completeness, Chamfer distance and F-score of a reconstruction.

    Parameters
    ----------
    recon, truth : trimesh.Trimesh
    views : sequence of View, optional
        When given, completeness counts only ground-truth points seen by two or more views.
    threshold : float, optional
        Completeness / F-score distance (default 1.25 % of the ground truth's largest extent).
    n_points : int
        Surface samples on each mesh.
    region : (min_xyz, max_xyz), optional
        Only points inside this box count (e.g. the working volume).

    Returns
    -------
    dict with ``accuracy`` (90 % distance), ``completeness`` (share in [0, 1]), ``chamfer``,
    ``fscore``, ``threshold``; an empty reconstruction, or none of it or of the (seen) truth inside
    ``region``, gives ``inf`` accuracy and Chamfer distance and 0 completeness and F-score.
    """
    if threshold is None:
        threshold = 0.0125 * float(np.max(truth.bounds[1] - truth.bounds[0]))
    if len(recon.faces) == 0:
        return {
            "accuracy": float("inf"),
            "completeness": 0.0,
            "chamfer": float("inf"),
            "fscore": 0.0,
            "threshold": threshold,
        }
    r = sample_surface(recon, n_points, seed)
    t = sample_surface(truth, n_points, seed + 1)
    if region is not None:
        lo, hi = (np.asarray(b) for b in region)
        r = r[np.all((r >= lo) & (r <= hi), axis=1)]
        t = t[np.all((t >= lo) & (t <= hi), axis=1)]
    if views is not None:
        t = t[seen_by(t, views)]
    if len(r) == 0 or len(t) == 0:  # nothing of one mesh in the region, or no truth seen by two views
        return {"accuracy": float("inf"), "completeness": 0.0, "chamfer": float("inf"), "fscore": 0.0,
                "threshold": float(threshold)}  # fmt: skip
    d_r = _distance_to(truth, r)
    d_t = _distance_to(recon, t)
    precision = float((d_r < threshold).mean())
    recall = float((d_t < threshold).mean())
    return {
        "accuracy": float(np.percentile(d_r, 90)),
        "completeness": recall,
        "chamfer": float(0.5 * (d_r.mean() + d_t.mean())),
        "fscore": 2 * precision * recall / (precision + recall) if precision + recall else 0.0,
        "threshold": float(threshold),
    }
