"""Chunked TSDF fusion: the volume split into chunks of blocks, each integrated and meshed alone.

The block grid of the whole volume (:class:`~mvrecon.fusion.tsdf.TSDFVolume`) is cut into chunks
of ``chunk_blocks``\\ :sup:`3` blocks. A chunk *owns* its blocks and also holds the first block of
the next chunk along each axis (a one-block overlap), because the marching cubes whose lower corner
lies on the chunk's last voxel layer need the next layer's values. Each chunk integrates every
depth map that touches it, with the volume's own origin and block indices, so its voxels hold
exactly the values the single volume holds there; it runs marching cubes over its blocks and keeps
the faces of the cubes it owns. The merge welds the vertices on the chunk borders (the same grid
edge, computed from the same corner values, gives the same coordinates in both chunks) and then
cleans the mesh and drops small components as the single volume does.

Equality with the single volume: the same faces (count, connectivity and components); vertex
coordinates agree to float32 rounding of marching-cubes coordinates (scikit-image returns them in
float32, relative to a different corner in a chunk), far below 1e-6 of the object's size.

The chunks are independent: :func:`fuse_chunked` runs them in this process one after another;
:mod:`mvrecon.distributed` runs :func:`fuse_chunk` as one task per chunk.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from ..dataset import Dataset
from ..errors import InputError
from ..io.images import read_pfm, write_pfm
from ..mvs.depthmaps import DepthResult
from .depth_fusion import FuseOptions, fusion_frame, fusion_grid
from .tsdf import BLOCK, TSDFVolume

__all__ = [
    "ChunkPiece",
    "FusionGrid",
    "chunk_ranges",
    "chunks_touched",
    "fuse_chunk",
    "fuse_chunked",
    "merge_pieces",
    "write_frame",
]

#: Default chunk side, in blocks of 8 voxels (128 voxels: at most ~80 MB of blocks and dense grid per chunk;
#: smaller chunks mean more tasks, each reading every view that touches it).
CHUNK_BLOCKS = 16


@dataclass(frozen=True)
class FusionGrid:
    """What defines the volume every chunk shares: box, voxel size, truncation and chunk side (blocks)."""

    box: tuple
    voxel_size: float
    truncation: float | None
    chunk_blocks: int = CHUNK_BLOCKS

    def volume(self, blocks: tuple | None = None, **kw) -> TSDFVolume:
        """The TSDF volume (or the part of it holding ``blocks``: (lo, hi) block indices)."""
        return TSDFVolume(self.box, self.voxel_size, self.truncation, blocks=blocks, **kw)


@dataclass
class ChunkPiece:
    """The faces one chunk owns: vertices in voxel units of the whole volume (float64), faces, colours."""

    lo: np.ndarray
    verts: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None
    blocks: int
    views: int
    owned_blocks: int = 0


def chunk_ranges(nb: Sequence[int], chunk_blocks: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Owned block ranges ``(lo, hi)`` of the chunks tiling a block grid of ``nb`` blocks, in grid order."""
    if chunk_blocks < 1:
        raise InputError(f"chunk_blocks must be a positive number of blocks (got {chunk_blocks!r})")
    axes = [range(0, int(n), chunk_blocks) for n in nb]
    nb = np.asarray(nb, np.int64)
    return [
        (np.array(lo, np.int64), np.minimum(np.array(lo, np.int64) + chunk_blocks, nb))
        for lo in ((i, j, k) for i in axes[0] for j in axes[1] for k in axes[2])
    ]


def extended(rng: tuple[np.ndarray, np.ndarray], nb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A chunk's blocks with the one-block overlap towards the next chunk on each axis."""
    return rng[0], np.minimum(rng[1] + 1, nb)


def chunks_touched(grid: FusionGrid, depth: np.ndarray, camera) -> list[int]:
    """Indices (in :func:`chunk_ranges` order) of the chunks a depth map touches, overlaps included."""
    probe = grid.volume(max_blocks=1)  # the block index only: no voxel arrays
    touched = probe.touched_blocks(depth, camera)
    out = []
    for c, rng in enumerate(chunk_ranges(probe.nb, grid.chunk_blocks)):
        lo, hi = extended(rng, probe.nb)
        if touched[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]].any():
            out.append(c)
    return out


