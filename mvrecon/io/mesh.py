"""Mesh export: PLY (binary, vertex colours), OBJ, GLB (glTF, Y-up), STL; atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError
from .atomic import atomic_path

MESH_FORMATS = (".ply", ".obj", ".glb", ".stl")

#: Z-up (the synthetic scenes, most turntables) to glTF's Y-up: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=float)


def rotation_to_y(up) -> np.ndarray:
    """4x4 rotation taking the direction ``up`` to +Y (Rodrigues)."""
    u = np.asarray(up, float)
    u = u / np.linalg.norm(u)
    y = np.array([0.0, 1.0, 0.0])
    v = np.cross(u, y)
    c = float(u @ y)
    T = np.eye(4)
    if np.linalg.norm(v) < 1e-12:
        T[:3, :3] = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        return T
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    T[:3, :3] = np.eye(3) + vx + vx @ vx / (1 + c)
    return T


def decimate(mesh: trimesh.Trimesh, target_faces: int) -> trimesh.Trimesh:
    """Quadric-error decimation (Open3D) to about ``target_faces`` faces, keeping vertex colours."""
    import open3d as o3d

    if target_faces < 4:
        raise InputError(f"decimation target must be at least 4 faces (got {target_faces})")
    if len(mesh.faces) <= target_faces:
        return mesh
    m = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(mesh.vertices, float)),
        o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)),
    )
    vc = getattr(mesh.visual, "vertex_colors", None)
    has_color = mesh.visual.kind == "vertex" and vc is not None and len(vc) == len(mesh.vertices)
    if has_color:
        m.vertex_colors = o3d.utility.Vector3dVector(np.asarray(vc)[:, :3] / 255.0)
    s = m.simplify_quadric_decimation(int(target_faces))
    out = trimesh.Trimesh(np.asarray(s.vertices), np.asarray(s.triangles), process=False)
    if has_color and s.has_vertex_colors():
        rgb = np.clip(np.asarray(s.vertex_colors) * 255, 0, 255).astype(np.uint8)
        out.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return out


def save_mesh(
    mesh: trimesh.Trimesh,
    path: str | Path,
    *,
    overwrite: bool = True,
    up="z",
    recenter: bool = False,
) -> Path:
    """Write a mesh; the extension chooses the format. Written to a temporary file, then renamed.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    path : path
        ``.ply`` (binary, vertex colours), ``.obj``, ``.glb`` or ``.stl``.
    up : {"z", "y", "keep"} or (3,) vector
        The dataset's up direction; GLB exports are rotated so that it becomes glTF's +Y,
        unless ``"keep"`` (or ``"y"``, already Y-up). Other formats keep the dataset's axes.
    recenter : bool
        Move the bounding-box centre to the origin (GLB viewers frame the origin).
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_FORMATS:
        raise InputError(f"{path}: unknown mesh format {ext!r}; use one of {', '.join(MESH_FORMATS)}")
    if isinstance(up, str) and up not in ("z", "y", "keep"):
        raise InputError(f"up must be 'z', 'y', 'keep' or a vector (got {up!r})")
    if len(mesh.faces) == 0:
        raise InputError(f"{path}: the mesh is empty; nothing to write")
    out = mesh.copy()
    if recenter:
        out.apply_translation(-out.bounds.mean(axis=0))
    if ext == ".glb" and not (isinstance(up, str) and up in ("y", "keep")):
        out.apply_transform(Z_UP_TO_Y_UP if isinstance(up, str) else rotation_to_y(up))
    with atomic_path(path, overwrite) as tmp:
        if ext == ".ply":
            data = trimesh.exchange.ply.export_ply(out, encoding="binary", vertex_normal=False)
        elif ext == ".glb":
            data = trimesh.Scene(out).export(file_type="glb")
        else:
            data = out.export(file_type=ext[1:])
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a mesh file (any format trimesh reads) as one Trimesh."""
    from ..errors import DatasetError

    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: mesh file not found")
    try:
        m = trimesh.load(p, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types on bad files
        raise DatasetError(f"{p}: not a readable mesh ({e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise DatasetError(f"{p}: no triangles in the file")
    return m
