"""TSDF fusion (Curless & Levoy 1996) in a sparse block grid.

Each voxel keeps a truncated signed distance to the nearest observed surface along
the camera's viewing direction (the depth map sampled bilinearly at the voxel's
projection where the four pixels around it lie on one surface, else the nearest
pixel), positive in front of the surface (towards the camera) and negative behind,
as a weighted running average over the depth maps:
``D <- (W D + w d) / (W + w)``, ``W <- W + w``. Only blocks of 8^3 voxels near
observed surfaces are allocated, so fine voxels fit in memory over large volumes;
the mesh is the zero level set, extracted by marching cubes over the allocated
blocks.
"""

from __future__ import annotations

import numpy as np
import trimesh
from numba import njit, prange

from ..camera import Camera
from ..errors import InputError
from ..isosurface import clean_mesh
from ..kernels.arrays import read_only
from ..memory import array_bytes, check_memory

BLOCK = 8


@njit(cache=True, parallel=True)
def _mark_touched(depth, Kinv, Rt, C, origin, block_len, lo, nb, trunc, stride, touched):
    """Flag, in the block grid, the blocks within ``trunc`` of the back-projected depth pixels.

    Samples each pixel's ray every half block between ``d - trunc`` and ``d + trunc``.
    Rows run in parallel; every write stores True, so the result does not depend on timing.
    ``touched`` covers blocks ``lo .. lo + nb`` of the volume's block grid (a chunk's range): block
    indices are found from the volume's origin, then shifted, so a chunk flags exactly the blocks
    the whole volume would flag there.
    """
    h, w = depth.shape
    step = 0.5 * block_len
    for yy in prange((h + stride - 1) // stride):
        y = yy * stride
        for x in range(0, w, stride):
            d = depth[y, x]
            if not (d > 0) or not np.isfinite(d):
                continue
            # ray direction with camera-z 1, in world coordinates: its parameter is the depth
            rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
            ry = Kinv[1, 1] * y + Kinv[1, 2]
            dx = Rt[0, 0] * rx + Rt[0, 1] * ry + Rt[0, 2]
            dy = Rt[1, 0] * rx + Rt[1, 1] * ry + Rt[1, 2]
            dz = Rt[2, 0] * rx + Rt[2, 1] * ry + Rt[2, 2]
            norm = np.sqrt(dx * dx + dy * dy + dz * dz)
            n_steps = int(np.ceil(2 * trunc * norm / step)) + 1
            for s in range(n_steps):
                t = max(d - trunc + s * (2 * trunc) / max(n_steps - 1, 1), 1e-6)
                bi = int(np.floor((C[0] + dx * t - origin[0]) / block_len)) - lo[0]
                bj = int(np.floor((C[1] + dy * t - origin[1]) / block_len)) - lo[1]
                bk = int(np.floor((C[2] + dz * t - origin[2]) / block_len)) - lo[2]
                if bi < 0 or bj < 0 or bk < 0 or bi >= nb[0] or bj >= nb[1] or bk >= nb[2]:
                    continue
                touched[bi, bj, bk] = True


@njit(cache=True)
def _allocate(touched, block_ids, lo, order, n_alloc, flag):
    """Give touched blocks ids (in grid order, so runs are reproducible) and flag them active.

    ``touched`` and ``block_ids`` cover blocks ``lo ..``; ``order`` holds the volume's block indices.

    Returns the new number of allocated blocks, or -1 when ``order`` is full (nothing changed then
    for the blocks not yet reached; the caller grows the arrays and calls again).
    """
    nx, ny, nz = touched.shape
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if not touched[i, j, k]:
                    continue
                b = block_ids[i, j, k]
                if b < 0:
                    if n_alloc >= order.shape[0]:
                        return -1
                    b = n_alloc
                    block_ids[i, j, k] = b
                    order[b, 0], order[b, 1], order[b, 2] = lo[0] + i, lo[1] + j, lo[2] + k
                    n_alloc += 1
                flag[b] = True
    return n_alloc


@njit(cache=True, inline="always")
def _bilinear_depth(depth, u, v, nearest, tol):
    """Depth at (u, v) interpolated from the four pixels around it when they lie on one surface
    (all valid and within ``tol`` of the nearest pixel's depth), else the nearest pixel's depth."""
    h, w = depth.shape
    x0 = int(np.floor(u))
    y0 = int(np.floor(v))
    if x0 < 0 or y0 < 0 or x0 + 1 >= w or y0 + 1 >= h:
        return nearest
    a, b = depth[y0, x0], depth[y0, x0 + 1]
    c, e = depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]
    if not (a > 0 and b > 0 and c > 0 and e > 0):
        return nearest
    if abs(a - nearest) > tol or abs(b - nearest) > tol or abs(c - nearest) > tol or abs(e - nearest) > tol:
        return nearest
    fx = u - x0
    fy = v - y0
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + e * fx) * fy


