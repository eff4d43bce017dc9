"""PatchMatch multi-view stereo on the CPU: per-pixel slanted planes, adaptive checkerboard propagation,
random refinement, per-pixel view selection and a geometric-consistency pass.

:func:`patchmatch` computes the depth, normal and confidence of one view against its source
views (photometric pass); :func:`patchmatch_all` runs it for every view, then repeats the
propagation and refinement with COLMAP's geometric term (the forward-backward reprojection error
through each source's depth map, capped and weighted, added to that source's cost), which pulls
the views' depths onto one surface and pushes lone outliers away. The kernels are in
:mod:`mvrecon.mvs.pm_kernels`.

The per-view steps are public so that the in-process loop and the Dask tasks
(:mod:`mvrecon.distributed.tasks`) run the same code, bit for bit:

- :func:`prepare_view`: a view at the working resolution (grey image, camera, pixels to solve, depth
  range per pixel), as a reference (masked, hull-limited) or as a source;
- :func:`solve_view`: propagation + refinement of one reference against its sources: the photometric
  pass, or with ``source_depths`` the geometric pass continuing from a :class:`PlaneState`;
- :func:`empty_state`: the state of a view without sources (no depth);
- :func:`view_maps`: a state's depth, normal and confidence at the view's own size (the maps a depth
  folder holds, :mod:`mvrecon.mvs.depthmaps`: normals in the camera frame, 0 where no depth);
- :func:`fine_view`: the optional full-resolution iterations of one view from those maps.

References
----------
M. Bleyer, C. Rhemann, C. Rother, "PatchMatch Stereo - Stereo Matching with Slanted Support Windows",
BMVC 2011. S. Galliani, K. Lasinger, K. Schindler, "Massively Parallel Multiview Stereopsis by Surface
Normal Diffusion" (Gipuma), ICCV 2015. J. L. Schönberger, E. Zheng, M. Pollefeys, J.-M. Frahm,
"Pixelwise View Selection for Unstructured Multi-View Stereo", ECCV 2016. Q. Xu, W. Tao, "Multi-Scale
Geometric Consistency Guided Multi-View Stereo" (ACMH, ACMM), CVPR 2019.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from ..camera import Camera
from ..dataset import Dataset
from ..errors import InputError
from ..kernels.checks import check_odd_window, check_positive_int, check_range
from ..memory import check_memory
from . import pm_kernels as K
from .depthmaps import DepthResult, streamed, write_view_maps
from .neighbors import depth_bounds, select_neighbors

__all__ = [
    "PatchMatchOptions",
    "PatchMatchResult",
    "PlaneState",
    "PreparedView",
    "empty_state",
    "fine_options",
    "fine_view",
    "folder_result",
    "has_fine_pass",
    "patchmatch",
    "patchmatch_all",
    "prepare_view",
    "solve_view",
    "view_maps",
]


@dataclass(kw_only=True)
class PatchMatchOptions:
    """Options of :func:`patchmatch` and :func:`patchmatch_all` (validated on construction).

    Attributes
    ----------
    neighbors : int
        Source views per reference view, chosen by :func:`~mvrecon.mvs.neighbors.select_neighbors` (4).
    max_angle : float
        Widest angle (degrees, towards the box centre) between a reference and a source view (50: the
        slanted windows match wider baselines than the sweep's 45, and a 16-view ring then has 4 sources).
    k_best : int
        Per-pixel view selection: the cost is the mean of the ``k_best`` lowest source costs (2).
    window : int
        Matching window side in pixels, odd (11, Gipuma's), at the working resolution. At half
        resolution it spans 22 image pixels and straddles creases and thin oblique bands (a cake
        tier's top seen from 20 degrees), where it takes the next face's plane; 7 was more accurate on
        all eight of the family's tune seeds and took 39 % less time, but less accurate on the noisier,
        glossier held-out seed 101 (0.0047 against 0.0032), whose signal-to-noise ratio is below every
        tune seed's (``scripts/bench_mvs.py --pm window=7``; measured with ``sigma_color`` 0.1). With
        0.05, 7 was more accurate on six tune seeds but no more complete on average, and worse on both
        numbers on seed 4.
    window_step : int
        Window sampled every ``window_step`` pixels (2: 36 of the 121 samples, as Gipuma).
    sigma_color : float
        Bilateral weight's intensity scale (0.03, images in [0, 1]): a sample that differs from the window's
        centre by 0.042 weighs 0.37 (Gipuma's ``exp(-dI / 10)`` on 0..255 falls to 0.37 at 0.04). Wider
        weights hardly separate a tier's or a box's top, seen at 20 degrees of elevation as a band a few
        working pixels high, from the wall behind it: the window fits the chord across the crease, some
        3 cm in front of the top, in every view. Chosen on the family's tune seeds 0-7 (``scripts/bench_mvs.py
        --scenes family-0 ... family-7 --no-real --skip-sweep --pm sigma_color=S``): 0.05 had been more
        accurate than 0.1 on all eight and more complete on seven; 0.03 was then more accurate than 0.05 on
        all eight and more complete on six (mean completeness 99.64 % against 99.47 %; seed 1 99.87 against
        99.95 %, seed 6 99.985 against 99.99 %), and stayed better on both with the image noise raised to
        0.03 (seeds 0 and 5, ``--set render.noise=0.03``). 0.02 was as complete on average (99.64 %) but,
        against 0.05, lost 0.41 % on seed 1 and 0.10 % on seed 7. On texture that is white noise at the
        pixel scale (the unit tests' 96x72 slanted plane) wide weights are better: median depth error 0.23 %
        at 0.1, 0.30 % at 0.05, 0.42 % at 0.03; there the intensity steps inside a window carry no
        structure.
    sigma_space : float, optional
        Bilateral weight's spatial scale in pixels (default half the window).
    iterations : int
        Red-black propagation + refinement iterations of the photometric pass (3).
    geom_iterations : int
        Iterations of the geometric-consistency pass in :func:`patchmatch_all` (2; 0 = none).
    geom_weight : float
        Weight of the reprojection error in a source's cost (0.3, COLMAP's).
    max_reproj_error : float
        Cap on the reprojection error term, in working-resolution pixels (3, COLMAP's).
    scale : float
        Working resolution relative to the images (0.5); depth is brought back to full size by
        intersecting each pixel's ray with the plane of the nearest working pixel.
    use_mask : bool
        Skip pixels outside reliable masks (True).
    hull_range : bool
        Search each pixel only between the near and far depth of the visual hull of the reliable
        masks (True when such masks exist); else the box's range.
    fronto_parallel : bool
        Keep every normal facing the camera straight on (a fronto-parallel baseline; False).
    seed : int
        Seed of every random draw (results are identical for a seed, whatever the thread count).
    fine_iterations : int
        Iterations at the images' own resolution after the geometric pass, when ``scale`` < 1 (0: none):
        each view's planes, brought to full size (:func:`view_maps`), are propagated and refined again
        with the geometric term through the sources' full-size depth and the perturbation schedule
        continued (:func:`fine_view`), as coarse-to-fine PatchMatch does (Xu & Tao, ACMM, CVPR 2019).
        Recovers detail that half resolution blurs: on the family's eight tune seeds (24 views, 640x480)
        more accurate on all eight (mean 90 % distance 0.0018 -> 0.0014) for 1.7-3.5 s more a view, but
        less complete on two (seed 4 by 0.6 %) and on a 64x48 ring it halved the fused surface, so it is
        off by default (README, PatchMatch section).
    fine_window : int
        Matching window of the full-resolution iterations, odd (7: at full size it spans what 3.5
        working pixels do).
    adaptive_propagation : bool
        Adaptive checkerboard sampling (Xu & Tao, ACMH, CVPR 2019; True): in each of four directions a
        pixel tries the plane of the cheapest pixel of a V-shaped region of 7 near pixels and of a strip
        of 11 reaching 23 pixels, instead of Gipuma's fixed neighbours at 1 and 5 pixels (False). On the
        family's tune seeds 0-7 (``scripts/bench_mvs.py --scenes family-0 ... family-7 --no-real --skip-sweep
        --pm adaptive_propagation=false``) it was more accurate on all eight (mean 90 % distance 0.00157
        -> 0.00138) and more complete on six (mean 99.64 -> 99.71 %; seed 1 99.87 -> 99.80 %): a plane
        found on a thin band, a cake tier's top seen at 20 degrees, reaches along the band.
    """

    neighbors: int = 4
    max_angle: float = 50.0
    k_best: int = 2
    window: int = 11
    window_step: int = 2
    sigma_color: float = 0.03
    sigma_space: float | None = None
    iterations: int = 3
    geom_iterations: int = 2
    geom_weight: float = 0.3
    max_reproj_error: float = 3.0
    scale: float = 0.5
    use_mask: bool = True
    hull_range: bool = True
    fronto_parallel: bool = False
    seed: int = 0
    fine_iterations: int = 0
    fine_window: int = 7
    adaptive_propagation: bool = True

    def __post_init__(self) -> None:
        check_positive_int("neighbors", self.neighbors)
        check_range("max_angle", self.max_angle, 0, 90, open_lo=True)
        check_positive_int("k_best", self.k_best)
        check_odd_window("window", self.window, 31)
        check_positive_int("window_step", self.window_step)
        if self.window_step > self.window // 2 + 1 and self.window > 1:
            raise InputError(f"window_step must be at most half the window + 1 (got {self.window_step!r})")
        check_range("sigma_color", self.sigma_color, 0, None, open_lo=True)
        if self.sigma_space is not None:
            check_range("sigma_space", self.sigma_space, 0, None, open_lo=True)
        check_positive_int("iterations", self.iterations)
        check_positive_int("geom_iterations", self.geom_iterations, 0)
        check_range("geom_weight", self.geom_weight, 0, None)
        check_range("max_reproj_error", self.max_reproj_error, 0, None, open_lo=True)
        check_range("scale", self.scale, 0, 1, open_lo=True)
        check_positive_int("seed", self.seed, 0)
        check_positive_int("fine_iterations", self.fine_iterations, 0)
        check_odd_window("fine_window", self.fine_window, 31)
        if self.window_step > self.fine_window // 2 + 1 and self.fine_window > 1:
            raise InputError(f"window_step must be at most half the fine_window + 1 (got {self.window_step!r})")
        for name in ("use_mask", "hull_range", "fronto_parallel", "adaptive_propagation"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"{name} must be true or false (got {getattr(self, name)!r})")


def _options(options: PatchMatchOptions | None, kw: dict) -> PatchMatchOptions:
    names = {f.name for f in fields(PatchMatchOptions)}
    bad = sorted(set(kw) - names)
    if bad:
        raise InputError(f"unknown PatchMatch option {bad[0]!r}; choose among {', '.join(sorted(names))}")
    return replace(options, **kw) if options is not None else PatchMatchOptions(**kw)


@dataclass
class PatchMatchResult(DepthResult):
    """:class:`~mvrecon.mvs.depthmaps.DepthResult` whose ``normals`` are always set (each view's (H, W, 3)
    normal map, reference camera coordinates, 0 where no depth), with the mean cost after each
    iteration (for diagnostics)."""

    cost_history: list[list[float]] = field(default_factory=list)


class PreparedView(NamedTuple):
    """A view at the working resolution (:func:`prepare_view`).

    Attributes
    ----------
    gray : (h, w) float32
        Grey image in [0, 1].
    camera : Camera
        The view's camera scaled to (w, h).
    active : (h, w) bool
        Pixels to solve (inside a reliable mask and the hull's range, for a reference view).
    near, far : (h, w) float32
        Depth range searched at each pixel, in scene units.
    """

    gray: np.ndarray
    camera: Camera
    active: np.ndarray
    near: np.ndarray
    far: np.ndarray


class PlaneState(NamedTuple):
    """Per-pixel planes of a view at the working resolution (:func:`solve_view`).

    Attributes
    ----------
    depth : (h, w) float32
        Camera-z depth in scene units (0 where inactive).
    normal : (h, w, 3) float32
        Unit plane normals, camera frame.
    cost : (h, w) float32
        Matching cost (1 - the mean ZNCC of the selected views, plus the geometric term).
    """

    depth: np.ndarray
    normal: np.ndarray
    cost: np.ndarray


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img, np.float32)
    return img if img.ndim == 2 else (img[..., :3] @ np.array([0.299, 0.587, 0.114], np.float32))


def _resize(a: np.ndarray, shape: tuple[int, int], order: int) -> np.ndarray:
    from skimage.transform import resize

    if a.shape[:2] == shape:
        return a
    return resize(a, shape, order=order, anti_aliasing=order > 0, preserve_range=True)


def hull_mesh(ds: Dataset, resolution: int = 96):
    """Visual hull mesh of the reliable masks (None when fewer than three views have them)."""
    from ..carving import visual_hull

    if len(ds.silhouette_views()) < 3 or ds.bbox is None:
        return None
    return visual_hull(ds, resolution=resolution).to_mesh()


def hull_range(mesh, cam: Camera, far_box: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Near and far depth (H, W) of a closed mesh along each pixel's ray (0 where the ray misses it),
    widened by ``margin`` scene units: the first hit from the camera, and the first hit of the ray cast
    back from beyond the box."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32))
    )
    o, d = cam.rays()
    t_near = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))["t_hit"].numpy()
    back = o + d * far_box
    t_back = scene.cast_rays(o3d.core.Tensor(np.concatenate([back, -d], 1).astype(np.float32)))["t_hit"].numpy()
    hit = np.isfinite(t_near) & np.isfinite(t_back)
    near = np.where(hit, np.maximum(t_near - margin, 1e-6), 0).reshape(cam.height, cam.width)
    far = np.where(hit, far_box - t_back + margin, 0).reshape(cam.height, cam.width)
    return near.astype(np.float32), far.astype(np.float32)


def _working_camera(cam: Camera, o: PatchMatchOptions) -> Camera:
    return cam.scaled(o.scale) if o.scale != 1 else cam


def prepare_view(ds: Dataset, i: int, options: PatchMatchOptions, hull=None, *, source: bool = False) -> PreparedView:
    """View ``i`` at the working resolution (``options.scale``), as a reference or (``source``) a source view.

    Parameters
    ----------
    ds : Dataset
    i : int
        The view.
    options : PatchMatchOptions
    hull : trimesh.Trimesh, optional
        Visual hull (:func:`hull_mesh`) limiting a reference view's pixels and depth range; ignored for a
        source view.
    source : bool
        A source view: every pixel, the box's depth range (no mask, no hull).
    """
    if source:
        return _prepare(ds, i, replace(options, use_mask=False))
    return _prepare(ds, i, options, hull)


def _prepare(ds: Dataset, ref: int, o: PatchMatchOptions, hull=None) -> PreparedView:
    v = ds.views[ref]
    cam = _working_camera(v.camera, o)
    shape = (cam.height, cam.width)
    gray = np.ascontiguousarray(_resize(_gray(v.image), shape, 1), np.float32)
    active = np.ones(shape, bool)
    if o.use_mask and v.mask is not None and v.mask_reliable:
        active = _resize(v.mask.astype(np.float32), shape, 0) > 0.5
    near, far = depth_bounds(ds, ref)
    near_map, far_map = np.full(shape, near, np.float32), np.full(shape, far, np.float32)
    if hull is not None:
        # two hull voxels of slack: the hull's surface is sampled at its voxel size
        margin = 2 * float(np.max(ds.bbox[1] - ds.bbox[0])) / 96
        hn, hf = hull_range(hull, cam, far, margin)
        active &= hf > 0
        near_map = np.where(hf > 0, np.maximum(hn, near), near).astype(np.float32)
        far_map = np.where(hf > 0, np.minimum(hf, far), far).astype(np.float32)
    return PreparedView(gray, cam, active, near_map, far_map)


def _offsets(o: PatchMatchOptions) -> np.ndarray:
    r = o.window // 2
    steps = np.arange(-r, r + 1, o.window_step)
    return np.array([(dx, dy) for dy in steps for dx in steps], np.int64)


def _relative(ref: Camera, src: Camera) -> tuple[np.ndarray, np.ndarray]:
    R = src.R @ ref.R.T
    return R, src.t - R @ ref.t


def _memory(ref: PreparedView, srcs: list[PreparedView], m: int) -> int:
    h, w = ref.gray.shape
    return h * w * (4 * m + 4 * 3 + 4 * 3 + 4 * 6) + sum(s.gray.nbytes * 2 for s in srcs)


class _Problem(NamedTuple):
    """Kernel arguments of one reference view (everything but the planes)."""

    ref: np.ndarray
    stats: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray
    srcs: np.ndarray
    swh: np.ndarray
    Ks: np.ndarray
    Rs: np.ndarray
    ts: np.ndarray
    As: np.ndarray
    bs: np.ndarray
    Kinv: np.ndarray


def _problem(ref: PreparedView, srcs: list[PreparedView], o: PatchMatchOptions) -> _Problem:
    offsets = _offsets(o)
    check_memory(_memory(ref, srcs, len(offsets)), "PatchMatch work arrays", "use a smaller scale or window")
    h, w = ref.gray.shape
    weights = np.zeros((h, w, len(offsets)), np.float32)
    stats = np.zeros((h, w, 3), np.float64)
    sigma_space = o.sigma_space if o.sigma_space is not None else max(o.window / 2, 1.0)
    K.bilateral_window(ref.gray, offsets, o.sigma_color, sigma_space, weights, stats)
    hs = max(s.gray.shape[0] for s in srcs)
    ws = max(s.gray.shape[1] for s in srcs)
    stack = np.zeros((len(srcs), hs, ws, 1), np.float32)
    swh = np.zeros((len(srcs), 2), np.int64)
    Rs = np.zeros((len(srcs), 3, 3))
    ts = np.zeros((len(srcs), 3))
    for i, s in enumerate(srcs):
        stack[i, : s.gray.shape[0], : s.gray.shape[1], 0] = s.gray
        swh[i] = (s.gray.shape[1], s.gray.shape[0])
        Rs[i], ts[i] = _relative(ref.camera, s.camera)
    Ks = np.stack([s.camera.K for s in srcs])
    Kinv = np.linalg.inv(ref.camera.K)
    As = np.einsum("sij,sjk,kl->sil", Ks, Rs, Kinv)
    bs = np.einsum("sij,sj->si", Ks, ts)
    return _Problem(ref.gray, stats, weights, offsets, stack, swh, Ks, Rs, ts, As, bs, Kinv)


_NO_GEO = np.zeros((1, 1, 1), np.float32)


def _geo_stack(srcs_depth: list[np.ndarray] | None, shape: tuple[int, int]) -> tuple[np.ndarray, bool]:
    if srcs_depth is None:
        return _NO_GEO, False
    g = np.zeros((len(srcs_depth), *shape), np.float32)
    for i, d in enumerate(srcs_depth):
        g[i, : d.shape[0], : d.shape[1]] = d
    return g, True


def solve_view(
    ref: PreparedView,
    sources: list[PreparedView],
    options: PatchMatchOptions,
    *,
    init: PlaneState | None = None,
    source_depths: list[np.ndarray] | None = None,
) -> tuple[PlaneState, list[float]]:
    """Propagation + refinement of one reference view against its sources.

    Parameters
    ----------
    ref : PreparedView
        The reference view (:func:`prepare_view`).
    sources : list of PreparedView
        Its source views (``prepare_view(..., source=True)``), at least one.
    options : PatchMatchOptions
    init : PlaneState, optional
        Planes to continue from (the photometric pass's); default random planes from ``options.seed``.
    source_depths : list of (h, w) float32, optional
        The sources' photometric depth at the working resolution (their :attr:`PlaneState.depth`): the
        geometric pass (``options.geom_iterations`` iterations, continuing the photometric pass's
        perturbation schedule); without it the photometric pass (``options.iterations``).

    Returns
    -------
    state : PlaneState
    history : list of float
        Mean cost of the active pixels before the first and after every iteration.
    """
    if not sources:
        raise InputError("solve_view: no source views to match against (give at least one)")
    pb = _problem(ref, sources, options)
    iterations = None if source_depths is None else options.geom_iterations
    return _solve(pb, ref, options, init=init, geo=source_depths, iterations=iterations)


def empty_state(camera: Camera, options: PatchMatchOptions) -> PlaneState:
    """The state of a view without source views: no depth, cost 1 (confidence 0), at the working size."""
    cam = _working_camera(camera, options)
    h, w = cam.height, cam.width
    return PlaneState(np.zeros((h, w), np.float32), np.zeros((h, w, 3), np.float32), np.ones((h, w), np.float32))


def _solve(
    pb: _Problem,
    view: PreparedView,
    o: PatchMatchOptions,
    *,
    init: PlaneState | None = None,
    geo: list[np.ndarray] | None = None,
    iterations: int | None = None,
    start: int | None = None,
) -> tuple[PlaneState, list[float]]:
    """Propagation + refinement from random planes (or ``init``); with ``geo`` (the sources' depth maps at
    the working resolution) the geometric term joins the cost. ``start``: the first iteration's place in
    the perturbation schedule (default ``o.iterations`` with ``geo``, else 0). Returns the planes and the
    mean cost of the active pixels before the first and after every iteration."""
    h, w = view.active.shape
    iters = o.iterations if iterations is None else iterations
    shape = (max(pb.swh[:, 1]), max(pb.swh[:, 0]))
    geo_depths, use_geo = _geo_stack(geo, shape)
    if init is None:
        depth = np.zeros((h, w), np.float32)
        normal = np.zeros((h, w, 3), np.float32)
        K.initialize(view.active, view.near, view.far, pb.Kinv, o.seed, o.fronto_parallel, depth, normal)
    else:
        depth, normal = init.depth.copy(), init.normal.copy()
    cost = np.zeros((h, w), np.float32)
    k_best = min(o.k_best, len(pb.srcs))
    geo_args = (geo_depths, float(o.geom_weight), float(o.max_reproj_error), use_geo)
    K.evaluate(view.active, depth, normal, pb, geo_args, k_best, cost)
    n_act = max(int(view.active.sum()), 1)
    history = [float(cost[view.active].sum() / n_act)]
    # Geometric iterations continue the photometric pass's schedule of perturbation sizes.
    first = (o.iterations if use_geo else 0) if start is None else start
    for it in range(iters):
        step = 0.5 ** (first + it + 1)
        for parity in (0, 1):
            K.half_sweep(
                parity,
                2 * (first + it) + parity + 1,
                o.seed,
                view.active,
                view.near,
                view.far,
                depth,
                normal,
                cost,
                pb,
                geo_args,
                k_best,
                o.fronto_parallel,
                (step, 2.0 * step),
                K.ADAPTIVE_PROPAGATION if o.adaptive_propagation else K.PROPAGATION,
            )
        history.append(float(cost[view.active].sum() / n_act))
    return PlaneState(depth, normal, cost), history


def view_maps(
    state: PlaneState, camera: Camera, options: PatchMatchOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth, normal and confidence of a view's planes at the view's own size.

    Parameters
    ----------
    state : PlaneState
        The view's planes at the working resolution (:func:`solve_view`, :func:`empty_state`).
    camera : Camera
        The view's own camera (the working one is ``camera`` scaled by ``options.scale``).
    options : PatchMatchOptions

    Returns
    -------
    depth : (H, W) float32
        Camera-z depth in scene units, 0 where none: each pixel's ray meets the plane of the nearest
        working pixel.
    normal : (H, W, 3) float32
        Unit normals in the camera frame, 0 where no depth.
    confidence : (H, W) float32
        ``1 - cost`` clipped to [0, 1], 0 where no depth.
    """
    work = _working_camera(camera, options)
    if (work.height, work.width) == (camera.height, camera.width):
        d, n, c = state.depth, state.normal, state.cost
    else:
        d = np.zeros((camera.height, camera.width), np.float32)
        n = np.zeros((camera.height, camera.width, 3), np.float32)
        c = np.zeros((camera.height, camera.width), np.float32)
        K.upsample_planes(
            state.depth,
            np.ascontiguousarray(state.normal),
            state.cost,
            np.linalg.inv(work.K),
            np.linalg.inv(camera.K),
            d,
            n,
            c,
        )
    conf = np.clip(1.0 - c, 0.0, 1.0).astype(np.float32)
    d = np.where(d > 0, d, 0).astype(np.float32)
    conf[d <= 0] = 0
    # the depth folder's convention: no normal where there is no depth
    n = np.where((d > 0)[..., None], n, 0).astype(np.float32)
    return d, n, conf


def fine_options(o: PatchMatchOptions) -> PatchMatchOptions:
    """The options of the full-resolution iterations: scale 1, ``fine_window``."""
    return replace(o, scale=1.0, window=o.fine_window)


def has_fine_pass(o: PatchMatchOptions) -> bool:
    """Whether :func:`patchmatch_all` runs full-resolution iterations after the geometric pass."""
    return o.fine_iterations > 0 and o.scale < 1


def fine_view(
    ds: Dataset,
    i: int,
    sources: list[int],
    options: PatchMatchOptions,
    hull,
    maps: tuple[np.ndarray, np.ndarray],
    source_depths: list[np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full-resolution iterations of view ``i`` (``options.fine_iterations``, see :class:`PatchMatchOptions`).

    Parameters
    ----------
    maps : ((H, W), (H, W, 3)) float32
        The view's depth and normal after the geometric pass, at its own size (:func:`view_maps`).
        Pixels to solve that have no depth there start from random planes.
    source_depths : list of (H, W) float32
        The sources' depth after the geometric pass, at their own sizes.

    Returns
    -------
    depth, normal, confidence at the view's size, as :func:`view_maps`.
    """
    of = fine_options(options)
    view = prepare_view(ds, i, of, hull)
    srcs = [prepare_view(ds, s, of, source=True) for s in sources]
    depth = np.where(view.active, maps[0], 0).astype(np.float32)
    normal = np.ascontiguousarray(maps[1], np.float32).copy()
    empty = view.active & (depth <= 0)
    if empty.any():
        d0 = np.zeros_like(depth)
        n0 = np.zeros_like(normal)
        K.initialize(empty, view.near, view.far, np.linalg.inv(view.camera.K), options.seed, of.fronto_parallel, d0, n0)
        depth[empty], normal[empty] = d0[empty], n0[empty]
    init = PlaneState(depth, normal, np.zeros_like(depth))
    pb = _problem(view, srcs, of)
    start = options.iterations + options.geom_iterations
    state, _ = _solve(pb, view, of, init=init, geo=source_depths, iterations=options.fine_iterations, start=start)
    return view_maps(state, ds.views[i].camera, of)


def _sources(ds: Dataset, ref: int, sources, o: PatchMatchOptions) -> list[int]:
    if sources is None:
        src = select_neighbors(ds, ref, o.neighbors, max_angle=o.max_angle)
    else:
        src = [int(s) for s in sources]
    if not src:
        raise InputError(f"view {ds.views[ref].name}: no source views to match against (neighbors={o.neighbors})")
    if any(s == ref or not 0 <= s < len(ds) for s in src):
        raise InputError(f"sources must be indices of other views in 0..{len(ds) - 1} (got {list(src)})")
    return src


def patchmatch(
    ds: Dataset, ref: int, sources=None, *, options: PatchMatchOptions | None = None, **kw
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PatchMatch MVS depth, normal and confidence of one view (photometric pass).

    Parameters
    ----------
    ds : Dataset
        Calibrated views with a box (depth range and initialisation) and, optionally, reliable masks
        (pixels outside are skipped; with ``hull_range`` the search runs between the visual hull's surfaces).
    ref : int
        Reference view.
    sources : sequence of int, optional
        Source views; default :func:`~mvrecon.mvs.neighbors.select_neighbors` (``options.neighbors``).
    options : PatchMatchOptions, optional
    **kw
        Fields of :class:`PatchMatchOptions` replacing those of ``options``.

    Returns
    -------
    depth : (H, W) float32
        Camera-z depth in scene units, 0 where none.
    normal : (H, W, 3) float32
        Unit normals in the reference camera's coordinates (facing the camera), 0 where no depth.
    confidence : (H, W) float32
        ``1 - cost`` clipped to [0, 1] (the mean ZNCC of the selected views).
    """
    o = _options(options, kw)
    src = _sources(ds, ref, sources, o)
    hull = hull_mesh(ds) if o.hull_range and o.use_mask else None
    view = prepare_view(ds, ref, o, hull)
    state, _ = solve_view(view, [prepare_view(ds, s, o, source=True) for s in src], o)
    return view_maps(state, ds.views[ref].camera, o)


def patchmatch_all(
    ds: Dataset, options: PatchMatchOptions | None = None, progress: bool = True, folder: str | Path | None = None
) -> PatchMatchResult:
    """PatchMatch MVS of every view, then the geometric-consistency pass (COLMAP's).

    The photometric pass solves each view against its sources; the geometric pass then continues
    propagation and refinement of every view with the reprojection error through the sources'
    photometric depth maps in the cost (``geom_iterations``). Returns a
    :class:`PatchMatchResult` (a :class:`~mvrecon.mvs.depthmaps.DepthResult`: depths, confidences and
    normals at the views' sizes, the neighbours to check consistency against, the options, the seconds).

    With ``folder``, the views' full-size maps are written there one at a time when the passes end
    (``<stem>.pfm``, ``<stem>.conf.pfm``, ``<stem>.normal.pfm``: :func:`~mvrecon.mvs.depthmaps.write_view_maps`)
    and the result reads them back on access; without it they are kept in memory. The maps are the
    same either way.
    """
    o = options or PatchMatchOptions()
    t0 = time.perf_counter()
    hull = hull_mesh(ds) if o.hull_range and o.use_mask else None
    views = [prepare_view(ds, i, o, hull) for i in range(len(ds))]
    # without masks the reference and the source preparation are the same: prepare once
    plain = [v if not o.use_mask else prepare_view(ds, i, o, source=True) for i, v in enumerate(views)]
    # a view without sources (nothing within max_angle) gets no depth, as in the plane sweep
    srcs = [select_neighbors(ds, i, o.neighbors, max_angle=o.max_angle) for i in range(len(ds))]
    states, history = [], []
    for i in tqdm(range(len(ds)), desc="PatchMatch", unit="view", disable=not progress):
        if srcs[i]:
            st, hist = solve_view(views[i], [plain[s] for s in srcs[i]], o)
        else:
            st, hist = empty_state(ds.views[i].camera, o), []
        states.append(st)
        history.append(hist)
        ds.views[i].release()
    if o.geom_iterations > 0:
        photometric = [s.depth for s in states]
        for i in tqdm(range(len(ds)), desc="geometric pass", unit="view", disable=not progress):
            if not srcs[i]:
                continue
            geo = [photometric[s] for s in srcs[i]]
            states[i], hist = solve_view(views[i], [plain[s] for s in srcs[i]], o, init=states[i], source_depths=geo)
            history[i] += hist
    maps = [view_maps(st, ds.views[i].camera, o) for i, st in enumerate(states)]
    if has_fine_pass(o):
        coarse = maps
        maps = []
        for i in tqdm(range(len(ds)), desc="full resolution", unit="view", disable=not progress):
            if srcs[i]:
                geo = [coarse[s][0] for s in srcs[i]]
                maps.append(fine_view(ds, i, srcs[i], o, hull, coarse[i][:2], geo))
            else:
                maps.append(coarse[i])
            ds.views[i].release()
    if folder is not None:
        Path(folder).mkdir(parents=True, exist_ok=True)
        for i, (d, n, c) in enumerate(maps):
            write_view_maps(folder, ds.views[i], d, c, n)
        return folder_result(ds, folder, o, time.perf_counter() - t0, history)
    depths, normals, confs = (list(m) for m in zip(*maps, strict=True))
    seconds = time.perf_counter() - t0
    nbrs = _check_neighbors(ds, o)
    return PatchMatchResult(depths, confs, nbrs, _record(o), seconds, normals=normals, cost_history=history)


def _check_neighbors(ds: Dataset, o: PatchMatchOptions) -> list[list[int]]:
    """Each view's neighbours for the fusion's agreement rule (more than its sources: at least 6)."""
    return [select_neighbors(ds, i, max(6, o.neighbors), max_angle=o.max_angle) for i in range(len(ds))]


def _record(o: PatchMatchOptions) -> dict:
    """The options as results and ``depth.json`` record them."""
    return dict(method="patchmatch", **asdict(o))


def folder_result(
    ds: Dataset, folder: str | Path, options: PatchMatchOptions, seconds: float, cost_history: list[list[float]]
) -> PatchMatchResult:
    """A :class:`PatchMatchResult` over the maps :func:`view_maps` gave and
    :func:`~mvrecon.mvs.depthmaps.write_view_maps` wrote to ``folder`` (read on access).

    For the writers that stream (:func:`patchmatch_all` with ``folder``, the Dask tasks).
    """
    base = streamed(ds, folder, _check_neighbors(ds, options), _record(options), seconds, normals=True)
    return PatchMatchResult(**{f.name: getattr(base, f.name) for f in fields(DepthResult)}, cost_history=cost_history)
