"""Estimating a dataset's working volume when no bounding box is given.

In order of preference: from reliable silhouettes (a coarse visual hull inside the
region the cameras look at), from depth maps (back-projected points), from sparse
points (robust percentiles), and, failing all, from the cameras alone.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from .dataset import Dataset


def look_at_point(centers: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Least-squares point closest to all viewing rays ``centers + s * axes`` (N, 3)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, a in zip(centers, axes, strict=True):
        P = np.eye(3) - np.outer(a, a)
        A += P
        b += P @ c
    if np.linalg.cond(A) > 1e8:  # parallel axes (forward-facing rigs)
        return centers.mean(axis=0) + axes.mean(axis=0) * np.linalg.norm(np.ptp(centers, axis=0) + 1.0)
    return np.linalg.solve(A, b)


def bbox_from_cameras(ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """A box around the point the cameras look at, half the median camera distance wide."""
    centers = ds.centers
    axes = np.array([v.camera.axis for v in ds.views])
    p = look_at_point(centers, axes)
    r = 0.5 * float(np.median(np.linalg.norm(centers - p, axis=1)))
    return p - r, p + r


def bbox_from_points(points: np.ndarray, lo: float = 2.0, hi: float = 98.0, margin: float = 0.1):
    """Robust box of a point cloud: percentiles ``lo``..``hi`` per axis, grown by ``margin`` of its size."""
    points = np.asarray(points, dtype=np.float64)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < 10:
        return None
    a = np.percentile(points, lo, axis=0)
    b = np.percentile(points, hi, axis=0)
    pad = margin * (b - a).max()
    return a - pad, b + pad


def _outside_distances(views) -> list[np.ndarray]:
    """Per view, each pixel's distance to its silhouette (0 inside): what :func:`_hull_box` dilates by."""
    return [distance_transform_edt(~v.mask) for v in views]


def _hull_box(ds: Dataset, lo: np.ndarray, hi: np.ndarray, dist: list[np.ndarray], n: int = 48):
    """Bounding box of a coarse visual hull in ``[lo, hi]``; ``(box, touches_border)``.

    ``dist``: :func:`_outside_distances` of the silhouette views (computed once for all the hulls).
    """
    views = ds.silhouette_views()
    size = (hi - lo).max() / n
    shape = np.maximum(np.ceil((hi - lo) / size).astype(int), 1)
    axes = [lo[k] + (np.arange(shape[k]) + 0.5) * size for k in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    keep = np.ones(len(X), bool)
    seen = np.zeros(len(X), np.int32)
    half_diag = 0.5 * np.sqrt(3) * size
    for v, dv in zip(views, dist, strict=True):
        cam, m = v.camera, v.mask
        uv, z = cam.project(X[keep])
        inside = cam.in_image(uv) & (z > 0)
        # Voxels are kept when any part could be in the silhouette: test the
        # mask dilated by the voxel's projected radius, at a conservative depth.
        rad = int(np.ceil(cam.K[0, 0] * half_diag / max(np.median(z[z > 0]) if np.any(z > 0) else 1, 1e-9)))
        grown = dv <= rad + 1 if rad > 0 else m
        ok = np.ones(len(uv), bool)
        ui = np.clip(np.round(uv[inside, 0]).astype(int), 0, cam.width - 1)
        vi = np.clip(np.round(uv[inside, 1]).astype(int), 0, cam.height - 1)
        ok[inside] = grown[vi, ui]
        idx = np.flatnonzero(keep)
        seen[idx[inside]] += 1
        keep[idx[~ok]] = False
    # Outside an image is no evidence of empty space, but a box must hold what most views see.
    keep &= seen >= max(2, len(views) // 2)
    if not keep.any():
        return None, False
    occ = keep.reshape(tuple(shape))
    ijk = np.argwhere(occ)
    a, b = ijk.min(0), ijk.max(0)
    touches = bool(np.any(a == 0) or np.any(b == shape - 1))
    box_lo = lo + a * size
    box_hi = lo + (b + 1) * size
    return (box_lo - size, box_hi + size), touches


def _zoom_hull_box(ds: Dataset, box, dist, rounds: int = 3):
    """Tighten a hull box by coarse hulls inside it, until one no longer shrinks it by a fifth.

    The first box comes from a hull of 48 voxels across the cameras' box, which for a narrow lens
    far from a small object spans the object by a handful of voxels (dinoSparseRing: the box was 5 to
    10 times the object's extent, and a 128^3 hull in it scored silhouette IoU 0.90 against 0.98 in
    the published box). Each hull of a box holds the object, so the finer one's box does too.
    """
    for _ in range(rounds):
        lo, hi = box
        tighter, touches = _hull_box(ds, lo, hi, dist)
        if tighter is None or touches:
            break
        shrink = np.prod(tighter[1] - tighter[0]) / np.prod(hi - lo)
        box = tighter
        if shrink > 0.8:
            break
    return box


def estimate_bbox(ds: Dataset):
    """Estimate the working volume of ``ds``; returns ``(box or None, source description)``."""
    if len(ds.silhouette_views()) >= 2:
        lo, hi = bbox_from_cameras(ds)
        dist = _outside_distances(ds.silhouette_views())  # once: every hull below dilates by them
        for _ in range(3):
            box, touches = _hull_box(ds, lo, hi, dist)
            if box is None:
                break
            if not touches:
                return _zoom_hull_box(ds, box, dist), "estimated from masks"
            c, r = 0.5 * (lo + hi), (hi - lo)
            lo, hi = c - r, c + r
        if box is not None:
            return box, "estimated from masks"
    depth_views = [v for v in ds.views if v.has_depth]
    if depth_views:
        step = max(1, len(depth_views) // 20)
        pts = []
        for v in depth_views[::step]:
            d = v.depth
            vv, uu = np.nonzero(d > 0)
            sel = slice(None, None, max(1, len(vv) // 5000))
            pts.append(v.camera.unproject(np.column_stack([uu[sel], vv[sel]]), d[vv[sel], uu[sel]]))
        box = bbox_from_points(np.concatenate(pts), 1, 99, 0.05)
        if box is not None:
            return box, "estimated from depth maps"
    if ds.points is not None:
        box = bbox_from_points(ds.points)
        if box is not None:
            return box, "estimated from sparse points"
    return bbox_from_cameras(ds), "estimated from cameras (no masks, depth or points)"


def ensure_bbox(ds: Dataset) -> tuple[np.ndarray, np.ndarray] | None:
    """The dataset's working volume, estimated (:func:`estimate_bbox`) and recorded when it has none.

    The explicit box step: :func:`mvrecon.load` runs it after loading, and methods run it
    on datasets built in memory. ``ds.bbox_source`` says where the box came from.
    """
    if not ds.bbox_known:
        box, source = estimate_bbox(ds)
        ds.set_bbox(box, source)
    return ds.bbox