@njit(cache=True, parallel=True)
def _integrate(active, order, origin, voxel, trunc, depth, weight_map, image, has_color, P, w_max, tsdf, weight, color):
    """Update the voxels of the ``active`` blocks with one depth map (weighted running average)."""
    h, w = depth.shape
    # projective coordinates are linear along a voxel column: step them instead of recomputing
    sx, sy, sz = P[0, 2] * voxel, P[1, 2] * voxel, P[2, 2] * voxel
    for a in prange(active.shape[0]):
        b = active[a]
        bi, bj, bk = order[b, 0], order[b, 1], order[b, 2]
        z0 = origin[2] + (bk * 8 + 0.5) * voxel
        for i in range(8):
            x = origin[0] + ((bi * 8 + i) + 0.5) * voxel
            for j in range(8):
                y = origin[1] + ((bj * 8 + j) + 0.5) * voxel
                px = P[0, 0] * x + P[0, 1] * y + P[0, 2] * z0 + P[0, 3]
                py = P[1, 0] * x + P[1, 1] * y + P[1, 2] * z0 + P[1, 3]
                pz = P[2, 0] * x + P[2, 1] * y + P[2, 2] * z0 + P[2, 3]
                for k in range(8):
                    zc = pz + k * sz
                    if zc <= 0:
                        continue
                    u = (px + k * sx) / zc
                    v = (py + k * sy) / zc
                    # pixel centres at integer coordinates: nearest pixel
                    ui = int(np.floor(u + 0.5))
                    vi = int(np.floor(v + 0.5))
                    if ui < 0 or vi < 0 or ui >= w or vi >= h:
                        continue
                    d = depth[vi, ui]
                    if not (d > 0) or not np.isfinite(d):
                        continue
                    sdf = d - zc
                    # the bilinear sample moves d by at most trunc: decide far voxels on the nearest pixel
                    if sdf < -2 * trunc:
                        continue
                    if sdf < 2 * trunc:
                        sdf = _bilinear_depth(depth, u, v, d, trunc) - zc
                        if sdf < -trunc:
                            continue
                    ws = weight_map[vi, ui]
                    if not (ws > 0):
                        continue
                    val = min(1.0, sdf / trunc)
                    W = weight[b, i, j, k]
                    nw = W + ws
                    tsdf[b, i, j, k] = (tsdf[b, i, j, k] * W + val * ws) / nw
                    weight[b, i, j, k] = min(nw, w_max)
                    if has_color:
                        for c in range(3):
                            color[b, i, j, k, c] = (color[b, i, j, k, c] * W + image[vi, ui, c] * ws) / nw


