"""Views and datasets: calibrated images with optional masks and depth maps.

A :class:`View` holds a :class:`~mvrecon.camera.Camera` and loads its image, mask and
depth on first use (datasets of hundreds of views stay cheap to open). A
:class:`Dataset` is the list of views plus the working volume (bounding box) and
where each piece came from, which ``mvrecon info`` reports.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .camera import Camera
from .errors import DatasetError, InputError

ArraySource = np.ndarray | Callable[[], np.ndarray] | None


class View:
    """One calibrated view.

    Parameters
    ----------
    name : str
        Image path relative to the dataset root (``"dinoSR0001.png"``, ``"train/r_0.png"``).
    camera : Camera
    image, mask, depth : ndarray, callable or None
        The data, or a function that loads it on first access. ``image`` is float32
        (H, W, 3) in [0, 1]; ``mask`` bool (H, W); ``depth`` float32 (H, W), 0 = none.
    mask_reliable : bool
        False where the dataset says this view's silhouette is unusable.
    """

    def __init__(
        self,
        name: str,
        camera: Camera,
        *,
        image: ArraySource = None,
        mask: ArraySource = None,
        depth: ArraySource = None,
        mask_reliable: bool = True,
    ) -> None:
        self.name = name
        self.camera = camera
        self._sources = {"image": image, "mask": mask, "depth": depth}
        self._cache: dict[str, np.ndarray | None] = {}
        self._mask_reliable = bool(mask_reliable)

    def _get(self, key: str) -> np.ndarray | None:
        if key in self._cache:
            return self._cache[key]
        src = self._sources[key]
        value = src() if callable(src) else src
        if value is not None:
            value = self._check(key, value)
        self._cache[key] = value
        return value

    def _check(self, key: str, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a)
        h, w = self.camera.height, self.camera.width
        if a.shape[:2] != (h, w):
            raise DatasetError(
                f"{self.name}: {key} is {a.shape[1]}x{a.shape[0]} but the camera says {w}x{h}; "
                "check that the calibration belongs to these images"
            )
        if key == "image":
            a = a.astype(np.float32, copy=False)
            if a.ndim == 2:
                a = np.repeat(a[..., None], 3, axis=2)
            a = np.ascontiguousarray(a[..., :3])
        elif key == "mask":
            a = a.astype(bool, copy=False)
        else:
            a = a.astype(np.float32, copy=False)
        a.setflags(write=False)
        return a

    @property
    def image(self) -> np.ndarray:
        """float32 (H, W, 3) in [0, 1]."""
        img = self._get("image")
        if img is None:
            raise DatasetError(f"{self.name}: this view has no image")
        return img

    @property
    def mask(self) -> np.ndarray | None:
        """bool (H, W) silhouette (True = object), or None."""
        return self._get("mask")

    @property
    def depth(self) -> np.ndarray | None:
        """float32 (H, W) depth (camera z, scene units; 0 = no data), or None."""
        return self._get("depth")

    @property
    def has_mask(self) -> bool:
        """Whether a mask is available (without loading it)."""
        return self._sources["mask"] is not None

    @property
    def has_depth(self) -> bool:
        """Whether a depth map is available (without loading it)."""
        return self._sources["depth"] is not None

    @property
    def mask_reliable(self) -> bool:
        """False where the dataset marks this view's mask unusable (or there is none)."""
        return self._mask_reliable and self.has_mask

    @property
    def stem(self) -> str:
        """File-name-safe identifier of the view (its name without extension, '/' -> '_')."""
        return str(Path(self.name).with_suffix("")).replace("/", "_").replace("\\", "_")

    def release(self) -> None:
        """Forget loaded arrays (they are loaded again on next access)."""
        for k, src in self._sources.items():
            if callable(src):
                self._cache.pop(k, None)

    def __repr__(self) -> str:
        return f"View({self.name!r}, {self.camera!r})"


