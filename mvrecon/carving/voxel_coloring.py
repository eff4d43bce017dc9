"""Voxel coloring (Seitz & Dyer 1997): one occlusion-ordered sweep of voxel layers.

When no scene point lies between the cameras and the volume — here, when a plane
separates every camera centre from the box — layers of voxels parallel to that
plane, visited from the camera side outwards, are ordered so that a voxel's
occluders (from every camera) lie in earlier layers: the ordinal visibility
constraint. Each voxel is tested over the pixels of its footprints not yet
explained by a coloured voxel (the per-image occlusion bitmaps); consistent voxels
are coloured and mark their footprints, inconsistent ones are carved. Voxels no
camera sees any more are kept (they lie behind the coloured surface).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from numba import njit, prange
from tqdm import tqdm

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import ConfigurationError
from ..volume import VoxelGrid
from .options import CarveOptions
from .photo import AGREE, MAX_ANGLE, judge_voxel, mark_kept, on_surface, store_color
from .prepare import finish_sdf, lattice, photo_setup, starting_grid

#: Thresholds per measure: one sweep decides each voxel once, so it can be stricter than space carving.
DEFAULT_THRESHOLD = {"robust": 0.08, "between": 0.08, "std": 0.12}


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    return np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])


def sweep_direction(centers: np.ndarray, bbox) -> tuple[np.ndarray, np.ndarray, float]:
    """Direction ``n`` of the layer sweep and which cameras satisfy the ordinal visibility constraint.

    Looks for the plane normal that separates the most camera centres from the box
    (cameras at ``n . C`` above every box corner), preferring the widest margin. The
    sweep visits layers in increasing distance from the cameras, i.e. along ``-n``.

    Returns
    -------
    n : (3,) unit vector pointing from the volume towards the cameras
    ok : (V,) bool, cameras strictly on the camera side of the plane
    margin : float, smallest camera distance to the plane through the nearest box corner (scene units)
    """
    lo, hi = (np.asarray(b, float) for b in bbox)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    cands = np.vstack([np.eye(3), -np.eye(3), _fibonacci_sphere(4000)])
    top = (cands @ corners.T).max(axis=1)
    proj = cands @ centers.T - top[:, None]
    count = (proj > 0).sum(axis=1)
    best_count = count.max()
    sel = np.flatnonzero(count == best_count)
    margins = np.array([proj[i][proj[i] > 0].min() for i in sel])
    b = sel[np.argmax(margins)]
    # Prefer an axis when it does as well: layers are then exact grid slices.
    for a in range(6):
        if count[a] == best_count and proj[a][proj[a] > 0].min() >= 0.5 * margins.max():
            b = a
            break
    return cands[b], proj[b] > 0, float(proj[b][proj[b] > 0].min()) if best_count else 0.0


@njit(cache=True)
def carve_from_outside(occ, idx, verdict):
    """Carve the inconsistent voxels (``verdict == 2``) of a layer that the outside reaches.

    A voxel is carved once it has an empty 6-neighbour (:func:`~.photo.on_surface`),
    repeatedly, so that a run of inconsistent voxels opens from the outside inwards (a
    pocket in a side face); inconsistent voxels enclosed by kept ones stay, with verdict
    0: carving them would leave a cavity inside the object. All verdicts were taken
    before, against the same occlusion state, so one false carve cannot cascade inwards.
    Returns the number carved.
    """
    carved = 0
    while True:
        n = 0
        for c in range(idx.shape[0]):
            i, j, k = idx[c, 0], idx[c, 1], idx[c, 2]
            if verdict[c] == 2 and occ[i, j, k] and on_surface(occ, i, j, k):
                occ[i, j, k] = False
                n += 1
        carved += n
        if n == 0:
            break
    for c in range(idx.shape[0]):
        if verdict[c] == 2 and occ[idx[c, 0], idx[c, 1], idx[c, 2]]:
            verdict[c] = 0
    return carved


@njit(cache=True, parallel=True)
def color_layers(occ, order, starts, lat, va, test, colors, occl):
    """Visit voxels ``order`` (M, 3) layer by layer (``starts``); carve ``occ`` and fill ``colors`` in place.

    ``lat``, ``va`` and ``test`` are the grid's :class:`~.photo.Lattice`, the packed
    :class:`~.photo.ViewArrays` and the :class:`~.photo.PhotoTest`. ``occl`` (V, H, W) are
    the occlusion bitmaps, carried from one call to the next so that the sweep can run in
    chunks of layers. Returns (voxels tested, voxels carved).
    """
    active = np.ones(va.P.shape[0], np.bool_)
    tested = 0
    carved = 0
    for layer in range(starts.shape[0] - 1):
        a, b = starts[layer], starts[layer + 1]
        idx = order[a:b]
        m = b - a
        verdict = np.zeros(m, np.int8)  # 0 unseen (kept), 1 coloured, 2 inconsistent
        for c in prange(m):
            i, j, k = idx[c, 0], idx[c, 1], idx[c, 2]
            # voxels seen by too few views to judge are kept and coloured (few=1)
            verdict[c], means, counts = judge_voxel(occ, i, j, k, lat, va, test, 0, 1, occl, True, active)
            if verdict[c] == 1:
                store_color(colors, i, j, k, means, counts)
        tested += np.sum(verdict > 0)
        carved += carve_from_outside(occ, idx, verdict)
        mark_kept(occ, idx, verdict, 1, lat, va, occl, active)
    return tested, carved


def voxel_coloring(
    ds: Dataset,
    resolution: int = 128,
    *,
    bbox=None,
    measure: str = "robust",
    threshold: float | None = None,
    min_views: int = 3,
    agree: float = AGREE,
    max_angle: float = MAX_ANGLE,
    subset: bool = True,
    use_hull: bool | None = None,
    progress: bool = False,
) -> VoxelGrid:
    """Voxel coloring: carve and colour the volume in one occlusion-ordered layer sweep.

    Parameters
    ----------
    ds : Dataset
    resolution : int
        Voxels along the longest side of the box.
    measure : {"robust", "between", "std"}
        Photo-consistency measure (see :mod:`mvrecon.carving.photo`).
    threshold : float, optional
        Consistency threshold (colour standard deviation, values in [0, 1]).
    agree : float
        Share of the views that must agree for the ``"robust"`` measure.
    max_angle : float
        Views seeing a surface voxel farther than this from its outward normal (degrees) are not used.
    min_views : int
        Views needed before a voxel can be carved.
    subset : bool
        When no plane separates all cameras from the volume, use the largest subset
        of cameras that one plane separates (with a warning naming them); with
        ``False``, refuse.
    use_hull : bool, optional
        Start from the visual hull (default: when reliable masks exist).

    Raises
    ------
    ConfigurationError
        When the cameras admit no layer order (no camera, or fewer than two, on one side of a plane).

    References
    ----------
    S. M. Seitz and C. R. Dyer, "Photorealistic Scene Reconstruction by Voxel Coloring", CVPR 1997.
    """
    CarveOptions.validate_arguments(locals())
    t0 = time.perf_counter()
    box = bbox if bbox is not None else ensure_bbox(ds)
    if box is None:
        from ..errors import InputError

        raise InputError("no bounding box: give --bbox or masks to estimate one")
    n, ok, margin = sweep_direction(ds.centers, box)
    if ok.sum() < 2 or (not subset and not ok.all()):
        raise ConfigurationError(
            f"voxel coloring needs the cameras on one side of a plane that clears the volume (ordinal visibility); "
            f"at most {int(ok.sum())} of {len(ds)} cameras are: use space carving (--method space-carving)"
        )
    used = ds if ok.all() else ds.subset(np.flatnonzero(ok))
    if not ok.all():
        left_out = [v.name for v, k in zip(ds.views, ok, strict=True) if not k]
        warnings.warn(
            f"voxel coloring: no layer order suits all cameras; using the {int(ok.sum())} of {len(ds)} on one side "
            f"of the plane with normal {np.round(n, 3).tolist()} (left out: {', '.join(left_out[:8])}"
            f"{' ...' if len(left_out) > 8 else ''})",
            stacklevel=2,
        )
    grid, hull = starting_grid(used, resolution, box, use_hull)
    setup = photo_setup(
        used, measure, threshold, hull, grid, agree, DEFAULT_THRESHOLD.get(measure), "voxel-coloring", max_angle
    )
    occ = grid.occupancy
    start = int(occ.sum())
    ijk = np.argwhere(occ)
    d = -(grid.centers(ijk) @ n)  # distance from the camera side, increasing along the sweep
    axis_aligned = np.isclose(np.abs(n).max(), 1.0)
    thick = grid.size if axis_aligned else 0.5 * grid.size
    layer = np.floor((d - d.min()) / thick + 1e-9).astype(np.int64)
    order = np.argsort(layer, kind="stable")
    ijk = ijk[order].astype(np.int64)
    starts = np.searchsorted(layer[order], np.arange(layer.max() + 2)).astype(np.int64)
    lat, va, test = lattice(grid), setup.views, setup.test(agree, max_angle, min_views)
    occl = np.zeros(va.valid.shape, np.bool_)
    tested = carved = 0
    n_layers = len(starts) - 1
    chunk = max(1, n_layers // 20)
    bar = tqdm(total=n_layers, desc="voxel coloring", unit="layer", disable=not progress, leave=False)
    for c0 in range(0, n_layers, chunk):
        t_c, c_c = color_layers(occ, ijk, starts[c0 : min(c0 + chunk, n_layers) + 1], lat, va, test, grid.colors, occl)
        tested += t_c
        carved += c_c
        bar.update(min(chunk, n_layers - c0))
    bar.close()
    finish_sdf(grid)
    dt = time.perf_counter() - t0
    grid.info.update(
        method="voxel-coloring",
        measure=measure,
        threshold=setup.threshold,
        **setup.info,
        min_views=min_views,
        start="visual hull" if hull else "full box",
        sweep_normal=n.tolist(),
        cameras_used=int(ok.sum()),
        cameras_total=len(ds),
        layers=int(len(starts) - 1),
        voxels_tested=int(tested),
        voxels_carved=int(carved),
        start_voxels=start,
        occupied=int(occ.sum()),
        time_s=dt,
        voxels_tested_per_s=tested / dt if dt > 0 else 0.0,
    )
    return grid