def fuse_chunk(
    grid: FusionGrid,
    rng: tuple[np.ndarray, np.ndarray],
    views: Sequence[int],
    frame: Callable[[int], tuple[np.ndarray, np.ndarray | None]],
    ds: Dataset,
    min_weight: float = 0.0,
) -> ChunkPiece | None:
    """Integrate ``views`` (in order) into one chunk and mesh the cubes it owns.

    ``frame(i)`` gives view ``i``'s depth and weight maps as the single volume integrates them;
    images are loaded only for views that touch the chunk. None when no block of the chunk is touched;
    a piece without faces when its blocks hold no surface.
    """
    nb = grid.volume(max_blocks=1).nb
    lo, hi = extended(rng, nb)
    vol = grid.volume((lo, hi))
    used = 0
    for i in views:
        d, w = frame(i)
        v = ds.views[i]
        touched = vol.touched_blocks(d, v.camera)
        if touched.any():
            vol.integrate(d, v.camera, v.image, weight=w, touched=touched)
            used += 1
        else:
            vol.frames += 1  # the single volume counts every frame (colours are kept when any frame ran)
        v.release()
    if vol.n_blocks == 0:
        return None
    got = vol.surface(lo, hi, min_weight)
    if got is None:  # blocks but no surface: an empty piece still counts its blocks
        got = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), None)
    verts, faces, rgb = got
    own = (rng[1] - rng[0]) * BLOCK
    if len(faces):
        cube = np.floor(verts.astype(np.float64)[faces].mean(axis=1)).astype(np.int64)
        faces = faces[np.all(cube < own, axis=1)]
    keep = np.unique(faces)
    remap = np.full(len(verts), -1, np.int64)
    remap[keep] = np.arange(len(keep))
    g = verts[keep].astype(np.float64) + lo * BLOCK
    # allocated blocks this chunk owns (its overlap block belongs to the next chunk): they sum to the single volume's
    owned = int(np.all(vol.order[: vol.n_blocks] < rng[1], axis=1).sum())
    return ChunkPiece(lo, g, remap[faces], None if rgb is None else rgb[keep], vol.n_blocks, used, owned)


def merge_pieces(grid: FusionGrid, pieces: Sequence[ChunkPiece | None], min_component: float = 0.0) -> trimesh.Trimesh:
    """One mesh from the chunks' pieces: border vertices welded, cleaned as the single volume's mesh."""
    pieces = [p for p in pieces if p is not None and len(p.faces)]
    if not pieces:
        raise InputError("TSDF volume holds no surface (no zero crossing among observed voxels)")
    verts = np.concatenate([p.verts for p in pieces])
    offsets = np.cumsum([0] + [len(p.verts) for p in pieces])
    faces = np.concatenate([p.faces + o for p, o in zip(pieces, offsets, strict=False)])
    colors = None
    if any(p.colors is not None for p in pieces):  # a chunk whose voxels are all black has none
        colors = np.concatenate(
            [p.colors if p.colors is not None else np.zeros((len(p.verts), 3), np.uint8) for p in pieces]
        )
    # Weld vertices lying on a chunk border (a coordinate equal to a border's voxel index): the two
    # chunks computed them from the same two corner values, so they are equal bit for bit.
    seams = [np.unique([p.lo[a] * BLOCK for p in pieces if p.lo[a] > 0]) for a in range(3)]
    on_seam = np.zeros(len(verts), bool)
    for a in range(3):
        on_seam |= np.isin(verts[:, a], seams[a])
    idx = np.flatnonzero(on_seam)
    remap = np.arange(len(verts))
    if len(idx):
        _, first, inv = np.unique(verts[idx], axis=0, return_index=True, return_inverse=True)
        remap[idx] = idx[first][inv.reshape(-1)]
    keep, inv = np.unique(remap, return_inverse=True)
    faces = inv.reshape(-1)[faces]
    verts = verts[keep]
    colors = None if colors is None else colors[keep]
    vol = grid.volume(max_blocks=1)
    lo_b = np.floor(verts.min(axis=0) / BLOCK).astype(np.int64)  # any corner works; as the single volume's
    rel = (verts - lo_b * BLOCK).astype(np.float32)
    return vol.to_mesh(rel, faces, colors, lo_b, min_component=min_component)


