"""Two-view stereo on a rectified pair: ``match(left, right, max_disp, method="bm" | "dp" | "sgm" | ...)``.

The special case of the plane sweep: two views, fronto-parallel planes that are horizontal
shifts. It shares the sweep family's kernels (:mod:`mvrecon.kernels`: cost vocabulary, census,
window sums, winner-take-all + parabola + confidence) and runs in stages: validate the options
(:class:`MatchOptions`) -> plan the memory -> costs (``mvrecon.stereo.cost``) -> aggregation (box,
shiftable or guided windows) -> optimisation (winner-take-all, SGM paths or scanline DP) ->
refinement (left-right check, uniqueness, speckle removal, optional background fill and median).

The global optimisers (``bp``: loopy belief propagation, ``graphcut``: alpha-expansion, ``cooperative``:
Zitnick & Kanade) take the same window sums as SGM and hand their labels to the same refinement;
the right image's disparities for the left-right check are the left labels' claims (per right
pixel, the left pixel with the lowest belief, cost or match score that lands there).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..kernels.checks import check_choice, check_odd_window, check_positive_int, check_range, option
from ..memory import array_bytes, check_memory
from .aggregate import box_volume_into, guided_windows, shiftable_windows
from .block import block_match, block_match_census
from .bp import bp_optimise, edge_truncations
from .cooperative import cooperative_optimise
from .cost import census_transform, dob_prefilter, quantization_steps, quantized_cost_volume, resolve_cost, to_gray
from .dp import scanline_dp
from .graphcut import graphcut_optimise
from .refine import (
    fill_background,
    lr_check,
    median3,
    remove_speckles,
    right_claims,
    subpixel_disparity,
    wta_sum,
)
from .sgm import sgm_aggregate

__all__ = [
    "AGGREGATIONS",
    "COST_SCALE",
    "DEFAULT_COST",
    "GLOBAL_METHODS",
    "METHODS",
    "PATHS",
    "MatchOptions",
    "StereoMatcher",
    "match",
]

#: ``method=``: box-window block matching, scanline dynamic programming, semi-global matching,
#: loopy belief propagation, graph cuts (alpha-expansion), cooperative stereo
METHODS = ("bm", "dp", "sgm", "bp", "graphcut", "cooperative")
#: the optimisers over the whole grid, whose labels the right view's claims check
GLOBAL_METHODS = ("bp", "graphcut", "cooperative")
#: ``aggregation=``: centred boxes, shiftable windows, guided-filter (edge-aware) windows
AGGREGATIONS = ("box", "shiftable", "guided")
#: ``paths=`` of SGM
PATHS = (8, 16)
#: the cost each method uses when ``cost`` is not given
DEFAULT_COST = {"bm": "census", "dp": "ad-census", "sgm": "ad-census", **dict.fromkeys(GLOBAL_METHODS, "ad-census")}
#: the window each method uses when ``window`` is not given (sgm and dp pre-aggregate)
DEFAULT_WINDOW = {"bm": 9, "dp": 3, "sgm": 3, "bp": 1, "graphcut": 1, "cooperative": 3}
#: ``iterations`` when not given: BP rounds per pyramid level, expansion cycles, cooperative rounds.
#: BP's 7 (7 / 3 / 1 rounds at coarse / half / full resolution) was chosen on teddy, one thread, as the
#: most rounds within twice SGM's time: 8 took 2.50x sgm at 5.16 % bad > 1, 7 1.81x at 5.44 %,
#: 6 1.76x at 5.45 %, 4 1.56x at 5.72 % (``scripts/bench_stereo.py --pairs teddy --methods sgm,bp
#: --threads 1 --no-multi-baseline --bp-iterations K``).
DEFAULT_ITERATIONS = {"bp": 7, "graphcut": 2, "cooperative": 8}
#: typical cost of a wrong match, in each cost's units: the penalties and occlusion costs scale with it
COST_SCALE = {"ad-census": 1.0, "census": 24.0, "sad": 0.1, "bt": 0.1, "ssd": 0.02, "rank": 6.0, "zncc": 0.5}
#: Bytes per pixel and disparity beside the uint8 costs: uint16 window sums; DP float32 costs; SGM uint16
#: window sums and its two uint16 path passes (measured: scripts/check_memory.py). BP: uint16 window
#: sums, four uint16 message volumes (integer costs and penalties: exact) and a third more for the
#: pyramid, whose costs are float32 (teddy 450x375x64: estimate 162 MB, peak RSS increase 136 MB);
#: graph cuts: float32 costs and float64 slices per expansion; cooperative: float32 costs, initial and
#: current match values, support sums and their scratch.
_BYTES_PER_VOXEL = {"bm": 2, "dp": 4, "sgm": 6, "bp": 14, "graphcut": 12, "cooperative": 26}
#: bytes per pixel beside the volume: the max-flow graph of an expansion (nodes, 4 arcs, terminal arcs)
_BYTES_PER_PIXEL = {"graphcut": 400}


@dataclass(kw_only=True)
class MatchOptions:
    """Options of :func:`match` and :class:`StereoMatcher`, validated on creation (and by ``replace``).

    The command line and ``--config`` files build the same object: each field's ``metadata`` holds
    its help text and, where it has them, its ``choices``.
    """

    max_disp: int = option(64, "disparities searched: 0 .. max_disp - 1 (pixels, < image width, <= 32767)")
    method: str = option(
        "sgm",
        "bm (box windows), dp (scanline DP), sgm (semi-global), bp (belief propagation), graphcut or cooperative",
        choices=METHODS,
    )
    cost: str | None = option(
        None, "matching cost (default census for bm, ad-census for dp and sgm); ad/sd are aliases of sad/ssd"
    )
    window: int | None = option(
        None, "aggregation window side, odd, at most 15 pixels (default bm 9, dp, sgm, cooperative 3, bp, graphcut 1)"
    )
    aggregation: str = option("box", "box, shiftable (best box containing the pixel) or guided", choices=AGGREGATIONS)
    P1: float | None = option(
        None, "SGM penalty of a disparity change of one; bp/graphcut: slope per unit (cost units, default per method)"
    )
    P2: float | None = option(
        None, "SGM penalty of a larger change; bp/graphcut: truncation (default per method; lower across edges)"
    )
    iterations: int | None = option(
        None, "bp: rounds per coarse pyramid level (7; a quarter at full size), graphcut: cycles (2), cooperative: 8"
    )
    paths: int = option(8, "SGM paths (8 or 16)", choices=PATHS)
    lr_tol: float = option(1.0, "left-right consistency tolerance in pixels (0 disables)")
    uniqueness: float = option(0.97, "reject pixels whose best cost exceeds this share of the runner-up (1 disables)")
    speckle_size: int = option(100, "remove disparity regions smaller than this many pixels (0 disables)")
    occlusion: float = option(0.5, "DP cost of one pixel of occlusion, as a share of the cost scale")
    prefilter: bool = option(False, "difference-of-boxes band-pass of both images first (for sad/ssd/bt)")
    curvature: float = option(0.0, "reject flat cost minima: curvature below this share of the cost scale (0 disables)")
    fill_holes: bool = option(False, "return a dense map: background-favouring fill and a 3x3 median")

    def __post_init__(self) -> None:
        check_choice("stereo method", self.method, METHODS)
        check_positive_int("max_disp", self.max_disp)
        if self.max_disp >= 2**15:
            raise InputError(f"max_disp {self.max_disp} is too large (disparities are 16-bit: at most 32767)")
        if self.cost is not None:
            self.cost = resolve_cost(self.cost)
        if self.window is not None:
            check_odd_window("window", self.window, 15)
        check_choice("aggregation", self.aggregation, AGGREGATIONS)
        if self.paths not in PATHS:
            raise InputError(f"paths must be 8 or 16 (got {self.paths})")
        for name in ("P1", "P2"):
            if getattr(self, name) is not None:
                check_range(name, getattr(self, name), 0)
        check_range("lr_tol", self.lr_tol, 0)
        check_range("uniqueness", self.uniqueness, 0, open_lo=True)
        check_positive_int("speckle_size", self.speckle_size, 0)
        check_range("occlusion", self.occlusion, 0)
        check_range("curvature", self.curvature, 0)
        if self.iterations is not None:
            check_positive_int("iterations", self.iterations)

    @property
    def cost_name(self) -> str:
        """The cost used: ``cost``, or the method's default."""
        return self.cost or DEFAULT_COST[self.method]

    @property
    def window_size(self) -> int:
        """The window used: ``window``, or the method's default."""
        return DEFAULT_WINDOW[self.method] if self.window is None else int(self.window)

    @property
    def streamed(self) -> bool:
        """Census block matching with box windows: rows streamed, no cost volume."""
        return self.method == "bm" and self.cost_name == "census" and self.aggregation == "box"


