"""Silhouette masks: from a folder of mask images, or the Middlebury threshold recipe."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

from ..errors import InputError
from .images import IMAGE_EXTENSIONS_READ, read_mask


@dataclass(frozen=True)
class MaskRecipe:
    """Threshold / dilate / erode silhouette extraction (Middlebury multi-view recipe).

    Luminance (ITU-R 601 weights) above ``threshold`` (values in 0..1), then a
    dilation by a disk of ``dilate`` pixels that closes dark shadows on the object,
    then an erosion by a disk of ``erode`` pixels, which leaves the silhouette
    ``dilate - erode`` pixels wider than the thresholded object: conservative, as
    a visual hull needs.
    """

    threshold: float = 0.19
    dilate: float = 10.0
    erode: float = 7.0

    def __post_init__(self) -> None:
        if not 0 <= self.threshold < 1:
            raise InputError(f"mask threshold must be in [0, 1) (got {self.threshold})")
        if self.dilate < 0 or self.erode < 0:
            raise InputError("mask dilate/erode radii must be >= 0 pixels")

    def __call__(self, image: np.ndarray) -> np.ndarray:
        return threshold_mask(image, self.threshold, self.dilate, self.erode)

    def describe(self, note: str = "") -> str:
        """One line for the dataset's mask source, with ``note`` (where the values came from) appended."""
        steps = f"luminance > {self.threshold:g}, dilate {self.dilate:g} px, erode {self.erode:g} px"
        return f"threshold recipe ({steps}{'; ' + note if note else ''})"


def threshold_mask(image: np.ndarray, threshold: float = 0.19, dilate: float = 10, erode: float = 7) -> np.ndarray:
    """Silhouette by luminance threshold, disk dilation then disk erosion.

    Parameters
    ----------
    image : (H, W, 3) or (H, W) float array in [0, 1]
    threshold : float
        Luminance threshold.
    dilate, erode : float
        Disk radii in pixels (a pixel is in the disk when its distance is <= the radius).

    Returns
    -------
    (H, W) bool
    """
    img = np.asarray(image, dtype=np.float32)
    lum = img @ np.array([0.2989, 0.5870, 0.1140], np.float32) if img.ndim == 3 else img
    m = lum > threshold
    # Morphology by Euclidean distance transforms: exact disks, cost independent of the radius.
    if dilate > 0 and m.any():
        m = distance_transform_edt(~m) <= dilate
    if erode > 0 and m.any() and not m.all():
        m = distance_transform_edt(m) > erode
    return m


def find_mask(mask_dir: Path, name: str) -> Path | None:
    """The mask file for image ``name`` in ``mask_dir``: same relative name, the name plus an image
    extension (COLMAP's ``image.jpg.png``), or the same stem with any image extension."""
    cands = [mask_dir / name, mask_dir / Path(name).name]
    cands += [mask_dir / f"{n}{ext}" for n in dict.fromkeys((name, Path(name).name)) for ext in IMAGE_EXTENSIONS_READ]
    stems = [mask_dir / Path(name).with_suffix(""), mask_dir / Path(name).stem]
    for c in cands:
        if c.is_file():
            return c
    for s in stems:
        for ext in IMAGE_EXTENSIONS_READ:
            for q in (s.with_name(s.name + ext), s.with_name(s.name + ".mask" + ext)):
                if q.is_file():
                    return q
    return None


def masks_from_folder(mask_dir: str | Path, names: list[str], label: str | None = None) -> list[Path | None]:
    """Mask paths for each image name; warns once, with the count, about views without one.

    ``label`` names the folder in messages (default ``--masks FOLDER``: the option that gave it).
    """
    mask_dir = Path(mask_dir)
    label = label or f"--masks {mask_dir}"
    if not mask_dir.is_dir():
        raise InputError(f"{label}: not a folder")
    found = [find_mask(mask_dir, n) for n in names]
    seen: dict[Path, str] = {}
    for n, f in zip(names, found, strict=True):
        if f is not None and f in seen:
            # one file for two views (a flat folder for views in subfolders): never what was meant
            raise InputError(
                f"{label}: mask {f.name} matches both {seen[f]!r} and {n!r}; put the masks in the views' "
                "subfolders (named like the images, relative to the dataset)"
            )
        if f is not None:
            seen[f] = n
    missing = sum(f is None for f in found)
    if missing == len(names):
        raise InputError(
            f"{label}: no mask matches any image name (e.g. {names[0]!r}: looked for the same name, the name "
            "plus an image extension, or the same stem with one)"
        )
    if missing:
        warnings.warn(
            f"{mask_dir}: {missing} of {len(names)} views have no mask; they are not used for silhouettes", stacklevel=3
        )
    return found


def mask_loader(path: Path):
    """A loader function for a mask file (for lazy views)."""
    return lambda: read_mask(path)
