"""Dataset loaders, one module per format, and file formats for images, depth and meshes.

Each format module exposes ``detect(path) -> bool`` and ``load(path, *, masks=None, **options)``;
:data:`FORMATS` is the registry, tried in order by :func:`detect_format`. Adding a format is
adding a module and one entry here.
"""

from __future__ import annotations

from pathlib import Path

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import DatasetError, InputError
from . import colmap, middlebury, native, nerf, rgbd
from .native import save_dataset

#: Format name -> module with ``detect`` and ``load``, in detection order.
FORMATS = {"native": native, "middlebury": middlebury, "nerf": nerf, "colmap": colmap, "rgbd": rgbd}


def detect_format(path: str | Path) -> str:
    """Name of the dataset format at ``path`` (a key of :data:`FORMATS`)."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder")
    for name, module in FORMATS.items():
        if module.detect(p):
            return name
    if p.is_file():
        raise DatasetError(f"{p}: not a dataset file (give the dataset folder)")
    hint = ""
    pair = [f for n in ("im2", "im6", "im0", "im1", "view1", "view5") for f in sorted(p.glob(f"{n}.*"))[:1]]
    if len(pair) >= 2:
        # a Middlebury stereo folder: rectified pairs are not calibrated multi-view datasets
        hint = (
            f"; it holds a rectified stereo pair: mvrecon stereo {pair[0]} {pair[1]} --max-disp D -o OUT "
            "(then mvrecon evaluate with --scale for the ground truth)"
        )
    raise DatasetError(
        f"{p}: no recognisable dataset (looked for scene.json, *_par.txt, transforms*.json, "
        f"a COLMAP images/ + sparse/ workspace, 7-Scenes frame-*.color.png){hint}"
    )


def load(
    path: str | Path,
    *,
    format: str | None = None,
    masks: str | Path | None = None,
    bbox=None,
    estimate_bbox: bool = True,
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
    estimate_bbox : bool
        When the dataset gives no box, estimate one now (:func:`mvrecon.bounds.ensure_bbox`:
        from masks, depth, sparse points or the cameras); ``ds.bbox_source`` says which.
    **options
        Format options: ``mask_threshold``, ``mask_dilate``, ``mask_erode`` (Middlebury),
        ``split``, ``background`` (NeRF), ``undistort`` (COLMAP), ``stride``,
        ``depth_scale``, ``max_depth`` (RGB-D).

    Returns
    -------
    Dataset
    """
    fmt = format or detect_format(path)
    if fmt not in FORMATS:
        raise InputError(f"unknown dataset format {fmt!r}; choose one of {', '.join(FORMATS)}")
    try:
        ds = FORMATS[fmt].load(path, masks=masks, **options)
    except TypeError as e:
        if "unexpected keyword" in str(e):
            raise InputError(f"option not understood by the {fmt} loader: {e}") from None
        raise
    except PermissionError as e:
        raise DatasetError(f"{e.filename}: permission denied") from None
    if bbox is not None:
        ds.set_bbox(bbox, "given")
    elif estimate_bbox:
        ensure_bbox(ds)
    return ds


__all__ = ["FORMATS", "detect_format", "load", "save_dataset"]
