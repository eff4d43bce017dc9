"""Julesz random-dot stereogram: a square floating in front of a background, exact disparities.

The left image is a field of random black and white dots. In the right image the
background is the same field shifted by ``background_disparity`` pixels and the
square by ``square_disparity``: a left pixel ``(u, v)`` matches the right pixel
``(u - d, v)``. Disparities are whole pixels, so the pair is exact, and the cameras
are a rectified pair with depth ``Z = f B / d``.
"""

from __future__ import annotations

import numpy as np
import trimesh

from ..camera import Camera
from ..dataset import Dataset, View
from ..errors import InputError


def random_dot_pair(
    width: int = 256,
    height: int = 192,
    background_disparity: int = 4,
    square_disparity: int = 12,
    square: float = 0.4,
    focal: float = 300.0,
    baseline: float = 0.1,
    dot: int = 1,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Camera]]:
    """Left and right images (H, W) in {0.1, 0.9}, left and right disparity (H, W), and the two cameras."""
    if not 0 < background_disparity < square_disparity < width // 2:
        raise InputError("random dots need 0 < background_disparity < square_disparity < width / 2")
    rng = np.random.default_rng(seed)
    big = width + square_disparity + dot
    field = rng.random((height // dot + 1, big // dot + 1)) > 0.5
    field = np.repeat(np.repeat(field, dot, 0), dot, 1)[:height, :big]
    field = np.where(field, 0.9, 0.1).astype(np.float32)
    sw, sh = int(square * width), int(square * height)
    x0, y0 = (width - sw) // 2, (height - sh) // 2
    in_sq_left = np.zeros((height, width), bool)
    in_sq_left[y0 : y0 + sh, x0 : x0 + sw] = True
    left = field[:, :width].copy()
    dl = np.where(in_sq_left, square_disparity, background_disparity).astype(np.float32)
    xs = np.arange(width)
    in_sq_right = np.zeros((height, width), bool)
    in_sq_right[y0 : y0 + sh, x0 - square_disparity : x0 + sw - square_disparity] = True
    right = np.where(in_sq_right, field[:, xs + square_disparity], field[:, xs + background_disparity])
    dr = np.where(in_sq_right, square_disparity, background_disparity).astype(np.float32)
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])
    cams = [Camera(K, np.eye(3), [0, 0, 0], width, height), Camera(K, np.eye(3), [-baseline, 0, 0], width, height)]
    return left, right.astype(np.float32), dl, dr, cams


def random_dots_dataset(**params) -> tuple[Dataset, trimesh.Trimesh]:
    """The stereogram as a two-view dataset with depth, and its ground-truth mesh (two rectangles)."""
    left, right, dl, dr, cams = random_dot_pair(**params)
    f, B = cams[0].K[0, 0], -cams[1].t[0]
    views = []
    for name, img, d, cam in (("left.png", left, dl, cams[0]), ("right.png", right, dr, cams[1])):
        views.append(View(name, cam, image=np.repeat(img[..., None], 3, 2), depth=(f * B / d).astype(np.float32)))
    H, W = left.shape
    z_bg = f * B / params.get("background_disparity", 4)
    z_sq = f * B / params.get("square_disparity", 12)
    sq = params.get("square", 0.4)
    meshes = []
    for z, sx, sy in ((z_bg, 1.6, 1.6), (z_sq, sq, sq)):
        hx, hy = sx * W / 2 / f * z, sy * H / 2 / f * z
        v = np.array([[-hx, -hy, z], [hx, -hy, z], [hx, hy, z], [-hx, hy, z]])
        meshes.append(trimesh.Trimesh(v, [[0, 2, 1], [0, 3, 2]], process=False))
    mesh = trimesh.util.concatenate(meshes)
    lo, hi = mesh.bounds
    ds = Dataset(views, bbox=(lo - 0.05, hi + 0.05), bbox_source="file (scene spec)", format="memory")
    ds.meta["stereo"] = {"focal": f, "baseline": B, "doffs": 0.0}
    return ds, mesh
