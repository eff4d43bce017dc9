"""Image, mask and depth-map files: PNG/JPEG/PPM/PGM through Pillow, PFM by hand.

Images in memory are float32 in [0, 1], (H, W, 3) or (H, W); masks are bool (H, W);
depth and disparity maps float32 (H, W). Every reader checks the declared size
before decoding, so a decompression bomb or an absurd PFM header is refused
without allocating.
"""

from __future__ import annotations

import io
import os
import re
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from ..errors import DatasetError
from ..settings import env_number
from .atomic import atomic_path

IMAGE_EXTENSIONS_READ = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff")
#: Largest image (pixels) any reader decodes; None: ``MVRECON_MAX_PIXELS`` (default 200 M).
MAX_PIXELS: int | None = None


def max_pixels() -> int:
    """:data:`MAX_PIXELS` when set, else ``MVRECON_MAX_PIXELS`` (default 200 M)."""
    return MAX_PIXELS if MAX_PIXELS is not None else env_number("MVRECON_MAX_PIXELS", 200_000_000, integer=True)


# mvrecon checks sizes itself (below); Pillow's own bomb check would only warn or
# raise with a message that does not name the file.
Image.MAX_IMAGE_PIXELS = None


def _open(path: str | os.PathLike) -> Image.Image:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: image file not found")
    try:
        im = Image.open(path)
    except (OSError, ValueError, SyntaxError) as e:
        raise DatasetError(f"{path}: not a readable image ({e})") from None
    w, h = im.size
    limit = max_pixels()
    if w <= 0 or h <= 0 or w * h > limit:
        im.close()
        raise DatasetError(
            f"{path}: image declares {w}x{h} pixels, over the limit of {limit} "
            "(set MVRECON_MAX_PIXELS to allow larger images)"
        )
    return im


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of an image file, read from its header only."""
    with _open(path) as im:
        return im.size


def has_alpha(path: str | os.PathLike) -> bool:
    """Whether an image file has an alpha channel (header only)."""
    with _open(path) as im:
        return im.mode in ("RGBA", "LA", "PA", "RGBa", "La") or "transparency" in im.info


def warn_unused_alpha(paths, where) -> None:
    """One warning counting the images whose alpha channel the loader ignores."""
    n = sum(has_alpha(p) for p in paths)
    if n:
        warnings.warn(
            f"{where}: {n} of {len(paths)} images have an alpha channel, which is ignored "
            "(give --masks DIR to use masks)",
            stacklevel=3,
        )


def _decode(path, im: Image.Image) -> np.ndarray:
    try:
        im.load()
    except (OSError, ValueError, SyntaxError) as e:
        raise DatasetError(f"{path}: corrupt or truncated image ({e})") from None
    return np.asarray(im)


def _to_float(a: np.ndarray, path) -> np.ndarray:
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    if a.dtype in (np.uint16, np.int32, np.uint32) or a.dtype == np.dtype(">u2"):
        return a.astype(np.float32) / 65535.0
    if a.dtype == bool:
        return a.astype(np.float32)
    if np.issubdtype(a.dtype, np.floating):
        return np.clip(a.astype(np.float32), 0, 1)
    raise DatasetError(f"{path}: unsupported pixel type {a.dtype}")


def read_image_rgba(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read an image as float32 RGB (H, W, 3) in [0, 1] and its alpha (H, W) or None."""
    with _open(path) as im:
        mode = im.mode
        if mode in ("P", "PA", "LA", "RGBA", "La", "RGBa") or "transparency" in im.info:
            im = im.convert("RGBA")
            a = _decode(path, im)
            return a[..., :3].astype(np.float32) / 255.0, a[..., 3].astype(np.float32) / 255.0
        if mode == "CMYK" or mode == "YCbCr" or mode == "1":
            im = im.convert("RGB")
        a = _decode(path, im)
    f = _to_float(a, path)
    if f.ndim == 2:
        f = np.repeat(f[..., None], 3, axis=2)
    return np.ascontiguousarray(f[..., :3]), None


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image as float32 RGB (H, W, 3) in [0, 1] (alpha is dropped)."""
    return read_image_rgba(path)[0]


def read_raw(path: str | os.PathLike) -> np.ndarray:
    """Read an image's stored values unchanged (e.g. 16-bit depth in millimetres)."""
    with _open(path) as im:
        a = _decode(path, im)
    return np.array(a)


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """Read a mask image as bool (H, W): pixels above half the value range (or alpha when present).

    A label image of small values (0 and 1, or a few classes, at most 16 values, none above half the
    range) is the object wherever it is not 0: read against the full range it would come out empty.
    """
    rgb, alpha = read_image_rgba(path)
    if alpha is not None and alpha.min() < 1.0:
        return alpha > 0.5
    v = rgb.max(axis=2)
    top = float(v.max())
    if 0.0 < top <= 0.5 and len(np.unique(v)) <= 16:
        # small labels (0 / 1, or a few classes): everything not 0 is the object
        return v > 0
    return v > 0.5


