"""Two-view stereo on a rectified pair: ``match(left, right, max_disp, method="bm" | "dp" | "sgm")``.

The special case of the plane sweep: two views, fronto-parallel planes that are
horizontal shifts. Cost (``mvrecon.stereo.cost``) -> aggregation (box windows, or SGM
paths, or scanline DP) -> winner-take-all with sub-pixel parabola -> left-right check,
uniqueness, speckle removal -> optional hole filling (background-favouring) and median.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..memory import array_bytes, check_memory
from .aggregate import box_volume_into, guided_windows, shiftable_windows
from .block import block_match, block_match_census
from .cost import COSTS, census_transform, dob_prefilter, quantization_steps, quantized_cost_volume, to_gray
from .dp import scanline_dp
from .refine import fill_background, lr_check, median3, remove_speckles, wta_sum
from .sgm import path_directions, sgm_aggregate

METHODS = ("bm", "dp", "sgm")
AGGREGATIONS = ("box", "shiftable", "guided")
DEFAULT_COST = {"bm": "census", "dp": "ad-census", "sgm": "ad-census"}
#: typical cost of a wrong match, in each cost's units: the penalties and occlusion costs scale with it
COST_SCALE = {"ad-census": 1.0, "census": 24.0, "ad": 0.1, "bt": 0.1, "sd": 0.02, "rank": 6.0, "zncc": 0.5}


def match(
    left,
    right,
    max_disp: int = 64,
    method: str = "sgm",
    *,
    fill_holes: bool = False,
    cost: str | None = None,
    window: int | None = None,
    P1: float | None = None,
    P2: float | None = None,
    paths: int = 8,
    lr_tol: float = 1.0,
    uniqueness: float = 0.97,
    speckle_size: int = 100,
    occlusion: float = 0.5,
    prefilter: bool = False,
    aggregation: str = "box",
    curvature: float = 0.0,
    return_right: bool = False,
    buffers: dict | None = None,
):
    """Disparity of the left image of a rectified pair.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) arrays, uint8 or float
        Rectified pair; a left pixel ``(x, y)`` matches the right pixel ``(x - d, y)``.
    max_disp : int
        Disparities searched: ``0 .. max_disp - 1``.
    method : {"bm", "dp", "sgm"}
        Box-window block matching, scanline dynamic programming with occlusion costs, or
        semi-global matching.
    fill_holes : bool
        Return a dense map (invalid pixels filled from the background side, then a 3x3 median).
    cost : str, optional
        One of :data:`mvrecon.stereo.cost.COSTS` (default: census for bm, ad-census for dp and sgm).
    window : int, optional
        Aggregation window side, odd, at most 15 (bm default 9; sgm and dp pre-aggregate over 3).
    P1, P2 : float, optional
        SGM penalties for disparity changes of one and of more than one (default 0.6 and 3.0 of
        the ad-census scale, scaled for other costs); P2 drops across intensity edges.
    paths : {8, 16}
    lr_tol : float
        Left-right consistency tolerance (pixels); 0 disables the check.
    uniqueness : float
        Reject pixels whose best cost exceeds this fraction of the second-best (1 disables).
    speckle_size : int
        Remove disparity regions smaller than this (pixels); 0 disables.
    occlusion : float
        DP cost per pixel of occlusion (per unit of disparity change).
    prefilter : bool
        Apply the difference-of-boxes band-pass to both images first (cancels brightness
        differences for the AD / SD / BT costs; census and rank do not need it).
    aggregation : {"box", "shiftable", "guided"}
        How costs are summed over the window: a box centred on the pixel; shiftable windows (each
        pixel takes the best box that contains it, :func:`mvrecon.stereo.aggregate.shiftable_windows`);
        or a guided filter of the left image, which averages within regions of similar grey
        (:func:`mvrecon.stereo.aggregate.guided_windows`). The last two keep windows off depth
        discontinuities.
    curvature : float
        Peak-sharpness check (bm and sgm): reject pixels whose cost curve at the minimum,
        ``c(d - 1) + c(d + 1) - 2 c(d)``, is below this fraction of a typical wrong-match cost
        (the cost's scale); flat minima come from textureless regions. 0 disables.
    buffers : dict, optional
        Work buffers kept between calls (cost volumes, SGM path sums), reused while the image size
        and options stay the same: repeated calls skip allocating and faulting in tens of MB.
        :class:`StereoMatcher` keeps one.

    Returns
    -------
    (H, W) float32 disparity, ``inf`` where invalid (none with ``fill_holes``); with
    ``return_right`` also the right image's disparity.

    References
    ----------
    H. Hirschmüller, "Stereo Processing by Semiglobal Matching and Mutual Information", PAMI 30(2), 2008.
    A. F. Bobick and S. S. Intille, "Large Occlusion Stereo", IJCV 33(3), 1999.
    R. Zabih and J. Woodfill, "Non-parametric Local Transforms for Computing Visual Correspondence", ECCV 1994.
    """
    if method not in METHODS:
        raise InputError(f"unknown stereo method {method!r}; choose one of {', '.join(METHODS)}")
    L, R = to_gray(left), to_gray(right)
    if prefilter and L.shape == R.shape:
        # shift the band-passed images back into [0, 1] so the costs' scales still apply
        L = np.clip(dob_prefilter(L) + 0.5, 0, 1).astype(np.float32)
        R = np.clip(dob_prefilter(R) + 0.5, 0, 1).astype(np.float32)
    if L.shape != R.shape:
        raise InputError(
            f"left and right images differ in size: {L.shape[1]}x{L.shape[0]} vs {R.shape[1]}x{R.shape[0]}"
        )
    H, W = L.shape
    if not isinstance(max_disp, int | np.integer) or max_disp <= 0:
        raise InputError(f"max_disp must be a positive integer (got {max_disp!r})")
    if max_disp >= W:
        raise InputError(f"max_disp {max_disp} is not smaller than the image width {W}")
    if max_disp >= 2**15:
        raise InputError(f"max_disp {max_disp} is too large (disparities are 16-bit: at most 32767)")
    path_directions(paths)  # checks paths
    cost = cost or DEFAULT_COST[method]
    if cost not in COSTS:
        raise InputError(f"unknown cost {cost!r}; choose one of {', '.join(COSTS)}")
    win = (9 if method == "bm" else 3) if window is None else int(window)
    if win < 1 or win % 2 == 0 or win > 15:
        raise InputError(f"window must be odd and at most 15 (got {win})")
    if curvature < 0:
        raise InputError(f"curvature must be >= 0 (got {curvature})")

    def buffer(name: str, shape: tuple, dtype) -> np.ndarray:
        if buffers is None:
            return np.empty(shape, dtype)
        a = buffers.get(name)
        if a is None or a.shape != shape or a.dtype != dtype:
            buffers.pop(name, None)  # free the old one before allocating its successor
            a = buffers[name] = np.empty(shape, dtype)
        return a

    r = win // 2
    voxels = H * W * int(max_disp)
    # uint8 costs (+ float32 while quantising the float costs), uint16 window sums (+ the shifted
    # windows), two uint16 SGM passes; census block matching needs no volume: the matcher makes its rows
    if aggregation not in AGGREGATIONS:
        raise InputError(f"unknown aggregation {aggregation!r}; choose one of {', '.join(AGGREGATIONS)}")
    boxed = aggregation == "box"
    streamed = method == "bm" and cost == "census" and boxed
    per_voxel = 1 + (0 if cost in ("census", "ad-census") else 4) + {"bm": 2, "dp": 4, "sgm": 8}[method]
    per_voxel = 0 if streamed else per_voxel + 4 * (aggregation == "shiftable")
    check_memory(
        per_voxel * array_bytes((voxels,), np.uint8),
        f"stereo cost volume {W}x{H}x{max_disp}",
        "lower --max-disp or process smaller images",
    )
    step = quantization_steps(cost) * win * win  # integer steps per cost unit of the window mean
    scale = COST_SCALE[cost] * step
    shape = (H, W, int(max_disp))
    if streamed:
        cl, cr = census_transform(L, 3, 3), census_transform(R, 3, 3)
        dl, dr = block_match_census(cl, cr, int(max_disp), r, uniqueness, min_curv=curvature * scale, alloc=buffer)
    elif method == "bm" and boxed:
        C8, _ = quantized_cost_volume(L, R, int(max_disp), cost, out=buffer("costs", shape, np.uint8))
        dl, dr = block_match(C8, r, uniqueness, min_curv=curvature * scale, alloc=buffer)
    else:
        C8, _ = quantized_cost_volume(L, R, int(max_disp), cost, out=buffer("costs", shape, np.uint8))
        C = buffer("windows", shape, np.uint16)
        if aggregation == "guided" and r > 0:
            guided_windows(C8, L, r, out=C)
        elif win > 1:
            box_volume_into(C8, r, C)
        else:
            C[...] = C8
        if aggregation == "shiftable" and r > 0:
            C = shiftable_windows(C, r, out=buffer("shifted", shape, np.uint16))
        if method == "bm":
            dl, dr = wta_sum(C[None], uniqueness, min_curv=curvature * scale)
        elif method == "sgm":
            p1 = round((0.6 * scale) if P1 is None else float(P1) * step)
            p2 = round((3.0 * scale) if P2 is None else float(P2) * step)
            # halve the costs until the 16-bit sums over all paths cannot overflow (16 paths, large P2)
            shift = 0
            while paths * ((254 * win * win >> shift) + (p2 >> shift)) >= 2**16:
                shift += 1
            if shift:
                C >>= shift
                p1, p2 = p1 >> shift, p2 >> shift
            S = sgm_aggregate(C, L, p1, p2, 0.05, paths, out=buffer("paths", (2, *shape), np.uint16), alloc=buffer)
            # the aggregated cost sums one path cost per path, each of the matching cost's scale
            dl, dr = wta_sum(S, uniqueness, min_curv=curvature * paths * scale / 2**shift)
        else:
            d_int = scanline_dp(C, np.float32(occlusion * scale))
            dl = d_int.astype(np.float32)
            if max_disp >= 3:
                # sub-pixel: parabola through the window costs around the DP disparity
                idx = np.clip(d_int, 1, max_disp - 2)
                yy, xx = np.mgrid[0:H, 0:W]
                c0, c1, c2 = (C[yy, xx, idx + k].astype(np.float32) for k in (-1, 0, 1))
                den = c0 - 2 * c1 + c2
                off = np.where(den > 0, np.clip(0.5 * (c0 - c2) / np.where(den > 0, den, 1), -0.5, 0.5), 0)
                inner = (d_int > 0) & (d_int < max_disp - 1)
                dl = np.where(inner, idx + off, dl).astype(np.float32)
            dr = wta_sum(C[None], 1.0)[1]
    if lr_tol > 0:
        dl = lr_check(dl, dr, np.float32(lr_tol))
    if speckle_size > 0:
        dl = remove_speckles(dl, int(speckle_size), 1.0)
    if fill_holes:
        dl = median3(fill_background(dl))
    return (dl, dr) if return_right else dl


class StereoMatcher:
    """A two-view matcher: :func:`match`'s options, and work buffers reused from call to call.

    Like OpenCV's matcher objects: for a sequence of pairs of one size, ``compute`` skips
    allocating the cost volumes and path sums each time. Not for use from several threads at once.

    >>> m = StereoMatcher(64, "sgm", fill_holes=True)   # doctest: +SKIP
    >>> disp = m.compute(left, right)                    # doctest: +SKIP
    """

    def __init__(self, max_disp: int = 64, method: str = "sgm", **options) -> None:
        if "buffers" in options:
            raise InputError("StereoMatcher keeps its own buffers")
        self.max_disp, self.method, self.options = max_disp, method, options
        self._buffers: dict = {}

    def compute(self, left, right):
        """Disparity of ``left`` (see :func:`match`)."""
        return match(left, right, self.max_disp, self.method, buffers=self._buffers, **self.options)