def _options(options: MatchOptions | None, **given) -> MatchOptions:
    """``options`` with the given fields replaced (``None``: not given), or new options from them."""
    given = {k: v for k, v in given.items() if v is not None or k not in ("max_disp", "method")}
    return replace(options, **given) if options is not None else MatchOptions(**given)


def _prepare_images(left, right, o: MatchOptions) -> tuple[np.ndarray, np.ndarray]:
    """Grey float32 images (band-passed with ``prefilter``), checked against each other and ``max_disp``."""
    L, R = to_gray(left), to_gray(right)
    if o.prefilter and L.shape == R.shape:
        # shift the band-passed images back into [0, 1] so the costs' scales still apply
        L = np.clip(dob_prefilter(L) + 0.5, 0, 1).astype(np.float32)
        R = np.clip(dob_prefilter(R) + 0.5, 0, 1).astype(np.float32)
    if L.shape != R.shape:
        raise InputError(
            f"left and right images differ in size: {L.shape[1]}x{L.shape[0]} vs {R.shape[1]}x{R.shape[0]}"
        )
    if o.max_disp >= L.shape[1]:
        raise InputError(f"max_disp {o.max_disp} is not smaller than the image width {L.shape[1]}")
    return L, R


def _plan_memory(o: MatchOptions, H: int, W: int) -> None:
    """Refuse a cost volume that does not fit: bytes per pixel and disparity of the volumes the method keeps.

    uint8 costs (+ float32 while quantising the float costs), uint16 window sums (+ the shifted
    windows), two uint16 SGM passes; census block matching needs no volume: it makes its rows.
    """
    if o.streamed:
        return
    per_voxel = 1 + (0 if o.cost_name in ("census", "ad-census") else 4) + _BYTES_PER_VOXEL[o.method]
    per_voxel += 4 * (o.aggregation == "shiftable")
    check_memory(
        per_voxel * array_bytes((H * W * int(o.max_disp),), np.uint8) + _BYTES_PER_PIXEL.get(o.method, 0) * H * W,
        f"stereo cost volume {W}x{H}x{o.max_disp}",
        "lower --max-disp or process smaller images",
    )