class TSDFVolume:
    """Truncated signed distance volume with sparse 8^3 blocks.

    Parameters
    ----------
    bbox : (min_xyz, max_xyz)
        Volume that may be allocated (scene units).
    voxel_size : float
        Voxel edge (scene units), required.
    truncation : float, optional
        Truncation distance (scene units); default 4 voxels.
    max_weight : float
        Cap on a voxel's accumulated weight (lets later frames still move the surface).
    max_blocks : int, optional
        Cap on allocated blocks (default: what the memory guard allows).
    pad : float, optional
        Margin added around ``bbox`` on every side (scene units); default the truncation plus one
        voxel, so that a surface lying on the box's faces still has voxels on both sides of it and
        is extracted (tight boxes from README files put object faces exactly there).

    Examples
    --------
    >>> vol = TSDFVolume(ds.bbox, voxel_size=0.005)              # doctest: +SKIP
    >>> for v in ds.views: vol.integrate(v.depth, v.camera, v.image)
    >>> mesh = vol.extract_mesh()

    References
    ----------
    B. Curless and M. Levoy, "A Volumetric Method for Building Complex Models from Range Images", SIGGRAPH 1996.
    """

    def __init__(
        self,
        bbox,
        voxel_size: float,
        truncation: float | None = None,
        *,
        max_weight: float = 1e4,
        max_blocks: int | None = None,
        pad: float | None = None,
        blocks: tuple | None = None,
    ) -> None:
        from ..dataset import as_bbox

        lo, hi = as_bbox(bbox)
        if not (isinstance(voxel_size, int | float | np.floating) and voxel_size > 0 and np.isfinite(voxel_size)):
            raise InputError(f"voxel_size must be a positive number of scene units (got {voxel_size!r})")
        self.voxel_size = float(voxel_size)
        self.truncation = 4 * self.voxel_size if truncation is None else float(truncation)
        if not self.truncation > 0:
            raise InputError(f"truncation must be positive (got {truncation})")
        self.pad = self.truncation + self.voxel_size if pad is None else float(pad)
        if not self.pad >= 0:
            raise InputError(f"pad must be a non-negative number of scene units (got {pad!r})")
        self.bbox = (lo, hi)
        self.origin = lo - self.pad
        self.block_len = BLOCK * self.voxel_size
        self.nb = np.maximum(np.ceil((hi - lo + 2 * self.pad) / self.block_len).astype(np.int64), 1)
        self.lo, self.span = self._block_range(blocks)
        check_memory(
            array_bytes(tuple(self.span), np.int32),
            f"TSDF block index {tuple(self.span)}",
            "use a larger voxel size or a smaller box",
        )
        self.block_ids = np.full(tuple(self.span), -1, np.int32)
        per_block = BLOCK**3 * (4 + 4 + 12)
        if max_blocks is None:
            from ..memory import memory_limit

            max_blocks = int(min(np.prod(self.span), memory_limit()[0] // per_block))
        self.max_blocks = int(max_blocks)
        self.max_weight = float(max_weight)
        self.n_blocks = 0
        cap = min(self.max_blocks, 1024)
        self.order = np.zeros((cap, 3), np.int64)
        self.tsdf = np.ones((cap, BLOCK, BLOCK, BLOCK), np.float32)
        self.weight = np.zeros((cap, BLOCK, BLOCK, BLOCK), np.float32)
        self.color = np.zeros((cap, BLOCK, BLOCK, BLOCK, 3), np.float32)
        self.frames = 0

    def _block_range(self, blocks) -> tuple[np.ndarray, np.ndarray]:
        """First block and number of blocks per axis of the part of the block grid this volume holds."""
        if blocks is None:
            return np.zeros(3, np.int64), self.nb.copy()
        b_lo, b_hi = (np.asarray(b, np.int64).reshape(3) for b in blocks)
        b_lo, b_hi = np.maximum(b_lo, 0), np.minimum(b_hi, self.nb)
        if not (b_hi > b_lo).all():
            raise InputError(f"TSDF block range {blocks} holds no block of the {tuple(self.nb)} grid")
        return b_lo, b_hi - b_lo

    @property
    def nbytes(self) -> int:
        """Bytes held by the allocated blocks and the block index."""
        n = self.n_blocks * BLOCK**3 * (4 + 4 + 12)
        return n + self.block_ids.nbytes

    def _grow(self, need: int) -> None:
        cap = self.order.shape[0]
        if need <= cap:
            return
        new = min(max(need, 2 * cap), self.max_blocks)
        check_memory(
            (new - cap) * BLOCK**3 * 20,
            f"TSDF blocks ({new} of {BLOCK}^3 voxels)",
            "use a larger voxel size or a smaller box",
        )
        self.order = np.concatenate([self.order, np.zeros((new - cap, 3), np.int64)])
        self.tsdf = np.concatenate([self.tsdf, np.ones((new - cap, BLOCK, BLOCK, BLOCK), np.float32)])
        self.weight = np.concatenate([self.weight, np.zeros((new - cap, BLOCK, BLOCK, BLOCK), np.float32)])
        self.color = np.concatenate([self.color, np.zeros((new - cap, BLOCK, BLOCK, BLOCK, 3), np.float32)])

    def touched_blocks(self, depth: np.ndarray, camera: Camera, stride: int = 1) -> np.ndarray:
        """bool per block of this volume's range: within the truncation of a back-projected depth pixel.

        :meth:`integrate` updates exactly these blocks; a chunk calls this first to skip (without
        loading its image) a view that sees nothing of it.
        """
        depth = read_only(depth, np.float32)
        if depth.shape != (camera.height, camera.width):
            raise InputError(
                f"depth map is {depth.shape[1]}x{depth.shape[0]}, the camera {camera.width}x{camera.height}"
            )
        touched = np.zeros(tuple(self.span), np.bool_)
        Kinv = np.linalg.inv(camera.K)
        args = (Kinv, camera.R.T.copy(), camera.center, self.origin, self.block_len, self.lo, self.span)
        _mark_touched(depth, *args, self.truncation, stride, touched)
        return touched

    def integrate(
        self,
        depth: np.ndarray,
        camera: Camera,
        image: np.ndarray | None = None,
        weight: np.ndarray | float | None = None,
        *,
        stride: int = 1,
        touched: np.ndarray | None = None,
    ) -> None:
        """Fuse one depth map.

        Parameters
        ----------
        depth : (H, W) float
            Camera-z depth in scene units; 0 or non-finite = no data.
        camera : Camera
        image : (H, W, 3) float in [0, 1], optional
            Colours to fuse.
        weight : (H, W) float or float, optional
            Per-pixel weight of this frame's samples (e.g. confidence); default 1.
        stride : int
            Pixel stride for block allocation (1 is exact; 2 is faster for dense maps).
        touched : bool array, optional
            :meth:`touched_blocks` of this depth map, when already computed.
        """
        depth = read_only(depth, np.float32)
        if image is not None and np.asarray(image).shape[:2] != depth.shape:
            raise InputError("image and depth map sizes differ")
        if weight is None:
            wmap = np.ones(depth.shape, np.float32)
        elif np.isscalar(weight):
            wmap = np.full(depth.shape, float(weight), np.float32)
        else:
            wmap = np.asarray(weight, np.float32)
            if wmap.shape != depth.shape:
                raise InputError("weight map and depth map sizes differ")
        if touched is None:
            touched = self.touched_blocks(depth, camera, stride)
        active = self._activate(touched)
        img = read_only(np.zeros((1, 1, 3), np.float32) if image is None else image, np.float32)
        _integrate(
            active,
            self.order,
            self.origin,
            self.voxel_size,
            self.truncation,
            depth,
            read_only(wmap),
            img,
            image is not None,
            camera.P,
            self.max_weight,
            self.tsdf,
            self.weight,
            self.color,
        )
        self.frames += 1

    def _activate(self, touched: np.ndarray) -> np.ndarray:
        """Allocate the touched blocks (growing the arrays as needed); their ids, in grid order."""
        while True:
            flag = np.zeros(self.order.shape[0], np.bool_)
            n = _allocate(touched, self.block_ids, self.lo, self.order, self.n_blocks, flag)
            self.n_blocks = int((self.block_ids >= 0).sum())
            if n >= 0:
                break
            if self.order.shape[0] >= self.max_blocks:
                raise InputError(f"TSDF needs more than {self.max_blocks} blocks; use a larger voxel size")
            self._grow(2 * self.order.shape[0])
        return np.flatnonzero(flag[: self.n_blocks]).astype(np.int64)

    def surface(self, lo_b, hi_b, min_weight: float = 0.0):
        """Marching cubes of blocks ``lo_b .. hi_b`` (volume block indices, allocated ones only).

        Returns vertices in voxel-index units relative to voxel ``lo_b * 8`` (float32, as scikit-image
        gives them), faces of cubes whose eight corners were observed, and vertex colours (uint8, or
        None without colour); None when these blocks hold no zero crossing.
        """
        from skimage.measure import marching_cubes

        lo_b, hi_b = np.asarray(lo_b, np.int64), np.asarray(hi_b, np.int64)
        order = self.order[: self.n_blocks]
        inside = np.all((order >= lo_b) & (order < hi_b), axis=1)
        shape = tuple(int(s) for s in (hi_b - lo_b) * BLOCK)
        check_memory(array_bytes(shape, np.float32) * 3, f"TSDF extraction grid {shape}", "use a larger voxel size")
        D = np.ones(shape, np.float32)
        observed = np.zeros(shape, np.bool_)
        if inside.all():  # the whole volume: no copy of the blocks
            _scatter(self.tsdf, self.weight, order - lo_b, float(min_weight), D, observed)
        else:
            ids = np.flatnonzero(inside)
            _scatter(self.tsdf[ids], self.weight[ids], order[ids] - lo_b, float(min_weight), D, observed)
        if not (observed & (D < 0)).any() or not (observed & (D > 0)).any():
            return None
        # Exact zeros make degenerate triangles: nudge them to the front side.
        D[D == 0] = 1e-6
        # Degenerate triangles are kept (clean_mesh drops those repeating a vertex index): which are
        # degenerate in scikit-image's float32 coordinates depends on where the grid starts, so
        # removing them would make a chunk's faces differ from the whole volume's (mvrecon.fusion.chunked).
        verts, faces, _, _ = marching_cubes(D, 0.0, gradient_direction="descent", allow_degenerate=True)
        # Keep triangles of cubes whose eight corners were all observed: unobserved voxels
        # (behind the truncation band, or never seen) would make false crossings.
        faces = faces[_faces_observed(verts, faces, observed)]
        keep = np.unique(faces)
        remap = np.full(len(verts), -1, np.int64)
        remap[keep] = np.arange(len(keep))
        verts, faces = verts[keep], remap[faces]
        rgb = None
        if self.frames and self.color.any():
            rgb = np.zeros((len(verts), 3), np.float32)
            _vertex_colors(verts, lo_b - self.lo, self.block_ids, self.color, rgb)
            rgb = np.clip(rgb * 255, 0, 255).astype(np.uint8)
        return verts, faces, rgb

    def extract_mesh(
        self, *, min_weight: float = 0.0, min_component: float = 0.0, keep_share: float = 0.0
    ) -> trimesh.Trimesh:
        """The zero level set by marching cubes over the allocated blocks, with vertex colours.

        The blocks are scattered into one dense grid over their bounding range (numba), meshed by one
        scikit-image marching cubes call; triangles of cubes with an unobserved corner are dropped,
        and components are labelled on the vertex graph (scipy), not by splitting meshes.

        Parameters
        ----------
        min_weight : float
            Voxels with less accumulated weight are treated as unobserved.
        min_component : float
            Drop connected components with fewer than this share of all faces (clean-up of floaters).
        keep_share : float
            Also drop components with fewer than this share of the largest component's faces.
        """
        if self.n_blocks == 0:
            raise InputError("TSDF volume is empty: no depth was integrated inside the box")
        order = self.order[: self.n_blocks]
        lo_b = order.min(axis=0)
        got = self.surface(lo_b, order.max(axis=0) + 1, min_weight)
        if got is None:
            raise InputError("TSDF volume holds no surface (no zero crossing among observed voxels)")
        verts, faces, rgb = got
        return self.to_mesh(verts, faces, rgb, lo_b, min_component=min_component, keep_share=keep_share)

    def to_mesh(self, verts, faces, rgb, lo_b, *, min_component: float = 0.0, keep_share: float = 0.0):
        """Mesh in scene units from :meth:`surface`'s output (vertices relative to block ``lo_b``), cleaned."""
        from .meshing import keep_components

        origin = self.origin + (np.asarray(lo_b) * BLOCK + 0.5) * self.voxel_size
        mesh = trimesh.Trimesh(verts * self.voxel_size + origin, faces, process=False)
        if rgb is not None:
            mesh.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
        mesh = clean_mesh(mesh, 0)
        return keep_components(mesh, min_share=min_component, share_of_largest=keep_share)


@njit(cache=True, parallel=True)
def _scatter(tsdf, weight, order, min_weight, D, observed):
    """Copy the blocks' distances and observed flags into the dense grid (block ``b`` at ``order[b] * 8``)."""
    for b in prange(order.shape[0]):
        i0, j0, k0 = order[b, 0] * BLOCK, order[b, 1] * BLOCK, order[b, 2] * BLOCK
        for i in range(BLOCK):
            for j in range(BLOCK):
                for k in range(BLOCK):
                    D[i0 + i, j0 + j, k0 + k] = tsdf[b, i, j, k]
                    observed[i0 + i, j0 + j, k0 + k] = weight[b, i, j, k] > min_weight


@njit(cache=True, parallel=True)
def _faces_mask(verts, faces, observed, out):
    nx, ny, nz = observed.shape
    for f in prange(faces.shape[0]):
        c = np.zeros(3, np.int64)
        for a in range(3):
            m = (verts[faces[f, 0], a] + verts[faces[f, 1], a] + verts[faces[f, 2], a]) / 3.0
            c[a] = int(np.floor(m))
        i = min(max(c[0], 0), nx - 2)
        j = min(max(c[1], 0), ny - 2)
        k = min(max(c[2], 0), nz - 2)
        ok = True
        for di in range(2):
            for dj in range(2):
                for dk in range(2):
                    ok = ok and observed[i + di, j + dj, k + dk]
        out[f] = ok


def _faces_observed(verts: np.ndarray, faces: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """bool per face: the marching cube holding the face's centroid has eight observed corners."""
    out = np.zeros(len(faces), np.bool_)
    if len(faces):
        _faces_mask(verts.astype(np.float64), faces.astype(np.int64), observed, out)
    return out


@njit(cache=True, parallel=True)
def _vertex_colors(verts, lo_b, block_ids, color, out):
    """Colour of the voxel nearest each vertex (grid-index coordinates relative to block ``lo_b``)."""
    nx, ny, nz = block_ids.shape
    for v in prange(verts.shape[0]):
        gi = int(np.floor(verts[v, 0] + 0.5)) + lo_b[0] * BLOCK
        gj = int(np.floor(verts[v, 1] + 0.5)) + lo_b[1] * BLOCK
        gk = int(np.floor(verts[v, 2] + 0.5)) + lo_b[2] * BLOCK
        bi, bj, bk = gi // BLOCK, gj // BLOCK, gk // BLOCK
        if bi < 0 or bj < 0 or bk < 0 or bi >= nx or bj >= ny or bk >= nz:
            continue
        b = block_ids[bi, bj, bk]
        if b < 0:
            continue
        for c in range(3):
            out[v, c] = color[b, gi - bi * BLOCK, gj - bj * BLOCK, gk - bk * BLOCK, c]
