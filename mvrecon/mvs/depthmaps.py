"""Depth maps of every view, and the depth-folder format (``mvrecon depth`` writes it, ``mvrecon fuse`` reads it).

A depth folder holds, per view:

- ``<view stem>.pfm``: depth (camera z) in scene units, (H, W), 0 / non-finite = none;
- ``<view stem>.conf.pfm``: confidence in [0, 1], (H, W);
- ``<view stem>.normal.pfm`` (methods that give normals: PatchMatch): the surface normal, (H, W, 3),
  unit vectors in the view's camera frame (x right, y down, z forward, as :class:`~mvrecon.camera.Camera`),
  facing the camera (negative z component); (0, 0, 0) where there is no depth (read back as 0 where a
  file holds NaN);

and ``depth.json`` (the dataset, each view's files (``depth``, ``confidence`` and, when the folder has
normals, ``normal``), size and neighbours, the options and the versions). Folders without normals (plane
sweep, or written before normals were kept) read as before: their result's ``normals`` is None.

Each file is written atomically, companions first (confidence, normal, then depth), so a depth file
that exists always has its companions beside it.

Maps are streamed: :func:`compute_depths` writes each view's maps to a folder as soon as they are
computed, and :class:`DepthMaps` reads them back one at a time on access, so the memory of the
depth stage (and of the fusion that reads its folder) does not grow with the number of views.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..dataset import Dataset, View
from ..errors import DatasetError, InputError
from ..io.atomic import atomic_dir
from ..io.images import read_depth, read_pfm, write_pfm
from ..versions import versions
from .neighbors import select_neighbors
from .plane_sweep import SweepOptions, plane_sweep

__all__ = [
    "NORMAL_SUFFIX",
    "DepthMaps",
    "DepthResult",
    "compute_depths",
    "depth_manifest",
    "fill_depth_folder",
    "read_depths",
    "sweep_view",
    "write_depths",
    "write_view_maps",
]

#: Maps a :class:`DepthMaps` keeps after reading (the consistency filter reads a view's
#: neighbours, which on a ring are the views just before and after it).
CACHE_MAPS = 8

#: File-name suffix of a view's normal map (``<stem>.normal.pfm``).
NORMAL_SUFFIX = ".normal.pfm"

KINDS = ("depth", "confidence", "normal")


class DepthMaps(Sequence):
    """Depth, confidence or normal maps of a folder, read from disk on access (a read-only-list look-alike).

    Parameters
    ----------
    folder : path
    files : list of str
        One file name per view (``None``: no file, e.g. a confidence the folder lacks: ones).
    shapes : list of (H, W)
        Each view's size (checked on read).
    kind : {"depth", "confidence", "normal"}
        Depth maps are sanitised (:func:`mvrecon.io.images.read_depth`); confidences have NaN set to 0;
        normal maps are (H, W, 3) with non-finite values set to 0 (no normal).

    Assigning ``maps[i] = array`` writes that file (atomically), so code that edits a result's
    maps keeps working.
    """

    def __init__(self, folder: str | Path, files: list[str | None], shapes: list[tuple[int, int]], kind: str) -> None:
        self.folder = Path(folder)
        self.files = list(files)
        self.shapes = [tuple(int(s) for s in sh) for sh in shapes]
        if kind not in KINDS:
            raise InputError(f"DepthMaps: kind must be one of {', '.join(KINDS)} (got {kind!r})")
        self.kind = kind
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def __len__(self) -> int:
        return len(self.files)

    def __getstate__(self) -> dict:
        # sent to workers as file names: they read the maps themselves, no cached array travels
        return {**self.__dict__, "_cache": OrderedDict()}

    def _read(self, i: int) -> np.ndarray:
        name = self.files[i]
        if name is None:
            return np.ones(self.shapes[i], np.float32)
        p = self.folder / name
        if self.kind == "depth":
            a = read_depth(p)
        elif self.kind == "normal":
            a = np.nan_to_num(read_pfm(p), nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32, copy=False)
        else:
            a = np.nan_to_num(read_pfm(p), nan=0.0).astype(np.float32, copy=False)
        channels = 3 if self.kind == "normal" else 1
        if a.shape[:2] != self.shapes[i] or (a.shape[2] if a.ndim == 3 else 1) != channels:
            h, w = self.shapes[i]
            c = a.shape[2] if a.ndim == 3 else 1
            raise DatasetError(
                f"{p}: {self.kind} map is {a.shape[1]}x{a.shape[0]}x{c}, its view needs {w}x{h}x{channels}"
            )
        return a

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        i = range(len(self))[i]  # negative indices and the IndexError of a list
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        a = self._read(i)
        a.setflags(write=False)  # a cached map is shared between readers: edit a copy
        self._cache[i] = a
        while len(self._cache) > CACHE_MAPS:
            self._cache.popitem(last=False)
        return a

    def __setitem__(self, i: int, value: np.ndarray) -> None:
        i = range(len(self))[i]
        name = self.files[i]
        if name is None:
            raise InputError(f"{self.folder}: view {i} has no {self.kind} file to replace")
        write_pfm(self.folder / name, np.asarray(value, np.float32))
        self._cache.pop(i, None)

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self[i]


@dataclass
class DepthResult:
    """Per-view depth, confidence and (when the method gives them) normal maps, with the neighbours
    used for consistency checks.

    ``depths``, ``confs`` and ``normals`` are lists of arrays or, for streamed results
    (:func:`compute_depths`, :func:`read_depths`), :class:`DepthMaps` that read each map from
    ``folder`` on access. ``normals`` ((H, W, 3) per view, camera frame, 0 where no depth: the
    module docstring's convention) is None when the method gives none (plane sweep).
    """

    depths: Sequence[np.ndarray]
    confs: Sequence[np.ndarray]
    neighbors: list[list[int]]
    options: dict = field(default_factory=dict)
    seconds: float = 0.0
    folder: Path | None = None
    normals: Sequence[np.ndarray] | None = None
    #: Keeps a private temporary folder alive as long as the result (removed with it).
    _scratch: object = field(default=None, repr=False, compare=False)


def _shapes(ds: Dataset) -> list[tuple[int, int]]:
    return [(v.camera.height, v.camera.width) for v in ds.views]


def streamed(
    ds: Dataset,
    folder: str | Path,
    neighbors: list[list[int]],
    options: dict,
    seconds: float,
    normals: bool = False,
) -> DepthResult:
    """A :class:`DepthResult` over the ``<stem>.pfm`` / ``<stem>.conf.pfm`` (and, with ``normals``,
    ``<stem>.normal.pfm``) files of ``folder``."""
    depths = DepthMaps(folder, [f"{v.stem}.pfm" for v in ds.views], _shapes(ds), "depth")
    confs = DepthMaps(folder, [f"{v.stem}.conf.pfm" for v in ds.views], _shapes(ds), "confidence")
    nrm = DepthMaps(folder, [v.stem + NORMAL_SUFFIX for v in ds.views], _shapes(ds), "normal") if normals else None
    return DepthResult(depths, confs, neighbors, options, seconds, Path(folder), nrm)


def write_view_maps(
    folder: str | Path, view: View, depth: np.ndarray, conf: np.ndarray, normal: np.ndarray | None = None
) -> None:
    """Write one view's ``<stem>.pfm``, ``<stem>.conf.pfm`` and, when given, ``<stem>.normal.pfm``
    into ``folder``, each atomically.

    Parameters
    ----------
    depth, conf : (H, W) float32
        Depth in scene units (0 = none) and confidence in [0, 1].
    normal : (H, W, 3) float32, optional
        Camera-frame unit normals; set to 0 where ``depth`` has none (the folder's convention).

    The companions are written first: a depth file that exists always has its confidence (and normal)
    beside it.
    """
    folder = Path(folder)
    write_pfm(folder / f"{view.stem}.conf.pfm", conf)
    if normal is not None:
        write_pfm(folder / (view.stem + NORMAL_SUFFIX), _normal_file(normal, depth, view.name))
    write_pfm(folder / f"{view.stem}.pfm", depth)


def _normal_file(normal: np.ndarray, depth: np.ndarray, name: str) -> np.ndarray:
    """``normal`` as the folder stores it: float32 (H, W, 3), 0 where ``depth`` has none."""
    n, d = np.asarray(normal, np.float32), np.asarray(depth)
    if n.shape != (*d.shape, 3):
        raise InputError(f"view {name}: normal map is {n.shape}, its depth map needs {(*d.shape, 3)}")
    return np.where((d > 0)[..., None], n, 0).astype(np.float32)


def sweep_options(options: SweepOptions | None, planes=None, neighbors=None, cost=None, window=None) -> SweepOptions:
    """``options`` with the given fields replaced (defaults 128 planes, 4 neighbours, "sad", 5)."""
    given = {k: v for k, v in (("planes", planes), ("neighbors", neighbors), ("cost", cost), ("window", window)) if v}
    o = replace(options, **given) if options is not None else SweepOptions(**given)
    if not isinstance(o.neighbors, int):
        raise InputError("compute_depths: neighbors must be a number of views (each view picks its own)")
    return o


def sweep_view(ds: Dataset, i: int, o: SweepOptions) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Plane-sweep depth and confidence of view ``i`` and the neighbours to check it against.

    A view without neighbours gets zeros (no depth). The in-process and the distributed depth
    stages both call this, so they compute the same maps.
    """
    nb = select_neighbors(ds, i, o.neighbors)
    if not nb:
        v = ds.views[i]
        z = np.zeros((v.camera.height, v.camera.width), np.float32)
        return z, z.copy(), []
    d, c = plane_sweep(ds, i, options=replace(o, neighbors=nb), return_confidence=True)
    return d, c, select_neighbors(ds, i, max(6, o.neighbors))


def sweep_record(o: SweepOptions) -> dict:
    """The options as a depth folder's ``depth.json`` records them."""
    opts = dict(planes=o.planes, neighbors=o.neighbors, cost=o.cost, window=o.window)
    opts.update((k, v) for k, v in asdict(o).items() if k not in opts)
    return opts


def compute_depths(
    ds: Dataset,
    *,
    planes: int | None = None,
    neighbors: int | None = None,
    cost: str | None = None,
    window: int | None = None,
    progress: bool = True,
    options: SweepOptions | None = None,
    folder: str | Path | None = None,
) -> DepthResult:
    """Plane-sweep depth and confidence for every view (:func:`mvrecon.mvs.plane_sweep.plane_sweep`).

    ``options`` (:class:`~mvrecon.mvs.plane_sweep.SweepOptions`) gives every sweep option;
    ``planes``, ``neighbors``, ``cost`` and ``window`` replace its fields (defaults 128, 4, "sad", 5).
    ``neighbors`` must be a count here: each view picks its own.

    Each view's maps are written to ``folder`` (``<stem>.pfm``, ``<stem>.conf.pfm``) as soon as
    they are computed and not kept: the result reads them back on access (:class:`DepthMaps`).
    Without ``folder`` a private temporary folder is used, removed with the result.
    """
    o = sweep_options(options, planes, neighbors, cost, window)
    scratch = None
    if folder is None:
        scratch = tempfile.TemporaryDirectory(prefix="mvrecon-depth-")
        folder = scratch.name
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    nbrs = []
    for i in tqdm(range(len(ds)), desc="plane sweep", unit="view", disable=not progress):
        d, c, nb = sweep_view(ds, i, o)
        write_view_maps(folder, ds.views[i], d, c)
        nbrs.append(nb)
        ds.views[i].release()
        del d, c
    res = streamed(ds, folder, nbrs, sweep_record(o), time.perf_counter() - t)
    res._scratch = scratch
    return res


def depth_manifest(ds: Dataset, res: DepthResult) -> dict:
    """The content of ``depth.json`` for ``res`` (its maps named ``<stem>.pfm`` / ``<stem>.conf.pfm``
    and, when ``res`` has normals, ``<stem>.normal.pfm``)."""
    entries = []
    for v, nb in zip(ds.views, res.neighbors, strict=True):
        e = {"view": v.name, "depth": f"{v.stem}.pfm", "confidence": f"{v.stem}.conf.pfm"}
        if res.normals is not None:
            e["normal"] = v.stem + NORMAL_SUFFIX
        entries.append(e | {"width": v.camera.width, "height": v.camera.height, "neighbors": nb})
    return {
        "dataset": str(ds.root) if ds.root else None,
        "views": entries,
        "options": res.options,
        "seconds": res.seconds,
        "versions": versions(),
    }


def _copy_maps(ds: Dataset, res: DepthResult, tmp: Path) -> None:
    """Put every view's maps into ``tmp``, one view at a time (copied from a streamed result's folder),
    companions before the depth as :func:`write_view_maps` does."""
    src = Path(res.folder) if res.folder is not None else None
    if src is not None and src.resolve() == tmp.resolve():
        return  # computed in place
    for i, v in enumerate(ds.views):
        kinds = [(f"{v.stem}.conf.pfm", res.confs)]
        if res.normals is not None:
            kinds.append((v.stem + NORMAL_SUFFIX, res.normals))
        for name, maps in [*kinds, (f"{v.stem}.pfm", res.depths)]:
            if src is not None and isinstance(maps, DepthMaps) and maps.files[i] == name and (src / name).is_file():
                shutil.copyfile(src / name, tmp / name)
            elif maps is res.normals:
                write_pfm(tmp / name, _normal_file(maps[i], res.depths[i], v.name))
            else:
                write_pfm(tmp / name, maps[i])


def write_depths(
    ds: Dataset, res: DepthResult, out: str | Path, overwrite: bool = False, extra: dict[str, str] | None = None
) -> Path:
    """Write a depth folder (``<stem>.pfm``, ``<stem>.conf.pfm``, ``<stem>.normal.pfm`` when ``res`` has
    normals, ``depth.json``), atomically.

    ``extra`` maps further file names to their text (``run.json``): written inside the folder
    before it is swapped in, so the folder appears complete or not at all. A streamed result's
    files are copied one by one (no map is held in memory).
    """
    out = Path(out)
    for kind, maps in (("depth", res.depths), ("confidence", res.confs), ("normal", res.normals)):
        if maps is not None and len(maps) != len(ds):
            raise InputError(f"write_depths: {len(maps)} {kind} maps for a dataset of {len(ds)} views")
    with atomic_dir(out, overwrite) as tmp:
        fill_depth_folder(ds, res, tmp, extra)
    return out


def fill_depth_folder(ds: Dataset, res: DepthResult, folder: str | Path, extra: dict[str, str] | None = None) -> None:
    """Complete a (temporary) depth folder: the maps not computed in it already, ``depth.json``, ``extra``.

    For commands that compute straight into the temporary folder of :func:`~mvrecon.io.atomic.atomic_dir`.
    """
    folder = Path(folder)
    _copy_maps(ds, res, folder)
    (folder / "depth.json").write_text(json.dumps(depth_manifest(ds, res), indent=1))
    for name, text in (extra or {}).items():
        (folder / name).write_text(text)


def read_depths(ds: Dataset, folder: str | Path) -> DepthResult:
    """Read a depth folder written by ``mvrecon depth``; refuse one that does not match the dataset's views.

    Every map is checked (size, readable) here, one at a time; the result then reads them again
    on access (:class:`DepthMaps`), so memory does not grow with the number of views. The result has
    normals when every view's entry names a ``normal`` file (folders written without them: None).
    """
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
    dfiles, cfiles, nfiles, nbrs = [], [], [], []
    for v in ds.views:
        e = by_name[v.name]
        dfiles.append(Path(e["depth"]).name)
        c_name = Path(e.get("confidence") or "").name
        cfiles.append(c_name if c_name and (folder / c_name).is_file() else None)
        nfiles.append(Path(e["normal"]).name if e.get("normal") else None)
        nbrs.append([int(i) for i in e.get("neighbors", []) if 0 <= int(i) < len(ds)])
    depths = DepthMaps(folder, dfiles, _shapes(ds), "depth")
    confs = DepthMaps(folder, cfiles, _shapes(ds), "confidence")
    normals = _normal_maps(folder, ds, nfiles)
    for i in range(len(ds)):
        depths._read(i)  # size check now, without keeping the map
        if normals is not None:
            normals._read(i)
    opts, secs = meta.get("options", {}), float(meta.get("seconds", 0.0))
    return DepthResult(depths, confs, nbrs, opts, secs, folder, normals)


def _normal_maps(folder: Path, ds: Dataset, files: list[str | None]) -> DepthMaps | None:
    """The folder's normal maps: None when no view lists one; refused when only some views do."""
    given = [f for f in files if f is not None]
    if not given:
        return None
    if len(given) < len(files):
        name = ds.views[files.index(None)].name
        raise DatasetError(
            f"{folder}: depth.json lists normal maps for {len(given)} of {len(files)} views (not {name!r}); "
            "write the folder again with `mvrecon depth`"
        )
    return DepthMaps(folder, files, _shapes(ds), "normal")
