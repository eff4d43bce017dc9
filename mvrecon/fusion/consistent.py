"""Fusion of computed depth that survives real data: multi-view agreement, weighted TSDF or
screened Poisson, component selection and the visual-hull limit.

The rules (defaults in :class:`ConsistentFuseOptions`):

- **agreement**: a depth survives when at least ``min_agree`` of the view's fusion neighbours
  (``res.neighbors``) see the same surface: the point, projected into the other view, lands on a pixel
  whose own point projects back within ``max_reproj`` pixels of where it started (forward-backward
  reprojection error) and at a depth within ``rel_depth`` of it (defaults 2 views, 2 pixels, 1 %,
  COLMAP's fusion defaults; 1 pixel lost half the object on the family's tune seed 0). With
  ``witness_agree`` (default) the count required is lowered to the number of the point's witnesses,
  but not below one. A witness is a neighbour where the point lands inside the image on a depth that
  is not in front of it by more than ``rel_depth`` (or that agrees): a neighbour whose depth there is
  nearer has the point occluded, and one without depth there (as outside its mask: the neighbours'
  raw maps are read, before their own confidence rule) cannot tell. A wall inside a pocket that one
  other view looks into then survives when that view agrees, while a floater in front of the surface
  keeps every neighbour that sees through it as a witness and needs as many agreeing, up to
  ``min_agree``. On the family's tune seeds 0-8 the rule made eight seeds more complete and left
  seed 2 as it was (mean over 0-7 99.71 to 99.73 %; seed 8, a dimple box whose misses faced sideways
  and were seen by a median of two views, 99.74 to 99.80 %). Two stricter variants were measured
  (temporary changes) and not kept: counting a neighbour without depth there as a witness (mask
  errors then cut true surface: seed 0 lost 0.05 %), and an occlusion margin of 2 % instead of
  ``rel_depth`` (less complete on six seeds, seed 8 99.80 to 99.76 %; it did restore seed 4's
  accuracy, 0.00220 to 0.00213, which a depth wrongly behind the surface costs when one other view
  agrees with it);
- **confidence**: in a view with a reliable mask no depth is dropped for its confidence by default
  (``min_conf`` None: 0 there, :data:`UNMASKED_MIN_CONF` in views without one). PatchMatch's
  confidence is one minus its cost, the mean over the best two sources of 1 - ZNCC plus, after the
  geometric pass, 0.3 times the capped reprojection error (up to 0.9). A surface that only one
  source sees (a wall inside a pocket) takes the second source's cost, one that cannot see it and
  whose depth does not reproject, and gets a confidence near 0 even where its depth is right. The
  agreement rules above judge such depth, and the confidence still weights it in the TSDF. With a
  floor of 0.2, on tune seed 8, 149 of the 178 right depths on the truth the fused mesh missed
  were below it. Chosen on the family's tune seeds 0-8: against 0.2, more complete on seeds 1, 7
  and 8 (99.80 to 99.92, 99.87 to 99.92 and 99.80 to 99.90 %, seed 8 past the sweep's 99.85), the
  same on 0, 2, 3, 5 and 6 and 0.01 % less on seed 4; at most 0.00002 less accurate, 0.0001 on seed
  4 (0.00230 against 0.00220). Lowering the floor only where fewer than ``min_agree`` neighbours
  witness the point (a temporary change) gained less (seed 8 99.85 %, seed 1 99.82 %). Those scenes
  all have masks. Without them, neither the masks' drop nor the hull trim removes background
  depth, and on the real ``colmap-video`` model (7 frames, no masks) dropping the floor there added
  19 % more faces, farther from COLMAP's sparse points (median 0.0244 against 0.0206 of the box
  diagonal), in 43 components against 15, for hardly more of the sparse points covered (63.6 against 63.5 %): views
  without a reliable mask keep the earlier floor;
- **weights**: a surviving depth enters the TSDF with weight ``confidence * cos(angle)`` between its
  normal and the viewing ray (at least ``min_weight_cos``), so grazing and doubtful samples count less;
  depth without normals (``res.normals`` None: plane sweep, old depth folders) is weighted by its
  confidence alone. Normal maps read from a depth folder are used exactly as in-memory ones, so
  ``mvrecon fuse`` of a PatchMatch folder gives the mesh of ``reconstruct --method patchmatch``;
- **masks**: with reliable masks, depths outside the view's mask are dropped, and mesh faces that project
  outside the reliable masks (more than ``hull_tolerance`` pixels from them) of ``hull_views`` views are
  removed: nothing survives outside the visual hull. Two views, not one, because real masks have
  boundary errors of a few pixels that cut into the object here and there: a face that one mask
  alone excludes is usually true surface at that mask's error (on the photo-cake scene, whose masks
  err by 2 px, the one-view rule cut 0.8 % of the surface away), while a floater outside the hull
  lies outside the masks of most views;
- **components**: components with fewer than ``keep_share`` of the largest component's faces (or
  ``min_component`` of all faces) are dropped (:func:`mvrecon.fusion.meshing.keep_components`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh
from numba import njit, prange
from scipy.ndimage import binary_dilation
from tqdm import tqdm

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import InputError
from ..kernels.checks import check_choice, check_positive_int, check_range
from ..mvs.depthmaps import DepthResult
from ..mvs.filtering import agreement_and_witnesses
from .meshing import keep_components, poisson_mesh
from .tsdf import TSDFVolume

__all__ = ["MESHERS", "UNMASKED_MIN_CONF", "ConsistentFuseOptions", "fuse_consistent", "hull_trim"]

MESHERS = ("tsdf", "poisson")
#: The confidence floor of views without a reliable mask (the default before masked views lost theirs).
UNMASKED_MIN_CONF = 0.2


@dataclass(kw_only=True)
class ConsistentFuseOptions:
    """Options of :func:`fuse_consistent` (see the module docstring for the rules).

    Attributes
    ----------
    mesher : {"tsdf", "poisson"}
        TSDF fusion + marching cubes, or screened Poisson on the surviving oriented points ("tsdf").
    voxel_size : float, optional
        TSDF voxel / Poisson point spacing in scene units (default 1/256 of the box's longest side).
    truncation : float, optional
        TSDF truncation (default 4 voxels).
    min_conf : float, optional
        Depths with lower confidence are dropped first; a value given applies to every view. Default
        None: no floor in views with a reliable mask (``View.mask_reliable``: a mask the dataset does not
        mark unusable, as Middlebury views outside the good-silhouette list are), :data:`UNMASKED_MIN_CONF`
        in the others (see the module docstring).
    min_agree : int
        Other views that must agree (2; fewer where fewer can see the point, with ``witness_agree``).
    max_reproj : float
        Forward-backward reprojection error allowed, in pixels (2.0).
    rel_depth : float
        Relative depth difference allowed (0.01).
    witness_agree : bool
        Lower ``min_agree`` to the number of the point's witnesses, but not below 1 (True): the neighbours
        where it lands inside the image on a depth not in front of it by more than ``rel_depth``, and
        the agreeing ones.
    min_weight_cos : float
        Floor of the cosine term of the TSDF weight (0.1).
    hull_tolerance : float
        Pixels a face may project outside a reliable mask before it is removed (2; negative: no trim).
    hull_views : int
        Views whose masks must exclude a face before it is removed (2: one mask's error does not cut).
    keep_share : float
        Components with fewer than this share of the largest one's faces are dropped (0.1).
    min_component : float
        Components with fewer than this share of all faces are dropped (0.0).
    poisson_depth : int
        Octree depth of the Poisson solver (8: on the ring, 9 gave the same silhouettes in 40 % more time).
    poisson_spacing : float
        Points are averaged on a grid of this many voxels before Poisson (2).
    density_quantile : float
        Poisson low-density trimming quantile (0.05).
    """

    mesher: str = "tsdf"
    voxel_size: float | None = None
    truncation: float | None = None
    min_conf: float | None = None
    min_agree: int = 2
    max_reproj: float = 2.0
    rel_depth: float = 0.01
    witness_agree: bool = True
    min_weight_cos: float = 0.1
    hull_tolerance: float = 2.0
    hull_views: int = 2
    keep_share: float = 0.1
    min_component: float = 0.0
    poisson_depth: int = 8
    poisson_spacing: float = 2.0
    density_quantile: float = 0.05

    def __post_init__(self) -> None:
        check_choice("mesher", self.mesher, MESHERS)
        for name in ("voxel_size", "truncation"):
            v = getattr(self, name)
            if v is not None:
                check_range(name, v, 0, None, open_lo=True)
        if self.min_conf is not None:
            check_range("min_conf", self.min_conf, 0, 1)
        check_positive_int("min_agree", self.min_agree, 0)
        check_range("max_reproj", self.max_reproj, 0, None, open_lo=True)
        check_range("rel_depth", self.rel_depth, 0, None, open_lo=True)
        if not isinstance(self.witness_agree, bool):
            raise InputError(f"witness_agree must be true or false (got {self.witness_agree!r})")
        check_range("min_weight_cos", self.min_weight_cos, 0, 1)
        check_range("hull_tolerance", self.hull_tolerance, None, None)
        check_positive_int("hull_views", self.hull_views, 1)
        check_range("keep_share", self.keep_share, 0, 1)
        check_range("min_component", self.min_component, 0, 1)
        check_positive_int("poisson_depth", self.poisson_depth, 4)
        check_range("poisson_spacing", self.poisson_spacing, 0, None)
        check_range("density_quantile", self.density_quantile, 0, 0.99)


def consistent_depths(ds: Dataset, res: DepthResult, o: ConsistentFuseOptions) -> list[np.ndarray]:
    """The depth maps after the confidence, mask and agreement rules (0 where dropped)."""
    first = []
    for i, v in enumerate(ds.views):
        masked = v.mask is not None and v.mask_reliable
        floor = o.min_conf if o.min_conf is not None else (0.0 if masked else UNMASKED_MIN_CONF)
        d = np.where(res.confs[i] >= floor, res.depths[i], 0).astype(np.float32)
        if masked:
            d[~v.mask] = 0
        first.append(d)
    out = []
    for i, v in enumerate(ds.views):
        nb = [(res.depths[j], ds.views[j].camera) for j in res.neighbors[i] if j != i]
        d = first[i].copy()
        if nb and o.min_agree > 0:
            cnt, seen = agreement_and_witnesses(d, v.camera, nb, o.max_reproj, o.rel_depth)
            need = min(o.min_agree, len(nb))
            if o.witness_agree:
                need = np.clip(seen, 1, need)
            d[cnt < need] = 0
        out.append(d)
    return out


@njit(cache=True, parallel=True)
def _outside_masks(points, Ps, masks, wh, min_views, out):
    """``out[i]``: point ``i`` projects, in front of the camera and inside the image, outside the mask
    of at least ``min_views`` views."""
    for i in prange(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        count = 0
        for n in range(Ps.shape[0]):
            P = Ps[n]
            w = P[2, 0] * x + P[2, 1] * y + P[2, 2] * z + P[2, 3]
            if w <= 0:
                continue
            u = int(np.floor((P[0, 0] * x + P[0, 1] * y + P[0, 2] * z + P[0, 3]) / w + 0.5))
            v = int(np.floor((P[1, 0] * x + P[1, 1] * y + P[1, 2] * z + P[1, 3]) / w + 0.5))
            if 0 <= u < wh[n, 0] and 0 <= v < wh[n, 1] and not masks[n, v, u]:
                count += 1
                if count >= min_views:
                    break
        out[i] = count >= min_views


def hull_trim(mesh: trimesh.Trimesh, ds: Dataset, tolerance: float = 2.0, min_views: int = 2) -> trimesh.Trimesh:
    """Remove faces whose centroid projects outside the reliable masks (dilated by ``tolerance`` pixels)
    of at least ``min_views`` of the views that see it inside the image: the mesh is kept within the
    visual hull (``min_views`` 1: the exact hull; 2 tolerates one mask's error)."""
    views = [v for v in ds.views if v.mask is not None and v.mask_reliable]
    if tolerance < 0 or not views or len(mesh.faces) == 0:
        return mesh
    r = int(np.ceil(tolerance))
    H = max(v.camera.height for v in views)
    W = max(v.camera.width for v in views)
    masks = np.zeros((len(views), H, W), np.bool_)
    for i, v in enumerate(views):
        masks[i, : v.camera.height, : v.camera.width] = binary_dilation(v.mask, iterations=r) if r > 0 else v.mask
    wh = np.array([(v.camera.width, v.camera.height) for v in views], np.int64)
    out = np.zeros(len(mesh.faces), np.bool_)
    _outside_masks(mesh.triangles_center, np.stack([v.camera.P for v in views]), masks, wh, min_views, out)
    if out.any():
        mesh.update_faces(~out)
        mesh.remove_unreferenced_vertices()
    return mesh


def _weights(ds: Dataset, res: DepthResult, o: ConsistentFuseOptions) -> list[np.ndarray]:
    """TSDF weight per pixel: confidence times the cosine between the normal and the viewing ray."""
    normals = res.normals if res.normals is not None else [None] * len(ds)
    out = []
    for v, c, n in zip(ds.views, res.confs, normals, strict=True):
        w = np.asarray(c, np.float32).copy()
        if n is not None:
            ray = v.camera.rays(normalize=True)[1].reshape(v.camera.height, v.camera.width, 3) @ v.camera.R.T
            cos = -(n * ray).sum(axis=2)
            w *= np.clip(cos, o.min_weight_cos, 1.0)
        out.append(np.maximum(w, 1e-3).astype(np.float32))
    return out


def oriented_points(ds: Dataset, depths: list[np.ndarray], normals: list[np.ndarray], stride: int = 1):
    """World points, world normals (outward, from the camera-frame normal maps) and colours of the
    surviving depths, every ``stride`` pixels."""
    P, N, C = [], [], []
    for v, d, n in zip(ds.views, depths, normals, strict=True):
        sub = np.zeros_like(d, bool)
        sub[::stride, ::stride] = True
        yy, xx = np.nonzero((d > 0) & sub)
        if len(yy) == 0:
            continue
        P.append(v.camera.unproject(np.column_stack([xx, yy]), d[yy, xx]))
        N.append(n[yy, xx].astype(np.float64) @ v.camera.R)
        C.append(v.image[yy, xx, :3])
    if not P:
        raise InputError("no depth survived the consistency rules: nothing to mesh")
    return np.concatenate(P), np.concatenate(N), np.concatenate(C)


def fuse_consistent(
    ds: Dataset, res: DepthResult, options: ConsistentFuseOptions | None = None, *, progress: bool = True
) -> tuple[trimesh.Trimesh, dict]:
    """Mesh from computed depth maps (PatchMatch's, or any :class:`~mvrecon.mvs.depthmaps.DepthResult`)
    under the rules of the module docstring.

    Returns
    -------
    mesh : trimesh.Trimesh
    info : dict
        Mesher, voxel size, surviving share of the depths, and the seconds of each stage
        (``time_filter_s``, ``time_integrate_s``, ``time_extract_s``).
    """
    o = options or ConsistentFuseOptions()
    box = ensure_bbox(ds)
    if box is None:
        raise InputError("no bounding box for fusion: give --bbox")
    vs = o.voxel_size or float(np.max(box[1] - box[0])) / 256
    t = time.perf_counter()
    depths = consistent_depths(ds, res, o)
    total = sum(int((d > 0).sum()) for d in res.depths)
    kept = sum(int((d > 0).sum()) for d in depths)
    info = dict(mesher=o.mesher, voxel_size=vs, kept_share=kept / max(total, 1), time_filter_s=time.perf_counter() - t)
    t = time.perf_counter()
    if o.mesher == "poisson":
        normals = res.normals
        if normals is None:
            raise InputError(
                "--mesher poisson needs normal maps and this depth has none: compute it with PatchMatch "
                "(`mvrecon depth --method patchmatch` writes <stem>.normal.pfm)"
            )
        pts, nrm, col = oriented_points(ds, depths, normals)
        info["points"] = len(pts)
        info["time_integrate_s"] = time.perf_counter() - t
        t = time.perf_counter()
        mesh = poisson_mesh(
            pts,
            nrm,
            depth=o.poisson_depth,
            density_quantile=o.density_quantile,
            colors=col,
            bbox=box,
            spacing=o.poisson_spacing * vs,
        )
    else:
        vol = TSDFVolume(box, vs, o.truncation)
        weights = _weights(ds, res, o)
        for v, d, w in tqdm(
            list(zip(ds.views, depths, weights, strict=True)), desc="TSDF", unit="view", disable=not progress
        ):
            vol.integrate(d, v.camera, v.image, weight=w)
        info.update(truncation=vol.truncation, blocks=vol.n_blocks, time_integrate_s=time.perf_counter() - t)
        t = time.perf_counter()
        mesh = vol.extract_mesh()
    mesh = hull_trim(mesh, ds, o.hull_tolerance, o.hull_views)
    mesh = keep_components(mesh, min_share=o.min_component, share_of_largest=o.keep_share)
    info["time_extract_s"] = time.perf_counter() - t
    return mesh, info
