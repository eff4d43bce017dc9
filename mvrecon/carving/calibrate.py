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
   sample's brightness, expressed at mid-grey: see :mod:`mvrecon.carving.photo`), at the voxel
   and at points 0.5 to 8 voxels further in along its outward normal (:data:`CAL_DEPTHS`), with
   the views chosen at the voxel; the sample's value is the least of these. On the object that
   is about its value at the voxel: the consistent spread (noise, shading and resampling at this
   voxel size). On the hull's excess (a third to four fifths of the samples) the object's surface
   lies a few voxels further in, and the least value is found there, so the excess no longer
   inflates the statistics unless it is deeper than the search. The threshold is
   :data:`SPREAD_FACTOR` times the values' 75th percentile (:data:`SPREAD_QUANTILE`; a high
   quantile follows the object's own tail: highlights, coarse texture), and at least three noise
   standard deviations of a footprint mean (``3 sigma / sqrt(n)``, ``n`` the median footprint
   pixel count).

The rule and its constants were chosen on the tuning seeds of :mod:`mvrecon.scenes.family` only
(seeds 0-15; 0-31 since the inward test of :mod:`mvrecon.carving.photo`, 0-47 since its
cross-section footprint. They carry the effects of real captures: glossy highlights, white-balance
jitter, loose boxes, masks with boundary errors). A false carve exposes the voxel behind it, which
then sees the surface in front of it and fails in turn, so object loss rises steeply below a
threshold that differs from seed to seed. For each seed at 96^3, fixed thresholds around the
estimate gave the one at which voxel coloring (space carving) loses 1.5 % of the object; its ratio
to a candidate statistic should be the same on every seed, so that one factor fits them all. The
spread of that log ratio over the seeds was 0.33 (0.30) for the lower quartile of the values at the
voxel alone (the rule before, with factors 3.5 and 4) and 0.16 (0.15) for the 75th percentile of the
least values over 0-4 voxels; the search was then extended to 8 voxels and the factors set by full
runs (docs/carving.md, "The threshold's statistic").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..memory import array_bytes, check_memory
from . import photo
from .photo import facing_views, on_surface_mask, outward_normal, voxel_center, voxel_views

#: Surface voxels sampled for the statistics; fewer with many views, so that samples x depths x
#: views stays within SAMPLE_ENTRIES (4000 samples of 11 depths in 48 views), but at least MIN_SAMPLES.
SAMPLES = 4000
SAMPLE_ENTRIES = 4000 * 11 * 48
MIN_SAMPLES = 500
#: Fewest views a sample needs to count.
CAL_MIN_VIEWS = 4
#: Quantile (%) of the samples' pass thresholds taken as the consistent spread.
SPREAD_QUANTILE = 75.0
#: Threshold = factor x the consistent spread, per method: space carving tests a surface voxel
#: again in every sweep and round, so a per-test false-carve rate that voxel coloring's single
#: test tolerates compounds there and erodes the object. Space carving's 1.9 (2 before) came with
#: the inward test (photo.INWARD_TEST), chosen on the tuning seeds 0-31; its 1.75 with the
#: cross-section footprint (photo.CROSS_SECTION), chosen on the tuning seeds 0-47 (docs/carving.md).
SPREAD_FACTOR = {"voxel-coloring": 1.7, "space-carving": 1.75}
#: Inward offsets (voxel edges) along a sample's normal at which it is tested; its value is the least.
CAL_DEPTHS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
# measure codes as module globals: numba freezes them into the kernels as constants (a dict it cannot read)
_BETWEEN, _STD = photo.MEASURES["between"], photo.MEASURES["std"]