def _allocator(buffers: dict | None):
    """``alloc(name, shape, dtype)``: a buffer of ``buffers`` reused while its shape and type stay, else new."""

    def alloc(name: str, shape: tuple, dtype) -> np.ndarray:
        if buffers is None:
            return np.empty(shape, dtype)
        a = buffers.get(name)
        if a is None or a.shape != shape or a.dtype != dtype:
            buffers.pop(name, None)  # free the old one before allocating its successor
            a = buffers[name] = np.empty(shape, dtype)
        return a

    return alloc


def _aggregate(C8: np.ndarray, L: np.ndarray, o: MatchOptions, alloc) -> np.ndarray:
    """uint16 window sums (H, W, D) of the uint8 costs: box, guided or shiftable windows."""
    r = o.window_size // 2
    C = alloc("windows", C8.shape, np.uint16)
    if o.aggregation == "guided" and r > 0:
        guided_windows(C8, L, r, out=C)
    elif r > 0:
        box_volume_into(C8, r, C)
    else:
        C[...] = C8
    if o.aggregation == "shiftable" and r > 0:
        C = shiftable_windows(C, r, out=alloc("shifted", C8.shape, np.uint16))
    return C


def _sgm(C: np.ndarray, L: np.ndarray, o: MatchOptions, step: float, scale: float, alloc):
    """SGM path sums, then winner-take-all of both images."""
    win = o.window_size
    p1 = round((0.6 * scale) if o.P1 is None else float(o.P1) * step)
    p2 = round((3.0 * scale) if o.P2 is None else float(o.P2) * step)
    # halve the costs until the 16-bit sums over all paths cannot overflow (16 paths, large P2)
    shift = 0
    while o.paths * ((254 * win * win >> shift) + (p2 >> shift)) >= 2**16:
        shift += 1
    if shift:
        C >>= shift
        p1, p2 = p1 >> shift, p2 >> shift
    S = sgm_aggregate(C, L, p1, p2, 0.05, o.paths, out=alloc("paths", (2, *C.shape), np.uint16), alloc=alloc)
    # the aggregated cost sums one path cost per path, each of the matching cost's scale
    return wta_sum(S, o.uniqueness, min_curv=o.curvature * o.paths * scale / 2**shift)


