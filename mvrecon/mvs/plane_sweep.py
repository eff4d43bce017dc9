"""Plane-sweep depth for any calibrated views (Collins 1996).

Planes fronto-parallel to the reference camera are sampled uniformly in inverse
depth between near and far bounds (from the bounding box, or the sparse points).
For each plane every neighbour is warped into the reference view by the plane's
homography ``H = K_n (R_rel + t_rel e_z^T / z) K_r^-1`` (bilinear), a per-pixel cost
is aggregated over a window, and the neighbours' costs are combined: the plain mean,
or the mean of the best ``k`` of ``N`` (Kang, Szeliski & Chai 2001), which ignores
neighbours where the point is occluded. The depth is the winner-take-all plane,
refined to sub-plane precision by a parabola through the costs around it, with the
sweep family's confidence (:mod:`mvrecon.kernels.wta`: the best cost against the
lowest competing minimum).

Costs (``cost=``, the sweep family's vocabulary, :mod:`mvrecon.kernels.costs`): ``"sad"``
and ``"ssd"`` (colour differences, truncated; aliases ``"ad"``, ``"sd"``), ``"zncc"``
(zero-mean normalised cross-correlation of grey windows, cost ``1 - ncc``), ``"census"``
(Hamming distance of 7x7 census signatures of the grey images, over 48), ``"variance"``
(variance of the reference and all warped views around their mean: the sweep's mean
composite / variance error image; no best-k).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..dataset import Dataset
from ..errors import InputError
from ..kernels.arrays import read_only
from ..kernels.checks import check_odd_window, check_positive_int, check_range, option
from ..kernels.costs import accepted_names, canonical_cost, cost_params, reference_census
from ..kernels.sweep import SweepInputs, sweep_volume
from ..kernels.wta import winners
from ..memory import array_bytes, check_memory
from .neighbors import depth_bounds, select_neighbors

__all__ = [
    "COSTS",
    "SWEEP_COSTS",
    "SweepOptions",
    "plane_homographies",
    "plane_sweep",
]

#: the plane sweep's costs (canonical names)
SWEEP_COSTS = ("sad", "ssd", "zncc", "census", "variance")
#: every name ``cost=`` accepts: the canonical ones and the aliases ``ad`` / ``sd``
COSTS = accepted_names(SWEEP_COSTS)


@dataclass(kw_only=True)
class SweepOptions:
    """Options of :func:`plane_sweep` and :func:`mvrecon.mvs.compute_depths`, validated on creation.

    Each field's ``metadata`` holds its help text (and ``choices``) for the command line.
    """

    planes: int = option(128, "fronto-parallel planes, uniform in inverse depth (at least 2)")
    neighbors: int | list[int] = option(4, "neighbour views per reference (chosen by angle), or their indices")
    cost: str = option("sad", "matching cost; ad/sd are aliases of sad/ssd", choices=COSTS)
    window: int = option(5, "aggregation window side, odd pixels")
    k_best: int | None = option(None, "combine the best k neighbour costs per pixel (default half the neighbours)")
    depth_range: tuple[float, float] | None = option(None, "near and far depth, scene units (default from the box)")
    use_mask: bool = option(True, "no depth outside the reference view's mask, where it has one")
    truncation: float = option(0.25, "truncation of per-pixel colour differences (sad; ssd: its square)")

    def __post_init__(self) -> None:
        check_positive_int("planes", self.planes, 2)
        if isinstance(self.neighbors, bool) or not isinstance(self.neighbors, int | np.integer):
            self.neighbors = [int(i) for i in self.neighbors]
        else:
            check_positive_int("neighbors", self.neighbors)
        self.cost = canonical_cost(self.cost, SWEEP_COSTS, "the plane sweep")
        check_odd_window("window", self.window)
        if self.k_best is not None:
            check_positive_int("k_best", self.k_best)
        if self.depth_range is not None:
            near, far = self.depth_range
            if not 0 < near < far:
                raise InputError(f"depth range must satisfy 0 < near < far (got {near}, {far})")
        check_range("truncation", self.truncation, 0, open_lo=True)


def plane_homographies(ref_cam, nbr_cams, depths: np.ndarray) -> np.ndarray:
    """Homographies (D, N, 3, 3) taking reference pixels to neighbour pixels for planes at ``depths``."""
    Kr_inv = np.linalg.inv(ref_cam.K)
    out = np.empty((len(depths), len(nbr_cams), 3, 3))
    ez = np.array([0.0, 0.0, 1.0])
    for n, c in enumerate(nbr_cams):
        R_rel = c.R @ ref_cam.R.T
        t_rel = c.t - R_rel @ ref_cam.t
        for d, z in enumerate(depths):
            out[d, n] = c.K @ (R_rel + np.outer(t_rel, ez) / z) @ Kr_inv
    return out


def _sweep_inputs(ds: Dataset, r: int, nbr: list[int], inv: np.ndarray, cost: str) -> SweepInputs:
    """The kernel's inputs: reference, neighbours zero-padded to one size, homographies of the planes."""
    rv = ds.views[r]
    Hs = plane_homographies(rv.camera, [ds.views[i].camera for i in nbr], 1.0 / inv)
    hn = max(ds.views[i].camera.height for i in nbr)
    wn = max(ds.views[i].camera.width for i in nbr)
    imgs = np.zeros((len(nbr), hn, wn, 3), np.float32)
    wh = np.zeros((len(nbr), 2), np.int64)
    for j, i in enumerate(nbr):
        v = ds.views[i]
        imgs[j, : v.camera.height, : v.camera.width] = v.image
        wh[j] = (v.camera.width, v.camera.height)
    ref = read_only(rv.image, np.float32)
    # samples stay valid up to the pixel edges, half a pixel beyond the outer centres
    return SweepInputs(ref, reference_census(ref, cost), imgs, wh, Hs, 0.5)


