"""NeRF / Blender ``transforms*.json`` datasets.

Intrinsics from ``camera_angle_x`` (horizontal field of view) or ``fl_x/fl_y/cx/cy/w/h``
(per frame values win over the file's); ``transform_matrix`` is camera-to-world in
the OpenGL convention (camera looks along -z, y up), converted here to the project's
world-to-camera convention (looks along +z, y down). These formats put the centre of
the top-left pixel at (0.5, 0.5), so 0.5 is subtracted from the principal point. An
alpha channel gives the mask; the colour is composited over ``background``.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from ..camera import ROTATION_WARN, Camera, orthonormalize
from ..dataset import Dataset, View
from ..errors import DatasetError, InputError
from .images import image_size, read_image_rgba
from .masks import mask_loader, masks_from_folder
from .paths import inside, with_image_extension

#: OpenGL camera axes (x right, y up, looking down -z) to OpenCV's (x right, y down, +z).
GL_TO_CV = np.diag([1.0, -1.0, -1.0])


def find_transforms(folder: Path, split: str = "train") -> Path | None:
    """The transforms file of ``split`` in ``folder`` (``transforms.json`` when alone)."""
    files = sorted(folder.glob("transforms*.json"))
    if not files:
        return None
    if len(files) == 1:
        return files[0]
    for f in files:
        if f.stem == f"transforms_{split}":
            return f
    plain = folder / "transforms.json"
    if plain in files:
        return plain
    raise DatasetError(
        f"{folder}: several transforms files ({', '.join(f.name for f in files)}) and none for split {split!r}"
    )


def _num(d: dict, key: str, where: str) -> float | None:
    if key not in d:
        return None
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {key} must be a number (got {d[key]!r})") from None
    if not math.isfinite(v):
        raise DatasetError(f"{where}: {key} is not finite")
    return v


def load_nerf(
    path: str | Path,
    *,
    split: str = "train",
    masks: str | Path | None = None,
    background: float = 0.0,
) -> Dataset:
    """Load a NeRF/Blender dataset (folder or ``transforms*.json`` file).

    Parameters
    ----------
    path : path
    split : str
        Which ``transforms_<split>.json`` to read when several exist.
    masks : path, optional
        Folder of masks named like the images (wins over the alpha channel).
    background : float
        Grey level the RGBA images are composited over (0 = black).
    """
    path = Path(path)
    tf = path if path.is_file() else find_transforms(path, split)
    if tf is None:
        raise DatasetError(f"{path}: no transforms*.json")
    root = tf.parent
    try:
        meta = json.loads(tf.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{tf}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
        raise DatasetError(f"{tf}: needs a non-empty 'frames' list")
    frames = meta["frames"]
    names, cams, paths = [], [], []
    worst = 0.0
    for i, fr in enumerate(frames):
        where = f"{tf} frame {i}"
        if not isinstance(fr, dict) or "file_path" not in fr or "transform_matrix" not in fr:
            raise DatasetError(f"{where}: each frame needs 'file_path' and 'transform_matrix'")
        img = with_image_extension(inside(root, fr["file_path"], where), where)
        try:
            c2w = np.asarray(fr["transform_matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"{where}: transform_matrix must be a 4x4 (or 3x4) list of numbers") from None
        if c2w.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(c2w)):
            raise DatasetError(f"{where}: transform_matrix must be a finite 4x4 matrix (got shape {c2w.shape})")
        try:
            Rc2w, err = orthonormalize(c2w[:3, :3], where)
        except InputError as e:
            raise DatasetError(str(e)) from None
        worst = max(worst, err)
        R = (Rc2w @ GL_TO_CV).T
        t = -R @ c2w[:3, 3]
        W, H = image_size(img)
        merged = {**meta, **fr}
        w = _num(merged, "w", where)
        h = _num(merged, "h", where)
        if (w is not None and int(w) != W) or (h is not None and int(h) != H):
            raise DatasetError(f"{where}: image {img.name} is {W}x{H} but the file says {w:g}x{h:g}")
        fx = _num(merged, "fl_x", where)
        fy = _num(merged, "fl_y", where)
        if fx is None:
            ang = _num(merged, "camera_angle_x", where)
            if ang is None:
                raise DatasetError(f"{where}: needs camera_angle_x or fl_x")
            if not 0 < ang < math.pi:
                raise DatasetError(f"{where}: camera_angle_x must be in (0, pi) radians (got {ang})")
            fx = 0.5 * W / math.tan(0.5 * ang)
        if fy is None:
            ang_y = _num(merged, "camera_angle_y", where)
            fy = 0.5 * H / math.tan(0.5 * ang_y) if ang_y else fx
        cx = _num(merged, "cx", where)
        cy = _num(merged, "cy", where)
        cx = (W / 2 if cx is None else cx) - 0.5
        cy = (H / 2 if cy is None else cy) - 0.5
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
        try:
            cams.append(Camera(K, R, t, W, H))
        except InputError as e:
            raise DatasetError(f"{where}: {e}") from None
        names.append(str(img.relative_to(root.resolve())))
        paths.append(img)
    if worst > ROTATION_WARN:
        warnings.warn(f"{tf}: rotations were off by up to {worst:.2g}; re-orthonormalised", stacklevel=2)
    mask_paths = masks_from_folder(masks, names) if masks is not None else None
    views = []
    has_alpha = False
    for i, (name, cam, p) in enumerate(zip(names, cams, paths, strict=True)):
        loader = _RGBA(p, background)
        if mask_paths is not None:
            mask = mask_loader(mask_paths[i]) if mask_paths[i] is not None else None
        else:
            mask = loader.mask if _has_alpha(p) else None
            has_alpha |= mask is not None
        views.append(View(name, cam, image=loader.image, mask=mask))
    source = f"{masks} folder" if masks is not None else ("alpha channel" if has_alpha else "none")
    ds = Dataset(views, root=root, format="nerf", mask_source=source)
    ds.meta["transforms"] = tf.name
    return ds


def _has_alpha(p: Path) -> bool:
    from PIL import Image

    with Image.open(p) as im:
        return im.mode in ("RGBA", "LA", "PA") or "transparency" in im.info


class _RGBA:
    """Reads an RGBA file and serves the composited colour and the alpha mask.

    The View caches what it asks for, so this keeps nothing but the alpha of a file
    whose colour was already handed out.
    """

    def __init__(self, path: Path, background: float) -> None:
        self.path, self.background = path, background
        self._alpha = None

    def image(self):
        rgb, alpha = read_image_rgba(self.path)
        if alpha is not None:
            rgb = rgb * alpha[..., None] + self.background * (1 - alpha[..., None])
        self._alpha = alpha
        return rgb.astype(np.float32)

    def mask(self):
        a = self._alpha
        if a is None:
            a = read_image_rgba(self.path)[1]
        self._alpha = None
        return None if a is None else a > 0.5


def detect(p: Path) -> bool:
    """Whether ``p`` is a NeRF / Blender dataset (``transforms*.json`` or a folder with one)."""
    if p.is_file():
        return p.name.startswith("transforms") and p.suffix == ".json"
    return any(p.glob("transforms*.json"))


load = load_nerf
