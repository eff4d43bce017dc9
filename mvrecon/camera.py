"""Pinhole camera: ``x ~ K (R X + t)``.

Conventions (contract): world-to-camera ``R, t`` as in the Middlebury ``*_par.txt``
files; pixel ``(u, v) = (column, row)`` with the centre of the top-left pixel at
``(0, 0)``; depth is the camera-space ``z`` of a point, not the length of the ray;
camera centre ``C = -R^T t``. Loaders of formats that put the top-left pixel centre
at ``(0.5, 0.5)`` (COLMAP, NeRF/Blender) subtract 0.5 from the principal point.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .errors import InputError

#: Rotations off by more than this (max |R R^T - I|) are refused.
ROTATION_REFUSE = 1e-3
#: Rotations off by more than this are re-orthonormalised with a warning.
ROTATION_WARN = 1e-5


def rotation_error(R: np.ndarray) -> float:
    """Largest entry of ``|R R^T - I|``, or ``inf`` when ``det R <= 0``."""
    R = np.asarray(R, dtype=np.float64)
    if np.linalg.det(R) <= 0:
        return float("inf")
    return float(np.abs(R @ R.T - np.eye(3)).max())


def orthonormalize(R: np.ndarray, where: str = "rotation") -> tuple[np.ndarray, float]:
    """Nearest rotation to ``R`` (SVD), and how far ``R`` was from one.

    Raises
    ------
    InputError
        When ``R`` is not finite, is a reflection, or is off by more than
        :data:`ROTATION_REFUSE`.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{where}: rotation must be a finite 3x3 matrix")
    err = rotation_error(R)
    if not err <= ROTATION_REFUSE:
        what = "a reflection or singular" if err == float("inf") else f"off by {err:.2g}"
        raise InputError(
            f"{where}: matrix is not a rotation ({what}; tolerance {ROTATION_REFUSE:g}); "
            "check the file's matrix layout (row- vs column-major, camera-to-world vs world-to-camera)"
        )
    if err <= 1e-12:  # float noise: keep the numbers exactly as given (round trips stay exact)
        return R.copy(), err
    u, _, vt = np.linalg.svd(R)
    return u @ vt, err


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated pinhole camera.

    Parameters
    ----------
    K : (3, 3) array_like
        Intrinsics, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels, top-left pixel centre at 0.
    R : (3, 3) array_like
        World-to-camera rotation. Rotations off by less than 1e-3 are re-orthonormalised
        (with a warning above 1e-5); worse ones are refused.
    t : (3,) array_like
        World-to-camera translation (scene units).
    width, height : int
        Image size in pixels.
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        t = np.array(self.t, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise InputError("camera K must be a finite 3x3 matrix")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise InputError("camera t must be 3 finite numbers")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise InputError(f"camera focal lengths must be positive (got fx={K[0, 0]}, fy={K[1, 1]})")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            if K[2, 2] != 0 and np.allclose(K[1:, :1], 0) and np.isclose(K[2, 1], 0):
                K = K / K[2, 2]
            else:
                raise InputError("camera K must be upper triangular with K[2, 2] = 1")
        R, err = orthonormalize(self.R, "camera R")
        if err > ROTATION_WARN:
            warnings.warn(f"camera R was off a rotation by {err:.2g}; re-orthonormalised", stacklevel=3)
        w, h = int(self.width), int(self.height)
        if w <= 0 or h <= 0 or w != self.width or h != self.height:
            raise InputError(f"camera image size must be positive integers (got {self.width}x{self.height})")
        for name, val in (("K", K), ("R", R), ("t", t)):
            val.setflags(write=False)
            object.__setattr__(self, name, val)
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "height", h)

    # -- constructors -------------------------------------------------------------
    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 0.0, 1.0),
        *,
        width: int = 640,
        height: int = 480,
        fov_deg: float | None = 40.0,
        focal: float | None = None,
    ) -> Camera:
        """Camera at ``eye`` looking at ``target``, with image rows going along ``-up``.

        The principal point is the image centre, ``((W - 1) / 2, (H - 1) / 2)``, so
        ``target`` projects there. ``focal`` (pixels) wins over ``fov_deg``
        (horizontal field of view).
        """
        eye = np.asarray(eye, dtype=np.float64)
        target = np.asarray(target, dtype=np.float64)
        up = np.asarray(up, dtype=np.float64)
        z = target - eye
        if np.linalg.norm(z) == 0:
            raise InputError("look_at: eye and target coincide")
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9:
            raise InputError("look_at: up is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        if focal is None:
            if fov_deg is None or not 0 < fov_deg < 180:
                raise InputError("look_at: give focal (pixels) or fov_deg in (0, 180)")
            focal = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
        K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])
        return cls(K, R, -R @ eye, width, height)

    @classmethod
    def from_projection(cls, P, width: int, height: int) -> Camera:
        """Decompose a 3x4 projection matrix ``P ~ K [R | t]`` (RQ decomposition)."""
        P = np.asarray(P, dtype=np.float64)
        M = P[:, :3]
        # RQ via QR of the flipped matrix.
        q, r = np.linalg.qr(np.flipud(M).T)
        K = np.flipud(np.fliplr(r.T))
        R = np.flipud(q.T)
        S = np.diag(np.sign(np.diag(K)))
        K, R = K @ S, S @ R
        t = np.linalg.solve(K, P[:, 3])
        if np.linalg.det(R) < 0:
            R, t = -R, -t
        return cls(K / K[2, 2], R, t, width, height)

    # -- derived --------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, ``-R^T t``, shape (3,)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``K [R | t]``, shape (3, 4)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def axis(self) -> np.ndarray:
        """Viewing direction (camera +z) in world coordinates, unit (3,)."""
        return self.R[2].copy()

    def with_K(self, K) -> Camera:
        """Same pose, other intrinsics."""
        return Camera(K, self.R, self.t, self.width, self.height)

    def shifted(self, du: float, dv: float | None = None) -> Camera:
        """The same camera with its principal point moved by ``(du, dv)`` pixels.

        ``shifted(0.5)`` gives the intrinsics for libraries that place the top-left
        pixel centre at (0.5, 0.5) (Open3D ray casting and ``VoxelBlockGrid``).
        """
        K = self.K.copy()
        K[0, 2] += du
        K[1, 2] += du if dv is None else dv
        return self.with_K(K)

    def scaled(self, factor: float) -> Camera:
        """Camera for the image resized by ``factor`` (pixel centres kept consistent)."""
        w = max(1, int(round(self.width * factor)))
        h = max(1, int(round(self.height * factor)))
        sx, sy = w / self.width, h / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Camera(K, self.R, self.t, w, h)

    # -- geometry -------------------------------------------------------------
    def to_camera(self, points) -> np.ndarray:
        """World points (N, 3) to camera coordinates (N, 3)."""
        X = np.asarray(points, dtype=np.float64)
        return X @ self.R.T + self.t

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Parameters
        ----------
        points : (N, 3) array_like
            World coordinates.

        Returns
        -------
        uv : (N, 2) ndarray
            Pixel coordinates (column, row); NaN for points with depth <= 0.
        depth : (N,) ndarray
            Camera-space z (scene units).
        """
        Xc = self.to_camera(np.atleast_2d(points))
        z = Xc[:, 2]
        x = Xc @ self.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = x[:, :2] / z[:, None]
        uv[z <= 0] = np.nan
        return uv, z

    def unproject(self, uv, depth) -> np.ndarray:
        """World points (N, 3) at pixel coordinates ``uv`` (N, 2) and camera-z ``depth`` (N,)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        d = np.asarray(depth, dtype=np.float64).reshape(-1)
        rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(self.K).T
        Xc = rays * d[:, None]
        return (Xc - self.t) @ self.R

    def rays(self, uv=None, normalize: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and directions in world coordinates.

        Parameters
        ----------
        uv : (N, 2) array_like, optional
            Pixel coordinates; default every pixel centre in row-major order (H*W rays).
        normalize : bool
            Unit directions. By default a direction has camera-z 1, so the ray
            parameter of a point is its depth.

        Returns
        -------
        origins, directions : (N, 3) ndarray
        """
        if uv is None:
            vv, uu = np.mgrid[0 : self.height, 0 : self.width]
            uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(np.float64)
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        d = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(self.K).T @ self.R
        if normalize:
            d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.center, d.shape).copy(), d

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        """Whether pixel coordinates lie inside the image (pixel extents, -0.5 .. W-0.5)."""
        uv = np.atleast_2d(uv)
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                (u >= -0.5 - margin)
                & (u < self.width - 0.5 + margin)
                & (v >= -0.5 - margin)
                & (v < self.height - 0.5 + margin)
            )

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Camera)
            and self.width == other.width
            and self.height == other.height
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.R, other.R)
            and np.array_equal(self.t, other.t)
        )

    def __repr__(self) -> str:
        f = self.K[0, 0]
        return f"Camera({self.width}x{self.height}, f={f:.1f}, center={np.round(self.center, 4).tolist()})"

    def to_dict(self) -> dict:
        """JSON-ready dict (lists of floats)."""
        return {
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        """Inverse of :meth:`to_dict`."""
        return cls(d["K"], d["R"], d["t"], d["width"], d["height"])
