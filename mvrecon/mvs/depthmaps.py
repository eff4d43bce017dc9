"""Depth maps of every view, and the depth-folder format (``mvrecon depth`` writes it, ``mvrecon fuse`` reads it).

A depth folder holds ``<view stem>.pfm`` (depth in scene units, 0 / non-finite = none),
``<view stem>.conf.pfm`` (confidence in [0, 1]) and ``depth.json`` (the dataset, each view's
files, size and neighbours, the options and the versions).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..dataset import Dataset
from ..errors import DatasetError, InputError
from ..io.atomic import atomic_dir
from ..io.images import read_depth, read_pfm, write_pfm
from ..versions import versions
from .neighbors import select_neighbors
from .plane_sweep import SweepOptions, plane_sweep

__all__ = ["DepthResult", "compute_depths", "read_depths", "write_depths"]


@dataclass
class DepthResult:
    """Per-view depth and confidence maps, with the neighbours used for consistency checks."""

    depths: list[np.ndarray]
    confs: list[np.ndarray]
    neighbors: list[list[int]]
    options: dict = field(default_factory=dict)
    seconds: float = 0.0


def compute_depths(
    ds: Dataset,
    *,
    planes: int | None = None,
    neighbors: int | None = None,
    cost: str | None = None,
    window: int | None = None,
    progress: bool = True,
    options: SweepOptions | None = None,
) -> DepthResult:
    """Plane-sweep depth and confidence for every view (:func:`mvrecon.mvs.plane_sweep.plane_sweep`).

    ``options`` (:class:`~mvrecon.mvs.plane_sweep.SweepOptions`) gives every sweep option;
    ``planes``, ``neighbors``, ``cost`` and ``window`` replace its fields (defaults 128, 4, "sad", 5).
    ``neighbors`` must be a count here: each view picks its own.
    """
    given = {k: v for k, v in (("planes", planes), ("neighbors", neighbors), ("cost", cost), ("window", window)) if v}
    o = replace(options, **given) if options is not None else SweepOptions(**given)
    if not isinstance(o.neighbors, int):
        raise InputError("compute_depths: neighbors must be a number of views (each view picks its own)")
    t = time.perf_counter()
    depths, confs, nbrs = [], [], []
    for i in tqdm(range(len(ds)), desc="plane sweep", unit="view", disable=not progress):
        nb = select_neighbors(ds, i, o.neighbors)
        if not nb:
            v = ds.views[i]
            depths.append(np.zeros((v.camera.height, v.camera.width), np.float32))
            confs.append(np.zeros_like(depths[-1]))
            nbrs.append([])
            continue
        d, c = plane_sweep(ds, i, options=replace(o, neighbors=nb), return_confidence=True)
        depths.append(d)
        confs.append(c)
        nbrs.append(select_neighbors(ds, i, max(6, o.neighbors)))
        ds.views[i].release()
    opts = dict(planes=o.planes, neighbors=o.neighbors, cost=o.cost, window=o.window)
    opts.update((k, v) for k, v in asdict(o).items() if k not in opts)
    return DepthResult(depths, confs, nbrs, opts, time.perf_counter() - t)


def write_depths(
    ds: Dataset, res: DepthResult, out: str | Path, overwrite: bool = False, extra: dict[str, str] | None = None
) -> Path:
    """Write a depth folder (``<stem>.pfm``, ``<stem>.conf.pfm``, ``depth.json``), atomically.

    ``extra`` maps further file names to their text (``run.json``): written inside the folder
    before it is swapped in, so the folder appears complete or not at all.
    """
    out = Path(out)
    with atomic_dir(out, overwrite) as tmp:
        entries = []
        for v, d, c, nb in zip(ds.views, res.depths, res.confs, res.neighbors, strict=True):
            write_pfm(tmp / f"{v.stem}.pfm", d)
            write_pfm(tmp / f"{v.stem}.conf.pfm", c)
            entries.append(
                {
                    "view": v.name,
                    "depth": f"{v.stem}.pfm",
                    "confidence": f"{v.stem}.conf.pfm",
                    "width": v.camera.width,
                    "height": v.camera.height,
                    "neighbors": nb,
                }
            )
        meta = {
            "dataset": str(ds.root) if ds.root else None,
            "views": entries,
            "options": res.options,
            "seconds": res.seconds,
            "versions": versions(),
        }
        (tmp / "depth.json").write_text(json.dumps(meta, indent=1))
        for name, text in (extra or {}).items():
            (tmp / name).write_text(text)
    return out


def read_depths(ds: Dataset, folder: str | Path) -> DepthResult:
    """Read a depth folder written by ``mvrecon depth``; refuse one that does not match the dataset's views."""
    folder = Path(folder)
    meta_p = folder / "depth.json"
    if not meta_p.is_file():
        raise DatasetError(f"{folder}: no depth.json (write depth folders with `mvrecon depth`)")
    try:
        meta = json.loads(meta_p.read_text())
        entries = meta["views"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise DatasetError(f"{meta_p}: not a depth manifest ({e})") from None
    by_name = {e.get("view"): e for e in entries if isinstance(e, dict)}
    missing = [v.name for v in ds.views if v.name not in by_name]
    if missing:
        raise DatasetError(
            f"{folder}: no depth map for {len(missing)} of the dataset's {len(ds)} views "
            f"(e.g. {missing[0]!r}); was it made from this dataset?"
        )
    depths, confs, nbrs = [], [], []
    for v in ds.views:
        e = by_name[v.name]
        d = read_depth(folder / Path(e["depth"]).name)
        if d.shape != (v.camera.height, v.camera.width):
            raise DatasetError(
                f"{folder / e['depth']}: depth map is {d.shape[1]}x{d.shape[0]}, view {v.name} is "
                f"{v.camera.width}x{v.camera.height}"
            )
        c_p = folder / Path(e.get("confidence", "")).name
        c = read_pfm(c_p) if e.get("confidence") and c_p.is_file() else np.ones_like(d)
        depths.append(d)
        confs.append(np.nan_to_num(c, nan=0.0))
        nbrs.append([int(i) for i in e.get("neighbors", []) if 0 <= int(i) < len(ds)])
    return DepthResult(depths, confs, nbrs, meta.get("options", {}))
