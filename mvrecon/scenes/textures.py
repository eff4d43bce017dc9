"""Procedural solid textures: colour as a function of the 3D surface point (no UV maps).

A point has the same albedo whichever view sees it, so with a light fixed in the
world the rendered colour is view-independent (photo-consistent), as voxel coloring,
space carving and plane sweeps assume.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) on the integer lattice (integer mixing)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (iz.astype(np.int64) * 83492791)
    h = (h ^ (seed * 2654435761)) & 0xFFFFFFFF
    h = (h ^ (h >> 16)) * 0x45D9F3B & 0xFFFFFFFF
    h = (h ^ (h >> 16)) * 0x45D9F3B & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(np.float64) / float(1 << 24)


def value_noise(p: np.ndarray, scale: float, seed: int = 0) -> np.ndarray:
    """Smooth value noise in [0, 1] with feature size ``scale`` (scene units), trilinear with smoothstep."""
    q = np.asarray(p, dtype=np.float64) / scale
    i = np.floor(q)
    f = q - i
    f = f * f * (3 - 2 * f)
    i = i.astype(np.int64)
    out = np.zeros(q.shape[:-1])
    for dx in (0, 1):
        wx = f[..., 0] if dx else 1 - f[..., 0]
        for dy in (0, 1):
            wy = f[..., 1] if dy else 1 - f[..., 1]
            for dz in (0, 1):
                wz = f[..., 2] if dz else 1 - f[..., 2]
                out += wx * wy * wz * _hash(i[..., 0] + dx, i[..., 1] + dy, i[..., 2] + dz, seed)
    return out


def albedo(p: np.ndarray, spec: dict) -> np.ndarray:
    """Albedo (N, 3) in [0, 1] at surface points ``p`` (N, 3) for a texture spec.

    Kinds: ``"noise"`` (coloured multi-octave value noise, ``scale``, ``octaves``,
    ``seed``, ``contrast`` (1 = full), ``tint``), ``"dots"`` (random black/white cells of
    size ``scale``), ``"uniform"`` (``color``), ``"checker"`` (``scale``), ``"image"`` (a
    natural image from ``skimage.data``, ``name``, one image width per ``scale`` scene
    units, projected along the three axes and averaged so that every face is textured;
    ``contrast``).
    """
    kind = spec.get("kind", "noise")
    scale = float(spec.get("scale", 0.05))
    seed = int(spec.get("seed", 0))
    if scale <= 0:
        raise InputError(f"texture scale must be positive (got {scale})")
    if kind == "uniform":
        c = np.asarray(spec.get("color", (0.8, 0.8, 0.8)), dtype=np.float64)
        return np.broadcast_to(c, p.shape).copy()
    if kind == "checker":
        i = np.floor(p / scale).astype(np.int64).sum(axis=-1) & 1
        return np.repeat((0.2 + 0.7 * i)[..., None], 3, axis=-1)
    if kind == "dots":
        i = np.floor(p / scale).astype(np.int64)
        v = _hash(i[..., 0], i[..., 1], i[..., 2], seed) > 0.5
        return np.repeat((0.1 + 0.8 * v)[..., None].astype(np.float64), 3, axis=-1)
    if kind == "image":
        return _image_albedo(p, spec.get("name", "astronaut"), scale, float(spec.get("contrast", 1.0)))
    if kind == "noise":
        octaves = int(spec.get("octaves", 3))
        out = np.zeros(p.shape)
        for c in range(3):
            acc, amp, total = 0.0, 1.0, 0.0
            for o in range(octaves):
                acc = acc + amp * value_noise(p, scale / 2**o, seed * 101 + c * 7 + o)
                total += amp
                amp *= 0.5
            out[..., c] = acc / total
        # Stretch the contrast (value noise clusters around 0.5).
        out = np.clip(0.5 + 2.2 * float(spec.get("contrast", 1.0)) * (out - 0.5), 0, 1)
        base = np.asarray(spec.get("tint", (1.0, 0.85, 0.7)))
        return 0.08 + 0.9 * out * base
    raise InputError(f"unknown texture kind {kind!r} (noise, dots, checker, uniform, image)")


#: Natural images of ``skimage.data`` usable as textures (shipped with scikit-image: no download).
IMAGES = ("astronaut", "chelsea", "coffee", "rocket", "brick", "grass", "gravel", "camera")


def _image_albedo(p: np.ndarray, name: str, scale: float, contrast: float) -> np.ndarray:
    """Mean of three axis projections of a tiled natural image (bilinear), contrast around the mean."""
    import skimage.data
    from scipy.ndimage import map_coordinates

    if name not in IMAGES:
        raise InputError(f"unknown texture image {name!r}; choose one of {', '.join(IMAGES)}")
    img = getattr(skimage.data, name)().astype(np.float64) / 255.0
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    img = img[..., :3]
    h, w = img.shape[:2]
    out = np.zeros(p.shape)
    for a, b in ((0, 1), (1, 2), (0, 2)):
        u = (p[..., a] / scale) * w
        v = (p[..., b] / scale) * w
        for c in range(3):
            out[..., c] += map_coordinates(img[..., c], [v % h, u % w], order=1, mode="grid-wrap")
    out /= 3
    mean = out.mean(axis=tuple(range(out.ndim - 1)), keepdims=True) if out.size else out
    return np.clip(mean + 1.8 * contrast * (out - mean), 0.03, 1.0)
