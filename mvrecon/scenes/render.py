"""Ray-casting renderer for synthetic scenes (Open3D ``RaycastingScene``).

Rays are generated from :class:`~mvrecon.camera.Camera` itself (pixel centres at
integer coordinates, direction with camera-z 1), so the hit parameter is the depth
and no other library's pixel convention enters. Shading is Lambertian under a
directional light fixed in the world, with a procedural solid albedo, plus an optional
Blinn-Phong specular part (white highlights that move with the viewpoint, as on glazed or
varnished objects: the part of real images that no photo-consistency measure explains).
Without it a surface point has the same colour in every view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh

from ..camera import Camera
from .textures import albedo


@dataclass
class Surface:
    """A mesh in the scene with its texture; ``is_object`` surfaces make the mask."""

    mesh: trimesh.Trimesh
    texture: dict = field(default_factory=lambda: {"kind": "noise"})
    is_object: bool = True
    smooth: bool = False


class Renderer:
    """Renders images, masks and depth maps of a set of surfaces.

    Parameters
    ----------
    surfaces : list of Surface
    light : (3,) direction towards the light (world)
    ambient : float
        Share of light independent of orientation.
    background : float or (3,)
        Colour where no surface is hit.
    supersample : int
        Colour samples per pixel along each axis (box filter); depth and mask come
        from the pixel centre.
    specular : float
        Strength of the Blinn-Phong highlight (added white, 0 = matte).
    shininess : float
        Blinn-Phong exponent (higher: smaller, sharper highlights).
    """

    def __init__(
        self,
        surfaces,
        light=(0.4, -0.3, 0.85),
        ambient=0.35,
        background=0.0,
        supersample=2,
        specular=0.0,
        shininess=40.0,
    ):
        self.surfaces = list(surfaces)
        self.scene = o3d.t.geometry.RaycastingScene()
        self._ids = []
        for s in self.surfaces:
            gid = self.scene.add_triangles(
                o3d.core.Tensor(np.asarray(s.mesh.vertices, np.float32)),
                o3d.core.Tensor(np.asarray(s.mesh.faces, np.uint32)),
            )
            self._ids.append(gid)
        l = np.asarray(light, float)
        self.light = l / np.linalg.norm(l)
        self.ambient = float(ambient)
        self.background = np.broadcast_to(np.asarray(background, float), (3,))
        self.supersample = int(supersample)
        self.specular = float(specular)
        self.shininess = float(shininess)

    def _cast(self, origins: np.ndarray, dirs: np.ndarray):
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        r = self.scene.cast_rays(o3d.core.Tensor(rays))
        return (
            r["t_hit"].numpy().astype(np.float64),
            r["geometry_ids"].numpy(),
            r["primitive_ids"].numpy(),
            r["primitive_uvs"].numpy().astype(np.float64),
            r["primitive_normals"].numpy().astype(np.float64),
        )

    def _shade(self, origins, dirs):
        t, gid, pid, uvs, fnorm = self._cast(origins, dirs)
        hit = np.isfinite(t)
        col = np.broadcast_to(self.background, (len(t), 3)).copy()
        for s, sid in zip(self.surfaces, self._ids, strict=True):
            sel = hit & (gid == sid)
            if not sel.any():
                continue
            p = origins[sel] + t[sel, None] * dirs[sel]
            if s.smooth:
                vn = np.asarray(s.mesh.vertex_normals)[np.asarray(s.mesh.faces)[pid[sel]]]
                u, v = uvs[sel, 0:1], uvs[sel, 1:2]
                n = (1 - u - v) * vn[:, 0] + u * vn[:, 1] + v * vn[:, 2]
                n /= np.linalg.norm(n, axis=1, keepdims=True)
            else:
                n = fnorm[sel]
            lam = np.clip(n @ self.light, 0, None)
            col[sel] = albedo(p, s.texture) * (self.ambient + (1 - self.ambient) * lam)[:, None]
            if self.specular > 0:
                half = self.light - dirs[sel] / np.linalg.norm(dirs[sel], axis=1, keepdims=True)
                half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
                spec = np.clip(np.sum(n * half, axis=1), 0, None) ** self.shininess * (lam > 0)
                col[sel] += self.specular * spec[:, None]
        return np.clip(col, 0, 1), t, gid, hit

    def render(self, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render one view.

        Returns
        -------
        image : (H, W, 3) float32 in [0, 1], quantised to 8 bits
        mask : (H, W) bool, pixel centre hits an object surface
        depth : (H, W) float32 camera-z of the surface at the pixel centre, 0 where none
        """
        H, W = camera.height, camera.width
        o, d = camera.rays()
        _, t, gid, hit = self._shade(o, d)
        obj_ids = np.array([sid for s, sid in zip(self.surfaces, self._ids, strict=True) if s.is_object])
        mask = (hit & np.isin(gid, obj_ids)).reshape(H, W)
        depth = np.where(hit, t, 0.0).reshape(H, W).astype(np.float32)
        n = self.supersample
        offs = (np.arange(n) + 0.5) / n - 0.5
        vv, uu = np.mgrid[0:H, 0:W]
        acc = np.zeros((H * W, 3))
        for dy in offs:
            for dx in offs:
                uv = np.column_stack([uu.ravel() + dx, vv.ravel() + dy])
                o, d = camera.rays(uv)
                acc += self._shade(o, d)[0]
        img = acc.reshape(H, W, 3) / (n * n)
        img = (np.round(img * 255) / 255).astype(np.float32)
        return img, mask, depth
