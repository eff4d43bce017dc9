"""Ray casting of meshes through pixel centres (Open3D ``RaycastingScene``, rays from our Camera)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

from ..camera import Camera


class MeshCaster:
    """Casts rays from :class:`Camera` pixel centres against a triangle mesh."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)),
        )

    def cast(self, camera: Camera) -> dict[str, np.ndarray]:
        """``depth`` (H, W) camera-z (0 = miss), ``face`` (H, W) triangle index (-1 = miss), ``normal`` (H, W, 3)."""
        o, d = camera.rays()
        rays = np.concatenate([o, d], axis=1).astype(np.float32)
        r = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = r["t_hit"].numpy()
        hit = np.isfinite(t)
        H, W = camera.height, camera.width
        face = np.where(hit, r["primitive_ids"].numpy().astype(np.int64), -1)
        return {
            "depth": np.where(hit, t, 0).astype(np.float32).reshape(H, W),
            "face": face.reshape(H, W),
            "normal": r["primitive_normals"].numpy().reshape(H, W, 3),
        }

    def silhouette(self, camera: Camera) -> np.ndarray:
        """bool (H, W): pixel centres whose ray hits the mesh."""
        return self.cast(camera)["face"] >= 0
