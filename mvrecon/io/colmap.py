"""COLMAP models (sparse reconstructions and undistorted dense workspaces) via pycolmap.

A folder with ``images/`` and ``sparse/`` (or ``sparse/0/``). COLMAP puts the centre
of the top-left pixel at (0.5, 0.5): 0.5 is subtracted from the principal point.
Pinhole models load as they are; distorted models (SIMPLE_RADIAL, OPENCV, ...) are
undistorted on load into a pinhole camera with the same focal length and principal
point (``undistort=False`` refuses them instead). The bounding box is estimated from
the sparse points (robust percentiles).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.ndimage import map_coordinates

from ..camera import ROTATION_WARN, Camera, orthonormalize
from ..dataset import Dataset, View
from ..errors import DatasetError, InputError
from .images import image_size, read_image, read_mask
from .masks import mask_loader, masks_from_folder
from .paths import inside

PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")


def find_model(folder: Path) -> Path | None:
    """The sparse model folder of a COLMAP workspace (``sparse/0`` or ``sparse``), or None."""
    for cand in (folder / "sparse" / "0", folder / "sparse"):
        if any((cand / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return cand
    return None


#: COLMAP camera models that are not central perspective projections: no pinhole image can be made.
NON_PERSPECTIVE_MODELS = ("EQUIRECTANGULAR",)


def _pinhole_K(cam, where: str = "camera") -> np.ndarray:
    """The pinhole intrinsics (top-left pixel centre at 0) of a COLMAP camera: its own focal lengths and
    principal point, whatever the model's parameter order (pycolmap knows each model's)."""
    model = cam.model.name
    if model in NON_PERSPECTIVE_MODELS or not len(cam.focal_length_idxs()):
        raise DatasetError(
            f"{where}: camera model {model} is not a perspective projection; mvrecon needs pinhole cameras "
            "(re-run COLMAP with a perspective model such as SIMPLE_RADIAL or OPENCV)"
        )
    fx, fy = float(cam.focal_length_x), float(cam.focal_length_y)
    cx, cy = float(cam.principal_point_x), float(cam.principal_point_y)
    return np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]])


def _undistort_coords(cam, K: np.ndarray) -> np.ndarray:
    """For each pixel of the pinhole image, where to sample the distorted one: (2, H, W) row/col."""
    H, W = cam.height, cam.width
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    x = (uu.ravel() - K[0, 2]) / K[0, 0]
    y = (vv.ravel() - K[1, 2]) / K[1, 1]
    pts = np.column_stack([x, y, np.ones_like(x)])
    src = np.asarray(cam.img_from_cam(pts), dtype=np.float64) - 0.5  # COLMAP pixel centres at +0.5
    return np.stack([src[:, 1].reshape(H, W), src[:, 0].reshape(H, W)])


def load_colmap(
    path: str | Path,
    *,
    masks: str | Path | None = None,
    undistort: bool = True,
) -> Dataset:
    """Load a COLMAP workspace folder.

    Parameters
    ----------
    path : path
        Folder with ``images/`` and ``sparse/`` or ``sparse/0/``.
    masks : path, optional
        Folder of masks named like the images (or as COLMAP names them: the image's name plus ``.png``);
        resampled with the images when the model is undistorted.
    undistort : bool
        Undistort non-pinhole camera models on load (else refuse them).
    """
    import pycolmap

    path = Path(path)
    model = find_model(path)
    if model is None:
        raise DatasetError(f"{path}: no COLMAP model (sparse/cameras.bin or sparse/0/cameras.bin)")
    image_dir = path / "images"
    if not image_dir.is_dir():
        raise DatasetError(f"{path}: COLMAP workspace has no images/ folder")
    try:
        rec = pycolmap.Reconstruction(str(model))
    except Exception as e:  # pycolmap raises plain RuntimeError/ValueError on bad files
        raise DatasetError(f"{model}: cannot read COLMAP model ({e})") from None
    views = []
    cam_ids: list[int] = []
    worst = 0.0
    maps: dict[int, np.ndarray] = {}
    distorted = set()
    for iid in sorted(rec.images):
        im = rec.images[iid]
        if not getattr(im, "has_pose", True):
            continue
        pose = im.cam_from_world
        pose = pose() if callable(pose) else pose  # pycolmap 4.x: a method
        where = f"{model} image {im.name}"
        try:
            R, err = orthonormalize(pose.rotation.matrix(), where)
        except InputError as e:
            raise DatasetError(str(e)) from None
        worst = max(worst, err)
        cam = rec.cameras[im.camera_id]
        model_name = cam.model.name
        K = _pinhole_K(cam, where)
        if model_name not in PINHOLE_MODELS:
            if not undistort:
                raise DatasetError(
                    f"{model}: camera {im.camera_id} uses the distorted model {model_name}; undistort the "
                    "workspace (colmap image_undistorter --image_path images --input_path sparse/0 "
                    "--output_path dense) and load dense/, or load with undistort=True"
                )
            distorted.add(model_name)
            if im.camera_id not in maps:
                maps[im.camera_id] = _undistort_coords(cam, K)
        img_path = inside(image_dir, im.name, where)
        if not img_path.is_file():
            raise DatasetError(f"{where}: image file {img_path} not found")
        if image_size(img_path) != (cam.width, cam.height):
            w, h = image_size(img_path)
            raise DatasetError(
                f"{where}: image is {w}x{h} but camera {im.camera_id} says {cam.width}x{cam.height}; "
                "was the model made from resized images?"
            )
        try:
            camera = Camera(K, R, np.asarray(pose.translation), cam.width, cam.height)
        except InputError as e:
            raise DatasetError(f"{where}: {e}") from None
        views.append(View(im.name, camera, image=_loader(img_path, maps.get(im.camera_id))))
        cam_ids.append(im.camera_id)
    if not views:
        raise DatasetError(f"{model}: the model has no registered images")
    if worst > ROTATION_WARN:
        warnings.warn(f"{model}: rotations were off by up to {worst:.2g}; re-orthonormalised", stacklevel=2)
    if masks is not None:
        paths = masks_from_folder(masks, [v.name for v in views])
        for v, p, cam_id in zip(views, paths, cam_ids, strict=True):
            if p is not None:
                coords = maps.get(cam_id)
                v._sources["mask"] = mask_loader(p) if coords is None else _mask_undistorter(p, coords)
    pts = np.array([p.xyz for p in rec.points3D.values()]) if len(rec.points3D) else None
    ds = Dataset(
        views,
        root=path,
        format="colmap",
        mask_source=f"{masks} folder" if masks is not None else "none",
        points=pts,
    )
    ds.meta["model"] = str(model.relative_to(path))
    if distorted:
        ds.meta["undistorted"] = sorted(distorted)
    return ds


def _loader(p: Path, coords: np.ndarray | None):
    def load():
        img = read_image(p)
        if coords is None:
            return img
        if img.shape[:2] != coords.shape[1:]:
            raise DatasetError(
                f"{p}: image is {img.shape[1]}x{img.shape[0]}, the camera says {coords.shape[2]}x{coords.shape[1]}"
            )
        out = np.empty_like(img)
        for c in range(img.shape[2]):
            out[..., c] = map_coordinates(img[..., c], coords, order=1, mode="constant", cval=0.0)
        return out

    return load


def _mask_undistorter(p: Path, coords: np.ndarray):
    """A loader of mask ``p`` resampled into the pinhole image as the image is (nearest pixel)."""

    def load():
        m = read_mask(p)
        if m.shape != coords.shape[1:]:
            raise DatasetError(
                f"{p}: mask is {m.shape[1]}x{m.shape[0]}, the camera says {coords.shape[2]}x{coords.shape[1]}"
            )
        return map_coordinates(m.astype(np.uint8), coords, order=0, mode="constant", cval=0) > 0

    return load


def detect(p: Path) -> bool:
    """Whether ``p`` is a COLMAP workspace (``sparse/0`` or ``sparse`` with a model)."""
    return p.is_dir() and find_model(p) is not None


load = load_colmap
