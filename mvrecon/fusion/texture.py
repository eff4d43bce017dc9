"""Texture maps for meshes from calibrated views, in the spirit of Waechter, Moehrle & Goesele 2014.

"Let There Be Color! Large-Scale Texturing of 3D Reconstructions" (ECCV 2014) in four steps:

1. **UV atlas** by xatlas (charts cut and packed; face order kept).
2. **View selection**: each face gets one view, chosen by a Markov random field over the face
   adjacency: the data term prefers the view where the face is largest in pixels (projected area:
   resolution and angle at once; grazing views below ``min_cos`` are excluded), the Potts term
   prefers the neighbours' view (few seams); solved by iterated conditional modes from the best
   view. A view is a candidate only where the face is visible: rays from the camera centre to the
   face's centroid and to points near its corners (Open3D ``RaycastingScene``, an exact z-buffer)
   must reach them first, so occluded views never paint a face.
3. **Global colour adjustment**: one gain per view and channel, from the least-squares agreement
   (in log colour) of every face seen by its view and by the others, regularised towards 1: the
   global step of Waechter et al.'s seam levelling, as a per-view exposure (gain) correction.
4. **Blending across view borders**: a texel's colour is the mean of the views of the faces around
   its face's corners, weighted by barycentric interpolation of each corner's share of faces per
   view (each only where the texel is visible in that view): inside a patch one view, across a seam
   a feathered mix over one ring of faces (a local substitute for their Poisson editing).

The texture size follows the views: texels per scene unit are those of each face's chosen view (its
pixel density), so the atlas samples the images at about their resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import trimesh

from ..camera import Camera
from ..errors import InputError

#: Largest texture side, texels (what common viewers and GPUs load).
MAX_SIZE = 8192
#: Smallest texture side chosen automatically.
MIN_SIZE = 256


@dataclass
class TextureInfo:
    """What :func:`texture_mesh` did (also in ``mesh.metadata["texture"]``)."""

    size: tuple[int, int]  #: texture (width, height), texels
    charts: int  #: xatlas charts
    views_used: int  #: views that paint at least one face
    faces_unseen: int  #: faces no view sees (filled from neighbouring texels)
    gains: np.ndarray  #: (V, 3) per-view colour gains applied
    seconds: dict  #: wall time per step


# -- ray casting: visibility ------------------------------------------------------------------


class _Caster:
    """Open3D ray casting against one mesh; rays are built from mvrecon's Camera, so no pixel shift enters."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)),
        )

    def visible(self, center: np.ndarray, points: np.ndarray, rel_tol: float = 1e-3) -> np.ndarray:
        """bool (N,): whether the segment from ``center`` to each point is free of other surfaces.

        The first hit along the ray must be no nearer than the point itself, less ``rel_tol`` of
        the distance (float32 ray casting and points that lie on the surface).
        """
        d = points - center
        dist = np.linalg.norm(d, axis=1)
        rays = np.concatenate([np.broadcast_to(center, d.shape), d / np.maximum(dist, 1e-12)[:, None]], axis=1)
        t = self.scene.cast_rays(self._o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
        return t >= dist * (1 - rel_tol) - 1e-9

    def cast(self, camera: Camera) -> dict[str, np.ndarray]:
        """Per pixel of ``camera``: ``face`` (-1 where the ray misses) and ``bary`` (H*W, 2) of vertices 1 and 2."""
        o, d = camera.rays()
        r = self.scene.cast_rays(self._o3d.core.Tensor(np.concatenate([o, d], axis=1).astype(np.float32)))
        hit = np.isfinite(r["t_hit"].numpy())
        face = np.where(hit, r["primitive_ids"].numpy().astype(np.int64), -1)
        return {"face": face, "bary": r["primitive_uvs"].numpy().astype(np.float64)}


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Colours (N, C) of ``img`` (H, W, C) at pixel coordinates ``uv`` (N, 2) (centres at integers, clamped)."""
    H, W = img.shape[:2]
    u = np.clip(uv[:, 0], 0, W - 1)
    v = np.clip(uv[:, 1], 0, H - 1)
    u0 = np.minimum(np.floor(u).astype(np.int64), W - 2 if W > 1 else 0)
    v0 = np.minimum(np.floor(v).astype(np.int64), H - 2 if H > 1 else 0)
    fu, fv = (u - u0)[:, None], (v - v0)[:, None]
    u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
    top = img[v0, u0] * (1 - fu) + img[v0, u1] * fu
    bot = img[v1, u0] * (1 - fu) + img[v1, u1] * fu
    return top * (1 - fv) + bot * fv


def _rgb(img: np.ndarray) -> np.ndarray:
    return np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., :3]


# -- step 2: candidate views and the labelling ------------------------------------------------


def face_scores(caster: _Caster, V: np.ndarray, F: np.ndarray, cameras: list[Camera], masks, min_cos: float):
    """Data term of the view selection: (F, V) projected face area in pixels, 0 where a view may not paint.

    A view may paint a face when the face faces it (``cos`` above ``min_cos``), lies inside the image
    (all corners), its centroid is inside the view's mask (when it has one), and the ray-cast
    visibility test passes for the centroid and for three points near the corners (at 0.8 of the way
    from the centroid, so that neighbouring faces do not count as occluders).
    """
    tri = V[F]
    cen = tri.mean(axis=1)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    samples = np.concatenate([cen[None], cen[None] + 0.8 * (tri.transpose(1, 0, 2) - cen[None])])  # (4, F, 3)
    scores = np.zeros((len(F), len(cameras)), np.float32)
    for j, cam in enumerate(cameras):
        to_cam = cam.center - cen
        cos = np.einsum("ij,ij->i", nrm, to_cam) / np.linalg.norm(to_cam, axis=1)
        uv, z = cam.project(tri.reshape(-1, 3))
        uv = uv.reshape(-1, 3, 2)
        ok = (cos > min_cos) & np.all(z.reshape(-1, 3) > 0, axis=1)
        ok &= np.all(cam.in_image(uv.reshape(-1, 2)).reshape(-1, 3), axis=1)
        if masks[j] is not None:
            cuv, _ = cam.project(cen)
            c = np.clip(np.round(np.nan_to_num(cuv)).astype(np.int64), 0, [cam.width - 1, cam.height - 1])
            ok &= masks[j][c[:, 1], c[:, 0]]
        idx = np.flatnonzero(ok)
        if len(idx):
            vis = np.ones(len(idx), bool)
            for s in samples:
                vis &= caster.visible(cam.center, s[idx])
            idx = idx[vis]
        e1, e2 = uv[idx, 1] - uv[idx, 0], uv[idx, 2] - uv[idx, 0]
        scores[idx, j] = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return scores


@numba.njit(cache=True)
def _icm(cost, nbr_ptr, nbr, labels, smooth, iters):  # pragma: no cover - numba
    """Iterated conditional modes for a Potts MRF: labels (F,) updated in place, face by face."""
    F, L = cost.shape
    for _ in range(iters):
        changed = 0
        for f in range(F):
            if labels[f] < 0:
                continue
            best, best_c = labels[f], np.inf
            for lab in range(L):
                c = cost[f, lab]
                if not np.isfinite(c):
                    continue
                for k in range(nbr_ptr[f], nbr_ptr[f + 1]):
                    if labels[nbr[k]] != lab:
                        c += smooth
                if c < best_c:
                    best, best_c = lab, c
            if best != labels[f]:
                labels[f] = best
                changed += 1
        if changed == 0:
            break


def select_views(scores: np.ndarray, F: np.ndarray, smooth: float = 0.3, iters: int = 10) -> np.ndarray:
    """One view per face (F,), -1 where no view may paint it: the MRF labelling of the module docstring.

    The data cost of view ``v`` for face ``f`` is ``1 - scores[f, v] / max_v scores[f]`` (0 for the
    face's best view, infinite where the view may not paint it); each neighbour with another label
    costs ``smooth``.
    """
    best = scores.max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = np.where(scores > 0, 1.0 - scores / best[:, None], np.inf)
    labels = np.where(best > 0, scores.argmax(axis=1), -1).astype(np.int64)
    adj = trimesh.graph.face_adjacency(F)
    pairs = np.concatenate([adj, adj[:, ::-1]]) if len(adj) else np.zeros((0, 2), np.int64)
    order = np.argsort(pairs[:, 0], kind="stable")
    nbr = pairs[order, 1].astype(np.int64)
    ptr = np.zeros(len(F) + 1, np.int64)
    np.add.at(ptr, pairs[:, 0] + 1, 1)
    _icm(cost.astype(np.float64), np.cumsum(ptr), nbr, labels, float(smooth), int(iters))
    return labels


# -- step 3: global per-view gains ------------------------------------------------------------


def view_gains(colors: np.ndarray, valid: np.ndarray, labels: np.ndarray, reg: float = 0.05) -> np.ndarray:
    """Per-view, per-channel gains (V, 3) making a face's colour agree across the views that see it.

    Parameters
    ----------
    colors : (F, V, 3) float
        Face colour sampled in each view (at the centroid).
    valid : (F, V) bool
        Views that may paint the face.
    labels : (F,) int
        The face's chosen view (-1: none).
    reg : float
        Weight of the prior ``log g = 0`` relative to the mean number of equations per view.

    Notes
    -----
    Least squares in log colour: for each face ``f``, its view ``a`` and every other view ``b`` that
    sees it, ``log g_a + log c_fa = log g_b + log c_fb``; plus ``reg`` times ``log g_v = 0``.
    """
    Fn, Vn = valid.shape
    gains = np.ones((Vn, 3))
    f_idx, b_idx = np.nonzero(valid & (labels[:, None] >= 0) & (np.arange(Vn)[None] != labels[:, None]))
    a_idx = labels[f_idx]
    if len(f_idx) == 0:
        return gains
    for ch in range(3):
        ca, cb = colors[f_idx, a_idx, ch], colors[f_idx, b_idx, ch]
        ok = (ca > 0.02) & (cb > 0.02)  # the log of near-black colours is noise
        a, b = a_idx[ok], b_idx[ok]
        r = np.log(cb[ok]) - np.log(ca[ok])  # log g_a - log g_b = r
        A = np.zeros((Vn, Vn))
        rhs = np.zeros(Vn)
        np.add.at(A, (a, a), 1.0)
        np.add.at(A, (b, b), 1.0)
        np.add.at(A, (a, b), -1.0)
        np.add.at(A, (b, a), -1.0)
        np.add.at(rhs, a, r)
        np.add.at(rhs, b, -r)
        A[np.diag_indices(Vn)] += reg * max(len(r), 1) / Vn
        gains[:, ch] = np.exp(np.linalg.solve(A, rhs))
    return gains


# -- step 1 and 4: atlas, rasterisation, blending --------------------------------------------


def make_atlas(V: np.ndarray, F: np.ndarray, texels_per_unit: float, size: int | None, padding: int = 2):
    """xatlas charts and packing: (vmapping (N',), faces (F, 3), uv (N', 2) in [0, 1], width, height, charts)."""
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.uint32))
    po = xatlas.PackOptions()
    po.padding = int(padding)
    po.bilinear = True
    po.bruteForce = False
    if size is not None:
        po.resolution, po.texels_per_unit = int(size), 0.0
    else:
        po.resolution, po.texels_per_unit = 0, float(texels_per_unit)
    co = xatlas.ChartOptions()
    atlas.generate(chart_options=co, pack_options=po)
    if atlas.atlas_count != 1:
        raise InputError(f"texture: the charts need {atlas.atlas_count} atlases at this size; give a larger --size")
    vmap, faces, uv = atlas[0]
    return (
        vmap.astype(np.int64),
        faces.astype(np.int64),
        uv.astype(np.float64),
        atlas.width,
        atlas.height,
        atlas.chart_count,
    )


@numba.njit(cache=True)
def _raster(tex_xy, faces, W, H, face_id, bary, margin):  # pragma: no cover - numba
    """For each texel centre, the face covering it and its barycentric coordinates (texel coordinates in).

    Texels up to ``margin`` texels outside a triangle are given to it too (when no triangle covers them),
    so that bilinear sampling at chart borders reads the chart's own colours.
    """
    best = np.full((H, W), -np.inf)
    for f in range(faces.shape[0]):
        x0, y0 = tex_xy[faces[f, 0], 0], tex_xy[faces[f, 0], 1]
        x1, y1 = tex_xy[faces[f, 1], 0], tex_xy[faces[f, 1], 1]
        x2, y2 = tex_xy[faces[f, 2], 0], tex_xy[faces[f, 2], 1]
        den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
        if abs(den) < 1e-12:
            continue
        e = np.array([np.hypot(x1 - x2, y1 - y2), np.hypot(x2 - x0, y2 - y0), np.hypot(x0 - x1, y0 - y1)])
        c0 = max(int(np.floor(min(x0, x1, x2) - margin - 0.5)), 0)
        c1 = min(int(np.ceil(max(x0, x1, x2) + margin - 0.5)), W - 1)
        r0 = max(int(np.floor(min(y0, y1, y2) - margin - 0.5)), 0)
        r1 = min(int(np.ceil(max(y0, y1, y2) + margin - 0.5)), H - 1)
        for r in range(r0, r1 + 1):
            py = r + 0.5
            for c in range(c0, c1 + 1):
                px = c + 0.5
                b0 = ((y1 - y2) * (px - x2) + (x2 - x1) * (py - y2)) / den
                b1 = ((y2 - y0) * (px - x2) + (x0 - x2) * (py - y2)) / den
                b2 = 1.0 - b0 - b1
                # signed distance (texels) to the nearest edge: positive inside
                d = min(b0 * abs(den) / e[0], b1 * abs(den) / e[1], b2 * abs(den) / e[2])
                if d >= -margin and d > best[r, c]:
                    best[r, c] = d
                    face_id[r, c] = f
                    bary[r, c, 0], bary[r, c, 1], bary[r, c, 2] = b0, b1, b2


def _vertex_view_weights(F: np.ndarray, labels: np.ndarray, n_vertices: int, n_views: int) -> np.ndarray:
    """(N, V): each vertex's share of its (labelled) faces per view."""
    w = np.zeros((n_vertices, n_views))
    lab = labels >= 0
    for k in range(3):
        np.add.at(w, (F[lab, k], labels[lab]), 1.0)
    s = w.sum(axis=1, keepdims=True)
    return np.divide(w, s, out=np.zeros_like(w), where=s > 0)


def _blend_texels(caster, cameras, images, gains, P, w, fallback):
    """Colours (T, 3) of texels at world points P (T, 3) blended over views with weights w (T, V).

    A view contributes only where the texel is inside its image and visible from it; a texel none of
    whose weighted views sees it takes its face's own view (``fallback`` (T,)) when that sees it.
    """
    acc = np.zeros((len(P), 3))
    wsum = np.zeros(len(P))
    for j, cam in enumerate(cameras):
        idx = np.flatnonzero((w[:, j] > 0) | (fallback == j))
        if len(idx) == 0:
            continue
        uv, z = cam.project(P[idx])
        ok = (z > 0) & cam.in_image(np.nan_to_num(uv, nan=-1e9))
        idx, uv = idx[ok], uv[ok]
        vis = caster.visible(cam.center, P[idx])
        idx, uv = idx[vis], uv[vis]
        col = _bilinear(images[j], uv) * gains[j]
        # the face's own view gets a token weight: it colours the texel only where no blended view sees it
        ww = w[idx, j] + 1e-6 * (fallback[idx] == j)
        acc[idx] += ww[:, None] * col
        wsum[idx] += ww
    out = np.divide(acc, wsum[:, None], out=np.zeros_like(acc), where=wsum[:, None] > 0)
    return out, wsum > 0


def _fill_empty(tex: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """Texels without a colour take the nearest coloured texel's (no dark bleeding at chart borders)."""
    from scipy.ndimage import distance_transform_edt

    if filled.all() or not filled.any():
        return tex
    _, (ri, ci) = distance_transform_edt(~filled, return_indices=True)
    return tex[ri, ci]


def _texture_size(scores: np.ndarray, labels: np.ndarray, area3d: np.ndarray, size: int | None) -> float:
    """Texels per scene unit matching the chosen views' pixel density, capped so the atlas fits MAX_SIZE."""
    lab = labels >= 0
    px = scores[np.flatnonzero(lab), labels[lab]].sum()
    a = area3d[lab].sum()
    tpu = float(np.sqrt(px / a)) if a > 0 and px > 0 else 0.0
    # xatlas packs at about 60-70 % utilisation: keep the estimated square side within the limits
    side = np.sqrt(area3d.sum() * tpu**2 / 0.6) if tpu > 0 else 0.0
    if side > MAX_SIZE:
        tpu *= MAX_SIZE / side
    elif 0 < side < MIN_SIZE:
        tpu *= MIN_SIZE / side
    return tpu if tpu > 0 else 1.0


def texture_mesh(
    ds,
    mesh: trimesh.Trimesh,
    *,
    size: int | None = None,
    views=None,
    min_cos: float = 0.1,
    smoothness: float = 0.3,
    adjust_gains: bool = True,
    progress: bool = True,
) -> trimesh.Trimesh:
    """A copy of ``mesh`` with UVs and a texture image painted from the dataset's views.

    Parameters
    ----------
    ds : Dataset
        Calibrated views (images; masks, when present, keep a view from painting outside them).
    mesh : trimesh.Trimesh
        The surface, in the dataset's frame (F faces).
    size : int, optional
        Texture side in texels (a square texture). Default: from the views' resolution (each face
        gets about as many texels as it covers pixels in its chosen view), between 256 and 8192.
    views : sequence of int, optional
        Indices of the views to paint from (default all).
    min_cos : float
        Views seeing a face more obliquely than this cosine do not paint it.
    smoothness : float
        Potts weight of the view selection (0: every face its best view; larger: fewer seams).
    adjust_gains : bool
        Apply the global per-view colour gains.
    progress : bool
        Print the steps.

    Returns
    -------
    trimesh.Trimesh
        Vertices split along the atlas seams (same faces, same order), ``visual`` a
        ``TextureVisuals`` with ``uv`` (N', 2) in [0, 1] (origin bottom-left, as OBJ) and an sRGB
        PIL image; ``metadata["texture"]`` holds a :class:`TextureInfo`. Write it with
        :func:`mvrecon.io.mesh.save_mesh` (``.glb``: embedded PNG base colour; ``.obj``: OBJ + MTL + PNG).
    """
    import time

    from PIL import Image

    say = print if progress else (lambda *a, **k: None)
    if size is not None and not (16 <= int(size) <= MAX_SIZE):
        raise InputError(f"texture size must be between 16 and {MAX_SIZE} texels (got {size})")
    if len(mesh.faces) == 0:
        raise InputError("texture: the mesh has no faces")
    idx = list(range(len(ds))) if views is None else [ds.view_index(i) for i in views]
    if not idx:
        raise InputError("texture: no views to paint from")
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    cams = [ds[i].camera for i in idx]
    images = [_rgb(ds[i].image).astype(np.float64) for i in idx]
    masks = [ds[i].mask if ds[i].has_mask else None for i in idx]
    caster = _Caster(V, F)
    secs = {}
    t = time.perf_counter()
    scores = face_scores(caster, V, F, cams, masks, min_cos)
    labels = select_views(scores, F, smoothness)
    secs["view selection"] = time.perf_counter() - t
    say(f"texture: {len(F)} faces, {len(idx)} views, {int((labels < 0).sum())} faces seen by none")
    t = time.perf_counter()
    gains = np.ones((len(idx), 3))
    if adjust_gains and len(idx) > 1:
        cen = V[F].mean(axis=1)
        colors = np.zeros((len(F), len(idx), 3))
        for j, cam in enumerate(cams):
            sel = np.flatnonzero(scores[:, j] > 0)
            colors[sel, j] = _bilinear(images[j], cam.project(cen[sel])[0])
        gains = view_gains(colors, scores > 0, labels)
    secs["gains"] = time.perf_counter() - t
    t = time.perf_counter()
    area3d = np.asarray(trimesh.triangles.area(V[F]))
    vmap, faces_uv, uv, W, H, charts = make_atlas(V, F, _texture_size(scores, labels, area3d, size), size)
    if size is not None:  # xatlas only approaches the resolution asked for; the UVs are normalised
        W = H = int(size)
    secs["atlas"] = time.perf_counter() - t
    t = time.perf_counter()
    face_id = np.full((H, W), -1, np.int64)
    bary = np.zeros((H, W, 3))
    tex_xy = np.column_stack([uv[:, 0] * W, uv[:, 1] * H])  # xatlas rows go up the image: flipped below
    _raster(tex_xy, faces_uv, W, H, face_id, bary, 1.5)
    rr, cc = np.nonzero(face_id >= 0)
    fid = face_id[rr, cc]
    b = bary[rr, cc]
    P = np.einsum("tk,tkd->td", b, V[F[fid]])
    wv = _vertex_view_weights(F, labels, len(V), len(idx))
    w = np.einsum("tk,tkv->tv", np.clip(b, 0, None), wv[F[fid]])
    col, ok = _blend_texels(caster, cams, images, gains, P, w, labels[fid])
    tex = np.zeros((H, W, 3))
    filled = np.zeros((H, W), bool)
    tex[rr[ok], cc[ok]] = col[ok]
    filled[rr[ok], cc[ok]] = True
    tex = _fill_empty(tex, filled)[::-1]  # image row 0 at the top: uv's v points up (OBJ, trimesh)
    secs["painting"] = time.perf_counter() - t
    img = Image.fromarray(np.round(np.clip(tex, 0, 1) * 255).astype(np.uint8), "RGB")
    out = trimesh.Trimesh(V[vmap], faces_uv, process=False)
    out.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    info = TextureInfo((W, H), int(charts), int(len(np.unique(labels[labels >= 0]))), int((labels < 0).sum()),
                       gains, secs)  # fmt: skip
    out.metadata["texture"] = info
    say(f"texture: {W}x{H} texels, {charts} charts, {info.views_used} views paint, {sum(secs.values()):.1f} s")
    return out


# -- evaluation helpers: render a coloured mesh, per-vertex colours ---------------------------


def render_colors(mesh: trimesh.Trimesh, camera: Camera, caster: _Caster | None = None):
    """Render a textured or vertex-coloured mesh's colours (no shading) into ``camera``.

    Returns
    -------
    image : (H, W, 3) float64 in [0, 1]
        Texture (bilinear) or interpolated vertex colours; 0 where the mesh is missed.
    hit : (H, W) bool
    """
    caster = caster or _Caster(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    r = caster.cast(camera)
    hit = r["face"] >= 0
    f = np.asarray(mesh.faces)[r["face"][hit]]
    bu, bv = r["bary"][hit, 0:1], r["bary"][hit, 1:2]
    w = np.concatenate([1 - bu - bv, bu, bv], axis=1)
    vis = mesh.visual
    out = np.zeros((camera.height * camera.width, 3))
    if vis.kind == "texture":
        uv = np.einsum("tk,tkd->td", w, np.asarray(vis.uv)[f])
        tex = np.asarray(vis.material.image.convert("RGB"), np.float64) / 255.0
        Ht, Wt = tex.shape[:2]
        px = np.column_stack([uv[:, 0] * Wt - 0.5, (1 - uv[:, 1]) * Ht - 0.5])
        out[hit] = _bilinear(tex, px)
    else:
        vc = np.asarray(vis.vertex_colors)[:, :3] / 255.0
        out[hit] = np.einsum("tk,tkd->td", w, vc[f])
    return out.reshape(camera.height, camera.width, 3), hit.reshape(camera.height, camera.width)


def vertex_colors(ds, mesh: trimesh.Trimesh, *, views=None, min_cos: float = 0.1) -> trimesh.Trimesh:
    """A copy of ``mesh`` with per-vertex colours: the mean over the views that see each vertex.

    Each view is weighted by its pixel density at the vertex (``cos / depth^2``); visibility by the same
    ray casting as :func:`texture_mesh`. The baseline a texture map is compared with.
    """
    idx = list(range(len(ds))) if views is None else [ds.view_index(i) for i in views]
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    caster = _Caster(V, F)
    n = np.asarray(trimesh.Trimesh(V, F, process=False).vertex_normals)
    acc = np.zeros((len(V), 3))
    wsum = np.zeros(len(V))
    for i in idx:
        cam = ds[i].camera
        uv, z = cam.project(V)
        to_cam = cam.center - V
        dist = np.linalg.norm(to_cam, axis=1)
        cos = np.einsum("ij,ij->i", n, to_cam) / dist
        ok = np.flatnonzero((z > 0) & (cos > min_cos) & cam.in_image(np.nan_to_num(uv, nan=-1e9)))
        # a vertex lies on its faces: step it a little towards the camera before the occlusion test
        pts = V[ok] + to_cam[ok] / dist[ok, None] * 1e-4 * dist[ok, None]
        ok = ok[caster.visible(cam.center, pts)]
        w = cos[ok] / z[ok] ** 2
        acc[ok] += w[:, None] * _bilinear(_rgb(ds[i].image).astype(np.float64), uv[ok])
        wsum[ok] += w
    rgb = np.divide(acc, wsum[:, None], out=np.full_like(acc, 0.5), where=wsum[:, None] > 0)
    out = trimesh.Trimesh(V, F, process=False)
    rgba = np.column_stack([np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8), np.full(len(V), 255, np.uint8)])
    out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=rgba)
    return out
