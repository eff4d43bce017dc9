"""The depth and fusion stages as waves of Dask tasks, and the record of who ran what.

- depth (plane sweep): one task per view; PatchMatch: a photometric wave, then the geometric wave
  reading the sources' photometric maps from disk.
- fusion: a filter wave (one task per view: the consistency rule, reading the neighbours' maps from
  the depth folder; writes the filtered map and lists the chunks it touches), then one task per chunk
  that some view touches (:func:`mvrecon.fusion.chunked.fuse_chunk`); the pieces are merged here.

Each wave's results come back in any order; everything that depends on order (the views a chunk
integrates, the neighbours) is put back in view order, so results do not depend on scheduling.
"""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from ..dataset import Dataset
from ..errors import InputError
from ..fusion.chunked import CHUNK_BLOCKS, FrameFiles, FusionGrid, chunk_ranges, merge_pieces
from ..fusion.depth_fusion import FuseOptions, fusion_grid
from ..mvs.depthmaps import DepthMaps, DepthResult, streamed, sweep_options, sweep_record
from ..mvs.neighbors import select_neighbors
from . import tasks

if TYPE_CHECKING:  # distributed is imported only when a cluster is used
    from distributed import Client


@dataclass
class TaskLog:
    """Which worker ran how many tasks of each wave (for run.json)."""

    scheduler: str = ""
    workers: list[str] = field(default_factory=list)
    waves: dict[str, Counter] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    task_seconds: dict[str, list[float]] = field(default_factory=dict)
    task_cpu: dict[str, list[float]] = field(default_factory=dict)

    def add(self, wave: str, results: Sequence[dict], seconds: float) -> None:
        self.waves[wave] = Counter(r["worker"] for r in results)
        self.seconds[wave] = seconds
        self.task_seconds[wave] = [r["seconds"] for r in results]
        self.task_cpu[wave] = [r["cpu_s"] for r in results if r.get("cpu_s") is not None]

    def record(self) -> dict:
        """``{"scheduler", "workers", "tasks_per_worker", "tasks", "wave_seconds"}``: JSON-ready."""
        total: Counter = Counter()
        for c in self.waves.values():
            total.update(c)
        return {
            "scheduler": self.scheduler,
            "workers": sorted(set(self.workers) | set(total)),
            "tasks_per_worker": dict(sorted(total.items())),
            "tasks": {w: dict(sorted(c.items())) for w, c in self.waves.items()},
            "wave_seconds": dict(self.seconds),
        }


def new_log(client: Client, scheduler: str | None = None) -> TaskLog:
    """A :class:`TaskLog` naming the cluster and its workers now."""
    workers = sorted(client.scheduler_info()["workers"])
    return TaskLog(scheduler or str(client.scheduler.address), workers)


def run_wave(
    client: Client,
    fn: Callable,
    args: Sequence[tuple],
    data,
    *,
    desc: str,
    progress: bool,
    log: TaskLog | None,
    outputs: Path | None = None,
):
    """``fn(data, *a)`` for every ``a`` in ``args`` on the cluster; the results in ``args`` order.

    A worker lost mid-wave has its tasks run again elsewhere (Dask); their outputs are written
    atomically, so a half-done task publishes nothing. A worker killed mid-write cannot remove its
    temporary file, though: when every task is done, the atomic writers' leftovers (``.*.part*``) in
    ``outputs``, the folder the tasks write to, are removed. Tasks are submitted impure: the same
    arguments in a later run compute again (their files may have changed).
    """
    from distributed import as_completed

    t0 = time.perf_counter()
    futures = [client.submit(fn, data, *a, pure=False) for a in args]
    where = {f.key: k for k, f in enumerate(futures)}
    out: list = [None] * len(futures)
    for f in tqdm(as_completed(futures), total=len(futures), desc=desc, unit="task", disable=not progress):
        out[where[f.key]] = f.result()
        f.release()
    if log is not None:
        summaries = [r[1] if isinstance(r, tuple) else r for r in out]
        log.add(desc, summaries, time.perf_counter() - t0)
    for stale in Path(outputs).glob(".*.part*") if outputs is not None else ():
        stale.unlink(missing_ok=True)
    return out


def scatter_dataset(client: Client, ds: Dataset):
    """The dataset on every worker, once: its views' loaded arrays are released first, so a dataset
    read from disk travels as cameras and file paths (the workers read the images themselves)."""
    for v in ds.views:
        v.release()
    return client.scatter(ds, broadcast=True, hash=False)


def work_folder(work: str | Path | None, prefix: str) -> tempfile.TemporaryDirectory:
    """A temporary folder the workers can reach: inside ``work`` (default the system's temporary
    folder, enough for a local cluster; a shared folder for workers on other machines)."""
    if work is not None:
        Path(work).mkdir(parents=True, exist_ok=True)
    return tempfile.TemporaryDirectory(prefix=prefix, dir=work)


def sweep_depths(
    ds: Dataset, client: Client, options, folder: str | Path, *, progress: bool = True, log=None
) -> DepthResult:
    """Plane-sweep depth of every view, one task per view, written to ``folder`` (streamed result)."""
    o = sweep_options(options)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = scatter_dataset(client, ds)
    out = run_wave(client, tasks.sweep_task, [(i, o, str(folder)) for i in range(len(ds))], data,
                   desc="plane sweep", progress=progress, log=log, outputs=folder)  # fmt: skip
    return streamed(ds, folder, [r["neighbors"] for r in out], sweep_record(o), time.perf_counter() - t0)


