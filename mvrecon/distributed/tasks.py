"""The functions Dask workers run: one task per view (depth, filter) or per chunk (fusion).

Every task receives the dataset (scattered once to every worker: cameras and file paths, the views'
arrays released, so each worker loads its own images from the dataset's folder), reads what it
needs from the shared file system, writes its outputs there atomically (a task killed half-way
leaves no file that counts) and returns a small summary. Results are those of the in-process code:
the tasks call the same per-view functions.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..dataset import Dataset
from ..fusion.chunked import ChunkPiece, FrameFiles, FusionGrid, chunks_touched, fuse_chunk, write_frame
from ..fusion.depth_fusion import FuseOptions, fusion_frame
from ..io.atomic import atomic_path
from ..io.images import read_pfm
from ..mvs import patchmatch as pm
from ..mvs.depthmaps import NORMAL_SUFFIX, DepthResult, sweep_view, write_view_maps
from ..mvs.patchmatch import PatchMatchOptions
from ..mvs.plane_sweep import SweepOptions


def worker_name() -> str:
    """The address of the Dask worker running this task (``"local"`` outside a worker)."""
    try:
        from distributed import get_worker

        return get_worker().address
    except ValueError:
        return "local"


def summary(view: int, t0: float, c0: float | None = None, **extra) -> dict:
    """What a task returns: its view or chunk, the worker, its process, the seconds it took and (from
    ``c0``, :func:`time.process_time` at its start) its CPU seconds: wall above CPU means waiting for a core."""
    cpu = None if c0 is None else time.process_time() - c0
    return {"task": view, "worker": worker_name(), "pid": os.getpid(), "seconds": time.perf_counter() - t0,
            "cpu_s": cpu, **extra}  # fmt: skip


def sweep_task(ds: Dataset, i: int, options: SweepOptions, folder: str) -> dict:
    """Plane sweep of view ``i``: writes ``<stem>.pfm`` / ``<stem>.conf.pfm`` into ``folder``."""
    t0, c0 = time.perf_counter(), time.process_time()
    d, c, nb = sweep_view(ds, i, options)
    write_view_maps(folder, ds.views[i], d, c)
    ds.views[i].release()
    return summary(i, t0, c0, neighbors=nb, valid=int((d > 0).sum()))


def _pm_views(ds: Dataset, i: int, srcs: list[int], o: PatchMatchOptions, hull):
    """PatchMatch's reference view (hull-limited when masks are used) and its plain sources."""
    view = pm.prepare_view(ds, i, o, hull)
    return view, [pm.prepare_view(ds, s, o, source=True) for s in srcs]


def _state_path(work: str, stem: str) -> Path:
    return Path(work) / f"{stem}.state.npz"


def patchmatch_photometric_task(
    ds: Dataset, i: int, srcs: list[int], options: PatchMatchOptions, hull, work: str
) -> dict:
    """PatchMatch's photometric pass of view ``i``: its planes and costs to ``work/<stem>.state.npz``.

    ``hull`` is the visual hull the main process computed once (as :func:`~mvrecon.mvs.patchmatch.patchmatch_all`
    does), or None. A view without sources gets :func:`~mvrecon.mvs.patchmatch.empty_state` (no depth), as
    in the in-process loop, so that the geometric wave finds every view's state.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    if srcs:
        view, plain = _pm_views(ds, i, srcs, options, hull)
        st, hist = pm.solve_view(view, plain, options)
    else:
        st, hist = pm.empty_state(ds.views[i].camera, options), []
    with atomic_path(_state_path(work, ds.views[i].stem)) as tmp:
        np.savez(tmp, depth=st.depth, normal=st.normal, cost=st.cost, history=np.asarray(hist, np.float64))
    ds.views[i].release()
    return summary(i, t0, c0)


def _state(work: str, stem: str) -> tuple[pm.PlaneState, list[float]]:
    with np.load(_state_path(work, stem)) as z:
        return pm.PlaneState(z["depth"], z["normal"], z["cost"]), [float(h) for h in z["history"]]


def patchmatch_geometric_task(
    ds: Dataset, i: int, srcs: list[list[int]], options: PatchMatchOptions, hull, work: str, folder: str
) -> dict:
    """PatchMatch's geometric pass of view ``i`` (reading its sources' photometric depth from ``work``);
    writes its depth, confidence and normal maps into ``folder`` (:func:`~mvrecon.mvs.depthmaps.write_view_maps`).

    ``srcs`` holds every view's sources (a view without any gets no depth, as in the plane sweep).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    v, mine = ds.views[i], srcs[i]
    state, hist = _state(work, v.stem)
    if mine and options.geom_iterations > 0:
        view, plain = _pm_views(ds, i, mine, options, hull)
        geo = [_state(work, ds.views[s].stem)[0].depth for s in mine]
        state, more = pm.solve_view(view, plain, options, init=state, source_depths=geo)
        hist += more
    d, n, c = pm.view_maps(state, v.camera, options)
    write_view_maps(folder, v, d, c, n)
    v.release()
    return summary(i, t0, c0, history=hist, valid=int((d > 0).sum()))


def patchmatch_fine_task(
    ds: Dataset, i: int, srcs: list[list[int]], options: PatchMatchOptions, hull, coarse: str, folder: str
) -> dict:
    """PatchMatch's full-resolution iterations of view ``i`` (:func:`~mvrecon.mvs.patchmatch.fine_view`),
    from the geometric pass's maps in ``coarse``; writes the view's maps into ``folder``. A view without
    sources keeps its maps."""
    t0, c0 = time.perf_counter(), time.process_time()
    v, mine = ds.views[i], srcs[i]
    stem = Path(coarse) / v.stem
    d, c = read_pfm(f"{stem}.pfm"), read_pfm(f"{stem}.conf.pfm")
    n = read_pfm(f"{stem}{NORMAL_SUFFIX}")
    if mine:
        geo = [read_pfm(Path(coarse) / f"{ds.views[s].stem}.pfm") for s in mine]
        d, n, c = pm.fine_view(ds, i, mine, options, hull, (d, n), geo)
    write_view_maps(folder, v, d, c, n)
    v.release()
    return summary(i, t0, c0, valid=int((d > 0).sum()))


def filter_task(ds: Dataset, i: int, maps: tuple | None, o: FuseOptions, grid: FusionGrid, work: str) -> dict:
    """The fusion's first wave: view ``i``'s depth after the consistency rule, written to ``work``, and the
    chunks it touches. ``maps`` is ``(depths, confs, neighbors)`` of a depth folder (its
    :class:`~mvrecon.mvs.depthmaps.DepthMaps`: the task reads its own and its neighbours' maps from
    disk); None fuses the view's sensor depth."""
    t0 = time.perf_counter()
    res = None if maps is None else DepthResult(*maps)
    d, w = fusion_frame(ds, res, o, i)
    v = ds.views[i]
    write_frame(work, v.stem, d, w)
    chunks = chunks_touched(grid, d, v.camera)
    v.release()
    return summary(i, t0, chunks=chunks)


def chunk_task(
    ds: Dataset, c: int, grid: FusionGrid, rng, views: list[int], frames: FrameFiles
) -> tuple[ChunkPiece | None, dict]:
    """The fusion's second wave: chunk ``c`` integrated from ``views`` and meshed (its owned faces)."""
    t0 = time.perf_counter()
    piece = fuse_chunk(grid, rng, views, frames, ds)
    return piece, summary(c, t0, faces=0 if piece is None else len(piece.faces))
