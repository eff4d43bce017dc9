"""Space carving (Kutulakos & Seitz 2000) by multi-pass plane sweep.

A plane sweeps the volume along each of the six principal directions. During a
sweep only cameras strictly behind the plane (on the side already swept) take part,
so every voxel that could occlude the current one from those cameras has already
been decided; per-pass occlusion bitmaps record the pixels explained by surviving
voxels. Surface voxels whose unoccluded footprints disagree are carved. After the
six sweeps, every surface voxel evaluated in more than one sweep is tested again
against the union of the cameras of those sweeps (step 3 of the paper: without it,
cameras on opposite sides are never compared and the result is not the photo
hull). Rounds repeat until nothing is carved.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit, prange
from tqdm import tqdm

from ..dataset import Dataset
from ..errors import InputError
from ..volume import VoxelGrid
from .photo import (
    AGREE,
    MAX_ANGLE,
    consensus_color,
    grid_voxel_views,
    inconsistent,
    mark_voxel,
)
from .prepare import finish_sdf, photo_setup, starting_grid


@njit(cache=True, inline="always")
def _is_surface(occ, i, j, k):
    nx, ny, nz = occ.shape
    if i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1:
        return True
    return not (
        occ[i - 1, j, k]
        and occ[i + 1, j, k]
        and occ[i, j - 1, k]
        and occ[i, j + 1, k]
        and occ[i, j, k - 1]
        and occ[i, j, k + 1]
    )


@njit(cache=True, parallel=True)
def sweep(
    occ,
    origin,
    size,
    axis,
    direction,
    centers,
    P,
    f,
    wh,
    images,
    valid,
    measure,
    threshold,
    agree,
    cos_min,
    min_views,
    slot,
    vis,
    sweeps_seen,
    sweep_bit,
):
    """One plane sweep along ``axis`` (0, 1, 2) in ``direction`` (+1 / -1); carves ``occ`` in place.

    Consistent surface voxels record the views that saw them in the bitmask
    ``vis[slot[i, j, k]]`` (64 views a word) and set ``sweep_bit`` in ``sweeps_seen``.
    Returns (voxels tested, voxels carved).
    """
    nx, ny, nz = occ.shape
    n_slices = occ.shape[axis]
    V = P.shape[0]
    occl = np.zeros((V, images.shape[1], images.shape[2]), np.bool_)
    active = np.zeros(V, np.bool_)
    half = 0.5 * size
    dims = (nx, ny, nz)
    n1, n2 = dims[(axis + 1) % 3], dims[(axis + 2) % 3]
    tested = 0
    carved = 0
    idx = np.empty((n1 * n2, 3), np.int64)
    for step in range(n_slices):
        s = step if direction > 0 else n_slices - 1 - step
        plane = origin[axis] + (s + 0.5) * size
        n_active = 0
        for k in range(V):
            # Strictly behind the plane: on the swept side, beyond the slice's own half-thickness.
            active[k] = direction * (centers[k, axis] - plane) < -half
            n_active += active[k]
        m = 0
        for p in range(n1):
            for q in range(n2):
                if axis == 0:
                    i, j, k = s, p, q
                elif axis == 1:
                    i, j, k = q, s, p
                else:
                    i, j, k = p, q, s
                if occ[i, j, k]:
                    idx[m, 0], idx[m, 1], idx[m, 2] = i, j, k
                    m += 1
        if m == 0 or n_active == 0:
            continue
        verdict = np.zeros(m, np.int8)  # 0 untested, 1 consistent, 2 carve
        for c in prange(m):
            i, j, k = idx[c, 0], idx[c, 1], idx[c, 2]
            if not _is_surface(occ, i, j, k):
                continue
            seen, means, counts, var = grid_voxel_views(
                occ, i, j, k, origin, size, centers, cos_min, min_views, P, f, wh, images, valid, occl, True, active
            )
            if seen < min_views:
                continue
            if inconsistent(means, counts, var, measure, threshold, agree):
                verdict[c] = 2
            else:
                verdict[c] = 1
                sl = slot[i, j, k]
                for t in range(V):
                    if counts[t] > 0:
                        vis[sl, t >> 6] |= np.uint64(1) << np.uint64(t & 63)
                sweeps_seen[sl] |= sweep_bit
        for c in range(m):
            if verdict[c] > 0:
                tested += 1
            if verdict[c] == 2:
                occ[idx[c, 0], idx[c, 1], idx[c, 2]] = False
                carved += 1
        for c in prange(m):
            i, j, k = idx[c, 0], idx[c, 1], idx[c, 2]
            if occ[i, j, k]:
                mark_voxel(origin, size, i, j, k, P, f, wh, occl, active)
    return tested, carved


@njit(cache=True, inline="always")
def _active_from_bits(vis_row, V, active):
    n = 0
    for t in range(V):
        active[t] = (vis_row[t >> 6] >> np.uint64(t & 63)) & np.uint64(1)
        n += active[t]
    return n


@njit(cache=True, parallel=True)
def multi_sweep_check(
    occ,
    cells,
    origin,
    size,
    centers,
    P,
    f,
    wh,
    images,
    valid,
    vis,
    sweeps_seen,
    slot,
    measure,
    threshold,
    agree,
    cos_min,
    min_views,
):
    """Step 3: re-test surface voxels seen in several sweeps against the union of the cameras that saw them."""
    V = P.shape[0]
    carve = np.zeros(cells.shape[0], np.bool_)
    dummy = np.zeros((1, 1, 1), np.bool_)
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        if not occ[i, j, k]:
            continue
        sl = slot[i, j, k]
        b = sweeps_seen[sl]
        nbits = 0
        while b:
            nbits += b & 1
            b >>= 1
        if nbits < 2 or not _is_surface(occ, i, j, k):
            continue
        active = np.zeros(V, np.bool_)
        if _active_from_bits(vis[sl], V, active) < min_views:
            continue
        _, means, counts, var = grid_voxel_views(
            occ, i, j, k, origin, size, centers, cos_min, min_views, P, f, wh, images, valid, dummy, False, active
        )
        # too few facing views: nothing sampled, and no verdict from an empty set
        carve[c] = inconsistent(means, counts, var, measure, threshold, agree)
    n = 0
    for c in range(cells.shape[0]):
        if carve[c]:
            occ[cells[c, 0], cells[c, 1], cells[c, 2]] = False
            n += 1
    return n


@njit(cache=True, parallel=True)
def surface_colors(occ, cells, origin, size, centers, P, f, wh, images, valid, vis, slot, colors):
    """Colour surface voxels from the views recorded as seeing them (pixel-weighted mean)."""
    V = P.shape[0]
    dummy = np.zeros((1, 1, 1), np.bool_)
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        sl = slot[i, j, k]
        if sl < 0:
            continue
        active = np.zeros(V, np.bool_)
        if _active_from_bits(vis[sl], V, active) == 0:
            continue
        # colour from every view that saw the voxel (no normal filter: cos_min -1)
        _, means, counts, var = grid_voxel_views(
            occ, i, j, k, origin, size, centers, -1.0, 0, P, f, wh, images, valid, dummy, False, active
        )
        col = consensus_color(means, counts)
        for t in range(3):
            colors[i, j, k, t] = min(255, max(0, int(np.round(col[t] * 255))))


SWEEPS = ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))


def space_carving(
    ds: Dataset,
    resolution: int = 128,
    *,
    bbox=None,
    measure: str = "robust",
    threshold: float | None = None,
    min_views: int = 4,
    agree: float = AGREE,
    max_angle: float = MAX_ANGLE,
    max_rounds: int = 10,
    use_hull: bool | None = None,
    progress: bool = False,
) -> VoxelGrid:
    """Photo hull by space carving with six plane sweeps per round.

    Parameters
    ----------
    ds : Dataset
    resolution : int
        Voxels along the longest side of the box.
    bbox : (min_xyz, max_xyz), optional
    measure : {"robust", "between", "std"}
        Photo-consistency measure (see :mod:`mvrecon.carving.photo`).
    threshold : float, optional
        Colour standard deviation (values in [0, 1]) above which a voxel is carved;
        default per measure.
    agree : float
        Share of the views that must agree for the ``"robust"`` measure.
    max_angle : float
        Views seeing a surface voxel farther than this from its outward normal (degrees) are not used.
    min_views : int
        Views with unoccluded footprint pixels needed to decide about a voxel. Fewer views
        make the decision unreliable, and a wrongly carved voxel opens a pit whose
        floor, seen by few views, fails in turn: 4 stops that erosion.
    max_rounds : int
        Upper bound on full rounds (six sweeps and the multi-sweep check).
    use_hull : bool, optional
        Start from the visual hull (default: when reliable masks exist).

    Returns
    -------
    VoxelGrid
        Occupancy, colours of surface voxels, a signed distance for meshing, and ``info``.

    References
    ----------
    K. N. Kutulakos and S. M. Seitz, "A Theory of Shape by Space Carving", IJCV 38(3), 2000.
    """
    if max_rounds < 1 or min_views < 1:
        raise InputError("max_rounds and min_views must be >= 1")
    t0 = time.perf_counter()
    grid, hull = starting_grid(ds, resolution, bbox, use_hull)
    setup = photo_setup(ds, measure, threshold, hull)
    occ = grid.occupancy
    start_volume = int(occ.sum())
    tested_total = 0
    carved_total = 0
    rounds = 0
    words = -(-len(ds) // 64)
    cos_min = float(np.cos(np.radians(max_angle)))
    bar = tqdm(total=max_rounds, desc="space carving", unit="round", disable=not progress, leave=False)
    for _ in range(max_rounds):
        rounds += 1
        cells = np.argwhere(occ).astype(np.int64)
        slot = np.full(grid.shape, -1, np.int32)
        slot[cells[:, 0], cells[:, 1], cells[:, 2]] = np.arange(len(cells), dtype=np.int32)
        vis = np.zeros((len(cells), words), np.uint64)
        seen = np.zeros(len(cells), np.int32)
        carved_round = 0
        for b, (axis, direction) in enumerate(SWEEPS):
            tested, carved = sweep(
                occ,
                grid.origin,
                grid.size,
                axis,
                direction,
                setup.centers,
                setup.P,
                setup.f,
                setup.wh,
                setup.images,
                setup.valid,
                setup.measure,
                setup.threshold,
                agree,
                cos_min,
                min_views,
                slot,
                vis,
                seen,
                np.int32(1 << b),
            )
            tested_total += tested
            carved_round += carved
        carved_round += multi_sweep_check(
            occ,
            cells,
            grid.origin,
            grid.size,
            setup.centers,
            setup.P,
            setup.f,
            setup.wh,
            setup.images,
            setup.valid,
            vis,
            seen,
            slot,
            setup.measure,
            setup.threshold,
            agree,
            cos_min,
            min_views,
        )
        carved_total += carved_round
        bar.update(1)
        if carved_round == 0:
            break
    bar.close()
    surface_colors(
        occ,
        np.argwhere(grid.surface_mask()).astype(np.int64),
        grid.origin,
        grid.size,
        setup.centers,
        setup.P,
        setup.f,
        setup.wh,
        setup.images,
        setup.valid,
        vis,
        slot,
        grid.colors,
    )
    finish_sdf(grid)
    dt = time.perf_counter() - t0
    grid.info.update(
        method="space-carving",
        measure=measure,
        threshold=setup.threshold,
        min_views=min_views,
        start="visual hull" if hull else "full box",
        rounds=rounds,
        voxels_tested=int(tested_total),
        voxels_carved=int(carved_total),
        converged=bool(carved_round == 0),
        start_voxels=start_volume,
        occupied=int(occ.sum()),
        time_s=dt,
        voxels_tested_per_s=tested_total / dt if dt > 0 else 0.0,
    )
    return grid
