"""RGB-D sequences in the Microsoft 7-Scenes layout.

``frame-XXXXXX.color.png`` (colour), ``frame-XXXXXX.depth.png`` (16-bit millimetres,
0 and 65535 = no reading), ``frame-XXXXXX.pose.txt`` (4x4 camera-to-world), and
``camera-intrinsics.txt`` (3x3 K, in the folder or its parent; without it, 7-Scenes'
published Kinect intrinsics, with a warning). Depth is converted to metres; poses to
world-to-camera. K is used as given. A scene folder's ``seq-*`` sequences load together.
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


def find_frames_dirs(folder: Path) -> list[Path]:
    """The folders holding ``frame-*.color.png``: the folder itself or ``frames/``, else every ``seq-*``
    in it that has frames (a 7-Scenes scene: its sequences share one world frame)."""

    def has_frames(d: Path) -> bool:
        return d.is_dir() and any(_FRAME.match(p.name) for p in d.iterdir())

    for cand in (folder, folder / "frames"):
        if has_frames(cand):
            return [cand]
    return [d for d in sorted(folder.glob("seq-*")) if has_frames(d)]


#: The intrinsics 7-Scenes publishes for its Kinect (640x480 colour and depth, registered), used when a
#: sequence comes without ``camera-intrinsics.txt`` (the original release ships none).
SEVEN_SCENES_K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])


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
        Folder of frames, or a folder with ``frames/`` in it, or a scene folder whose ``seq-*``
        sequences (all of those with frames, in one world frame) are loaded together.
    depth_scale : float
        Metres per depth unit (7-Scenes: millimetres, 0.001).
    stride : int
        Use every ``stride``-th frame.
    max_depth : float, optional
        Readings beyond this (metres) are dropped.
    """
    path = Path(path)
    frames_dirs = find_frames_dirs(path)
    if not frames_dirs:
        raise DatasetError(f"{path}: no frame-*.color.png files (in the folder, frames/ or seq-*/)")
    if stride < 1:
        raise InputError(f"stride must be >= 1 (got {stride})")
    views = []
    worst = 0.0
    for frames_dir in frames_dirs:
        stems = sorted({m.group(1): m.group(2) for p in frames_dir.iterdir() if (m := _FRAME.match(p.name))}.items())
        K, intr = _intrinsics(
            path, frames_dir, frames_dirs, image_size(frames_dir / f"{stems[0][0]}.color.{stems[0][1]}")
        )
        for stem, ext in stems[::stride]:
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
        warnings.warn(f"{path}: pose rotations were off by up to {worst:.2g}; re-orthonormalised", stacklevel=2)
    if masks is not None:
        for v, p in zip(views, masks_from_folder(masks, [v.name for v in views]), strict=True):
            if p is not None:
                v._sources["mask"] = mask_loader(p)
    ds = Dataset(views, root=path, format="rgbd", mask_source=f"{masks} folder" if masks else "none")
    if len(frames_dirs) > 1:
        ds.meta["sequences"] = [d.name for d in frames_dirs]
    return ds


def _intrinsics(path: Path, frames_dir: Path, siblings: list[Path], size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """K of a sequence from ``camera-intrinsics.txt`` beside or above its frames, or in a sibling sequence
    (a scene has one camera), else 7-Scenes' published one for 640x480 images."""
    for cand in (frames_dir, frames_dir.parent, path, *siblings):
        if (cand / "camera-intrinsics.txt").is_file():
            intr = cand / "camera-intrinsics.txt"
            return read_matrix(intr, (3, 3)), str(intr)
    if size != (640, 480):
        raise DatasetError(
            f"{frames_dir}: no camera-intrinsics.txt beside or above the frames, and the images are "
            f"{size[0]}x{size[1]}, not 7-Scenes' 640x480: write the camera's 3x3 K into camera-intrinsics.txt"
        )
    warnings.warn(
        f"{frames_dir}: no camera-intrinsics.txt beside or above the frames; using 7-Scenes' published Kinect "
        "intrinsics (fx = fy = 585, cx = 320, cy = 240); write the file (3x3 K) if the camera differs",
        stacklevel=3,
    )
    return SEVEN_SCENES_K.copy(), "7-Scenes' published intrinsics"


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
    return p.is_dir() and bool(find_frames_dirs(p))


load = load_rgbd
