"""Silhouette carving: the visual hull (Laurentini 1994) with a sub-voxel surface.

Each reliable view's silhouette becomes a signed distance image (pixels, negative
inside). A voxel's signed distance to the hull is approximated by the largest of
its per-view distances, each sampled bilinearly at the voxel's projection and
scaled from pixels to scene units at the voxel's depth (``d * z / f``): the hull is
the intersection of the silhouette cones, so its distance function is the maximum
of theirs. Marching cubes on this field puts the surface between voxel centres,
not on the staircase of a binary hull.

Evaluation is coarse to fine: cells of a coarse lattice whose centre lies farther
from the surface than the cell's half diagonal (with a margin) are filled whole;
only cells near the surface are subdivided, so the cost follows the surface area,
not the volume.

A voxel that projects outside an image (or behind its camera) gets no evidence from
that view: the Middlebury dino leaves the field of view in some images, and the
object is not carved there.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from numba import njit, prange

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import ConfigurationError, InputError
from ..kernels.sampling import bilinear_taps
from ..memory import check_memory
from ..volume import VoxelGrid, grid_bytes, grid_shape
from .options import CarveOptions
from .views import image_stack, projection_stack

#: Value given to points that no view sees (and to the far field).
FAR = np.float32(1e9)


_SQ2 = np.float32(np.sqrt(2.0))


@njit(cache=True)
def _chamfer_sdt(m, out):
    """Signed chamfer distance (pixels, negative inside) to the silhouette boundary.

    Boundary pixels (a 4-neighbour of the other label) are 0.5 from the boundary,
    which runs along pixel edges; two raster passes with 3x3 weights (1, sqrt 2)
    propagate the distance (within 8 % of Euclidean; exact along rows and columns).
    Works in a buffer with a one-pixel border so that the inner loops need no bounds tests.
    """
    h, w = m.shape
    big = np.float32(1e9)
    half = np.float32(0.5)
    one = np.float32(1.0)
    sq2 = np.float32(_SQ2)
    corner = np.float32(np.sqrt(0.5))  # touching the other label only at a corner
    # The mask with its edge pixels repeated once around: a comparison across the image edge then
    # never differs except where a 4-neighbour inside the image differs too (which wins), so one
    # branch-free pass over the pixels marks the boundary as pairwise tests inside the image would.
    pm = np.empty((h + 2, w + 2), np.uint8)
    for y in range(h + 2):
        yy = min(max(y - 1, 0), h - 1)
        for x in range(w + 2):
            pm[y, x] = m[yy, min(max(x - 1, 0), w - 1)]
    buf = np.empty((h + 2, w + 2), np.float32)
    buf[0, :] = big
    buf[h + 1, :] = big
    for y in range(1, h + 1):
        up, row, dn = pm[y - 1], pm[y], pm[y + 1]
        buf[y, 0] = big
        buf[y, w + 1] = big
        for x in range(1, w + 1):
            c = row[x]
            four = (row[x - 1] ^ c) | (row[x + 1] ^ c) | (up[x] ^ c) | (dn[x] ^ c)
            diag = (up[x - 1] ^ c) | (up[x + 1] ^ c) | (dn[x - 1] ^ c) | (dn[x + 1] ^ c)
            buf[y, x] = half if four else (corner if diag else big)
    # Each pass: the terms from the previous row vectorise; only the in-row scan is serial.
    for y in range(1, h + 1):
        prev = buf[y - 1]
        row = buf[y]
        for x in range(1, w + 1):
            row[x] = min(row[x], prev[x] + one, min(prev[x - 1], prev[x + 1]) + sq2)
        for x in range(1, w + 1):
            row[x] = min(row[x], row[x - 1] + one)
    for y in range(h, 0, -1):
        nxt = buf[y + 1]
        row = buf[y]
        for x in range(1, w + 1):
            row[x] = min(row[x], nxt[x] + one, min(nxt[x - 1], nxt[x + 1]) + sq2)
        for x in range(w, 0, -1):
            row[x] = min(row[x], row[x + 1] + one)
    for y in range(h):
        for x in range(w):
            out[y, x] = -buf[y + 1, x + 1] if m[y, x] else buf[y + 1, x + 1]


@njit(cache=True, parallel=True)
def _chamfer_sdt_stack(masks, rects, out):
    """Chamfer SDT of each mask inside its rectangle ``rects[k] = (x0, y0, x1, y1)``."""
    far = np.float32(FAR)
    H = out.shape[1]
    for k in prange(masks.shape[0]):
        x0, y0, x1, y1 = rects[k, 0], rects[k, 1], rects[k, 2], rects[k, 3]
        # outside the rectangle nothing is sampled; fill it rather than the whole stack up front
        for y in range(H):
            if y < y0 or y >= y1:
                out[k, y, :] = far
            else:
                out[k, y, :x0] = far
                out[k, y, x1:] = far
        if x1 > x0 and y1 > y0:
            _chamfer_sdt(masks[k, y0:y1, x0:x1], out[k, y0:y1, x0:x1])


def sdt_rects(views, bbox, margin_world: float, masks: np.ndarray | None = None) -> np.ndarray:
    """Per view, the pixel rectangle (x0, y0, x1, y1) where the silhouette distances are needed.

    That is the box's projection grown by ``margin_world`` (every voxel centre projects inside
    it; boundaries farther than the margin cannot change which cells the hierarchy fills
    whole), cut to the silhouette's bounding rectangle grown by the same margin when ``masks``
    (V, Hmax, Wmax) are given: beyond it every pixel is outside and farther than the margin
    from the silhouette, which the far value says as well as a distance would.
    """
    lo, hi = (np.asarray(b, float) for b in bbox)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rects = np.zeros((len(views), 4), np.int64)
    for i, v in enumerate(views):
        c = v.camera
        uv, z = c.project(corners)
        if np.any(z <= 0):
            rects[i] = (0, 0, c.width, c.height)
            continue
        m = margin_world * np.sqrt(c.K[0, 0] * c.K[1, 1]) / z.min() + 3
        x0, y0 = np.floor(uv.min(axis=0) - m).astype(int)
        x1, y1 = np.ceil(uv.max(axis=0) + m).astype(int) + 1
        if masks is not None:
            mk = masks[i, : c.height, : c.width]
            cols, rows = np.flatnonzero(mk.any(axis=0)), np.flatnonzero(mk.any(axis=1))
            if len(cols) == 0:
                rects[i] = (0, 0, 0, 0)  # nothing inside: every pixel is far outside
                continue
            x0, x1 = max(x0, int(np.floor(cols[0] - m))), min(x1, int(np.ceil(cols[-1] + m)) + 1)
            y0, y1 = max(y0, int(np.floor(rows[0] - m))), min(y1, int(np.ceil(rows[-1] + m)) + 1)
        rects[i] = (max(x0, 0), max(y0, 0), min(x1, c.width), min(y1, c.height))
    return rects


def silhouette_sdt(mask: np.ndarray) -> np.ndarray:
    """Signed distance (pixels) from each pixel centre to the silhouette boundary, negative inside.

    The boundary lies half-way between inside and outside pixel centres, so a
    bilinear sample crosses zero at the pixel edge (chamfer approximation of the
    Euclidean distance, see :func:`_chamfer_sdt`).

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    (H, W) float32
    """
    m = np.ascontiguousarray(mask, dtype=np.bool_)
    out = np.empty(m.shape, np.float32)
    if not m.any() or m.all():
        out[:] = -FAR if m.all() else FAR
        return out
    _chamfer_sdt(m, out)
    return out


@njit(cache=True, inline="always")
def _bilinear_k(imgs, k, w, h, u, v):
    """Bilinear sample of image k of a stack at (u, v), clamped to its w x h extent (no slicing in the hot loop)."""
    x0, x1, y0, y1, fx, fy = bilinear_taps(w, h, u, v)
    top = imgs[k, y0, x0] * (1 - fx) + imgs[k, y0, x1] * fx
    bot = imgs[k, y1, x0] * (1 - fx) + imgs[k, y1, x1] * fx
    return top * (1 - fy) + bot * fy


@njit(cache=True, parallel=True)
def hull_sdf_points(points, P, f, wh, sdts, cap=FAR):
    """Signed distance (scene units) of points to the visual hull of the views.

    Parameters
    ----------
    points : (N, 3) float64
    P : (V, 3, 4) float64 projection matrices
    f : (V,) focal lengths (pixels)
    wh : (V, 2) int64 image sizes (W, H)
    sdts : (V, Hmax, Wmax) float32 silhouette signed distance images (pixels)
    cap : float
        Values above ``cap`` are reported as ``cap``: once a view puts a point clearly
        outside, the remaining views are skipped for it.

    Returns
    -------
    (N,) float32: max over views that see the point of ``sdt(u, v) * z / f``; ``-FAR`` where none does.

    Notes
    -----
    Views are the outer loop, so each image is read in the spatially coherent order of
    the points (children of a cell are consecutive), which keeps its pixels in cache.
    """
    n = points.shape[0]
    out = np.full(n, -FAR, np.float32)
    for k in range(P.shape[0]):
        w, h = wh[k, 0], wh[k, 1]
        fk = f[k]
        for i in prange(n):
            best = out[i]
            if best >= cap:
                continue
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            zc = P[k, 2, 0] * x + P[k, 2, 1] * y + P[k, 2, 2] * z + P[k, 2, 3]
            if zc <= 0:
                continue
            u = (P[k, 0, 0] * x + P[k, 0, 1] * y + P[k, 0, 2] * z + P[k, 0, 3]) / zc
            v = (P[k, 1, 0] * x + P[k, 1, 1] * y + P[k, 1, 2] * z + P[k, 1, 3]) / zc
            if u < -0.5 or v < -0.5 or u >= w - 0.5 or v >= h - 0.5:
                continue  # outside this image: no evidence
            # Bound before the bilinear sample: chamfer distances differ by at most sqrt 2 between
            # (8-)neighbouring pixels, so where the nearest of the four taps is inside the silhouette
            # (no far value among them: far pixels lie outside it, beyond the rectangle's margin) the
            # sample is at most that tap + sqrt 2. A view that cannot raise the maximum is skipped.
            s0 = sdts[k, min(int(v + 0.5), h - 1), min(int(u + 0.5), w - 1)]
            if s0 < 0 and (s0 + 1.5) * zc / fk <= best:
                continue
            d = _bilinear_k(sdts, k, w, h, u, v) * zc / fk
            if d > best:
                out[i] = min(d, cap)
    return out


def hull_sdf_dense(grid_origin, size, shape, P, f, wh, sdts):
    """Reference: the hull distance at every voxel centre (no hierarchy)."""
    ijk = np.indices(shape).reshape(3, -1).T
    pts = np.ascontiguousarray(grid_origin + (ijk + 0.5) * size)
    return hull_sdf_points(pts, P, f, wh, sdts, FAR).reshape(shape)


@njit(cache=True, parallel=True)
def _hierarchical_kernel(origin, size, P, f, wh, sdts, block, margin, sdf):
    """Coarse-to-fine hull distance into ``sdf``; returns the number of points evaluated."""
    nx, ny, nz = sdf.shape
    bx, by, bz = -(-nx // block), -(-ny // block), -(-nz // block)
    cells = np.empty((bx * by * bz, 3), np.int64)
    n = 0
    for i in range(bx):
        for j in range(by):
            for k in range(bz):
                cells[n, 0], cells[n, 1], cells[n, 2] = i * block, j * block, k * block
                n += 1
    evaluated = 0
    b = block
    while n > 0:
        half = 0.5 * b
        pts = np.empty((n, 3))
        for c in range(n):
            for a in range(3):
                pts[c, a] = origin[a] + (cells[c, a] + half) * size
        reach = margin * 0.5 * np.sqrt(3.0) * b * size
        cap = np.float32(max(reach, 2.0 * size) * 1.01)
        d = hull_sdf_points(pts, P, f, wh, sdts, cap)
        evaluated += n
        if b == 1:
            for c in prange(n):
                sdf[cells[c, 0], cells[c, 1], cells[c, 2]] = d[c]
            break
        near = np.abs(d) <= reach
        for c in prange(n):
            if not near[c]:
                i0, j0, k0 = cells[c, 0], cells[c, 1], cells[c, 2]
                for i in range(i0, min(i0 + b, nx)):
                    for j in range(j0, min(j0 + b, ny)):
                        for k in range(k0, min(k0 + b, nz)):
                            sdf[i, j, k] = d[c]
        h = b // 2
        new = np.empty((int(near.sum()) * 8, 3), np.int64)
        m = 0
        for c in range(n):
            if near[c]:
                for di in (0, h):
                    for dj in (0, h):
                        for dk in (0, h):
                            i, j, k = cells[c, 0] + di, cells[c, 1] + dj, cells[c, 2] + dk
                            if i < nx and j < ny and k < nz:
                                new[m, 0], new[m, 1], new[m, 2] = i, j, k
                                m += 1
        cells = new
        n = m
        b = h
    return evaluated


def visual_hull(
    ds: Dataset,
    resolution: int = 128,
    *,
    bbox=None,
    block: int | None = None,
    hierarchical: bool = True,
    min_views: int = 2,
    progress: bool = False,
) -> VoxelGrid:
    """Visual hull of the reliable silhouettes, with a sub-voxel signed distance.

    Parameters
    ----------
    ds : Dataset
        Views with masks; only those with ``mask_reliable`` are used.
    resolution : int
        Voxels along the longest side of the box.
    bbox : (min_xyz, max_xyz), optional
        Working volume (default ``ds.bbox``).
    block : int, optional
        Coarsest cell size of the hierarchy (voxels, a power of two); default 8 up to 128^3, 16 above.
    hierarchical : bool
        Coarse-to-fine evaluation (False evaluates every voxel; same result up to the clamped far field).
    min_views : int
        Fewest reliable silhouettes accepted.

    Returns
    -------
    VoxelGrid
        ``occupancy`` (inside every silhouette that sees the voxel) and ``sdf`` (scene units).

    Notes
    -----
    Voxels that project outside an image are not carved by it (no evidence). The hull
    contains the object only when the masks do: masks that cut into the object carve it.

    References
    ----------
    A. Laurentini, "The visual hull concept for silhouette-based image understanding", PAMI 1994.
    """
    CarveOptions.validate_arguments(locals())
    t0 = time.perf_counter()
    views = ds.silhouette_views()
    if len(views) < min_views:
        raise ConfigurationError(
            f"visual hull needs at least {min_views} views with reliable masks; this dataset has {len(views)} "
            "(give --masks DIR)"
        )
    box = bbox if bbox is not None else ensure_bbox(ds)
    if box is None:
        raise InputError("no bounding box: give --bbox or masks to estimate one")
    if block is None:
        block = 8 if resolution <= 128 else 16
    if block < 1 or block & (block - 1):
        raise InputError(f"block must be a power of two (got {block})")
    shape, _ = grid_shape(box, resolution)
    # Beside the grid, the hierarchy's finest level lists the children of the cells near the surface:
    # up to about 36 n^2 of them for a closed surface in an n^3 grid, 24 bytes each (scripts/check_memory.py).
    check_memory(
        grid_bytes(shape, colors=False, sdf=True) + 864 * max(shape) ** 2,
        f"visual hull {shape[0]}x{shape[1]}x{shape[2]}",
        "use a lower --resolution",
    )
    grid = VoxelGrid.empty(box, resolution, sdf=True, fill=False, zero=False)
    P, f, wh = projection_stack(views)
    H, W = int(wh[:, 1].max()), int(wh[:, 0].max())
    sdts = np.empty((len(views), H, W), np.float32)
    margin = 1.25 * 0.5 * np.sqrt(3) * block * grid.size  # the coarsest cells' reach, with room to spare
    masks = image_stack(views, "mask")
    _chamfer_sdt_stack(masks, sdt_rects(views, box, margin, masks), sdts)
    t1 = time.perf_counter()
    if hierarchical:
        sdf = grid.sdf
        evaluated = _hierarchical_kernel(grid.origin, grid.size, P, f, wh, sdts, block, 1.15, sdf)
    else:
        sdf = hull_sdf_dense(grid.origin, grid.size, grid.shape, P, f, wh, sdts)
        evaluated = sdf.size
    grid.sdf = sdf
    np.less(sdf, 0, out=grid.occupancy)  # in place: no second grid-sized array at the peak
    grid.info.update(
        method="silhouette",
        views=len(views),
        resolution=resolution,
        shape=list(grid.shape),
        voxel_size=grid.size,
        evaluated_points=int(evaluated),
        occupied=int(grid.occupancy.sum()),
        time_prepare_s=t1 - t0,
        time_carve_s=time.perf_counter() - t1,
    )
    return grid


#: :func:`check_masks` warns when the hull's projection covers less than this share of some view's mask.
COVERAGE_WARN = 0.9


def check_masks(grid: VoxelGrid, ds: Dataset) -> np.ndarray:
    """Whether a dataset's reliable masks agree, judged by their visual hull ``grid``.

    Sets ``grid.info["mask_coverage"]`` = [smallest, median] :func:`mask_coverage` over the views and
    warns when the smallest is below :data:`COVERAGE_WARN`. The carving commands run it on their
    starting hull (it costs tens of milliseconds, so :func:`visual_hull` itself does not). Returns the
    per-view shares.
    """
    views = ds.silhouette_views()
    if not views:
        return np.zeros(0)
    masks = image_stack(views, "mask")
    coverage = mask_coverage(grid, views, masks)
    # a view whose mask is empty (the object outside its frame) has nothing to cover
    coverage[~masks.reshape(len(views), -1).any(axis=1)] = 1.0
    grid.info["mask_coverage"] = [float(coverage.min()), float(np.median(coverage))]
    if coverage.min() < COVERAGE_WARN:
        worst = int(np.argmin(coverage))
        occ = grid.occupancy
        clipped = any(f.any() for f in (occ[0], occ[-1], occ[:, 0], occ[:, -1], occ[:, :, 0], occ[:, :, -1]))
        why = (
            "the hull reaches the border of the box, which cuts it: give a larger --bbox"
            if clipped
            else "the masks disagree, and the hull keeps only what all of them hold (parts of the object missing "
            "from some masks, e.g. darker than a threshold recipe's cut: --mask-threshold or --masks; or cameras "
            "that do not fit the images)"
        )
        warnings.warn(
            f"visual hull: it covers only {coverage[worst]:.0%} of view {views[worst].name}'s mask (median "
            f"{np.median(coverage):.0%} over {len(views)} views): {why}",
            stacklevel=3,
        )
    return coverage


def mask_coverage(grid: VoxelGrid, views, masks: np.ndarray, cells: int = 64, pixels: int = 200) -> np.ndarray:
    """Share of each view's mask (V,) that the hull's projection covers.

    The hull is inside every silhouette by construction, so a share well below 1 means the other
    views' silhouettes cut away what this one holds: masks that disagree (an object part missing
    from some of them) or cameras that do not fit. A check, not a measurement, kept to a few
    milliseconds: the hull is taken at about ``cells`` cells along its longest side (every k-th
    voxel), its surface cells are splatted as disks of their projected half diagonal into images
    of about ``pixels`` pixels along the longer side, and the splats' outline is filled; the share
    comes out slightly high, never low. 0 for a view when the hull is empty.
    """
    from scipy.ndimage import binary_dilation, binary_erosion, binary_fill_holes

    k = max(1, max(grid.occupancy.shape) // cells)
    sub = grid.occupancy[k // 2 :: k, k // 2 :: k, k // 2 :: k]
    idx = np.argwhere(sub & ~binary_erosion(sub, border_value=0))
    if len(idx) == 0:
        return np.zeros(len(views))
    pts = np.asarray(grid.origin) + (idx * k + k // 2 + 0.5) * grid.size
    out = np.zeros(len(views))
    for n, v in enumerate(views):
        cam = v.camera
        uv, z = cam.project(pts)
        ok = z > 0
        if not ok.any():
            continue
        s = max(1, -(-max(cam.width, cam.height) // pixels))  # image step
        m = masks[n, : cam.height : s, : cam.width : s]
        h, w = m.shape
        x = np.floor((uv[ok, 0] + 0.5) / s).astype(np.int64)
        y = np.floor((uv[ok, 1] + 0.5) / s).astype(np.int64)
        inside = (x >= 0) & (y >= 0) & (x < w) & (y < h)
        img = np.zeros((h, w), bool)
        img[y[inside], x[inside]] = True
        r = 0.5 * np.sqrt(3) * k * grid.size * float(cam.K[0, 0]) / float(np.median(z[ok])) / s + 0.5
        rr = int(np.ceil(r))
        yy, xx = np.mgrid[-rr : rr + 1, -rr : rr + 1]
        # the surface's projection outlines the hull's; filling it gives the covered silhouette
        img = binary_fill_holes(binary_dilation(img, structure=(xx**2 + yy**2) <= r * r))
        out[n] = (img & m).sum() / max(int(m.sum()), 1)
    return out
