"""Photo-consistency of a voxel: footprint sampling and the consistency measures.

A voxel's footprint in a view is its square cross-section in the plane normal to its outward
normal, projected (:func:`tangent_footprint`; widened to a pixel where it is thinner): every view
then averages the same patch of a surface lying in that plane, where an image-space square
covers, in a view that sees the surface at 15 degrees, a strip some four voxels long along that
view's own direction. A voxel without a normal takes the square of pixels whose centres fall
within its projected half-width (at least the nearest pixel). Only pixels not yet
explained by a nearer voxel (the occlusion bitmap) and, when masks exist, inside
the silhouette are used. :func:`voxel_views` returns per view the mean colour of
those pixels, their count and their colour variance; the measures compare them:

``"std"`` (Seitz & Dyer 1997)
    Standard deviation of all footprint pixels pooled over the views (averaged
    over the colour channels) at most ``threshold``.
``"between"``
    Standard deviation of the views' mean footprint colours at most ``threshold``:
    texture inside one footprint does not count against the voxel.
``"robust"`` (default)
    At least ``agree`` (60 %) of the views have a mean colour within ``threshold``
    (max over channels) of the views' median colour. A voxel on a sharp edge is
    seen as one face by some views and as the other face by the rest; the pooled
    measures call it inconsistent, carving erodes the edge, and every carved edge
    voxel exposes another. The robust measure keeps such voxels while voxels in
    free space, whose views see unrelated surface points, still disagree. Optionally, views
    that see a highlight (brighter than the median by a common, white amount) leave the vote
    (:func:`inconsistent` with ``highlights >= 0``, :data:`HIGHLIGHT_MARGIN`; off by default).

Every measure scales its threshold with the voxel's brightness: ``threshold * (b + c) /
(0.5 + c)``, with ``b`` the views' mean footprint colour and ``c`` :data:`SHADE_OFFSET`
(``threshold`` itself holds at mid-grey). What makes the views of one surface point
differ -- exposure and white balance left after the gains, shading, the texture's
resampling at different angles -- is a share of the colour, not a fixed amount, while
the offset keeps the test from demanding a fraction of the noise on dark surfaces. A
constant threshold is too strict on bright surfaces (which then erode, each carved voxel
exposing the next) or too lax on dark ones.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ..errors import InputError

MEASURES = {"std": 0, "between": 1, "robust": 2}

#: Default thresholds (colour values in [0, 1]) per measure.
DEFAULT_THRESHOLD = {"std": 0.12, "between": 0.08, "robust": 0.1}
#: Share of views that must agree for the robust measure.
AGREE = 0.6
#: Views seeing a voxel more than this far from its outward normal (degrees) are not used:
#: at grazing angles a voxel whose centre lies a fraction of a voxel below the surface
#: samples surface points far away from it. The same for both carvers: on the family's tune
#: seeds 0-15 at 96^3, space carving with 70 (the first default, never tuned) lost up to 10.8 %
#: of the object (seed 15) at a median 52.0 % of the excess removed; with 80, 3.3 % at 55.9 %
#: (75: 2.9 % at 55.1 %; 85: 3.3 % at 56.6 %). Grazing views are those in which the shallow
#: hull excess over a face lands farthest from where the face itself is seen.
MAX_ANGLE = 80.0
#: A cross-section seen more nearly edge-on than this (the sine of the angle, 3 degrees) is
#: sampled as the image square: its image has hardly any area.
EDGE_ON = 0.05
#: Radius of the image-square footprint of a voxel without a normal, in projected half voxel edges
#: (1 = inscribed square, sqrt(3) = circumscribed).
FOOTPRINT = 1.0
#: Offset of the brightness scaling of the threshold (colour values; see the module docstring).
SHADE_OFFSET = 0.3
#: Points tested outwards from an inconsistent voxel's centre, :data:`DEPTH_STEP` apart (0: the centre only).
#: On the family's tuning seeds 0-15 at 96^3, reaching 1.5 voxels (3) instead of 0.5 (1) took the
#: worst object loss from 3.4 % to 1.3 % (voxel coloring) and from 4.9 % to 3.0 % (space carving) at
#: about one point less of the hull's excess removed (medians 58.9 and 52.0 %), and made both more
#: accurate (median 0.0166 against 0.0192, 0.0196 against 0.0212); reaching 2.5 voxels (5), space
#: carving lost 8.9 and 10.6 % of seeds 11 and 15. Since the cross-section footprint the same reach
#: is tested in 6 quarter-voxel steps (tuning seeds 0-47).
DEPTH_SEARCH = 6
#: Spacing of those points in voxel edges (a quarter: docs/carving.md, "The cross-section footprint").
DEPTH_STEP = 0.25
#: Whether a voxel's footprint is its cross-section in its tangent plane (True) or the image square
#: of its projected half-width (:func:`voxel_views`; docs/carving.md, "The cross-section footprint").
CROSS_SECTION = True
#: How far inwards (in voxel edges, along the normal) a voxel inconsistent at its centre is tested
#: first, before the outward points (0: not at all). A quarter edge stays inside the voxel, which is
#: consistent when the surface crosses it anywhere, not only through its centre: seen at grazing
#: angles, a surface voxel whose centre lies a quarter edge above the surface samples surface points
#: about one edge apart from view to view (cot 15° / 4), and carving it exposes the next one (a ring
#: 15° above a box carved its top face in). Chosen on the family's tuning seeds 0-31 at 96^3
#: (docs/carving.md, "The inward test").
INWARD_TEST = 0.25
#: Per method, the robust measure sets aside views that exceed the median by more than this many
#: thresholds in every channel, by a white excess (a highlight; see :func:`inconsistent`); negative:
#: it does not. Chosen on the family's tuning seeds 0-15 at 96^3. With the threshold's earlier
#: statistic (docs/carving.md) it cut voxel coloring's worst object loss from 16.1 % to 3.4 % (seed 11,
#: glossy) and space carving lost more with it on that seed (6.6 % against 4.9 %). With the
#: depth-searched statistic, whose 75th percentile takes in the highlights' spread, voxel coloring
#: without it removed a median 63.0 % (worst seed 17.0 %) against 60.9 % (8.8 %), at the same worst
#: loss (1.06 against 1.04 %; seed 11: 0.4 %): off for both methods, the rule kept for glossier data.
HIGHLIGHT_MARGIN = {"voxel-coloring": -1.0, "space-carving": -1.0}


class ViewArrays(NamedTuple):
    """A dataset's views as plain arrays, one argument for the numba kernels (numba takes NamedTuples).

    Attributes
    ----------
    P : (V, 3, 4) float64 projection matrices
    f : (V,) float64 focal lengths (pixels, geometric mean of fx and fy)
    wh : (V, 2) int64 image sizes (W, H)
    centers : (V, 3) float64 camera centres
    images : (V, Hmax, Wmax, 3) float32 colours in [0, 1], zero-padded
    valid : (V, Hmax, Wmax) bool pixels that may be used (the silhouette, or everything)
    """

    P: np.ndarray
    f: np.ndarray
    wh: np.ndarray
    centers: np.ndarray
    images: np.ndarray
    valid: np.ndarray


class PhotoTest(NamedTuple):
    """How a voxel is judged.

    Attributes
    ----------
    measure : int
        Measure code (:data:`MEASURES`).
    threshold : float
        Colour threshold, in [0, 1].
    agree : float
        The robust measure's share of agreeing views.
    cos_min : float
        Cosine of the largest view angle from the voxel's normal.
    min_views : int
        Views needed before a voxel can be carved.
    shade : float
        Offset of the threshold's brightness scaling (:data:`SHADE_OFFSET`); negative: a constant threshold.
    search : int
        Points tested outwards from an inconsistent centre (:data:`DEPTH_SEARCH`).
    step : float
        Their spacing in voxel edges (:data:`DEPTH_STEP`).
    cross : bool
        Footprints are the voxels' cross-sections in their tangent planes (:data:`CROSS_SECTION`).
    inward : float
        Offset (voxel edges) of the point tested inwards from an inconsistent centre before them
        (:data:`INWARD_TEST`; 0: none).
    highlights : float
        Margin (in thresholds) by which the robust measure recognises highlight views
        (:data:`HIGHLIGHT_MARGIN`); negative: none.
    """

    measure: int
    threshold: float
    agree: float
    cos_min: float
    min_views: int
    shade: float
    search: int
    step: float
    cross: bool
    inward: float
    highlights: float


class Lattice(NamedTuple):
    """Grid geometry: ``origin`` (3,) float64 corner of the box, ``size`` voxel edge (scene units)."""

    origin: np.ndarray
    size: float


def measure_code(name: str) -> int:
    """Kernel code of a consistency measure name."""
    if name not in MEASURES:
        raise InputError(f"unknown photo-consistency measure {name!r}; choose one of {', '.join(MEASURES)}")
    return MEASURES[name]


@njit(cache=True, inline="always")
def project(P, k, x, y, z):
    """Pixel (u, v) and depth of a point in view k; depth <= 0 when behind the camera."""
    zc = P[k, 2, 0] * x + P[k, 2, 1] * y + P[k, 2, 2] * z + P[k, 2, 3]
    if zc <= 0:
        return 0.0, 0.0, zc
    u = (P[k, 0, 0] * x + P[k, 0, 1] * y + P[k, 0, 2] * z + P[k, 0, 3]) / zc
    v = (P[k, 1, 0] * x + P[k, 1, 1] * y + P[k, 1, 2] * z + P[k, 1, 3]) / zc
    return u, v, zc


@njit(cache=True, inline="always")
def footprint(u, v, r, w, h):
    """Pixel ranges [x0, x1) x [y0, y1) of a footprint of radius r around (u, v), clipped to the image."""
    if r < 0.5:
        x0 = int(np.floor(u + 0.5))
        y0 = int(np.floor(v + 0.5))
        x1, y1 = x0 + 1, y0 + 1
    else:
        x0 = int(np.ceil(u - r))
        x1 = int(np.floor(u + r)) + 1
        y0 = int(np.ceil(v - r))
        y1 = int(np.floor(v + r)) + 1
    return max(x0, 0), min(x1, w), max(y0, 0), min(y1, h)


@njit(cache=True)
def outward_normal(occ, i, j, k):
    """Unit outward normal of a voxel from its empty 26-neighbours (zero when none is empty).

    Neighbours outside the grid count as empty.
    """
    nx, ny, nz = occ.shape
    n0 = n1 = n2 = 0.0
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            for dk in (-1, 0, 1):
                a, b, c = i + di, j + dj, k + dk
                if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz or not occ[a, b, c]:
                    w = 1.0 / np.sqrt(di * di + dj * dj + dk * dk + 1e-12) if (di or dj or dk) else 0.0
                    n0 += di * w
                    n1 += dj * w
                    n2 += dk * w
    L = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if L < 1e-9:
        return 0.0, 0.0, 0.0
    return n0 / L, n1 / L, n2 / L


@njit(cache=True)
def facing_views(x, y, z, nrm, centers, cos_min, active, out, wts):
    """``out[k]``: view k is active and sees the voxel within ``acos(cos_min)`` of its normal ``nrm``.

    ``wts[k]`` is the foreshortening weight of view k: the cosine between its viewing ray and
    the normal (at least 0.05), 1 where the voxel has no normal. A view at a grazing angle
    sees the voxel's footprint spread over a long strip of surface, so it counts for less.
    """
    n = 0
    has = nrm[0] != 0.0 or nrm[1] != 0.0 or nrm[2] != 0.0
    for k in range(centers.shape[0]):
        ok = active[k]
        wts[k] = 1.0
        if ok and has:
            dx, dy, dz = centers[k, 0] - x, centers[k, 1] - y, centers[k, 2] - z
            L = np.sqrt(dx * dx + dy * dy + dz * dz)
            cos = (dx * nrm[0] + dy * nrm[1] + dz * nrm[2]) / L
            ok = cos >= cos_min
            wts[k] = max(cos, 0.05)
        out[k] = ok
        n += ok
    return n


@njit(cache=True, inline="always")
def tangent_footprint(P, k, x, y, z, u, v, half, t1, t2):
    """The image in view k of a voxel's square of half side ``half`` spanned by ``t1``, ``t2`` about
    its centre (x, y, z), which projects to (u, v).

    Returns ``(ok, m00, m01, m10, m11, e1, e2, ex, ey)``: ``ok`` False where the square is seen
    within 3 degrees of edge-on (:data:`EDGE_ON`); the inverse of ``[a b]``, ``a`` and ``b`` the images (pixels) of
    the two half sides, which maps a pixel offset from (u, v) to square coordinates; the bounds
    ``e1``, ``e2`` on those coordinates (1, more where the image is less than a pixel wide across
    that pair of sides); the half extents ``ex``, ``ey`` (pixels) of the widened image.
    """
    u1, v1, _ = project(P, k, x + half * t1[0], y + half * t1[1], z + half * t1[2])
    u2, v2, _ = project(P, k, x + half * t2[0], y + half * t2[1], z + half * t2[2])
    ax, ay, bx, by = u1 - u, v1 - v, u2 - u, v2 - v
    la, lb = np.sqrt(ax * ax + ay * ay), np.sqrt(bx * bx + by * by)
    det = ax * by - ay * bx
    # seen within 3 degrees of edge-on (only colouring uses such views): the image square instead
    if abs(det) <= EDGE_ON * la * lb or la == 0.0 or lb == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    # the square's widths across its two pairs of sides, in pixels: 2 |det| / |b| and 2 |det| / |a|
    e1, e2 = max(1.0, lb / (2.0 * abs(det))), max(1.0, la / (2.0 * abs(det)))  # at least a pixel wide
    ex = e1 * abs(ax) + e2 * abs(bx)
    ey = e1 * abs(ay) + e2 * abs(by)
    return True, by / det, -bx / det, -ay / det, ax / det, e1, e2, ex, ey


@njit(cache=True, inline="always")
def tangent_basis(n0, n1, n2):
    """Two unit vectors that span the plane normal to the unit vector (n0, n1, n2)."""
    if abs(n2) < 0.9:
        a0, a1, a2 = -n1, n0, 0.0  # e_z x n: horizontal
    else:
        a0, a1, a2 = 0.0, n2, -n1  # n x e_x
    L = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    a0, a1, a2 = a0 / L, a1 / L, a2 / L
    return (a0, a1, a2), (n1 * a2 - n2 * a1, n2 * a0 - n0 * a2, n0 * a1 - n1 * a0)


@njit(cache=True)
def voxel_views(x, y, z, half, nrm, va, occl, use_occl, active, means, counts, var):
    """Footprint statistics of a voxel in each active view.

    The footprint is the voxel's cross-section in the plane normal to ``nrm`` (a square of one
    voxel edge) as each view sees it: so every view averages the same patch of a surface that
    lies in that plane. An image-space square (the fallback where ``nrm`` is zero) covers, in a
    view that sees the surface at 15 degrees, a strip of surface four voxels long (1 / sin 15°)
    along that view's own direction, and the views of a textured top face then disagree at its
    true height. The square's sides follow :func:`tangent_basis` (one side horizontal, unless the
    normal is near vertical: then along y), so that on axis-aligned faces it is the voxel's own
    cross-section. It is projected affinely (through the images of two half sides), widened to a
    pixel across where it is thinner and kept within the voxel's circumscribed image. A view in
    which it then holds no pixel centre does not sample the voxel: its nearest pixel would show
    surface some ``1 / sin`` (angle to the surface) pixels away. A cross-section seen within 3
    degrees of edge-on is sampled as the image square.

    Parameters
    ----------
    x, y, z : float
        Voxel centre; ``half`` half its edge (scene units).
    nrm : tuple of 3 float
        Unit outward normal of the voxel's surface, or zeros.
    va : ViewArrays
        Projections, images and the pixels that may be used (see :class:`ViewArrays`).
    occl : (V, H, W) bool
        Occlusion bitmaps (True = explained by a nearer voxel); ignored unless ``use_occl``.
    active : (V,) bool
        Views taking part.
    means, counts, var : (V, 3), (V,), (V,) outputs
        Mean footprint colour, pixel count (0 = not seen), mean per-channel variance.

    Returns
    -------
    int : number of views with at least one usable pixel.
    """
    images, valid = va.images, va.valid
    tangent = nrm[0] != 0.0 or nrm[1] != 0.0 or nrm[2] != 0.0
    t1, t2 = tangent_basis(nrm[0], nrm[1], nrm[2]) if tangent else ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    seen = 0
    for k in range(va.P.shape[0]):
        counts[k] = 0
        if not active[k]:
            continue
        u, v, zc = project(va.P, k, x, y, z)
        if zc <= 0:
            continue
        ok = False
        m00 = m01 = m10 = m11 = e1 = e2 = ex = ey = 0.0
        if tangent:
            ok, m00, m01, m10, m11, e1, e2, ex, ey = tangent_footprint(va.P, k, x, y, z, u, v, half, t1, t2)
        w, h = va.wh[k, 0], va.wh[k, 1]
        if ok:
            # never beyond the voxel's circumscribed image, however thin the widened square
            cap = max(1.7320508 * half * va.f[k] / zc, 1.0)
            ex, ey = min(ex, cap), min(ey, cap)
            x0, x1 = max(int(np.ceil(u - ex)), 0), min(int(np.floor(u + ex)) + 1, w)
            y0, y1 = max(int(np.ceil(v - ey)), 0), min(int(np.floor(v + ey)) + 1, h)
        else:
            x0, x1, y0, y1 = footprint(u, v, FOOTPRINT * half * va.f[k] / zc, w, h)
        s0 = s1 = s2 = q = 0.0
        n = 0
        for yy in range(y0, y1):
            for xx in range(x0, x1):
                if ok:
                    du, dv = xx - u, yy - v
                    if abs(m00 * du + m01 * dv) > e1 or abs(m10 * du + m11 * dv) > e2:
                        continue
                if (use_occl and occl[k, yy, xx]) or not valid[k, yy, xx]:
                    continue
                c0 = images[k, yy, xx, 0]
                c1 = images[k, yy, xx, 1]
                c2 = images[k, yy, xx, 2]
                s0 += c0
                s1 += c1
                s2 += c2
                q += c0 * c0 + c1 * c1 + c2 * c2
                n += 1
        if n == 0:
            continue
        m0, m1, m2 = s0 / n, s1 / n, s2 / n
        means[k, 0], means[k, 1], means[k, 2] = m0, m1, m2
        counts[k] = n
        var[k] = max(q / n - (m0 * m0 + m1 * m1 + m2 * m2), 0.0) / 3.0
        seen += 1
    return seen


@njit(cache=True)
def grid_voxel_views(occ, i, j, k, lat, va, cos_min, min_facing, occl, use_occl, active, cross):
    """:func:`voxel_views` of grid voxel (i, j, k) over the active views that face it.

    Views farther than ``acos(cos_min)`` from the voxel's outward normal are dropped; when
    fewer than ``min_facing`` remain, no footprint is sampled and 0 views are reported. ``cross``:
    the footprints are the voxel's cross-section in its tangent plane (:data:`CROSS_SECTION`),
    else image squares.

    Returns
    -------
    (seen, means, counts, var) as :func:`voxel_views` fills them, and the views' foreshortening
    weights (see :func:`facing_views`).
    """
    V = va.P.shape[0]
    means = np.empty((V, 3))
    counts = np.zeros(V)
    var = np.empty(V)
    wts = np.empty(V)
    x, y, z = voxel_center(lat, i, j, k)
    use = np.empty(V, np.bool_)
    nrm = outward_normal(occ, i, j, k)
    if facing_views(x, y, z, nrm, va.centers, cos_min, active, use, wts) < min_facing:
        return 0, means, counts, var, wts
    fp = nrm if cross else (0.0, 0.0, 0.0)
    seen = voxel_views(x, y, z, 0.5 * lat.size, fp, va, occl, use_occl, use, means, counts, var)
    return seen, means, counts, var, wts


@njit(cache=True)
def judge_voxel(occ, i, j, k, lat, va, test, min_facing, few, occl, use_occl, active):
    """Verdict on grid voxel (i, j, k): 0 unseen, 1 consistent, 2 carve; and its footprint statistics.

    A voxel seen by at least one but fewer than ``test.min_views`` views gets ``few``
    (1: keep and colour it, 0: leave it undecided). A voxel inconsistent at its centre is
    tested again ``test.inward`` voxel edges inwards along its normal (:data:`INWARD_TEST`), then
    at ``test.search`` points outwards, ``test.step`` voxel edges apart (:data:`DEPTH_SEARCH`,
    :data:`DEPTH_STEP`), and kept if
    any of them is consistent: a voxel of the object whose centre lies off the surface sees, at
    grazing angles, surface points a voxel or two apart from view to view, and carving it
    exposes the next, deeper one (a sweep cascades down a top face seen from 35° above).
    Inwards only within the voxel: further in, a voxel of free space would come close to the
    surface beneath it and pass; outwards it only moves further from the surface.
    """
    seen, means, counts, var, wts = grid_voxel_views(
        occ, i, j, k, lat, va, test.cos_min, min_facing, occl, use_occl, active, test.cross
    )
    if seen == 0:
        return 0, means, counts
    if seen < test.min_views:
        return few, means, counts
    if not inconsistent(means, counts, var, wts, test.measure, test.threshold, test.agree, test.shade, test.highlights):
        return 1, means, counts
    if test.search > 0:
        # the rare path (inconsistent voxels): normal and facing views again rather than carried out
        V = va.P.shape[0]
        x, y, z = voxel_center(lat, i, j, k)
        nrm = outward_normal(occ, i, j, k)
        use = np.empty(V, np.bool_)
        facing_views(x, y, z, nrm, va.centers, test.cos_min, active, use, np.empty(V))
        m2, c2, v2 = np.empty((V, 3)), np.zeros(V), np.empty(V)
        fp = nrm if test.cross else (0.0, 0.0, 0.0)
        for step in range(0 if test.inward > 0 else 1, test.search + 1):
            d = test.step * lat.size * step if step > 0 else -test.inward * lat.size
            px, py, pz = x + d * nrm[0], y + d * nrm[1], z + d * nrm[2]
            if voxel_views(px, py, pz, 0.5 * lat.size, fp, va, occl, use_occl, use, m2, c2, v2) < test.min_views:
                continue
            if not inconsistent(m2, c2, v2, wts, test.measure, test.threshold, test.agree, test.shade, test.highlights):
                return 1, m2, c2
    return 2, means, counts


@njit(cache=True, inline="always")
def voxel_center(lat, i, j, k):
    """World coordinates of the centre of grid voxel (i, j, k)."""
    return (
        lat.origin[0] + (i + 0.5) * lat.size,
        lat.origin[1] + (j + 0.5) * lat.size,
        lat.origin[2] + (k + 0.5) * lat.size,
    )


@njit(cache=True)
def weighted_median(vals, w):
    """Weighted median of ``vals`` (n,) with weights ``w`` (n,) > 0: the smallest value holding half the weight."""
    order = np.argsort(vals)
    half = 0.5 * w.sum()
    acc = 0.0
    for t in order:
        acc += w[t]
        if acc >= half:
            return vals[t]
    return vals[order[-1]]


@njit(cache=True)
def shade_scale(means, counts, shade):
    """``(b + shade) / (0.5 + shade)``, ``b`` the mean over the seeing views and channels of the footprint colours."""
    b = 0.0
    n = 0
    for k in range(counts.shape[0]):
        if counts[k] > 0:
            b += means[k, 0] + means[k, 1] + means[k, 2]
            n += 3
    return (b / max(n, 1) + shade) / (0.5 + shade)


@njit(cache=True)
def inconsistent(means, counts, var, wts, measure, threshold, agree=AGREE, shade=-1.0, highlights=-1.0):
    """Whether the views' footprint statistics disagree (see the module docstring for the measures).

    ``wts`` (V,) are the views' foreshortening weights; the ``"robust"`` measure takes the
    weighted median colour and the weighted share of agreeing views. With ``shade >= 0`` the
    threshold scales with the brightness (:func:`shade_scale`).

    With ``highlights >= 0`` the robust measure sets aside the views that see a highlight, under
    the dichromatic model (Shafer 1985): a highlight adds the light's colour (white, once the
    images are divided by their white-balance gains) to the surface's. A view that disagrees with
    the median, is brighter than it in every channel by more than ``highlights`` thresholds, and
    agrees with it within the threshold once that common excess is taken away, neither agrees nor
    disagrees: it leaves the vote. Views darker than the median, or differing in hue, still count
    against the voxel, so free space in front of a textured surface still fails. (The calibration
    measures the threshold without this rule: it measures how far the diffuse views of one point
    scatter.)
    """
    V = counts.shape[0]
    if shade >= 0.0:
        threshold = threshold * shade_scale(means, counts, shade)
    nv = 0
    npx = 0.0
    mu = np.zeros(3)
    for k in range(V):
        if counts[k] > 0:
            nv += 1
            npx += counts[k]
            for c in range(3):
                mu[c] += means[k, c] * (counts[k] if measure == 0 else 1.0)
    if nv < 2:
        return False
    if measure == 0:
        mu /= npx
        tot = 0.0
        for k in range(V):
            if counts[k] > 0:
                d = 0.0
                for c in range(3):
                    d += (means[k, c] - mu[c]) ** 2
                tot += counts[k] * (var[k] + d / 3.0)
        return np.sqrt(tot / npx) > threshold
    if measure == 1:
        mu /= nv
        tot = 0.0
        for k in range(V):
            if counts[k] > 0:
                for c in range(3):
                    tot += (means[k, c] - mu[c]) ** 2
        return np.sqrt(tot / (3.0 * nv)) > threshold
    # robust: weighted share of views within threshold of the weighted per-channel median
    ref = np.empty(3)
    vals = np.empty(nv)
    w = np.empty(nv)
    for c in range(3):
        j = 0
        for k in range(V):
            if counts[k] > 0:
                vals[j] = means[k, c]
                w[j] = wts[k]
                j += 1
        ref[c] = weighted_median(vals, w)
    n_agree = 0
    w_agree = 0.0
    w_lit = 0.0  # the weight of the highlight views
    for k in range(V):
        if counts[k] > 0:
            d = 0.0
            s = means[k, 0] - ref[0]
            for c in range(3):
                d = max(d, abs(means[k, c] - ref[c]))
                s = min(s, means[k, c] - ref[c])
            if d <= threshold:
                n_agree += 1
                w_agree += wts[k]
            elif highlights >= 0.0 and s > highlights * threshold:
                dh = 0.0
                for c in range(3):
                    dh = max(dh, abs(means[k, c] - ref[c] - s))
                if dh <= threshold:
                    w_lit += wts[k]
    return n_agree < 2 or w_agree < agree * (w.sum() - w_lit)


@njit(cache=True, inline="always")
def consensus_color(means, counts):
    """Pixel-weighted mean colour of the views (0..1)."""
    s = np.zeros(3)
    n = 0.0
    for k in range(counts.shape[0]):
        if counts[k] > 0:
            for c in range(3):
                s[c] += means[k, c] * counts[k]
            n += counts[k]
    return s / max(n, 1.0)


@njit(cache=True, inline="always")
def store_color(colors, i, j, k, means, counts):
    """Write the :func:`consensus_color` of the views into ``colors[i, j, k]`` as uint8."""
    rgb = consensus_color(means, counts)
    for t in range(3):
        colors[i, j, k, t] = min(255, max(0, int(np.round(rgb[t] * 255))))


@njit(cache=True)
def mark_footprint(x, y, z, half, va, occl, active):
    """Mark a voxel's footprint as explained in the occlusion bitmaps of the active views.

    Marks the circumscribed square (radius ``sqrt(3) * half`` projected), which holds the
    tested footprint (:func:`voxel_views` keeps it within that radius): gaps between the marks
    of neighbouring voxels would let voxels behind the surface see the surface's pixels, fail
    the test and be carved.
    """
    for k in range(va.P.shape[0]):
        if not active[k]:
            continue
        u, v, zc = project(va.P, k, x, y, z)
        if zc <= 0:
            continue
        r = 1.7320508 * half * va.f[k] / zc
        x0, x1, y0, y1 = footprint(u, v, max(r, 0.5), va.wh[k, 0], va.wh[k, 1])
        for yy in range(y0, y1):
            for xx in range(x0, x1):
                occl[k, yy, xx] = True


@njit(cache=True, inline="always")
def mark_voxel(lat, i, j, k, va, occl, active):
    """:func:`mark_footprint` of grid voxel (i, j, k)."""
    x, y, z = voxel_center(lat, i, j, k)
    mark_footprint(x, y, z, 0.5 * lat.size, va, occl, active)


@njit(cache=True, inline="always")
def on_surface(occ, i, j, k):
    """Whether grid voxel (i, j, k) has an empty 6-neighbour or lies on the grid's border.

    Carving starts from a volume without cavities and only ever removes such voxels, so
    every empty voxel stays connected to the outside: no interior cavity, and no inner
    shell in the mesh, can form.
    """
    nx, ny, nz = occ.shape
    if i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1:
        return True
    return not (
        occ[i - 1, j, k]
        and occ[i + 1, j, k]
        and occ[i, j - 1, k]
        and occ[i, j + 1, k]
        and occ[i, j, k - 1]
        and occ[i, j, k + 1]
    )


def on_surface_mask(occ: np.ndarray) -> np.ndarray:
    """:func:`on_surface` for every voxel of ``occ`` (nx, ny, nz) bool."""
    from scipy.ndimage import binary_erosion, generate_binary_structure

    return occ & ~binary_erosion(occ, generate_binary_structure(3, 1), border_value=0)


@njit(cache=True)
def apply_verdicts(occ, idx, verdict):
    """Carve the voxels ``idx`` (M, 3) whose verdict is 2; returns (voxels judged, voxels carved).

    Verdicts of one layer or slice are all taken before any is applied, so that the
    result does not depend on the order of the parallel loop.
    """
    tested = 0
    carved = 0
    for c in range(idx.shape[0]):
        if verdict[c] > 0:
            tested += 1
        if verdict[c] == 2:
            occ[idx[c, 0], idx[c, 1], idx[c, 2]] = False
            carved += 1
    return tested, carved


@njit(cache=True, parallel=True)
def mark_kept(occ, idx, verdict, lowest, lat, va, occl, active):
    """Mark the footprints of the voxels ``idx`` still occupied with ``verdict >= lowest`` as explained."""
    for c in prange(idx.shape[0]):
        i, j, k = idx[c, 0], idx[c, 1], idx[c, 2]
        if occ[i, j, k] and verdict[c] >= lowest:
            mark_voxel(lat, i, j, k, va, occl, active)
