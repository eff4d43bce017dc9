"""Iso-surfaces of sampled fields (scikit-image marching cubes) and mesh clean-up (trimesh).

Core: voxel grids and the TSDF volume both mesh their fields through these two functions.
"""

from __future__ import annotations

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from .errors import MvreconError


def mesh_from_field(field: np.ndarray, level: float, origin, spacing: float, outside: float) -> trimesh.Trimesh:
    """Iso-surface of a scalar field that is negative inside, as an outward-facing mesh.

    Parameters
    ----------
    field : (nx, ny, nz) float32
        Sampled at ``origin + ijk * spacing`` (voxel centres).
    level : float
        Iso-value.
    outside : float
        Value padded around the field so that the surface closes at the grid border.
    """
    if field.size == 0 or not (np.nanmin(field) < level < np.nanmax(np.append(field, outside))):
        raise MvreconError(
            "the volume holds no surface (everything empty or everything full); "
            "check the bounding box, masks and thresholds"
        )
    # Samples exactly at the iso-value make degenerate, non-manifold triangles: nudge them outward.
    field = np.where(field == level, np.float32(level + 1e-4 * spacing), field)
    padded = np.pad(field, 1, constant_values=outside)
    # Marching cubes in index units; scikit-image returns shared vertices already, so
    # no merging (which, at fine spacings, would fuse distinct nearby vertices).
    # "descent": for a field negative inside, the triangles then face outwards (towards larger values).
    verts, faces, _, _ = marching_cubes(padded, level, gradient_direction="descent", allow_degenerate=False)
    verts = (verts - 1.0) * spacing + np.asarray(origin, float)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    return clean_mesh(mesh)


def clean_mesh(mesh: trimesh.Trimesh, min_component_faces: int = 0) -> trimesh.Trimesh:
    """Drop faces with repeated vertices, unreferenced vertices (and components smaller than
    ``min_component_faces``); orient so that the enclosed volume is positive."""
    f = mesh.faces
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    if not ok.all():
        mesh.update_faces(ok)
    mesh.remove_unreferenced_vertices()
    if min_component_faces > 0 and len(mesh.faces):
        parts = mesh.split(only_watertight=False)
        keep = [p for p in parts if len(p.faces) >= min_component_faces]
        if keep and len(keep) < len(parts):
            mesh = trimesh.util.concatenate(keep)
    if len(mesh.faces) and mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    return mesh
