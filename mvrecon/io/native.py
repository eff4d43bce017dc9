"""The native format: ``scene.json`` with ``images/``, ``masks/`` and ``depth/`` beside it.

Written by :func:`save_dataset` and by the synthetic scene generator; reading it back
gives identical cameras, images, masks and depth. Images exactly representable in 8
bits are PNG, others ``.npy`` float32; masks PNG; depth PFM (float32, exact).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..dataset import Dataset, View
from ..errors import DatasetError, InputError
from .atomic import atomic_dir
from .images import image_size, is_8bit, read_depth, read_image, write_image, write_pfm
from .masks import mask_loader, masks_from_folder
from .paths import inside

FORMAT = "mvrecon-dataset"
VERSION = 1


def _read_array_image(p: Path) -> np.ndarray:
    if p.suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise DatasetError(f"{p}: unreadable .npy image ({e})") from None
        return a.astype(np.float32)
    return read_image(p)


def load_native(path: str | Path, *, masks: str | Path | None = None) -> Dataset:
    """Load a native dataset (folder with ``scene.json``, or the file)."""
    path = Path(path)
    sj = path if path.is_file() else path / "scene.json"
    root = sj.parent
    try:
        meta = json.loads(sj.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{sj}: not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{sj}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DatasetError(f"{sj}: not an mvrecon dataset (format must be {FORMAT!r})")
    if not isinstance(meta.get("views"), list) or not meta["views"]:
        raise DatasetError(f"{sj}: needs a non-empty 'views' list")
    views = []
    for i, v in enumerate(meta["views"]):
        where = f"{sj} view {i}"
        if not isinstance(v, dict) or "image" not in v or "camera" not in v:
            raise DatasetError(f"{where}: each view needs 'image' and 'camera'")
        try:
            cam = Camera.from_dict(v["camera"])
        except (InputError, KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{where}: bad camera ({e})") from None
        img = inside(root, v["image"], where)
        if not img.is_file():
            raise DatasetError(f"{where}: image {img} not found")
        if img.suffix != ".npy" and image_size(img) != (cam.width, cam.height):
            w, h = image_size(img)
            raise DatasetError(f"{where}: image {img.name} is {w}x{h} but its camera says {cam.width}x{cam.height}")
        mask = depth = None
        if v.get("mask"):
            mp = inside(root, v["mask"], where)
            if not mp.is_file():
                raise DatasetError(f"{where}: mask {mp} not found")
            mask = mask_loader(mp)
        if v.get("depth"):
            dp = inside(root, v["depth"], where)
            if not dp.is_file():
                raise DatasetError(f"{where}: depth {dp} not found")
            depth = _depth_loader(dp)
        views.append(
            View(
                v.get("name", v["image"]),
                cam,
                image=_img_loader(img),
                mask=mask,
                depth=depth,
                mask_reliable=bool(v.get("mask_reliable", True)),
            )
        )
    if masks is not None:
        for view, p in zip(views, masks_from_folder(masks, [x.name for x in views]), strict=True):
            view._sources["mask"] = mask_loader(p) if p is not None else None
    gt = {}
    for k, rel in (meta.get("ground_truth") or {}).items():
        gt[k] = inside(root, rel, f"{sj} ground_truth.{k}") if isinstance(rel, str) else rel
    has_masks = any(v.has_mask for v in views)
    ds = Dataset(
        views,
        root=root,
        format="native",
        mask_source=(f"{masks} folder" if masks else meta.get("mask_source", "masks/ folder")) if has_masks else "none",
        ground_truth=gt,
        meta=meta.get("meta") or {},
    )
    if meta.get("bbox") is not None:
        try:
            ds.set_bbox(meta["bbox"], meta.get("bbox_source", "file (scene.json)"))
        except InputError as e:
            raise DatasetError(f"{sj}: bad bbox ({e})") from None
    return ds


def _img_loader(p: Path):
    return lambda: _read_array_image(p)


def _depth_loader(p: Path):
    return lambda: read_depth(p)


def save_dataset(
    ds: Dataset, directory: str | Path, *, overwrite: bool = False, extra: dict | None = None, format: str = "native"
) -> Path:
    """Write ``ds`` to ``directory`` (atomically: built aside, then renamed).

    Parameters
    ----------
    ds : Dataset
    directory : path
        Output folder; an existing one is replaced only with ``overwrite=True``.
    extra : dict, optional
        Files to copy in as ground truth, ``{"mesh": Path}``; written as ``ground_truth/<name>``.
    format : {"native", "middlebury"}
        ``native``: ``scene.json`` + images, masks, depth, round-tripping exactly. ``middlebury``: a
        ``*_par.txt`` folder with 8-bit PNGs, ``masks/``, the box in README.txt
        (:func:`mvrecon.io.middlebury.save_middlebury`; depth maps are not part of that format).
    """
    if format == "middlebury":
        from .middlebury import save_middlebury

        return save_middlebury(ds, directory, overwrite=overwrite, extra=extra)
    if format != "native":
        raise InputError(f"save_dataset: format must be 'native' or 'middlebury' (got {format!r})")
    out = Path(directory)
    with atomic_dir(out, overwrite) as tmp:
        for sub in ("images", "masks", "depth"):
            (tmp / sub).mkdir()
        entries = []
        used = set()
        for i, v in enumerate(ds.views):
            stem = v.stem
            if stem in used:
                stem = f"{stem}_{i}"
            used.add(stem)
            img = v.image
            if is_8bit(img):
                rel = f"images/{stem}.png"
                write_image(tmp / rel, img)
            else:
                rel = f"images/{stem}.npy"
                np.save(tmp / rel, img.astype(np.float32), allow_pickle=False)
            e = {"name": v.name, "image": rel, "camera": v.camera.to_dict(), "mask_reliable": v.mask_reliable}
            if v.mask is not None:
                e["mask"] = f"masks/{stem}.png"
                write_image(tmp / e["mask"], v.mask)
                e["mask_reliable"] = v._mask_reliable
            if v.depth is not None:
                e["depth"] = f"depth/{stem}.pfm"
                write_pfm(tmp / e["depth"], v.depth)
            entries.append(e)
        gt = {}
        files = {**{k: p for k, p in ds.ground_truth.items() if isinstance(p, Path) and p.is_file()}, **(extra or {})}
        if files:
            (tmp / "ground_truth").mkdir()
        for k, p in files.items():
            p = Path(p)
            dst = tmp / "ground_truth" / p.name
            shutil.copyfile(p, dst)
            gt[k] = f"ground_truth/{p.name}"
        for k, val in ds.ground_truth.items():
            if k not in gt and not isinstance(val, Path):
                gt[k] = val
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "views": entries,
            "mask_source": ds.mask_source,
            "ground_truth": gt,
            "meta": ds.meta,
        }
        if ds._bbox is not None:
            meta["bbox"] = [ds._bbox[0].tolist(), ds._bbox[1].tolist()]
            meta["bbox_source"] = ds._bbox_source
        (tmp / "scene.json").write_text(json.dumps(meta, indent=1))
    return out


def detect(p: Path) -> bool:
    """Whether ``p`` is a native dataset (``scene.json`` or a folder holding one)."""
    return p.name == "scene.json" if p.is_file() else (p / "scene.json").is_file()


load = load_native
