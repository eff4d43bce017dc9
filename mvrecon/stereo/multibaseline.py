"""Multiple-baseline stereo (Okutomi & Kanade 1993): summed costs in inverse depth, every cost.

For rectified views equally spaced along a baseline, the disparity of a point in
view ``j`` relative to the reference is ``d * b_j``, with ``b_j`` the baseline in
steps (negative before the reference) and ``d`` the disparity per step, which is
proportional to inverse depth. Summing the windowed SSD of all views as a function
of ``d`` (the SSSD) removes the ambiguity of any single baseline: repeated texture
that matches at a wrong disparity for one baseline does not for the others, while
the true minimum is shared. Short baselines keep the search unambiguous, long ones
make it precise, so the search runs at sub-pixel steps (a quarter pixel per step or
finer by default) with a parabola through the SSSD minimum.

The kernels are the sweep family's (:mod:`mvrecon.kernels`): views warped by horizontal
shifts, the per-view window costs (``census`` by default; ``ad-census``, ``zncc``, ``sad`` and
``ssd``, Okutomi & Kanade's SSSD), the occlusion-robust best-k combination (Kang, Szeliski & Chai
2001: a view in which the point is hidden has a high cost and drops out), and the
winner-take-all + parabola + confidence. ``ad-census`` (Mei et al. 2011) combines the best-k
means of the census and the SAD sweeps as ``rho(census, 30) + rho(ad, 10)``, ``rho(c, l) = 1 -
exp(-c / l)`` (Hamming bits and grey levels): the robust function applies to window means here,
not to single pixels as in the two-view volume.

The post-processing is the two-view matcher's (:mod:`mvrecon.stereo.refine`): the uniqueness test
on the confidence, speckle removal (regions whose neighbours differ by at most one hypothesis step),
and with ``fill_holes`` the background-favouring fill and the 3x3 median.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError
from ..kernels.arrays import read_only
from ..kernels.checks import check_odd_window, check_positive_int, check_range, option
from ..kernels.costs import INVALID, accepted_names, canonical_cost, cost_params, reference_census
from ..kernels.sweep import SweepInputs, sweep_volume
from ..kernels.wta import winners
from ..memory import array_bytes, check_memory
from .refine import fill_background, median3, remove_speckles

__all__ = ["BASELINE_COSTS", "COSTS", "MultiBaselineOptions", "multi_baseline", "shift_homographies"]

#: multi-baseline costs (canonical names)
BASELINE_COSTS = ("census", "ad-census", "zncc", "sad", "ssd")
#: every name ``cost=`` accepts: the canonical ones and the aliases ``ad`` / ``sd``
COSTS = accepted_names(BASELINE_COSTS)


@dataclass(kw_only=True)
class MultiBaselineOptions:
    """Options of :func:`multi_baseline`, validated on creation (``metadata``: help text and choices)."""

    max_disp: float = option(16.0, "largest disparity per ONE baseline step (pixels)")
    min_disp: float = option(0.0, "smallest disparity per baseline step (pixels)")
    step: float = option(0.25, "disparity sampling per baseline step, in (0, 1] pixels")
    window: int = option(9, "cost window side, odd pixels")
    cost: str = option("census", "matching cost (ssd: Okutomi and Kanade's SSSD); ad/sd are aliases", choices=COSTS)
    k_best: int | None = option(None, "mean of the best k views per pixel (default 3/4 of the others)")
    positions: tuple[float, ...] | None = option(None, "baseline position of each view in steps (default 0, 1, 2, ...)")
    # 0.9 chosen on the 2001 sawtooth sequence (barn1 and bull held out): the two-view 0.97 keeps
    # more of the ambiguous pixels, the fill then does better from their neighbours
    uniqueness: float = option(0.9, "reject pixels whose best cost exceeds this share of the runner-up (1 disables)")
    speckle_size: int = option(100, "remove disparity regions smaller than this many pixels (0 disables)")
    fill_holes: bool = option(False, "return a dense map: background-favouring fill and a 3x3 median")

    def __post_init__(self) -> None:
        check_range("max_disp", self.max_disp)
        check_range("min_disp", self.min_disp)
        if not self.max_disp > self.min_disp:
            raise InputError(f"max_disp must be larger than min_disp (got {self.max_disp})")
        if not 0 < self.step <= 1:
            raise InputError(f"step must be in (0, 1] pixels (got {self.step})")
        check_odd_window("window", self.window)
        self.cost = canonical_cost(self.cost, BASELINE_COSTS, "multi-baseline stereo")
        if self.k_best is not None:
            check_positive_int("k_best", self.k_best)
        if self.positions is not None:
            self.positions = tuple(float(p) for p in self.positions)
        check_range("uniqueness", self.uniqueness, 0, open_lo=True)
        check_positive_int("speckle_size", self.speckle_size, 0)


def shift_homographies(disps: np.ndarray, baselines: np.ndarray) -> np.ndarray:
    """Homographies (D, N, 3, 3) of the shifts ``x' = x - d b``: disparity ``d`` per step, baseline ``b`` in steps."""
    H = np.zeros((len(disps), len(baselines), 3, 3))
    H[:, :, 0, 0] = H[:, :, 1, 1] = H[:, :, 2, 2] = 1.0
    H[:, :, 0, 2] = -(disps[:, None] * baselines[None, :])
    return H