#: default slope and truncation of bp / graphcut, and cooperative's sigma, as shares of the cost scale
#: (chosen on teddy only; cones and the 2001 sets are held out, see docs/stereo.md)
_SMOOTHNESS = {"bp": (0.3, 3.0), "graphcut": (0.3, 1.2)}
_COOP_SIGMA = 0.2


def _global(C: np.ndarray, L: np.ndarray, o: MatchOptions, step: float, scale: float, alloc):
    """BP, graph cuts or cooperative stereo on the window sums: left disparities and the right view's claims."""
    it = DEFAULT_ITERATIONS[o.method] if o.iterations is None else int(o.iterations)
    if o.method == "cooperative":
        lab, score, off = cooperative_optimise(C, _COOP_SIGMA * scale, iterations=it)
    else:
        ds, dk = _SMOOTHNESS[o.method]
        # whole cost steps, as SGM's penalties: BP then keeps its messages exactly in 16 bits
        s = round(ds * scale if o.P1 is None else float(o.P1) * step)
        K = max(round(dk * scale if o.P2 is None else float(o.P2) * step), s)
        if o.method == "bp":
            lab, score, off = bp_optimise(C, L, s, K, iterations=it, alloc=alloc)
        else:
            Kh, Kv = edge_truncations(L, s, K)
            lab = graphcut_optimise(C.astype(np.float32), Kh, Kv, s, cycles=it)
            score = np.take_along_axis(C, lab[..., None], axis=2)[..., 0].astype(np.float32)
            off = subpixel_disparity(C, lab) - lab
    dl = (lab + off).astype(np.float32)
    return dl, right_claims(lab, score, off.astype(np.float32))


def _optimise(L: np.ndarray, R: np.ndarray, o: MatchOptions, alloc) -> tuple[np.ndarray, np.ndarray]:
    """Costs -> aggregation -> optimisation: the left and right disparities (H, W) float32 before refinement."""
    cost, D, r = o.cost_name, int(o.max_disp), o.window_size // 2
    step = quantization_steps(cost) * o.window_size**2  # integer steps per cost unit of the window mean
    scale = COST_SCALE[cost] * step
    if o.streamed:
        cl, cr = census_transform(L, 3, 3), census_transform(R, 3, 3)
        return block_match_census(cl, cr, D, r, o.uniqueness, min_curv=o.curvature * scale, alloc=alloc)
    C8, _ = quantized_cost_volume(L, R, D, cost, out=alloc("costs", (*L.shape, D), np.uint8))
    if o.method == "bm" and o.aggregation == "box":
        # window sums fused with the winner-take-all, row by row: no aggregated volume
        return block_match(C8, r, o.uniqueness, min_curv=o.curvature * scale, alloc=alloc)
    if o.method in GLOBAL_METHODS and r == 0:
        # no window (bp's and graphcut's default): the optimisers read the uint8 costs, no uint16 copy
        return _global(C8, L, o, step, scale, alloc)
    C = _aggregate(C8, L, o, alloc)
    if o.method == "bm":
        return wta_sum(C[None], o.uniqueness, min_curv=o.curvature * scale)
    if o.method == "sgm":
        return _sgm(C, L, o, step, scale, alloc)
    if o.method in GLOBAL_METHODS:
        return _global(C, L, o, step, scale, alloc)
    d_int = scanline_dp(C, np.float32(o.occlusion * scale))
    # sub-pixel: the shared parabola through the window costs around the DP disparity
    return subpixel_disparity(C, d_int), wta_sum(C[None], 1.0)[1]


def _refine(dl: np.ndarray, dr: np.ndarray, o: MatchOptions) -> np.ndarray:
    """Left-right check, speckle removal, and with ``fill_holes`` the background fill and 3x3 median."""
    if o.lr_tol > 0:
        dl = lr_check(dl, dr, np.float32(o.lr_tol))
    if o.speckle_size > 0:
        dl = remove_speckles(dl, int(o.speckle_size), 1.0)
    if o.fill_holes:
        dl = median3(fill_background(dl))
    return dl


