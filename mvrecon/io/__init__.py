"""Dataset loaders, one module per format, and file formats for images, depth and meshes."""

from __future__ import annotations

from pathlib import Path

from ..dataset import Dataset
from ..errors import DatasetError, InputError
from .colmap import find_model, load_colmap
from .middlebury import find_par_file, load_middlebury
from .native import load_native, save_dataset
from .nerf import load_nerf
from .rgbd import find_frames_dir, load_rgbd

FORMATS = ("native", "middlebury", "nerf", "colmap", "rgbd")


def detect_format(path: str | Path) -> str:
    """Name of the dataset format at ``path`` (see :data:`FORMATS`)."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder")
    if p.is_file():
        if p.name == "scene.json":
            return "native"
        if p.name.endswith("_par.txt"):
            return "middlebury"
        if p.name.startswith("transforms") and p.suffix == ".json":
            return "nerf"
        raise DatasetError(f"{p}: not a dataset file (give the dataset folder)")
    if (p / "scene.json").is_file():
        return "native"
    if find_par_file(p) is not None:
        return "middlebury"
    if any(p.glob("transforms*.json")):
        return "nerf"
    if find_model(p) is not None:
        return "colmap"
    if find_frames_dir(p) is not None:
        return "rgbd"
    raise DatasetError(
        f"{p}: no recognisable dataset (looked for scene.json, *_par.txt, transforms*.json, "
        "a COLMAP images/ + sparse/ workspace, 7-Scenes frame-*.color.png)"
    )


def load(
    path: str | Path,
    *,
    format: str | None = None,
    masks: str | Path | None = None,
    bbox=None,
    **options,
) -> Dataset:
    """Load a dataset of calibrated views, detecting its format.

    Parameters
    ----------
    path : path
        Dataset folder (or its manifest file).
    format : str, optional
        Force one of :data:`FORMATS`.
    masks : path, optional
        Folder of masks named like the images (any format).
    bbox : (min_xyz, max_xyz) or 6 numbers, optional
        Working volume; overrides the dataset's own or the estimate.
    **options
        Format options: ``mask_threshold``, ``mask_dilate``, ``mask_erode`` (Middlebury),
        ``split``, ``background`` (NeRF), ``undistort`` (COLMAP), ``stride``,
        ``depth_scale``, ``max_depth`` (RGB-D).

    Returns
    -------
    Dataset
    """
    fmt = format or detect_format(path)
    loaders = {
        "native": load_native,
        "middlebury": load_middlebury,
        "nerf": load_nerf,
        "colmap": load_colmap,
        "rgbd": load_rgbd,
    }
    if fmt not in loaders:
        raise InputError(f"unknown dataset format {fmt!r}; choose one of {', '.join(FORMATS)}")
    try:
        ds = loaders[fmt](path, masks=masks, **options)
    except TypeError as e:
        if "unexpected keyword" in str(e):
            raise InputError(f"option not understood by the {fmt} loader: {e}") from None
        raise
    except PermissionError as e:
        raise DatasetError(f"{e.filename}: permission denied") from None
    if bbox is not None:
        ds.set_bbox(bbox, "given")
    return ds


__all__ = ["FORMATS", "detect_format", "load", "save_dataset"]
