"""RGB-D sequences in the Microsoft 7-Scenes layout.

``frame-XXXXXX.color.png`` (colour), ``frame-XXXXXX.depth.png`` (16-bit millimetres,
0 and 65535 = no reading), ``frame-XXXXXX.pose.txt`` (4x4 camera-to-world), and
``camera-intrinsics.txt`` (3x3 K, in the folder or its parent). Depth is converted
to metres; poses to world-to-camera. K is used as given.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..camera import ROTATION_WARN, Camera, orthonormalize
from ..dataset import Dataset, View
from ..errors import DatasetError, InputError
from .images import image_size, read_image, read_raw
from .masks import mask_loader, masks_from_folder

_FRAME = re.compile(r"^(frame-\d+)\.color\.(png|jpg)$")


def find_frames_dir(folder: Path) -> Path | None:
    """The folder holding ``frame-*.color.png`` (the folder itself, ``frames/`` or a ``seq-*``)."""
    for cand in [folder, folder / "frames", *sorted(folder.glob("seq-*"))]:
        if cand.is_dir() and any(_FRAME.match(p.name) for p in cand.iterdir()):
            return cand
    return None


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """Whitespace-separated numbers of a small text matrix, checked for shape and finiteness."""
    try:
        vals = [float(x) for x in path.read_text().split()]
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read ({e})") from None
    except ValueError:
        raise DatasetError(f"{path}: contains a field that is not a number") from None
    if len(vals) != shape[0] * shape[1]:
        raise DatasetError(f"{path}: expected {shape[0]}x{shape[1]} numbers, found {len(vals)}")
    m = np.array(vals).reshape(shape)
    if not np.all(np.isfinite(m)):
        raise DatasetError(f"{path}: non-finite numbers")
    return m


def load_rgbd(
    path: str | Path,
    *,
    masks: str | Path | None = None,
    depth_scale: float = 0.001,
    stride: int = 1,
    max_depth: float | None = None,
) -> Dataset:
    """Load a 7-Scenes-style RGB-D sequence.

    Parameters
    ----------
    path : path
        Folder of frames (or a folder with ``frames/`` / ``seq-*`` in it).
    depth_scale : float
        Metres per depth unit (7-Scenes: millimetres, 0.001).
    stride : int
        Use every ``stride``-th frame.
    max_depth : float, optional
        Readings beyond this (metres) are dropped.
    """
    path = Path(path)
    frames_dir = find_frames_dir(path)
    if frames_dir is None:
        raise DatasetError(f"{path}: no frame-*.color.png files")
    if stride < 1:
        raise InputError(f"stride must be >= 1 (got {stride})")
    intr = None
    for cand in (frames_dir, frames_dir.parent, path):
        if (cand / "camera-intrinsics.txt").is_file():
            intr = cand / "camera-intrinsics.txt"
            break
    if intr is None:
        raise DatasetError(f"{path}: camera-intrinsics.txt not found (3x3 K, beside or above the frames)")
    K = read_matrix(intr, (3, 3))
    stems = sorted({m.group(1): m.group(2) for p in frames_dir.iterdir() if (m := _FRAME.match(p.name))}.items())
    stems = stems[::stride]
    views = []
    worst = 0.0
    for stem, ext in stems:
        color = frames_dir / f"{stem}.color.{ext}"
        depth = frames_dir / f"{stem}.depth.png"
        pose_f = frames_dir / f"{stem}.pose.txt"
        if not pose_f.is_file():
            raise DatasetError(f"{pose_f}: pose file missing for {color.name}")
        c2w = read_matrix(pose_f, (4, 4))
        try:
            Rc2w, err = orthonormalize(c2w[:3, :3], str(pose_f))
        except InputError as e:
            raise DatasetError(str(e)) from None
        worst = max(worst, err)
        R = Rc2w.T
        w, h = image_size(color)
        try:
            cam = Camera(K, R, -R @ c2w[:3, 3], w, h)
        except InputError as e:
            raise DatasetError(f"{intr}: {e}") from None
        dl = _depth_loader(depth, depth_scale, max_depth) if depth.is_file() else None
        views.append(View(str(color.relative_to(path)), cam, image=_color_loader(color), depth=dl))
    if worst > ROTATION_WARN:
        warnings.warn(f"{frames_dir}: pose rotations were off by up to {worst:.2g}; re-orthonormalised", stacklevel=2)
    if masks is not None:
        for v, p in zip(views, masks_from_folder(masks, [v.name for v in views]), strict=True):
            if p is not None:
                v._sources["mask"] = mask_loader(p)
    return Dataset(views, root=path, format="rgbd", mask_source=f"{masks} folder" if masks else "none")


def _color_loader(p: Path):
    return lambda: read_image(p)


def _depth_loader(p: Path, scale: float, max_depth: float | None):
    def load():
        raw = read_raw(p)
        if raw.ndim != 2:
            raise DatasetError(f"{p}: depth image must have one channel")
        d = raw.astype(np.float32) * np.float32(scale)
        d[(raw == 0) | (raw == 65535)] = 0
        if max_depth is not None:
            d[d > max_depth] = 0
        return d

    return load


def detect(p: Path) -> bool:
    """Whether ``p`` is a 7-Scenes style RGB-D sequence (``frame-XXXXXX.color.png`` files)."""
    return p.is_dir() and find_frames_dir(p) is not None


load = load_rgbd