def write_image(path: str | os.PathLike, image: np.ndarray, overwrite: bool = True) -> Path:
    """Write an image atomically; the format follows the extension.

    Floats in [0, 1] are stored as 8 bits; uint8/uint16 arrays as they are; bool masks as 0/255.
    """
    a = np.asarray(image)
    if a.dtype == bool:
        a = a.astype(np.uint8) * 255
    elif np.issubdtype(a.dtype, np.floating):
        a = np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)
    with atomic_path(path, overwrite) as tmp:
        Image.fromarray(a).save(tmp)
    return Path(path)


def is_8bit(image: np.ndarray) -> bool:
    """Whether a float image is exactly representable in 8 bits (values k/255)."""
    a = np.asarray(image, dtype=np.float32)
    return bool(np.array_equal(np.round(a * 255).astype(np.float32) / np.float32(255.0), a))


# -- PFM ------------------------------------------------------------------------------

_PFM_HEADER = re.compile(rb"^(PF|Pf)\s+(-?\d+)\s+(-?\d+)\s+([-+0-9.eE]+)\s")


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """Read a PFM file (Middlebury 2014 convention: rows bottom-up, scale sign = endianness).

    Returns float32 (H, W) or (H, W, 3), top row first. The header's size is checked
    against the file length before anything is allocated.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: PFM file not found")
    with open(path, "rb") as f:
        head = f.read(256)
        m = _PFM_HEADER.match(head)
        if not m:
            raise DatasetError(f"{path}: not a PFM file (header must be 'PF' or 'Pf', width, height, scale)")
        channels = 3 if m.group(1) == b"PF" else 1
        w, h = int(m.group(2)), int(m.group(3))
        try:
            scale = float(m.group(4))
        except ValueError:
            raise DatasetError(f"{path}: PFM scale {m.group(4)!r} is not a number") from None
        if w <= 0 or h <= 0 or w * h > max_pixels() or scale == 0 or not np.isfinite(scale):
            raise DatasetError(f"{path}: PFM header declares an invalid size {w}x{h} or scale {scale}")
        need = w * h * channels * 4
        size = path.stat().st_size
        if size - m.end() < need:
            raise DatasetError(f"{path}: PFM file is truncated ({size - m.end()} data bytes, header declares {need})")
        f.seek(m.end())
        data = np.frombuffer(f.read(need), dtype="<f4" if scale < 0 else ">f4")
    shape = (h, w, 3) if channels == 3 else (h, w)
    return np.ascontiguousarray(np.flipud(data.reshape(shape)).astype(np.float32))


def write_pfm(path: str | os.PathLike, data: np.ndarray, overwrite: bool = True) -> Path:
    """Write float32 (H, W) or (H, W, 3) as little-endian PFM, atomically."""
    a = np.asarray(data, dtype="<f4")
    if a.ndim == 3 and a.shape[2] == 3:
        kind = b"PF"
    elif a.ndim == 2:
        kind = b"Pf"
    else:
        raise ValueError(f"write_pfm: need (H, W) or (H, W, 3), got {a.shape}")
    buf = io.BytesIO()
    buf.write(kind + b"\n%d %d\n-1\n" % (a.shape[1], a.shape[0]))
    buf.write(np.ascontiguousarray(np.flipud(a)).tobytes())
    with atomic_path(path, overwrite) as tmp:
        tmp.write_bytes(buf.getvalue())
    return Path(path)


def read_depth(path: str | os.PathLike, scale: float = 1.0) -> np.ndarray:
    """Read a depth map (PFM, NPY, or 16-bit PNG times ``scale``) as float32 (H, W); invalid -> 0.

    Negative and non-finite values are treated as missing (set to 0) with one warning
    that counts them.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pfm":
        d = read_pfm(path)
    elif suffix == ".npy":
        if not path.is_file():
            raise DatasetError(f"{path}: depth file not found")
        try:
            d = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: not a readable .npy depth map ({e})") from None
    else:
        d = read_raw(path).astype(np.float32) * scale
    if d.ndim != 2:
        raise DatasetError(f"{path}: depth map must be one channel, got shape {d.shape}")
    d = d.astype(np.float32)
    bad = ~np.isfinite(d) | (d < 0)
    if bad.any():
        warnings.warn(f"{path}: {int(bad.sum())} negative or non-finite depth pixels ignored", stacklevel=2)
        d[bad] = 0
    return d