def as_bbox(bbox) -> tuple[np.ndarray, np.ndarray]:
    """``(min_xyz, max_xyz)`` from a pair of 3-vectors or 6 numbers, validated."""
    msg = "bbox must be (min_xyz, max_xyz) or 6 numbers x0 y0 z0 x1 y1 z1"
    try:
        lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in bbox)
    except (TypeError, ValueError):
        try:
            a = np.asarray(bbox, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(msg) from None
        if a.size != 6:
            raise InputError(msg) from None
        lo, hi = a[:3], a[3:]
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise InputError(f"bbox must be finite with max > min on every axis (got {lo.tolist()} {hi.tolist()})")
    return lo, hi


class Dataset:
    """A set of calibrated views with the working volume.

    Attributes
    ----------
    views : list of View
    root : Path or None
        Folder the dataset was read from.
    format : str
        ``"middlebury"``, ``"nerf"``, ``"colmap"``, ``"rgbd"``, ``"native"`` or ``"memory"``.
    mask_source : str
        Where the masks came from (``"masks/ folder"``, ``"threshold recipe ..."``, ...).
    ground_truth : dict
        For synthetic scenes: ``{"mesh": Path, ...}``.
    points : (N, 3) ndarray or None
        Sparse scene points (COLMAP), when known.
    """

    def __init__(
        self,
        views: Sequence[View],
        *,
        bbox=None,
        bbox_source: str | None = None,
        root: str | Path | None = None,
        format: str = "memory",
        mask_source: str = "none",
        ground_truth: dict | None = None,
        points: np.ndarray | None = None,
        meta: dict | None = None,
    ) -> None:
        self.views = list(views)
        if not self.views:
            raise DatasetError(f"{root or 'dataset'}: no views")
        self.root = Path(root) if root is not None else None
        self.format = format
        self.mask_source = mask_source
        self.ground_truth = dict(ground_truth or {})
        self.points = points
        self.meta = dict(meta or {})
        self._bbox = None
        self._bbox_source = None
        if bbox is not None:
            self.set_bbox(bbox, bbox_source or "given")

    def set_bbox(self, bbox, source: str = "given") -> None:
        """Set the working volume ``(min_xyz, max_xyz)``; ``None`` records that none could be found."""
        self._bbox = None if bbox is None else as_bbox(bbox)
        self._bbox_source = source

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Axis-aligned working volume ``(min_xyz, max_xyz)``, or None when unknown.

        Reading it never computes anything: estimation is the explicit step
        :func:`mvrecon.bounds.ensure_bbox`, which :func:`mvrecon.load` runs after loading.
        """
        return self._bbox

    @property
    def bbox_source(self) -> str:
        """Where :attr:`bbox` came from (``"file (README.txt)"``, ``"estimated from masks"``, ...)."""
        return self._bbox_source or "unknown"

    @property
    def bbox_known(self) -> bool:
        """Whether a box was given, read or estimated (or estimation was tried and recorded)."""
        return self._bbox_source is not None

    def __len__(self) -> int:
        return len(self.views)

    def __getitem__(self, i: int) -> View:
        return self.views[i]

    def __iter__(self):
        return iter(self.views)

    @property
    def cameras(self) -> list[Camera]:
        """The views' cameras."""
        return [v.camera for v in self.views]

    @property
    def centers(self) -> np.ndarray:
        """Camera centres, (N, 3)."""
        return np.array([v.camera.center for v in self.views])

    @property
    def up(self) -> np.ndarray:
        """Estimated world up direction (unit): the cameras' image-up axes, averaged.

        When they cancel out (rings with views rolled by 180 degrees, as Middlebury's), the
        normal of the plane through the camera centres, oriented by the majority of the cameras.
        """
        ups = np.array([-v.camera.R[1] for v in self.views])
        m = ups.mean(axis=0)
        if np.linalg.norm(m) > 0.5 or len(self.views) < 3:
            return m / max(np.linalg.norm(m), 1e-12)
        c = self.centers - self.centers.mean(axis=0)
        n = np.linalg.svd(c, full_matrices=False)[2][-1]
        return n if (ups @ n > 0).sum() >= len(ups) / 2 else -n

    def silhouette_views(self) -> list[View]:
        """Views whose masks are present and reliable."""
        return [v for v in self.views if v.mask_reliable]

    def subset(self, indices: Sequence[int]) -> Dataset:
        """A dataset of some of the views (same box and metadata)."""
        ds = Dataset(
            [self.views[i] for i in indices],
            root=self.root,
            format=self.format,
            mask_source=self.mask_source,
            ground_truth=self.ground_truth,
            points=self.points,
            meta=self.meta,
        )
        ds._bbox, ds._bbox_source = self._bbox, self._bbox_source
        return ds

    def view_index(self, name_or_index: str | int) -> int:
        """Index of a view given by index or by name/stem."""
        if isinstance(name_or_index, int | np.integer):
            i = int(name_or_index)
            if not -len(self.views) <= i < len(self.views):
                raise InputError(f"view index {i} out of range (dataset has {len(self.views)} views)")
            return i % len(self.views)
        for i, v in enumerate(self.views):
            if name_or_index in (v.name, v.stem):
                return i
        raise InputError(f"no view named {name_or_index!r}")

    def __repr__(self) -> str:
        return f"Dataset({self.format}, {len(self.views)} views, root={self.root})"
