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


def save_mesh(
    mesh: trimesh.Trimesh,
    path: str | Path,
    *,
    overwrite: bool = True,
    up: str = "z",
    recenter: bool = False,
) -> Path:
    """Write a mesh; the extension chooses the format. Written to a temporary file, then renamed.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    path : path
        ``.ply`` (binary, vertex colours), ``.obj``, ``.glb`` or ``.stl``.
    up : {"z", "y", "keep"}
        The dataset's up axis; GLB exports are rotated to glTF's Y-up unless ``"keep"``
        (or ``"y"``, already Y-up). Other formats keep the dataset's axes.
    recenter : bool
        Move the bounding-box centre to the origin (GLB viewers frame the origin).
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_FORMATS:
        raise InputError(f"{path}: unknown mesh format {ext!r}; use one of {', '.join(MESH_FORMATS)}")
    if up not in ("z", "y", "keep"):
        raise InputError(f"up must be 'z', 'y' or 'keep' (got {up!r})")
    if len(mesh.faces) == 0:
        raise InputError(f"{path}: the mesh is empty; nothing to write")
    out = mesh.copy()
    if recenter:
        out.apply_translation(-out.bounds.mean(axis=0))
    if ext == ".glb" and up == "z":
        out.apply_transform(Z_UP_TO_Y_UP)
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
