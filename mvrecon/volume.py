"""VoxelGrid: an axis-aligned grid of voxels with occupancy, colours and signed distance.

Voxel ``(i, j, k)`` has its centre at ``min + (ijk + 0.5) * size``; ``resolution``
is the number of voxels along the longest side of the box.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from .errors import InputError
from .memory import array_bytes, check_memory


def grid_shape(bbox, resolution: int) -> tuple[tuple[int, int, int], float]:
    """Grid shape and voxel size for ``resolution`` voxels along the longest side of ``bbox``."""
    if not isinstance(resolution, int | np.integer) or resolution < 1:
        raise InputError(f"resolution must be a positive integer (got {resolution!r})")
    lo, hi = (np.asarray(b, float) for b in bbox)
    size = float((hi - lo).max()) / int(resolution)
    shape = tuple(int(max(1, np.ceil((hi[k] - lo[k]) / size - 1e-9))) for k in range(3))
    return shape, size


def grid_bytes(shape, colors: bool = True, sdf: bool = True) -> int:
    """Bytes a VoxelGrid of ``shape`` takes (occupancy, optional colours and signed distance)."""
    n = array_bytes(shape, np.bool_)
    if colors:
        n += array_bytes((*shape, 3), np.uint8)
    if sdf:
        n += array_bytes(shape, np.float32)
    return n


@dataclass
class VoxelGrid:
    """Voxel occupancy on an axis-aligned grid.

    Attributes
    ----------
    origin : (3,) ndarray
        Minimum corner of the box (``bbox[0]``).
    size : float
        Voxel edge length (scene units).
    occupancy : (nx, ny, nz) bool
    colors : (nx, ny, nz, 3) uint8 or None
    sdf : (nx, ny, nz) float32 or None
        Signed distance (scene units), negative inside; ``to_mesh`` uses it for a sub-voxel surface.
    info : dict
        What made the grid (method, parameters, timings, counts).
    """

    origin: np.ndarray
    size: float
    occupancy: np.ndarray
    colors: np.ndarray | None = None
    sdf: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @classmethod
    def empty(
        cls, bbox, resolution: int, *, colors: bool = False, sdf: bool = False, fill: bool = True, zero: bool = True
    ) -> VoxelGrid:
        """A grid filled with ``fill`` over ``bbox``, refused when it would not fit in memory.

        ``zero=False`` leaves the signed distance uninitialised (for callers that write every voxel).
        """
        shape, size = grid_shape(bbox, resolution)
        check_memory(
            grid_bytes(shape, colors, sdf), f"voxel grid {shape[0]}x{shape[1]}x{shape[2]}", "use a lower --resolution"
        )
        occ = np.full(shape, fill, dtype=bool)
        col = np.zeros((*shape, 3), np.uint8) if colors else None
        d = (np.zeros(shape, np.float32) if zero else np.empty(shape, np.float32)) if sdf else None
        return cls(np.asarray(bbox[0], float), size, occ, col, d)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.occupancy.shape

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        return self.origin, self.origin + np.asarray(self.shape) * self.size

    def centers(self, ijk: np.ndarray | None = None) -> np.ndarray:
        """World coordinates of voxel centres (all voxels, or the (N, 3) indices given)."""
        if ijk is None:
            ijk = np.indices(self.shape).reshape(3, -1).T
        return self.origin + (np.asarray(ijk) + 0.5) * self.size

    def world_to_index(self, points: np.ndarray) -> np.ndarray:
        """Integer voxel indices (N, 3) of world points (may lie outside the grid)."""
        return np.floor((np.asarray(points) - self.origin) / self.size).astype(np.int64)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether world points fall in occupied voxels."""
        ijk = self.world_to_index(points)
        ok = np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=1)
        out = np.zeros(len(ijk), bool)
        out[ok] = self.occupancy[ijk[ok, 0], ijk[ok, 1], ijk[ok, 2]]
        return out

    @property
    def volume(self) -> float:
        """Occupied volume (scene units cubed)."""
        return float(self.occupancy.sum()) * self.size**3

    def surface_mask(self) -> np.ndarray:
        """Occupied voxels with at least one empty (or out-of-grid) 6-neighbour."""
        occ = self.occupancy
        p = np.pad(occ, 1, constant_values=False)
        inner = p[2:, 1:-1, 1:-1] & p[:-2, 1:-1, 1:-1] & p[1:-1, 2:, 1:-1] & p[1:-1, :-2, 1:-1]
        inner &= p[1:-1, 1:-1, 2:] & p[1:-1, 1:-1, :-2]
        return occ & ~inner

    def to_mesh(self, *, use_sdf: bool = True, smooth: bool = True) -> trimesh.Trimesh:
        """Surface mesh by marching cubes (scikit-image), closed where the grid is, outward normals.

        Parameters
        ----------
        use_sdf : bool
            Use :attr:`sdf` when present (sub-voxel surface); else the occupancy.
        smooth : bool
            For occupancy, blur the 0/1 field slightly before meshing (removes the
            staircase without moving the surface by more than a fraction of a voxel).
        """
        from .isosurface import mesh_from_field

        if use_sdf and self.sdf is not None:
            field = np.where(np.isfinite(self.sdf), self.sdf, self.size * 4).astype(np.float32)
            field = np.maximum(field, np.where(self.occupancy, -np.inf, self.size * 0.01))
            level, outside = 0.0, max(float(field.max()), self.size)
        else:
            field = 0.5 - self.occupancy.astype(np.float32)
            if smooth:
                from scipy.ndimage import gaussian_filter

                field = gaussian_filter(field, 0.6, mode="nearest")
            level, outside = 0.0, 0.5
        # Beyond the grid is empty: the surface closes at the border.
        mesh = mesh_from_field(field, level, self.origin + 0.5 * self.size, self.size, outside=outside)
        if self.colors is not None and len(mesh.vertices):
            mesh.visual.vertex_colors = self._vertex_colors(mesh.vertices)
        return mesh

    def _vertex_colors(self, verts: np.ndarray) -> np.ndarray:
        """Colour of the nearest coloured occupied voxel for each vertex."""
        from scipy.spatial import cKDTree

        colored = self.occupancy & (self.colors.astype(np.int32).sum(axis=-1) > 0)
        ijk = np.argwhere(colored)
        if len(ijk) == 0:
            return np.full((len(verts), 4), 200, np.uint8)
        tree = cKDTree(self.centers(ijk))
        _, nn = tree.query(verts, k=1)
        rgb = self.colors[ijk[nn, 0], ijk[nn, 1], ijk[nn, 2]]
        return np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])

    def surface_points(self) -> tuple[np.ndarray, np.ndarray | None]:
        """Centres (N, 3) and colours (N, 3) uint8 of the surface voxels."""
        ijk = np.argwhere(self.surface_mask())
        cols = None if self.colors is None else self.colors[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
        return self.centers(ijk), cols

    def save(self, path: str | Path, overwrite: bool = True) -> Path:
        """Write the grid: ``.npz`` (arrays) or ``.ply`` (coloured point cloud of surface voxels)."""
        from .io.atomic import atomic_path

        path = Path(path)
        suffix = path.suffix.lower()
        with atomic_path(path, overwrite) as tmp:
            if suffix == ".npz":
                arrays = {"origin": self.origin, "size": np.float64(self.size), "occupancy": self.occupancy}
                if self.colors is not None:
                    arrays["colors"] = self.colors
                if self.sdf is not None:
                    arrays["sdf"] = self.sdf
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, **arrays)
            elif suffix == ".ply":
                pts, cols = self.surface_points()
                pc = trimesh.PointCloud(pts, colors=cols)
                pc.export(tmp, file_type="ply")
            else:
                raise InputError(f"{path}: voxel grids are saved as .npz or .ply")
        return path

    @classmethod
    def load(cls, path: str | Path) -> VoxelGrid:
        """Read a grid written by :meth:`save` (``.npz``)."""
        with np.load(path, allow_pickle=False) as z:
            return cls(z["origin"], float(z["size"]), z["occupancy"], z.get("colors"), z.get("sdf"))
