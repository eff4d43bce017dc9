"""Space carving (Kutulakos & Seitz 2000) by multi-pass plane sweep.

A plane sweeps the volume along each of the six principal directions. During a
sweep only cameras strictly behind the plane (on the side already swept) take part,
so every voxel that could occlude the current one from those cameras has already
been decided; per-pass occlusion bitmaps record the pixels explained by surviving
voxels. Surface voxels whose unoccluded footprints disagree are carved. After the
six sweeps, every surface voxel evaluated in more than one sweep is tested again
against the union of the cameras of those sweeps (step 3 of the paper: without it,
cameras on opposite sides are never compared and the result is not the photo
hull). Rounds repeat until nothing is carved, or at most :data:`HULL_ROUNDS` from the visual hull.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit, prange
from tqdm import tqdm

from ..dataset import Dataset
from ..volume import VoxelGrid
from .options import CarveOptions
from .photo import AGREE, MAX_ANGLE, apply_verdicts, grid_voxel_views, judge_voxel, mark_kept, on_surface, store_color
from .prepare import finish_sdf, lattice, photo_setup, starting_grid


@njit(cache=True)
def _slice_cells(occ, axis, s, idx):
    """Occupied voxels of slice ``s`` across ``axis`` into ``idx``; returns their count."""
    dims = occ.shape
    n1, n2 = dims[(axis + 1) % 3], dims[(axis + 2) % 3]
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
    return m


@njit(cache=True, parallel=True)
def sweep(occ, lat, axis, direction, va, test, slot, vis, sweeps_seen, sweep_bit):
    """One plane sweep along ``axis`` (0, 1, 2) in ``direction`` (+1 / -1); carves ``occ`` in place.

    ``lat``, ``va`` and ``test`` are the grid's :class:`~.photo.Lattice`, the packed
    :class:`~.photo.ViewArrays` and the :class:`~.photo.PhotoTest`. Consistent surface
    voxels record the views that saw them in the bitmask ``vis[slot[i, j, k]]`` (64 views
    a word) and set ``sweep_bit`` in ``sweeps_seen``. Returns (voxels tested, voxels carved).
    """
    n_slices = occ.shape[axis]
    V = va.P.shape[0]
    occl = np.zeros((V, va.images.shape[1], va.images.shape[2]), np.bool_)
    active = np.zeros(V, np.bool_)
    tested = 0
    carved = 0
    idx = np.empty((occ.size // n_slices, 3), np.int64)
    for step in range(n_slices):
        s = step if direction > 0 else n_slices - 1 - step
        plane = lat.origin[axis] + (s + 0.5) * lat.size
        n_active = 0
        for k in range(V):
            # Strictly behind the plane: on the swept side, beyond the slice's own half-thickness.
            active[k] = direction * (va.centers[k, axis] - plane) < -0.5 * lat.size
            n_active += active[k]
        m = _slice_cells(occ, axis, s, idx)
        if m == 0 or n_active == 0:
            continue
        verdict = np.zeros(m, np.int8)  # 0 untested, 1 consistent, 2 carve
        for c in prange(m):
            i, j, k = idx[c, 0], idx[c, 1], idx[c, 2]
            if not on_surface(occ, i, j, k):
                continue
            verdict[c], _, counts = judge_voxel(occ, i, j, k, lat, va, test, test.min_views, 0, occl, True, active)
            if verdict[c] == 1:
                _record_views(vis[slot[i, j, k]], counts)
                sweeps_seen[slot[i, j, k]] |= sweep_bit
        t, n = apply_verdicts(occ, idx[:m], verdict)
        tested += t
        carved += n
        mark_kept(occ, idx[:m], verdict, 0, lat, va, occl, active)
    return tested, carved


@njit(cache=True, inline="always")
def _record_views(vis_row, counts):
    """Set the bits of the views with footprint pixels (``counts > 0``) in a bitmask row."""
    for t in range(counts.shape[0]):
        if counts[t] > 0:
            vis_row[t >> 6] |= np.uint64(1) << np.uint64(t & 63)


@njit(cache=True, inline="always")
def _active_from_bits(vis_row, V, active):
    n = 0
    for t in range(V):
        active[t] = (vis_row[t >> 6] >> np.uint64(t & 63)) & np.uint64(1)
        n += active[t]
    return n


@njit(cache=True, parallel=True)
def multi_sweep_check(occ, cells, lat, va, test, vis, sweeps_seen, slot):
    """Step 3: re-test surface voxels seen in several sweeps against the union of the cameras that saw them."""
    V = va.P.shape[0]
    verdict = np.zeros(cells.shape[0], np.int8)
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
        if nbits < 2 or not on_surface(occ, i, j, k):
            continue
        active = np.zeros(V, np.bool_)
        if _active_from_bits(vis[sl], V, active) < test.min_views:
            continue
        # too few facing views: nothing sampled, and no verdict from an empty set
        verdict[c], _, _ = judge_voxel(occ, i, j, k, lat, va, test, test.min_views, 0, dummy, False, active)
    return apply_verdicts(occ, cells, verdict)[1]


@njit(cache=True, parallel=True)
def surface_colors(occ, cells, lat, va, vis, slot, colors, cross):
    """Colour surface voxels from the views recorded as seeing them (pixel-weighted mean; ``cross``:
    footprints as :data:`~.photo.CROSS_SECTION`)."""
    V = va.P.shape[0]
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
        _, means, counts, _, _ = grid_voxel_views(occ, i, j, k, lat, va, -1.0, 0, dummy, False, active, cross)
        store_color(colors, i, j, k, means, counts)


SWEEPS = ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))
#: Rounds from the visual hull when ``max_rounds`` is not given (from the full box: :data:`BOX_ROUNDS`).
#: From the hull the first round removes most of the excess and later ones mostly erode: on the
#: family's tuning seeds 0-15 (96^3) rounds 3 to 10 added 0.1 to 3 points of excess removed and 0.1
#: to 0.8 points of object lost, and on the two seeds whose rounds never settled they took the loss
#: from 19 % to 78 and 94 %. Each re-test of a consistent voxel is another chance of a false carve.
HULL_ROUNDS = 2
#: From the full box a round carves only down to what its sweeps can see, and the carving takes many
#: rounds to settle.
BOX_ROUNDS = 10
#: From the hull, a round that carves more than this share of the previous round's voxels is
#: eroding, not converging: it is undone and the carving stops. On the tuning seeds the second round
#: carved 0.12 to 0.49 of the first, except on the two that collapsed (0.91 and 0.64; loss 4.9 %
#: after the first round, 19 % after the second).
RUNAWAY = 0.5


def space_carving(
    ds: Dataset,
    resolution: int = 128,
    *,
    bbox=None,
    measure: str = "robust",
    threshold: float | None = None,
    min_views: int = 6,
    agree: float = AGREE,
    max_angle: float = MAX_ANGLE,
    max_rounds: int | None = None,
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
        floor, seen by few views, fails in turn: 6 stops most of that erosion (on the tuning
        seeds of the scene family; 4 lost twice as much of the object).
    max_rounds : int, optional
        Upper bound on full rounds (six sweeps and the multi-sweep check); default
        :data:`HULL_ROUNDS` (2) from the visual hull, :data:`BOX_ROUNDS` (10) from the box. From the
        hull a round after the first that carves more than :data:`RUNAWAY` of the previous round's
        voxels is undone and ends the carving (``info["stopped"]`` says so).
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
    CarveOptions.validate_arguments(locals())
    t0 = time.perf_counter()
    grid, hull = starting_grid(ds, resolution, bbox, use_hull)
    setup = photo_setup(ds, measure, threshold, hull, grid, agree, method="space-carving", max_angle=max_angle)
    lat, va, test = lattice(grid), setup.views, setup.test(agree, max_angle, min_views)
    occ = grid.occupancy
    start_volume = int(occ.sum())
    cap = max_rounds if max_rounds is not None else (HULL_ROUNDS if hull else BOX_ROUNDS)
    tested_total = carved_total = rounds = carved = 0
    vis = slot = None
    stopped = "converged"
    bar = tqdm(total=cap, desc="space carving", unit="round", disable=not progress, leave=False)
    for r in range(cap):
        before = occ.copy() if hull and r > 0 else None
        tested, n, round_vis, round_slot = _carve_round(occ, lat, va, test)
        bar.update(1)
        if before is not None and n > RUNAWAY * carved:
            occ[...] = before  # the previous round's visibility records still describe this occupancy
            stopped = f"round {r + 1} carved {n} voxels after {carved}: undone (eroding, not converging)"
            break
        rounds, carved, vis, slot = rounds + 1, n, round_vis, round_slot
        tested_total += tested
        carved_total += carved
        if carved == 0:
            break
    else:
        stopped = f"after {cap} rounds"
    bar.close()
    surf = np.ascontiguousarray(np.argwhere(grid.surface_mask()), np.int64)
    surface_colors(occ, surf, lat, va, vis, slot, grid.colors, test.cross)
    finish_sdf(grid)
    dt = time.perf_counter() - t0
    grid.info.update(
        method="space-carving",
        measure=measure,
        threshold=setup.threshold,
        **setup.info,
        min_views=min_views,
        start="visual hull" if hull else "full box",
        rounds=rounds,
        voxels_tested=int(tested_total),
        voxels_carved=int(carved_total),
        converged=bool(carved == 0),
        stopped=stopped,
        start_voxels=start_volume,
        occupied=int(occ.sum()),
        time_s=dt,
        voxels_tested_per_s=tested_total / dt if dt > 0 else 0.0,
    )
    return grid


def _carve_round(occ, lat, va, test):
    """Six sweeps and the multi-sweep check; returns (tested, carved, visibility bitmasks, slot map)."""
    cells = np.ascontiguousarray(np.argwhere(occ), np.int64)
    slot = np.full(occ.shape, -1, np.int32)
    slot[cells[:, 0], cells[:, 1], cells[:, 2]] = np.arange(len(cells), dtype=np.int32)
    vis = np.zeros((len(cells), -(-va.P.shape[0] // 64)), np.uint64)
    seen = np.zeros(len(cells), np.int32)
    tested = carved = 0
    for b, (axis, direction) in enumerate(SWEEPS):
        t, c = sweep(occ, lat, axis, direction, va, test, slot, vis, seen, np.int32(1 << b))
        tested += t
        carved += c
    carved += multi_sweep_check(occ, cells, lat, va, test, vis, seen, slot)
    return tested, carved, vis, slot