def plane_sweep(
    ds: Dataset,
    ref: int | str = 0,
    neighbors: int | list[int] | None = None,
    planes: int | None = None,
    *,
    options: SweepOptions | None = None,
    return_confidence: bool = False,
    **kwargs,
):
    """Depth map of one view by a plane sweep through the others.

    Parameters
    ----------
    ds : Dataset
    ref : int or str
        Reference view (index or name).
    neighbors : int or list of int
        How many neighbour views to pick (:func:`select_neighbors`; default 4), or their indices.
    planes : int
        Number of fronto-parallel planes, uniform in inverse depth (default 128).
    options : SweepOptions, optional
        All options at once; ``neighbors``, ``planes`` and keyword arguments replace its fields.
    **kwargs
        Any field of :class:`SweepOptions`: ``cost`` (:data:`COSTS`: ``sad``, ``ssd``, ``zncc``,
        ``census``, ``variance``), ``window`` (odd, pixels), ``k_best`` (combine the best ``k``
        neighbour costs per pixel, occlusion-robust; default half the neighbours, at least 1;
        ``k_best = N`` is the plain mean), ``depth_range`` ((near, far), default from the box),
        ``use_mask`` (no depth outside the reference view's mask), ``truncation``.
    return_confidence : bool
        Also return the confidence map in [0, 1] (:mod:`mvrecon.kernels.wta`).

    Returns
    -------
    depth : (H, W) float32, 0 where unknown
    conf : (H, W) float32, with ``return_confidence``

    References
    ----------
    R. T. Collins, "A Space-Sweep Approach to True Multi-Image Matching", CVPR 1996.
    S. B. Kang, R. Szeliski and J. Chai, "Handling Occlusions in Dense Multi-view Stereo", CVPR 2001.
    """
    given = {k: v for k, v in (("neighbors", neighbors), ("planes", planes)) if v is not None}
    o = replace(options, **given, **kwargs) if options is not None else SweepOptions(**given, **kwargs)
    r = ds.view_index(ref)
    nbr = select_neighbors(ds, r, o.neighbors) if isinstance(o.neighbors, int) else list(o.neighbors)
    if not nbr:
        raise InputError(f"view {ds.views[r].name}: no neighbour view with a usable baseline and angle")
    near, far = o.depth_range if o.depth_range is not None else depth_bounds(ds, r)
    if not 0 < near < far:
        raise InputError(f"depth range must satisfy 0 < near < far (got {near}, {far})")
    rv = ds.views[r]
    H, W = rv.camera.height, rv.camera.width
    check_memory(
        array_bytes((o.planes, H, W), np.float32) + 2 * array_bytes((len(nbr) + 6, H, W), np.float32),
        f"plane-sweep cost volume {o.planes}x{W}x{H}",
        "use fewer planes or smaller images",
    )
    inv = np.linspace(1.0 / near, 1.0 / far, o.planes)
    k = max(1, len(nbr) // 2) if o.k_best is None else int(o.k_best)
    # a window counts where at least half its pixels see the neighbour
    p = cost_params(o.cost, o.window, o.truncation, 0.5 * (o.window // 2 * 2 + 1) ** 2)
    vol = np.empty((o.planes, H, W), np.float32)
    sweep_volume(_sweep_inputs(ds, r, nbr, inv, o.cost), p, k, vol)
    best, off, conf = winners(vol)
    step = (inv[-1] - inv[0]) / (o.planes - 1)
    inv_d = inv[0] + (best + off) * step
    depth = np.where((best >= 0) & (inv_d > 0), 1.0 / np.where(inv_d > 0, inv_d, 1.0), 0.0).astype(np.float32)
    if o.use_mask and rv.mask is not None:
        depth[~rv.mask] = 0
        conf[~rv.mask] = 0
    return (depth, conf) if return_confidence else depth
