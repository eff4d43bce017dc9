"""Objects of the synthetic scenes, each with an exact inside test and a triangle mesh.

Compound objects are defined by signed distance functions (negative inside) and
meshed by marching cubes at a fine spacing; the mesh is what the renderer sees and
what evaluation compares against, so images, depth and ground truth agree exactly.
The signed distance gives the analytic inside test used for volume comparisons.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from ..errors import InputError


def box_sdf(p: np.ndarray, center, half) -> np.ndarray:
    """Signed distance to an axis-aligned box (exact)."""
    q = np.abs(p - np.asarray(center)) - np.asarray(half)
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0)
    return outside + inside


def sphere_sdf(p: np.ndarray, center, radius: float) -> np.ndarray:
    """Signed distance to a sphere."""
    return np.linalg.norm(p - np.asarray(center), axis=-1) - radius


@dataclass
class Shape:
    """A closed object: ``sdf(points)`` (negative inside) and ``mesh()``."""

    kind: str
    params: dict = field(default_factory=dict)
    #: marching-cubes spacing for SDF-defined shapes (scene units)
    spacing: float = 0.004

    def sdf(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        return _SDF[self.kind](p, **self.params)

    def contains(self, p: np.ndarray) -> np.ndarray:
        """Whether points (N, 3) lie inside the object."""
        return self.sdf(p) < 0

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = _BOUNDS[self.kind](**self.params)
        return np.asarray(lo, float), np.asarray(hi, float)

    def mesh(self) -> trimesh.Trimesh:
        """The triangle mesh (outward normals)."""
        if self.kind == "sphere":
            m = trimesh.creation.icosphere(subdivisions=6, radius=self.params["radius"])
            m.apply_translation(self.params.get("center", (0, 0, 0)))
            return m
        lo, hi = self.bounds
        h = self.spacing
        # Offset the lattice so that flat faces never pass exactly through grid points
        # (zero samples make degenerate, non-manifold marching-cubes triangles).
        lo = lo - 2.37 * h
        n = np.ceil((hi + 2 * h - lo) / h).astype(int) + 1
        axes = [lo[k] + h * np.arange(n[k]) for k in range(3)]
        vol = np.empty(tuple(n), np.float32)
        # Evaluate slab by slab to bound the temporary memory.
        Y, Z = np.meshgrid(axes[1], axes[2], indexing="ij")
        for i, x in enumerate(axes[0]):
            pts = np.stack([np.full_like(Y, x), Y, Z], axis=-1)
            vol[i] = self.sdf(pts)
        verts, faces, _, _ = marching_cubes(vol, 0.0, spacing=(h, h, h), gradient_direction="ascent")
        m = trimesh.Trimesh(verts + lo, faces, process=True)
        if m.volume < 0:
            m.invert()
        return m


def _dimple_box_sdf(p, size=(0.8, 0.6, 0.5), dimple_radius=0.18, dimple_depth=0.1, pocket=(0.25, 0.15, 0.2)):
    half = np.asarray(size) / 2
    d = box_sdf(p, (0, 0, 0), half)
    # Spherical dimple in the top face (z = +half_z): its deepest point dimple_depth below.
    c_dim = (0.1 * size[0], 0.0, half[2] + dimple_radius - dimple_depth)
    d = np.maximum(d, -sphere_sdf(p, c_dim, dimple_radius))
    # Rectangular pocket cut into the -y side face, open to the outside.
    pw, pdp, ph = pocket
    c_pk = (-0.15 * size[0], -half[1] + pdp / 2 - 1e-3, 0.0)
    d = np.maximum(d, -box_sdf(p, c_pk, (pw / 2, pdp / 2 + 1e-3, ph / 2)))
    return d


def _dimple_box_bounds(size=(0.8, 0.6, 0.5), **_):
    half = np.asarray(size) / 2
    return -half, half


def _cake_tiers(radii, heights, slope):
    z0 = -sum(heights) / 2
    tiers = []
    for r, h in zip(radii, heights, strict=True):
        tiers.append((r, z0, z0 + h))
        z0 += h
    return tiers


def _wedding_cake_sdf(p, radii=(0.5, 0.35, 0.2), heights=(0.2, 0.2, 0.2), slope=0.15, round=False):  # noqa: A002
    d = np.full(p.shape[:-1], np.inf)
    for r, zb, zt in _cake_tiers(radii, heights, slope):
        # Square (or round) tier with a sloping top (tilted along x): the "sloping wedding cake".
        if round:
            side = np.hypot(p[..., 0], p[..., 1]) - r
        else:
            side = np.maximum(np.abs(p[..., 0]) - r, np.abs(p[..., 1]) - r)
        top = (p[..., 2] - zt - slope * p[..., 0]) / np.sqrt(1 + slope**2)
        tier = np.maximum(np.maximum(side, zb - p[..., 2]), top)
        d = np.minimum(d, tier)
    return d


def _wedding_cake_bounds(radii=(0.5, 0.35, 0.2), heights=(0.2, 0.2, 0.2), slope=0.15, **_):
    r0 = max(radii)
    top = sum(heights) / 2 + abs(slope) * r0
    return (-r0, -r0, -sum(heights) / 2), (r0, r0, top)


def _sphere_sdf(p, radius=0.5, center=(0, 0, 0)):
    return sphere_sdf(p, center, radius)


def _sphere_bounds(radius=0.5, center=(0, 0, 0)):
    c = np.asarray(center, float)
    return c - radius, c + radius


_SDF = {"sphere": _sphere_sdf, "dimple_box": _dimple_box_sdf, "wedding_cake": _wedding_cake_sdf}
_BOUNDS = {"sphere": _sphere_bounds, "dimple_box": _dimple_box_bounds, "wedding_cake": _wedding_cake_bounds}
SHAPES = tuple(_SDF)


def make_shape(spec: dict) -> Shape:
    """Shape from a spec table: ``{"shape": "sphere", "radius": 0.5, ...}``."""
    spec = dict(spec)
    kind = spec.pop("shape", None)
    if kind not in _SDF:
        raise InputError(f"unknown shape {kind!r}; choose one of {', '.join(SHAPES)}")
    spacing = float(spec.pop("mesh_spacing", 0.004))
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()}
    return Shape(kind, params, spacing)


def plane_mesh(center, normal, size: float) -> trimesh.Trimesh:
    """A square facing ``normal`` (two triangles), for backdrops of forward-facing scenes."""
    n = np.asarray(normal, float)
    n /= np.linalg.norm(n)
    a = np.cross(n, [0, 0, 1] if abs(n[2]) < 0.9 else [1, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c = np.asarray(center, float)
    s = size / 2
    v = np.array([c - s * a - s * b, c + s * a - s * b, c + s * a + s * b, c - s * a + s * b])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    m = trimesh.Trimesh(v, f, process=False)
    if np.dot(m.face_normals[0], n) < 0:
        m.invert()
    return m
