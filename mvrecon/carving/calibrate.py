"""Photo-consistency parameters from the data: per-view exposure gains, image noise and the threshold.

Kutulakos & Seitz (2000, sec. 5) and Seitz & Dyer (1997, sec. 3) tie the consistency
threshold to the noise of the images: a surface point is consistent when its views
agree up to what noise (and, on real data, shading and resampling) makes them differ.
Those effects depend on the camera, the texture, the lighting and the voxel size, so a
constant threshold fits only the scenes it was chosen on. Here they are measured on the
voxels of the starting volume (the visual hull) that many views see:

1. **Samples.** Up to :data:`SAMPLES` surface voxels of the hull (seeded choice). For each,
   the views facing it within the method's largest view angle whose ray to the camera leaves the
   hull without crossing it (the hull contains the object, so such a view sees the point
   unless the hull is wrong there), and their mean footprint colours.
2. **Exposure gains.** Views of one surface point differ by the views' exposure and white
   balance; the gain of view ``k`` in a colour channel is the median, over the samples it
   sees, of its value over the sample's median value (in logs, three rounds, geometric
   mean 1). Images are divided by their gains before any test (:func:`estimate_gains`).
3. **Image noise** ``sigma``: Immerkaer's Laplacian-difference operator, with a median in
   place of his mean so that texture edges do not count (:func:`estimate_noise`).
4. **Threshold.** For each sample, the smallest threshold at which it passes the chosen
   measure (with gains applied), in the kernels' brightness-scaled units (a share of the
   sample's brightness, expressed at mid-grey: see :mod:`mvrecon.carving.photo`). On the
   object this value is the consistent spread (noise, shading and resampling at this voxel
   size); on the hull's excess (a third to two thirds of the samples on concave objects)
   it is larger. The lower quartile of the samples' values (:data:`SPREAD_QUANTILE`) comes
   from the object's part while the excess is under three quarters of the samples; seen from
   one low ring it can be four fifths, and the quartile then lies among the object's larger
   values (the threshold is conservative there: docs/carving.md). The threshold is
   :data:`SPREAD_FACTOR` times it, and at least three noise standard deviations of a footprint mean
   (``3 sigma / sqrt(n)``, ``n`` the median footprint pixel count).

The constants were chosen on the tuning seeds of :mod:`mvrecon.scenes.family` only (seeds
0-15, which carry the effects of real captures: glossy highlights, white-balance jitter,
loose boxes, masks with boundary errors). A false carve exposes the voxel behind it, which
then sees the surface in front of it and fails in turn, so object loss rises steeply
below a factor. At 96^3 on seeds 0-15, voxel coloring with factor 3.5 removed a median 60 %
of the hull's excess and lost a median 0.30 % of the object (worst seed 16 %); with the
threshold's brightness offset at 0.5 instead of 0.3, 25 % on that seed, and with a constant
threshold (no brightness scaling) 79 %; factor 2.5 (offset 0.1) lost up to 58 %.
Space carving on seeds 0-7 with factor 4: median 54 % removed, at most 2.2 % lost (factor 5:
43 %, 1.4 %). (These figures predate the highlight rule and the 1.5-voxel outward re-test of
:mod:`mvrecon.carving.photo`, with which the worst losses on seeds 0-15 are 1.3 % and 3.0 %.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from . import photo
from .photo import facing_views, on_surface_mask, outward_normal, voxel_center, voxel_views

#: Surface voxels sampled for the statistics.
SAMPLES = 4000
#: Fewest views a sample needs to count.
CAL_MIN_VIEWS = 4
#: Quantile (%) of the samples' pass thresholds taken as the consistent spread.
SPREAD_QUANTILE = 25.0
#: Threshold = factor x the consistent spread, per method: space carving tests a surface voxel
#: again in every sweep and round, so a per-test false-carve rate that voxel coloring's single
#: test tolerates compounds there and erodes the object.
SPREAD_FACTOR = {"voxel-coloring": 3.5, "space-carving": 4.0}


@dataclass
class Calibration:
    """What :func:`calibrate` measured: gains (V, 3), noise sigma, threshold and how many samples."""

    gains: np.ndarray
    noise: float
    threshold: float
    spread: float
    samples: int

    def info(self) -> dict:
        """Summary for ``VoxelGrid.info``."""
        g = self.gains
        return dict(
            threshold_source="estimated from the data",
            noise_sigma=self.noise,
            consistent_spread=self.spread,
            calibration_samples=self.samples,
            gain_range=[float(g.min()), float(g.max())] if len(g) else [1.0, 1.0],
        )


@njit(cache=True)
def _blocked(occ, lat, x, y, z, cx, cy, cz):
    """Whether the segment from a surface voxel centre towards a camera centre crosses an occupied voxel.

    Marching starts two voxels out (the voxel's own neighbours along a slanted ray belong to
    the same surface) and stops where the segment leaves the grid.
    """
    nx, ny, nz = occ.shape
    dx, dy, dz = cx - x, cy - y, cz - z
    L = np.sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx / L, dy / L, dz / L
    t = 2.0 * lat.size
    while t < L:
        i = int(np.floor((x + t * dx - lat.origin[0]) / lat.size))
        j = int(np.floor((y + t * dy - lat.origin[1]) / lat.size))
        k = int(np.floor((z + t * dz - lat.origin[2]) / lat.size))
        if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
            return False
        if occ[i, j, k]:
            return True
        t += 0.5 * lat.size
    return False


@njit(cache=True, parallel=True)
def sample_views(occ, cells, lat, va, cos_min, means, counts, var, wts):
    """Footprint statistics of surface voxels ``cells`` (N, 3) in the views that face and see them.

    Outputs ``means`` (N, V, 3), ``counts``, ``var``, ``wts`` (N, V) as
    :func:`~.photo.voxel_views` and :func:`~.photo.facing_views` fill them; views blocked
    by the volume (:func:`_blocked`) get a count of 0.
    """
    V = va.P.shape[0]
    dummy = np.zeros((1, 1, 1), np.bool_)
    every = np.ones(V, np.bool_)
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        x, y, z = voxel_center(lat, i, j, k)
        use = np.empty(V, np.bool_)
        facing_views(x, y, z, outward_normal(occ, i, j, k), va.centers, cos_min, every, use, wts[c])
        for t in range(V):
            if use[t] and _blocked(occ, lat, x, y, z, va.centers[t, 0], va.centers[t, 1], va.centers[t, 2]):
                use[t] = False
        voxel_views(x, y, z, 0.5 * lat.size, va, dummy, False, use, means[c], counts[c], var[c])


def estimate_noise(images, masks=None) -> float:
    """Standard deviation of additive image noise (colour values), averaged over the channels.

    Immerkaer's operator ``N = [[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` cancels smooth image
    content; on Gaussian noise of deviation sigma its response has deviation ``6 sigma``.
    The median absolute response over the pixels inside the (eroded) masks, divided by
    ``0.6745 * 6``, estimates sigma without the texture edges and silhouettes.

    Parameters
    ----------
    images : sequence of (H, W, 3) or (H, W) float arrays in [0, 1]
    masks : sequence of (H, W) bool, optional
        Where to measure (default everywhere).

    References
    ----------
    J. Immerkaer, "Fast noise variance estimation", CVIU 64(2), 1996.
    """
    from scipy.ndimage import binary_erosion, convolve

    kern = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)
    vals = []
    for n, img in enumerate(images):
        a = np.asarray(img, np.float64)
        a = a[..., None] if a.ndim == 2 else a
        sel = np.ones(a.shape[:2], bool)
        if masks is not None and masks[n] is not None:
            sel = binary_erosion(masks[n], iterations=2)
        sel[0, :] = sel[-1, :] = sel[:, 0] = sel[:, -1] = False
        if sel.sum() < 50:
            continue
        for c in range(a.shape[2]):
            vals.append(np.abs(convolve(a[..., c], kern, mode="nearest")[sel]))
    if not vals:
        return 0.0
    return float(np.median(np.concatenate(vals)) / (0.6745 * 6.0))


def estimate_gains(lum: np.ndarray, seen: np.ndarray, rounds: int = 3) -> np.ndarray:
    """Per-view exposure gains (V,) from sample luminances ``lum`` (N, V) where ``seen`` (N, V).

    Gain of view k = median over its samples of ``lum / median(lum of the sample's views)``,
    in logs, iterated ``rounds`` times on the corrected values; geometric mean 1; views with
    fewer than 20 samples keep gain 1.
    """
    N, V = lum.shape
    logl = np.where(seen, np.log(np.maximum(lum, 1e-3)), np.nan)
    g = np.zeros(V)
    for _ in range(rounds):
        cor = logl - g[None, :]
        ok = seen.sum(axis=1) >= CAL_MIN_VIEWS
        if ok.sum() < 20:
            break
        med = np.nanmedian(cor[ok], axis=1)
        r = cor[ok] - med[:, None]
        enough = np.sum(~np.isnan(r), axis=0) >= 20
        step = np.zeros(V)
        step[enough] = np.nanmedian(r[:, enough], axis=0)
        g += step
        g -= g[enough].mean() if enough.any() else 0.0
    return np.exp(g)


def pass_thresholds(means, counts, var, wts, measure: str, agree: float) -> np.ndarray:
    """Per sample, the smallest threshold at which it passes ``measure`` (NaN with fewer than 2 views).

    ``means`` (N, V, 3), ``counts``, ``var``, ``wts`` (N, V), as :func:`sample_views` gives them.
    """
    N = means.shape[0]
    out = np.full(N, np.nan)
    for n in range(N):
        seen = counts[n] > 0
        if seen.sum() < 2:
            continue
        m, c, w = means[n, seen], counts[n, seen], wts[n, seen]
        if measure == "between":
            out[n] = np.sqrt(((m - m.mean(0)) ** 2).mean())
        elif measure == "std":
            mu = (m * c[:, None]).sum(0) / c.sum()
            out[n] = np.sqrt((c * (var[n, seen] + ((m - mu) ** 2).sum(1) / 3)).sum() / c.sum())
        else:
            ref = np.array([_wmedian(m[:, ch], w) for ch in range(3)])
            d = np.abs(m - ref).max(axis=1)
            o = np.argsort(d)
            cum = np.cumsum(w[o])
            # smallest d with the agreeing weight reaching `agree` and at least two views agreeing
            first = max(int(np.searchsorted(cum, agree * w.sum() - 1e-12)), 1)
            out[n] = d[o][first]
    return out


def _wmedian(v, w):
    o = np.argsort(v)
    cum = np.cumsum(w[o])
    return v[o][int(np.searchsorted(cum, 0.5 * cum[-1] - 1e-12))]


def calibrate(
    ds, grid, va, lat, measure: str, agree: float, factor: float, *, max_angle: float = photo.MAX_ANGLE, seed: int = 0
) -> Calibration:
    """Gains, noise and threshold of a dataset from the starting volume ``grid`` (see the module docstring).

    Parameters
    ----------
    ds : Dataset
    grid : VoxelGrid
        The starting volume (the visual hull).
    va, lat : ViewArrays, Lattice
        The packed views (images not yet divided by the gains) and the grid geometry.
    measure : {"robust", "between", "std"}
    agree : float
        Share of agreeing views for the robust measure.
    factor : float
        Threshold over the consistent spread (:data:`SPREAD_FACTOR`).
    max_angle : float
        Largest angle (degrees) between a sample's normal and a view used: the method's own
        (a test that uses grazing views must be calibrated on them).
    seed : int
        Seed of the sample choice.
    """
    cells = np.ascontiguousarray(np.argwhere(on_surface_mask(grid.occupancy)), np.int64)  # argwhere: F order
    rng = np.random.default_rng(seed)
    if len(cells) > SAMPLES:
        cells = cells[np.sort(rng.choice(len(cells), SAMPLES, replace=False))]
    N, V = len(cells), va.P.shape[0]
    means, counts = np.zeros((N, V, 3)), np.zeros((N, V))
    var, wts = np.zeros((N, V)), np.ones((N, V))
    sample_views(grid.occupancy, cells, lat, va, float(np.cos(np.radians(max_angle))), means, counts, var, wts)
    seen = counts > 0
    # one gain per view and colour channel: white balance differs between views as exposure does
    gains = np.stack([estimate_gains(means[..., c], seen) for c in range(3)], axis=1)
    means = means / gains[None, :, :]
    var = var / (gains**2).mean(axis=1)[None, :]
    ok = seen.sum(axis=1) >= CAL_MIN_VIEWS
    need = pass_thresholds(means[ok], counts[ok], var[ok], wts[ok], measure, agree)
    if photo.SHADE_OFFSET >= 0:  # in units of the kernels' brightness-scaled threshold
        scale = [photo.shade_scale(m, n, photo.SHADE_OFFSET) for m, n in zip(means[ok], counts[ok], strict=True)]
        need = need / np.asarray(scale)
    need = need[np.isfinite(need)]
    noise = estimate_noise([v.image for v in ds.views], [v.mask if v.mask_reliable else None for v in ds.views])
    if len(need) < 20:
        return Calibration(gains, noise, float("nan"), float("nan"), int(len(need)))
    spread = float(np.percentile(need, SPREAD_QUANTILE))
    npx = float(np.median(counts[ok][counts[ok] > 0])) if (counts[ok] > 0).any() else 1.0
    thr = max(factor * spread, 3.0 * noise / np.sqrt(max(npx, 1.0)))
    return Calibration(gains, noise, float(thr), spread, int(len(need)))