def match(
    left,
    right,
    max_disp: int | None = None,
    method: str | None = None,
    *,
    options: MatchOptions | None = None,
    return_right: bool = False,
    buffers: dict | None = None,
    **kwargs,
):
    """Disparity of the left image of a rectified pair.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) arrays, uint8 or float
        Rectified pair; a left pixel ``(x, y)`` matches the right pixel ``(x - d, y)``.
    max_disp : int
        Disparities searched: ``0 .. max_disp - 1`` (default 64, or ``options.max_disp``).
    method : {"bm", "dp", "sgm", "bp", "graphcut", "cooperative"}
        Box-window block matching, scanline dynamic programming with occlusion costs,
        semi-global matching (default "sgm", or ``options.method``), coarse-to-fine loopy belief
        propagation, alpha-expansion graph cuts (:mod:`mvrecon.stereo.bp`,
        :mod:`mvrecon.stereo.graphcut`: truncated-linear smoothness, slope ``P1``, truncation ``P2``
        lowered across edges) or cooperative stereo (:mod:`mvrecon.stereo.cooperative`).
    options : MatchOptions, optional
        All options at once; keyword arguments replace its fields.
    **kwargs
        Any field of :class:`MatchOptions`: ``fill_holes``, ``cost`` (one of
        :data:`mvrecon.stereo.cost.COSTS`: ``sad``, ``ssd``, ``bt``, ``census``, ``rank``, ``zncc``,
        ``ad-census``; ``ad`` / ``sd`` are aliases), ``window`` (odd, at most 15), ``aggregation``
        (``box``; ``shiftable``: each pixel takes the best box that contains it; ``guided``: a guided
        filter of the left image averages within regions of similar grey), ``P1`` / ``P2`` (SGM
        penalties, in cost units; P2 drops across intensity edges), ``paths`` (8 or 16),
        ``lr_tol`` (pixels; 0 disables), ``uniqueness`` (reject a pixel whose confidence, see
        :mod:`mvrecon.kernels.wta`, is below ``1 - uniqueness``; 1 disables), ``speckle_size``,
        ``occlusion`` (DP), ``prefilter`` (difference-of-boxes band-pass, cancels brightness
        differences for sad / ssd / bt), ``curvature`` (bm and sgm: reject pixels whose cost curve
        at the minimum, ``c(d - 1) + c(d + 1) - 2 c(d)``, is below this share of a typical
        wrong-match cost; flat minima come from textureless regions), ``iterations`` (bp, graphcut,
        cooperative). ``uniqueness`` and ``curvature`` test winner-take-all costs: the optimisers
        that choose labels themselves (dp and the global ones) skip them.
    return_right : bool
        Also return the right image's disparity.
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
    P. F. Felzenszwalb and D. P. Huttenlocher, "Efficient Belief Propagation for Early Vision", IJCV 70(1), 2006.
    Y. Boykov, O. Veksler and R. Zabih, "Fast Approximate Energy Minimization via Graph Cuts", PAMI 23(11), 2001.
    C. L. Zitnick and T. Kanade, "A Cooperative Algorithm for Stereo Matching and Occlusion Detection",
    PAMI 22(7), 2000.
    A. F. Bobick and S. S. Intille, "Large Occlusion Stereo", IJCV 33(3), 1999.
    R. Zabih and J. Woodfill, "Non-parametric Local Transforms for Computing Visual Correspondence", ECCV 1994.
    """
    o = _options(options, max_disp=max_disp, method=method, **kwargs)
    L, R = _prepare_images(left, right, o)
    _plan_memory(o, *L.shape)
    dl, dr = _optimise(L, R, o, _allocator(buffers))
    dl = _refine(dl, dr, o)
    return (dl, dr) if return_right else dl


class StereoMatcher:
    """A two-view matcher: :func:`match`'s options, and work buffers reused from call to call.

    Like OpenCV's matcher objects: for a sequence of pairs of one size, ``compute`` skips
    allocating the cost volumes and path sums each time. Not for use from several threads at once.
    The options are validated when the matcher is made.

    >>> m = StereoMatcher(64, "sgm", fill_holes=True)   # doctest: +SKIP
    >>> disp = m.compute(left, right)                    # doctest: +SKIP
    """

    def __init__(
        self, max_disp: int | None = None, method: str | None = None, *, options: MatchOptions | None = None, **kw
    ) -> None:
        if "buffers" in kw:
            raise InputError("StereoMatcher keeps its own buffers")
        self.options = _options(options, max_disp=max_disp, method=method, **kw)
        self._buffers: dict = {}

    @property
    def max_disp(self) -> int:
        return self.options.max_disp

    @property
    def method(self) -> str:
        return self.options.method

    def compute(self, left, right):
        """Disparity of ``left`` (see :func:`match`)."""
        return match(left, right, options=self.options, buffers=self._buffers)
