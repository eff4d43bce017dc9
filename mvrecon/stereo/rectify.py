"""Calibrated rectification (Fusiello, Trucco & Verri 2000), resampling, depth and points from disparity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from ..camera import Camera
from ..errors import InputError


@dataclass
class Rectification:
    """New cameras (shared K and R, centres unchanged) and the homographies original -> rectified pixels."""

    left: Camera
    right: Camera
    H_left: np.ndarray
    H_right: np.ndarray

    @property
    def baseline(self) -> float:
        return float(np.linalg.norm(self.right.center - self.left.center))


def rectify(cam_l: Camera, cam_r: Camera, *, width: int | None = None, height: int | None = None) -> Rectification:
    """Rectify a calibrated pair: both new cameras share intrinsics and the rotation whose x axis is the baseline.

    The right camera ends up to the right of the left one; the new principal point keeps the left
    image centre in view.
    """
    c1, c2 = cam_l.center, cam_r.center
    b = c2 - c1
    if np.linalg.norm(b) < 1e-12:
        raise InputError("rectify: the two cameras have the same centre (no baseline)")
    x = b / np.linalg.norm(b)
    y = np.cross(cam_l.R[2], x)
    if np.linalg.norm(y) < 1e-9:
        raise InputError("rectify: the baseline is along the viewing direction; rectification is undefined")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    R = np.stack([x, y, z])
    K = (cam_l.K + cam_r.K) / 2
    K[0, 1] = 0
    K[1, 1] = K[0, 0] = (K[0, 0] + K[1, 1]) / 2
    w = width or cam_l.width
    h = height or cam_l.height
    # keep the left principal ray at the same place: centre the image on it
    Kn = K.copy()
    left = Camera(Kn, R, -R @ c1, w, h)
    right = Camera(Kn, R, -R @ c2, w, h)
    H_l = Kn @ R @ cam_l.R.T @ np.linalg.inv(cam_l.K)
    H_r = Kn @ R @ cam_r.R.T @ np.linalg.inv(cam_r.K)
    return Rectification(left, right, H_l, H_r)


def warp_image(img: np.ndarray, H: np.ndarray, width: int, height: int, order: int = 1) -> np.ndarray:
    """Resample ``img`` into the rectified frame (``H``: original -> rectified); bilinear (order 1) or nearest (0)."""
    Hinv = np.linalg.inv(H)
    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
    p = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    q = Hinv @ p
    xs, ys = q[0] / q[2], q[1] / q[2]
    a = np.asarray(img)
    if a.ndim == 2:
        return map_coordinates(a, [ys, xs], order=order, mode="constant", cval=0).reshape(height, width)
    return np.stack(
        [
            map_coordinates(a[..., c], [ys, xs], order=order, mode="constant", cval=0).reshape(height, width)
            for c in range(a.shape[2])
        ],
        axis=-1,
    )


def depth_from_disparity(disp: np.ndarray, focal: float, baseline: float, doffs: float = 0.0) -> np.ndarray:
    """Depth ``Z = f B / (d + doffs)`` (Middlebury 2014 ``doffs``: principal-point offset); 0 where invalid."""
    d = np.asarray(disp, np.float64) + doffs
    ok = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape, np.float32)
    out[ok] = focal * baseline / d[ok]
    return out


def disparity_points(
    disp: np.ndarray, camera: Camera, baseline: float, image: np.ndarray | None = None, doffs: float = 0.0
):
    """World points (N, 3) and colours (N, 3) uint8 of a left disparity map."""
    z = depth_from_disparity(disp, camera.K[0, 0], baseline, doffs)
    vv, uu = np.nonzero(z > 0)
    pts = camera.unproject(np.column_stack([uu, vv]), z[vv, uu])
    cols = None
    if image is not None:
        im = np.asarray(image)
        if im.ndim == 2:
            im = np.repeat(im[..., None], 3, 2)
        c = im[vv, uu, :3]
        cols = c if c.dtype == np.uint8 else np.clip(np.round(c * 255), 0, 255).astype(np.uint8)
    return pts, cols


def depth_in_view(points: np.ndarray, camera: Camera) -> np.ndarray:
    """Depth map (H, W) of ``camera`` from world points by a z-buffer (nearest pixel, nearest point wins)."""
    uv, z = camera.project(points)
    ok = camera.in_image(uv) & (z > 0)
    u = np.floor(uv[ok, 0] + 0.5).astype(np.int64)
    v = np.floor(uv[ok, 1] + 0.5).astype(np.int64)
    zz = z[ok]
    order = np.argsort(-zz)  # far first, so nearer points overwrite
    out = np.zeros((camera.height, camera.width), np.float32)
    out[v[order], u[order]] = zz[order]
    return out


def rectified_pair(left_view, right_view):
    """Rectified images of two calibrated views, and the :class:`Rectification`."""
    rect = rectify(left_view.camera, right_view.camera)
    w, h = rect.left.width, rect.left.height
    return warp_image(left_view.image, rect.H_left, w, h), warp_image(right_view.image, rect.H_right, w, h), rect