def patchmatch_depths(
    ds: Dataset, client: Client, options=None, folder: str | Path | None = None, *, work=None, progress=True, log=None
):
    """PatchMatch of every view in two waves (photometric, then geometric reading the sources' maps), and a
    third for the full-resolution iterations when the options ask for them (``fine_iterations``).

    Depth, confidence and normal maps go to ``folder`` (default a temporary folder in ``work`` that lives
    as long as the result); the planes between the waves to a temporary folder in ``work``, removed at
    the end. Returns a :class:`~mvrecon.mvs.patchmatch.PatchMatchResult` equal to
    :func:`~mvrecon.mvs.patchmatch.patchmatch_all`'s (its maps read from ``folder`` on access).
    """
    from ..mvs.patchmatch import PatchMatchOptions, folder_result, has_fine_pass, hull_mesh

    o = options or PatchMatchOptions()
    t0 = time.perf_counter()
    scratch = None
    if folder is None:
        scratch = work_folder(work, "mvrecon-pm-")
        folder = scratch.name
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    hull = hull_mesh(ds) if o.hull_range and o.use_mask else None
    srcs = [select_neighbors(ds, i, o.neighbors, max_angle=o.max_angle) for i in range(len(ds))]
    data = scatter_dataset(client, ds)
    hull_f = client.scatter(hull, broadcast=True, hash=False) if hull is not None else None
    with work_folder(work, "mvrecon-pm-state-") as states:
        todo = [(i, srcs[i], o, hull_f, states) for i in range(len(ds))]
        run_wave(client, tasks.patchmatch_photometric_task, todo, data, desc="PatchMatch", progress=progress, log=log)
        fine = has_fine_pass(o)
        # with full-resolution iterations the geometric pass's maps stay with the states: the fine wave reads
        # every source's coarse maps, so it must not find them overwritten by its own outputs
        coarse = str(Path(states) / "coarse") if fine else str(folder)
        Path(coarse).mkdir(parents=True, exist_ok=True)
        args = [(i, srcs, o, hull_f, states, coarse) for i in range(len(ds))]
        out = run_wave(client, tasks.patchmatch_geometric_task, args, data, desc="geometric pass", progress=progress,
                       log=log, outputs=Path(coarse))  # fmt: skip
        if fine:
            args = [(i, srcs, o, hull_f, coarse, str(folder)) for i in range(len(ds))]
            run_wave(client, tasks.patchmatch_fine_task, args, data, desc="full resolution", progress=progress,
                     log=log, outputs=folder)  # fmt: skip
    res = folder_result(ds, folder, o, time.perf_counter() - t0, [r["history"] for r in out])
    res._scratch = scratch
    return res


def fuse(
    ds: Dataset,
    depths: DepthResult | None,
    options: FuseOptions | None,
    client: Client,
    *,
    chunk_blocks: int = CHUNK_BLOCKS,
    work=None,
    progress: bool = True,
    log: TaskLog | None = None,
):
    """:func:`~mvrecon.fusion.depth_fusion.fuse_depths` on the cluster: a filter wave, then one task per chunk.

    ``depths`` must be a depth folder's result (``depths.folder``: the workers read it); None fuses
    the views' sensor depth. The mesh equals the single volume's (:mod:`mvrecon.fusion.chunked`).
    """
    o = options or FuseOptions()
    box, vs = fusion_grid(ds, o)
    if depths is not None and not (isinstance(depths.depths, DepthMaps) and isinstance(depths.confs, DepthMaps)):
        raise InputError("distributed fusion reads depth maps from a folder: pass a streamed result (read_depths)")
    grid = FusionGrid(box, vs, o.truncation, chunk_blocks)
    probe = grid.volume(max_blocks=1)
    ranges = chunk_ranges(probe.nb, chunk_blocks)
    data = scatter_dataset(client, ds)
    with work_folder(work, "mvrecon-fuse-") as tmp:
        t = time.perf_counter()
        maps = None if depths is None else (depths.depths, depths.confs, depths.neighbors)
        args = [(i, maps, o, grid, tmp) for i in range(len(ds))]
        out = run_wave(client, tasks.filter_task, args, data, desc="filter", progress=progress, log=log)
        users: list[list[int]] = [[] for _ in ranges]
        for r in out:  # in view order: each chunk integrates its views in the single volume's order
            for c in r["chunks"]:
                users[c].append(r["task"])
        t_filter = time.perf_counter() - t
        t = time.perf_counter()
        frames = FrameFiles(tmp, [v.stem for v in ds.views], depths is not None)
        args = [(c, grid, ranges[c], users[c], frames) for c in range(len(ranges)) if users[c]]
        got = run_wave(client, tasks.chunk_task, args, data, desc="TSDF chunks", progress=progress, log=log)
        t_int = time.perf_counter() - t
    t = time.perf_counter()
    pieces = [p for p, _ in got]
    mesh = merge_pieces(grid, pieces, o.min_component)
    blocks = sum(p.owned_blocks for p in pieces if p is not None)  # as many as the single volume allocates
    info = dict(
        voxel_size=vs,
        truncation=probe.truncation,
        blocks=blocks,
        memory_bytes=max((p.blocks for p in pieces if p is not None), default=0) * 8**3 * 20,
        min_conf=o.min_conf,
        min_agree=o.min_agree,
        chunks=len(args),
        chunk_views=sum(len(u) for u in users),  # (chunk, view) pairs integrated: the chunk wave's work
        chunk_blocks=chunk_blocks,
        time_filter_s=t_filter,
        time_integrate_s=t_int,
        time_extract_s=time.perf_counter() - t,
    )
    return mesh, info
