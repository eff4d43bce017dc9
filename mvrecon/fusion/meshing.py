"""Meshes from fused geometry: component selection (fast, on the vertex graph) and screened Poisson
surface reconstruction of oriented points (Open3D).

Component rule (:func:`keep_components`): a connected component survives when it holds at least
``min_share`` of all faces and at least ``share_of_largest`` of the largest component's faces;
the largest component always survives.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import InputError

__all__ = ["face_components", "keep_components", "poisson_mesh"]


def face_components(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Component label of every face (faces sharing a vertex are connected), int (F,)."""
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(g, directed=False)
    return labels[faces[:, 0]]


def keep_components(mesh: trimesh.Trimesh, min_share: float = 0.0, share_of_largest: float = 0.0) -> trimesh.Trimesh:
    """The mesh without its small components (the rule in the module docstring)."""
    if len(mesh.faces) == 0 or (min_share <= 0 and share_of_largest <= 0):
        return mesh
    labels = face_components(mesh.faces, len(mesh.vertices))
    counts = np.bincount(labels)
    need = max(min_share * len(mesh.faces), share_of_largest * counts.max())
    ok = counts >= need
    ok[np.argmax(counts)] = True
    keep = ok[labels]
    if keep.all():
        return mesh
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    return mesh


def largest_share(mesh: trimesh.Trimesh) -> float:
    """Share of the faces in the largest connected component (1 for one piece, 0 for no faces)."""
    if len(mesh.faces) == 0:
        return 0.0
    counts = np.bincount(face_components(mesh.faces, len(mesh.vertices)))
    return float(counts.max() / len(mesh.faces))


def poisson_mesh(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    depth: int = 9,
    density_quantile: float = 0.05,
    colors: np.ndarray | None = None,
    bbox=None,
    spacing: float | None = None,
    threads: int = 1,
) -> trimesh.Trimesh:
    """Screened Poisson surface of oriented points (Kazhdan & Hoppe 2013, Open3D's implementation).

    Parameters
    ----------
    points, normals : (N, 3) float
        Positions (scene units) and outward normals (any length; normalised here).
    depth : int
        Octree depth (9: about 512 cells across the points' extent).
    density_quantile : float
        Low-density trimming: vertices whose Poisson density (the number of points supporting them)
        is below this quantile are removed, with their faces (0.05; 0 keeps the closed surface).
    colors : (N, 3) float in [0, 1], optional
        Point colours, interpolated onto the vertices.
    bbox : (min_xyz, max_xyz), optional
        Vertices outside are removed (Poisson closes the surface beyond the data).
    spacing : float, optional
        Points are first averaged on a voxel grid of this size (scene units), which bounds the solver's work.
    threads : int
        Solver threads (-1: all). One by default: Open3D's threaded solver gives a slightly
        different mesh from run to run, one thread the same mesh (the bar: same input, same
        output; tests/test_patchmatch.py compares two fusions of the same points).

    Returns
    -------
    trimesh.Trimesh
    """
    import open3d as o3d

    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape or len(points) < 10:
        raise InputError(f"poisson_mesh needs (N, 3) points and normals, N >= 10 (got {points.shape}, {normals.shape})")
    if not 0 <= density_quantile < 1:
        raise InputError(f"density_quantile must be in [0, 1) (got {density_quantile!r})")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    pcd.normals = o3d.utility.Vector3dVector(n)
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.clip(np.asarray(colors, np.float64), 0, 1))
    if spacing is not None and spacing > 0:
        pcd = pcd.voxel_down_sample(float(spacing))
    m, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=int(depth), n_threads=threads)
    dens = np.asarray(dens)
    drop = dens < np.quantile(dens, density_quantile) if density_quantile > 0 else np.zeros(len(dens), bool)
    if bbox is not None:
        lo, hi = (np.asarray(b, float) for b in bbox)
        v = np.asarray(m.vertices)
        drop |= ~np.all((v >= lo) & (v <= hi), axis=1)
    m.remove_vertices_by_mask(drop)
    mesh = trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=False)
    if colors is not None and m.has_vertex_colors():
        rgb = (np.clip(np.asarray(m.vertex_colors), 0, 1) * 255).astype(np.uint8)
        mesh.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return mesh