@dataclass
class Calibration:
    """What :func:`calibrate` measured: gains (V, 3), noise sigma, threshold and how many samples.

    ``values`` (n, len(CAL_DEPTHS)): the pass threshold of each sample seen by at least
    :data:`CAL_MIN_VIEWS` views at each inward offset (inf where fewer than two views see that
    point), from which ``spread`` is taken.
    """

    gains: np.ndarray
    noise: float
    threshold: float
    spread: float
    samples: int
    values: np.ndarray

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
def sample_views(occ, cells, lat, va, cos_min, depths, means, counts, var, wts, cross):
    """Footprint statistics of surface voxels ``cells`` (N, 3) in the views that face and see them.

    ``depths`` (S,): offsets (voxel edges) inward along the voxel's outward normal at which the
    footprints are taken, with the views chosen at the voxel itself. Outputs ``means``
    (N, S, V, 3), ``counts``, ``var`` (N, S, V) and ``wts`` (N, V) as
    :func:`~.photo.voxel_views` and :func:`~.photo.facing_views` fill them; views blocked
    by the volume (:func:`_blocked`) get a count of 0. ``cross``: footprints are the voxels'
    cross-sections in their tangent planes (else image squares).
    """
    V = va.P.shape[0]
    dummy = np.zeros((1, 1, 1), np.bool_)
    every = np.ones(V, np.bool_)
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        x, y, z = voxel_center(lat, i, j, k)
        use = np.empty(V, np.bool_)
        nrm = outward_normal(occ, i, j, k)
        facing_views(x, y, z, nrm, va.centers, cos_min, every, use, wts[c])
        for t in range(V):
            if use[t] and _blocked(occ, lat, x, y, z, va.centers[t, 0], va.centers[t, 1], va.centers[t, 2]):
                use[t] = False
        fp = nrm if cross else (0.0, 0.0, 0.0)
        for s in range(depths.shape[0]):
            o = depths[s] * lat.size
            xs, ys, zs = x - o * nrm[0], y - o * nrm[1], z - o * nrm[2]
            voxel_views(xs, ys, zs, 0.5 * lat.size, fp, va, dummy, False, use, means[c, s], counts[c, s], var[c, s])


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

    ``means`` (N, V, 3), ``counts``, ``var``, ``wts`` (N, V), as :func:`sample_views` gives them
    (one row per sample and depth).
    """
    out = np.full(means.shape[0], np.nan)
    _pass_thresholds(
        np.ascontiguousarray(means, np.float64),
        np.ascontiguousarray(counts, np.float64),
        np.ascontiguousarray(var, np.float64),
        np.ascontiguousarray(wts, np.float64),
        photo.measure_code(measure),
        float(agree),
        out,
    )
    return out


@njit(cache=True, parallel=True)
def _pass_thresholds(means, counts, var, wts, code, agree, out):
    """Kernel of :func:`pass_thresholds`; ``code`` as :data:`~.photo.MEASURES`, rows with < 2 views left as they are."""
    N = means.shape[0]
    for n in prange(N):
        idx = np.nonzero(counts[n] > 0)[0]
        k = idx.size
        if k < 2:
            continue
        m = means[n][idx]
        c = counts[n][idx]
        w = wts[n][idx]
        if code == _BETWEEN:
            mu = np.zeros(3)
            for i in range(k):
                mu += m[i]
            mu /= k
            out[n] = np.sqrt(((m - mu) ** 2).sum() / (3 * k))
        elif code == _STD:
            mu = np.zeros(3)
            for i in range(k):
                mu += c[i] * m[i]
            mu /= c.sum()
            acc = 0.0
            for i in range(k):
                acc += c[i] * (var[n, idx[i]] + ((m[i] - mu) ** 2).sum() / 3)
            out[n] = np.sqrt(acc / c.sum())
        else:
            ref = np.empty(3)
            for ch in range(3):
                ref[ch] = photo.weighted_median(m[:, ch].copy(), w)
            d = np.empty(k)
            for i in range(k):
                d[i] = max(abs(m[i, 0] - ref[0]), abs(m[i, 1] - ref[1]), abs(m[i, 2] - ref[2]))
            o = np.argsort(d)
            cum = np.cumsum(w[o])
            # smallest d with the agreeing weight reaching `agree` and at least two views agreeing
            first = max(np.searchsorted(cum, agree * w.sum() - 1e-12), 1)
            out[n] = d[o[first]]


@njit(cache=True, parallel=True)
def _shade_scales(means, counts, shade):
    """:func:`~.photo.shade_scale` of each row of ``means`` (N, V, 3), ``counts`` (N, V)."""
    out = np.empty(means.shape[0])
    for n in prange(means.shape[0]):
        out[n] = photo.shade_scale(means[n], counts[n], shade)
    return out


def calibrate(
    ds,
    grid,
    va,
    lat,
    measure: str,
    agree: float,
    factor: float,
    *,
    max_angle: float = photo.MAX_ANGLE,
    seed: int = 0,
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
    depths = np.asarray(CAL_DEPTHS, np.float64)
    S, V = len(depths), va.P.shape[0]
    cells = np.ascontiguousarray(np.argwhere(on_surface_mask(grid.occupancy)), np.int64)  # argwhere: F order
    rng = np.random.default_rng(seed)
    n_max = min(SAMPLES, max(MIN_SAMPLES, SAMPLE_ENTRIES // (S * V)))
    if len(cells) > n_max:
        cells = cells[np.sort(rng.choice(len(cells), n_max, replace=False))]
    N = len(cells)
    # the footprint statistics and the per-depth copies made from them below
    check_memory(
        2 * array_bytes((N, S, V, 5), np.float64), f"calibration statistics of {N} samples x {S} depths x {V} views"
    )
    means, counts = np.zeros((N, S, V, 3)), np.zeros((N, S, V))
    var, wts = np.zeros((N, S, V)), np.ones((N, V))
    cos_min = float(np.cos(np.radians(max_angle)))
    # the footprints the methods test (photo.CROSS_SECTION)
    sample_views(grid.occupancy, cells, lat, va, cos_min, depths, means, counts, var, wts, bool(photo.CROSS_SECTION))
    seen = counts[:, 0] > 0
    # one gain per view and colour channel: white balance differs between views as exposure does
    gains = np.stack([estimate_gains(means[:, 0, :, c], seen) for c in range(3)], axis=1)
    means /= gains[None, None, :, :]
    var /= (gains**2).mean(axis=1)[None, None, :]
    ok = seen.sum(axis=1) >= CAL_MIN_VIEWS
    m_ok, c_ok = means[ok].reshape(-1, V, 3), counts[ok].reshape(-1, V)
    w_ok = np.repeat(wts[ok], S, axis=0)
    need = pass_thresholds(m_ok, c_ok, var[ok].reshape(-1, V), w_ok, measure, agree)
    if photo.SHADE_OFFSET >= 0:  # in units of the kernels' brightness-scaled threshold
        need = need / _shade_scales(m_ok, c_ok, photo.SHADE_OFFSET)
    # a sample's value is its least over the depths: on the hull's excess, where the object lies a
    # few voxels further in, that is the object's spread rather than the excess's
    values = np.where(np.isfinite(need), need, np.inf).reshape(-1, S)
    need = values.min(axis=1)
    need = need[np.isfinite(need)]
    counts = counts[:, 0]
    noise = estimate_noise([v.image for v in ds.views], [v.mask if v.mask_reliable else None for v in ds.views])
    if len(need) < 20:
        return Calibration(gains, noise, float("nan"), float("nan"), int(len(need)), values)
    spread = float(np.percentile(need, SPREAD_QUANTILE))
    npx = float(np.median(counts[ok][counts[ok] > 0])) if (counts[ok] > 0).any() else 1.0
    thr = max(factor * spread, 3.0 * noise / np.sqrt(max(npx, 1.0)))
    return Calibration(gains, noise, float(thr), spread, int(len(need)), values)