def _stack(images) -> np.ndarray:
    """The views as one (V, H, W, C) float32 stack in [0, 1] (8-bit ranges rescaled)."""
    imgs = [np.asarray(a, np.float32) for a in images]
    if len(imgs) < 2:
        raise InputError("multi_baseline needs at least two images")
    shapes = {a.shape for a in imgs}
    if len(shapes) != 1:
        raise InputError(f"multi_baseline: images differ in size ({sorted(shapes)})")
    stack = np.stack([a if a.ndim == 3 else a[..., None] for a in imgs])
    if stack.dtype != np.float32 or stack.max() > 1.5:
        stack = stack / 255.0
    return np.ascontiguousarray(stack, np.float32)


def multi_baseline(
    images,
    ref: int = 0,
    max_disp: float | None = None,
    *,
    options: MultiBaselineOptions | None = None,
    return_confidence: bool = False,
    **kwargs,
):
    """Disparity per baseline step of ``images[ref]`` by SSSD over all views.

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) arrays
        Rectified views along the baseline, in order, camera moving right.
    ref : int
        Reference view.
    max_disp : float
        Largest disparity per ONE baseline step (pixels; default 16).
    options : MultiBaselineOptions, optional
        All options at once; ``max_disp`` and keyword arguments replace its fields.
    **kwargs
        Any field of :class:`MultiBaselineOptions`: ``positions`` (baseline position of each view
        in steps, default ``0, 1, 2, ...``), ``step`` (disparity sampling per baseline step, default
        a quarter pixel), ``window`` (odd, pixels, default 9), ``min_disp``, ``cost`` (:data:`COSTS`,
        default ``census``), ``k_best`` (average only the ``k_best`` smallest per-view costs at each pixel,
        occlusion-robust, Kang, Szeliski & Chai 2001: default three quarters of the other views;
        ``len(images) - 1`` gives Okutomi & Kanade's plain SSSD), ``uniqueness`` (reject a pixel
        whose confidence is below ``1 - uniqueness``), ``speckle_size``, ``fill_holes`` (as
        :func:`mvrecon.stereo.match`).
    return_confidence : bool
        Also return the confidence (:mod:`mvrecon.kernels.wta`).

    Returns
    -------
    disp : (H, W) float32
        Disparity per baseline step (``inf`` where no view overlaps or a check rejects it; none
        with ``fill_holes``); multiply by ``b`` for the disparity between views ``b`` steps apart.
    conf : (H, W) float32 in [0, 1], with ``return_confidence``

    References
    ----------
    M. Okutomi and T. Kanade, "A Multiple-Baseline Stereo", PAMI 15(4), 1993.
    S. B. Kang, R. Szeliski and J. Chai, "Handling Occlusions in Dense Multi-view Stereo", CVPR 2001.
    """
    given = {"max_disp": max_disp} if max_disp is not None else {}
    o = replace(options, **given, **kwargs) if options is not None else MultiBaselineOptions(**given, **kwargs)
    stack = _stack(images)
    V, H, W, C = stack.shape
    if not 0 <= ref < V:
        raise InputError(f"ref must index the images (0..{V - 1}), got {ref}")
    pos = np.arange(V, dtype=np.float64) if o.positions is None else np.asarray(o.positions, np.float64)
    if len(pos) != V:
        raise InputError("positions must give one baseline position per image")
    disps = np.arange(o.min_disp, o.max_disp + 1e-9, o.step)
    n_vol = 2 if o.cost == "ad-census" else 1
    check_memory(
        n_vol * array_bytes((len(disps), H, W), np.float32),
        f"multi-baseline cost volume {len(disps)}x{W}x{H}",
        "use a coarser step or a smaller max_disp",
    )
    b = pos - pos[ref]
    k = max(1, int(np.ceil(0.75 * (V - 1)))) if o.k_best is None else int(o.k_best)
    vol = _volume(stack, ref, b, disps, o, k)
    best, off, conf = winners(vol)
    step = disps[1] - disps[0] if len(disps) > 1 else 1.0
    disp = np.where(best >= 0, disps[np.maximum(best, 0)] + off * step, np.inf).astype(np.float32)
    disp = _refine(disp, conf, o, float(step))
    return (disp, conf) if return_confidence else disp