def write_frame(folder: str | Path, stem: str, depth: np.ndarray, weight: np.ndarray | None) -> None:
    """Write a view's filtered depth (``<stem>.pfm``) and weight (``<stem>.w.pfm``) for the chunks to read."""
    folder = Path(folder)
    if weight is not None:
        write_pfm(folder / f"{stem}.w.pfm", weight)
    write_pfm(folder / f"{stem}.pfm", depth)


class FrameFiles:
    """``frame(i)`` over a folder of :func:`write_frame` files (picklable: workers read the files)."""

    def __init__(self, folder: str | Path, stems: Sequence[str], weighted: bool) -> None:
        self.folder, self.stems, self.weighted = Path(folder), list(stems), weighted

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray | None]:
        d = read_pfm(self.folder / f"{self.stems[i]}.pfm")
        return d, read_pfm(self.folder / f"{self.stems[i]}.w.pfm") if self.weighted else None


def fuse_chunked(
    ds: Dataset,
    depths: DepthResult | None = None,
    options: FuseOptions | None = None,
    *,
    chunk_blocks: int = CHUNK_BLOCKS,
    work: str | Path | None = None,
    progress: bool = True,
) -> tuple[trimesh.Trimesh, dict]:
    """:func:`~mvrecon.fusion.depth_fusion.fuse_depths` chunk by chunk, in this process.

    Each view is filtered once and written to ``work`` (default a temporary folder), then every
    chunk reads the views that touch it. The mesh equals the single volume's (module docstring).
    """
    import tempfile

    o = options or FuseOptions()
    box, vs = fusion_grid(ds, o)
    grid = FusionGrid(box, vs, o.truncation, chunk_blocks)
    ranges = chunk_ranges(grid.volume(max_blocks=1).nb, chunk_blocks)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mvrecon-fuse-", dir=work) as tmp:
        users: list[list[int]] = [[] for _ in ranges]
        for i in range(len(ds)):
            d, w = fusion_frame(ds, depths, o, i)
            write_frame(tmp, ds.views[i].stem, d, w)
            for c in chunks_touched(grid, d, ds.views[i].camera):
                users[c].append(i)
        t_filter = time.perf_counter() - t0
        frames = FrameFiles(tmp, [v.stem for v in ds.views], depths is not None)
        t = time.perf_counter()
        pieces = [
            fuse_chunk(grid, ranges[c], users[c], frames, ds)
            for c in tqdm(range(len(ranges)), desc="TSDF chunks", unit="chunk", disable=not progress)
            if users[c]
        ]
    t_int = time.perf_counter() - t
    t = time.perf_counter()
    mesh = merge_pieces(grid, pieces, o.min_component)
    info = dict(
        voxel_size=vs,
        chunks=len(ranges),
        chunks_with_surface=sum(p is not None and len(p.faces) > 0 for p in pieces),
        chunk_blocks=chunk_blocks,
        blocks=sum(p.owned_blocks for p in pieces if p is not None),
        time_filter_s=t_filter,
        time_integrate_s=t_int,
        time_extract_s=time.perf_counter() - t,
    )
    return mesh, info