def _sweep(stack: np.ndarray, ref: int, b: np.ndarray, disps: np.ndarray, cost: str, window: int, k: int):
    """Best-k mean cost volume (D, H, W) float32 of one sweep-family cost over the shifts ``disps * b``."""
    V, H, W, _ = stack.shape
    others = np.flatnonzero(b != 0).astype(np.int64)
    # sad / ssd untruncated; a window counts where one of its pixels overlaps
    p = cost_params(cost, window, np.inf, 0.5)
    vol = np.empty((len(disps), H, W), np.float32)
    wh = np.tile(np.array([W, H], np.int64), (len(others), 1))
    # samples only between the outer pixel centres (margin 0): the SSSD of Okutomi & Kanade
    ref_img = read_only(stack[ref])
    inp = SweepInputs(
        ref_img, reference_census(ref_img, cost), stack[others], wh, shift_homographies(disps, b[others]), 0.0
    )
    sweep_volume(inp, p, k, vol)
    return vol


def _volume(stack: np.ndarray, ref: int, b: np.ndarray, disps: np.ndarray, o: MultiBaselineOptions, k: int):
    """The combined cost volume (D, H, W) float32 of ``o.cost``; ``ad-census`` from two sweeps."""
    if o.cost != "ad-census":
        return _sweep(stack, ref, b, disps, o.cost, o.window, k)
    census = _sweep(stack, ref, b, disps, "census", o.window, k)
    ad = _sweep(stack, ref, b, disps, "sad", o.window, k)
    bad = (census >= INVALID) | (ad >= INVALID)
    # census: mean Hamming distance / 48 (7x7 bits); sad: mean grey difference in [0, 1]
    vol = (1 - np.exp(-census * (48 / 30.0))) + (1 - np.exp(-ad * (255 / 10.0)))
    vol[bad] = INVALID
    return vol.astype(np.float32)


def _refine(disp: np.ndarray, conf: np.ndarray, o: MultiBaselineOptions, step: float) -> np.ndarray:
    """The two-view post-processing: uniqueness on the confidence, speckles, optional fill + median."""
    if o.uniqueness < 1:
        disp = np.where(conf >= 1 - o.uniqueness, disp, np.inf).astype(np.float32)
    if o.speckle_size > 0:
        # neighbours within one hypothesis step belong to one region (two-view: one pixel)
        disp = remove_speckles(disp, int(o.speckle_size), step)
    if o.fill_holes:
        disp = median3(fill_background(disp))
    return disp
