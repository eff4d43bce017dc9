"""Numba kernels of PatchMatch multi-view stereo (:mod:`mvrecon.mvs.patchmatch`).

Each pixel of the reference view holds a plane: its depth ``d`` (camera z) and unit normal ``n``
in the reference camera's coordinates, facing the camera (``n . ray < 0``). The plane through the
pixel's point ``X = d K^-1 p`` is ``n . X + c = 0`` with ``c = -n . X > 0``; it maps reference
pixels into source view ``s`` by the homography ``H = K_s (R_s - t_s n^T / c) K^-1`` (``R_s, t_s``
the pose of the source relative to the reference).

The matching cost of a plane in one source is ``1 - ZNCC`` over a window sampled every
``step`` pixels with bilateral weights (Gipuma, Galliani et al. 2015); the multi-view cost is the
mean of the best ``k`` per-source costs (per-pixel view selection). Red-black checkerboard
updates (a half-sweep only reads the other colour; each pixel tries the plane of the cheapest pixel of
each of eight regions, ACMH's adaptive sampling) make each half-sweep parallel and the result
independent of the thread count; every random draw is a hash of (seed, iteration, pixel, draw),
so a run is reproducible.

References
----------
M. Bleyer, C. Rhemann, C. Rother, "PatchMatch Stereo - Stereo Matching with Slanted Support
Windows", BMVC 2011. S. Galliani, K. Lasinger, K. Schindler, "Massively Parallel Multiview
Stereopsis by Surface Normal Diffusion", ICCV 2015. J. L. Schönberger, E. Zheng, M. Pollefeys,
J.-M. Frahm, "Pixelwise View Selection for Unstructured Multi-View Stereo", ECCV 2016. Q. Xu, W. Tao,
"Multi-Scale Geometric Consistency Guided Multi-View Stereo", CVPR 2019 (adaptive checkerboard sampling).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..kernels.sampling import bilinear

#: Cost of a source that cannot judge a plane (sample outside its image, behind it, flat window).
BAD_COST = 2.0

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True, inline="always")
def _mix(z):
    """splitmix64 finaliser: a well-mixed 64-bit hash of ``z``."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def rand01(seed, it, pix, k):
    """Uniform number in [0, 1) from the hash of (seed, iteration, pixel, draw): no shared RNG state."""
    z = _mix(np.uint64(seed) * _GOLD + np.uint64(it))
    z = _mix(z ^ (np.uint64(pix) * _GOLD))
    z = _mix(z ^ (np.uint64(k) + _GOLD))
    return (z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline="always")
def ray_of(Kinv, x, y):
    """Reference ray of pixel (x, y) with camera z 1."""
    return (
        Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2],
        Kinv[1, 1] * y + Kinv[1, 2],
        1.0,
    )


@njit(cache=True, inline="always")
def depth_on_plane(Kinv_from, xf, yf, d, n0, n1, n2, Kinv_to, x, y):
    """Depth at pixel (x, y) (camera ``Kinv_to``) of the plane through pixel (xf, yf) at depth ``d``.

    Returns -1 when the ray is (nearly) parallel to the plane or meets it behind the camera.
    """
    a0, a1, a2 = ray_of(Kinv_from, xf, yf)
    c = -(n0 * a0 + n1 * a1 + n2 * a2) * d
    b0, b1, b2 = ray_of(Kinv_to, x, y)
    den = n0 * b0 + n1 * b1 + n2 * b2
    if den > -1e-8:
        return -1.0
    return -c / den


@njit(cache=True, inline="always")
def _homography(A, b, Kinv, d, n0, n1, n2, r0, r1, r2, H):
    """Plane-induced homography reference -> source into ``H`` (3, 3); False for a degenerate plane.

    ``A = K_s R_s K^-1`` and ``b = K_s t_s`` are the source's precomputed terms:
    ``H = A - b (n^T K^-1) / c``.
    """
    c = -(n0 * r0 + n1 * r1 + n2 * r2) * d
    if c <= 1e-12:
        return False
    m0 = (n0 * Kinv[0, 0]) / c
    m1 = (n0 * Kinv[0, 1] + n1 * Kinv[1, 1]) / c
    m2 = (n0 * Kinv[0, 2] + n1 * Kinv[1, 2] + n2) / c
    for i in range(3):
        H[i, 0] = A[i, 0] - b[i] * m0
        H[i, 1] = A[i, 1] - b[i] * m1
        H[i, 2] = A[i, 2] - b[i] * m2
    return True


@njit(cache=True)
def source_cost(ref, stats, weights, offsets, y, x, src, sw, sh, H):
    """``1 - ZNCC`` (bilateral-weighted) of the reference window at (x, y) against a source view under ``H``.

    ``stats[y, x]`` = (sum of weights, weighted mean, weighted variance) of the reference window;
    ``weights[y, x, m]`` the bilateral weight of sample ``offsets[m]`` (0 outside the image).
    """
    sumw, mr, vr = stats[y, x, 0], stats[y, x, 1], stats[y, x, 2]
    if sumw <= 0 or vr <= 1e-8:
        return BAD_COST
    s1 = 0.0
    s2 = 0.0
    rs = 0.0
    for m in range(offsets.shape[0]):
        wm = weights[y, x, m]
        if wm <= 0:
            continue
        qx = x + offsets[m, 0]
        qy = y + offsets[m, 1]
        hz = H[2, 0] * qx + H[2, 1] * qy + H[2, 2]
        if hz <= 0:
            return BAD_COST
        u = (H[0, 0] * qx + H[0, 1] * qy + H[0, 2]) / hz
        v = (H[1, 0] * qx + H[1, 1] * qy + H[1, 2]) / hz
        s = bilinear(src, sw, sh, u, v, 0)
        if np.isnan(s):
            return BAD_COST
        s1 += wm * s
        s2 += wm * s * s
        rs += wm * ref[qy, qx] * s
    ms = s1 / sumw
    vs = s2 / sumw - ms * ms
    if vs <= 1e-8:
        return BAD_COST
    ncc = (rs / sumw - mr * ms) / np.sqrt(vr * vs)
    return 1.0 - min(max(ncc, -1.0), 1.0)


@njit(cache=True)
def geometric_error(Kinv, Ks, Rs, ts, src_depth, sw, sh, x, y, d, max_err):
    """Forward-backward reprojection error (pixels, capped at ``max_err``) of pixel (x, y) at depth ``d``
    through a source's depth map (COLMAP's geometric consistency term)."""
    r0, r1, r2 = ray_of(Kinv, x, y)
    X0, X1, X2 = r0 * d, r1 * d, r2 * d
    Y0 = Rs[0, 0] * X0 + Rs[0, 1] * X1 + Rs[0, 2] * X2 + ts[0]
    Y1 = Rs[1, 0] * X0 + Rs[1, 1] * X1 + Rs[1, 2] * X2 + ts[1]
    Y2 = Rs[2, 0] * X0 + Rs[2, 1] * X1 + Rs[2, 2] * X2 + ts[2]
    if Y2 <= 0:
        return max_err
    u = (Ks[0, 0] * Y0 + Ks[0, 1] * Y1 + Ks[0, 2] * Y2) / Y2
    v = (Ks[1, 1] * Y1 + Ks[1, 2] * Y2) / Y2
    ui = int(np.floor(u + 0.5))
    vi = int(np.floor(v + 0.5))
    if ui < 0 or vi < 0 or ui >= sw or vi >= sh:
        return max_err
    ds = src_depth[vi, ui]
    if not (ds > 0):
        return max_err
    # back-project the source's own surface point and bring it into the reference view
    fx, fy, cx, cy, sk = Ks[0, 0], Ks[1, 1], Ks[0, 2], Ks[1, 2], Ks[0, 1]
    yc = (vi - cy) / fy
    xc = (ui - cx - sk * yc) / fx
    Z0, Z1, Z2 = xc * ds - ts[0], yc * ds - ts[1], ds - ts[2]
    W0 = Rs[0, 0] * Z0 + Rs[1, 0] * Z1 + Rs[2, 0] * Z2
    W1 = Rs[0, 1] * Z0 + Rs[1, 1] * Z1 + Rs[2, 1] * Z2
    W2 = Rs[0, 2] * Z0 + Rs[1, 2] * Z1 + Rs[2, 2] * Z2
    if W2 <= 0:
        return max_err
    # reference K from its inverse: K = inv(Kinv) for an upper-triangular pinhole K
    kfx = 1.0 / Kinv[0, 0]
    kfy = 1.0 / Kinv[1, 1]
    ksk = -Kinv[0, 1] * kfx * kfy
    kcx = -Kinv[0, 2] * kfx - ksk * Kinv[1, 2] * kfy
    kcy = -Kinv[1, 2] * kfy
    bu = (kfx * W0 + ksk * W1) / W2 + kcx
    bv = kfy * W1 / W2 + kcy
    e = np.sqrt((bu - x) ** 2 + (bv - y) ** 2)
    return min(e, max_err)


@njit(cache=True)
def plane_cost(pb, geo, y, x, d, n0, n1, n2, k_best, costs, H):
    """Multi-view cost of the plane (d, n) at (x, y): mean of the ``k_best`` lowest per-source costs.

    ``pb``: the reference's problem (:class:`mvrecon.mvs.patchmatch._Problem`: grey image, window
    statistics and weights, offsets, stacked sources and their sizes, ``Ks``, ``Rs``, ``ts``,
    ``As = K_s R_s K^-1``, ``bs = K_s t_s``, ``Kinv``). ``geo`` = (source depth maps, weight, cap, on):
    when on, each source's cost also gets ``weight * min(reprojection error, cap)`` through its depth
    map. ``costs`` (S,) and ``H`` (3, 3) are scratch space.
    """
    geo_depths, geo_weight, max_err, use_geo = geo
    r0, r1, r2 = ray_of(pb.Kinv, x, y)
    S = pb.srcs.shape[0]
    for s in range(S):
        if not _homography(pb.As[s], pb.bs[s], pb.Kinv, d, n0, n1, n2, r0, r1, r2, H):
            costs[s] = BAD_COST
            continue
        sw, sh = pb.swh[s, 0], pb.swh[s, 1]
        c = source_cost(pb.ref, pb.stats, pb.weights, pb.offsets, y, x, pb.srcs[s], sw, sh, H)
        if use_geo:
            e = geometric_error(pb.Kinv, pb.Ks[s], pb.Rs[s], pb.ts[s], geo_depths[s], sw, sh, x, y, d, max_err)
            c += geo_weight * e
        costs[s] = c
    costs.sort()
    k = min(k_best, S)
    tot = 0.0
    for i in range(k):
        tot += costs[i]
    return tot / k


@njit(cache=True, inline="always")
def random_normal(seed, it, pix, k, r0, r1, r2):
    """Random unit normal facing the camera (uniform on the visible hemisphere, not grazing)."""
    while True:
        a = 2.0 * rand01(seed, it, pix, k) - 1.0
        b = 2.0 * rand01(seed, it, pix, k + 1) - 1.0
        c = 2.0 * rand01(seed, it, pix, k + 2) - 1.0
        nn = a * a + b * b + c * c
        k += 3
        if 1e-6 < nn <= 1.0:
            break
    s = 1.0 / np.sqrt(nn)
    a, b, c = a * s, b * s, c * s
    rn = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    dot = (a * r0 + b * r1 + c * r2) / rn
    if dot > 0:
        a, b, c, dot = -a, -b, -c, -dot
    if dot > -0.1:
        # nearly grazing: tilt towards the camera
        a, b, c = a - 0.3 * r0 / rn, b - 0.3 * r1 / rn, c - 0.3 * r2 / rn
        s = 1.0 / np.sqrt(a * a + b * b + c * c)
        a, b, c = a * s, b * s, c * s
    return a, b, c


@njit(cache=True, inline="always")
def perturb_normal(seed, it, pix, k, n0, n1, n2, amount, r0, r1, r2):
    """Unit normal near (n0, n1, n2): a random offset of size up to ``amount``, kept facing the camera."""
    a = n0 + amount * (2.0 * rand01(seed, it, pix, k) - 1.0)
    b = n1 + amount * (2.0 * rand01(seed, it, pix, k + 1) - 1.0)
    c = n2 + amount * (2.0 * rand01(seed, it, pix, k + 2) - 1.0)
    s = 1.0 / max(np.sqrt(a * a + b * b + c * c), 1e-12)
    a, b, c = a * s, b * s, c * s
    if a * r0 + b * r1 + c * r2 >= -1e-3 * np.sqrt(r0 * r0 + r1 * r1 + r2 * r2):
        return n0, n1, n2
    return a, b, c


@njit(cache=True, parallel=True)
def bilateral_window(ref, offsets, sigma_color, sigma_space, weights, stats):
    """Bilateral weights of every window sample and the weighted mean and variance of each reference window.

    ``weights[y, x, m] = exp(-dI^2 / (2 sigma_color^2) - |offset|^2 / (2 sigma_space^2))``, 0 for samples
    outside the image; ``stats[y, x] = (sum of weights, weighted mean, weighted variance)``.
    """
    H, W = ref.shape
    M = offsets.shape[0]
    for y in prange(H):
        for x in range(W):
            c0 = ref[y, x]
            sw = 0.0
            s1 = 0.0
            s2 = 0.0
            for m in range(M):
                qx = x + offsets[m, 0]
                qy = y + offsets[m, 1]
                if qx < 0 or qy < 0 or qx >= W or qy >= H:
                    weights[y, x, m] = 0.0
                    continue
                di = ref[qy, qx] - c0
                r2 = offsets[m, 0] ** 2 + offsets[m, 1] ** 2
                wm = np.exp(-di * di / (2 * sigma_color**2) - r2 / (2 * sigma_space**2))
                weights[y, x, m] = wm
                sw += wm
                s1 += wm * ref[qy, qx]
                s2 += wm * ref[qy, qx] ** 2
            mean = s1 / sw if sw > 0 else 0.0
            stats[y, x, 0] = sw
            stats[y, x, 1] = mean
            stats[y, x, 2] = max(s2 / sw - mean * mean, 0.0) if sw > 0 else 0.0


@njit(cache=True, parallel=True)
def initialize(active, near, far, Kinv, seed, fixed_normal, depth, normal):
    """Random planes: depth uniform in [near, far] per pixel, normal random facing the camera (iteration 0)."""
    H, W = active.shape
    for y in prange(H):
        for x in range(W):
            if not active[y, x]:
                depth[y, x] = 0.0
                normal[y, x, 0], normal[y, x, 1], normal[y, x, 2] = 0.0, 0.0, -1.0
                continue
            pix = y * W + x
            depth[y, x] = near[y, x] + rand01(seed, 0, pix, 0) * (far[y, x] - near[y, x])
            if fixed_normal:
                normal[y, x, 0], normal[y, x, 1], normal[y, x, 2] = 0.0, 0.0, -1.0
            else:
                r0, r1, r2 = ray_of(Kinv, x, y)
                a, b, c = random_normal(seed, 0, pix, 1, r0, r1, r2)
                normal[y, x, 0], normal[y, x, 1], normal[y, x, 2] = a, b, c


@njit(cache=True, parallel=True)
def evaluate(active, depth, normal, pb, geo, k_best, cost):
    """Cost of every active pixel's current plane into ``cost`` (BAD_COST elsewhere)."""
    H, W = active.shape
    S = pb.srcs.shape[0]
    for y in prange(H):
        costs = np.empty(S)
        Hm = np.empty((3, 3))
        for x in range(W):
            if not active[y, x]:
                cost[y, x] = BAD_COST
                continue
            n0, n1, n2 = normal[y, x, 0], normal[y, x, 1], normal[y, x, 2]
            cost[y, x] = plane_cost(pb, geo, y, x, depth[y, x], n0, n1, n2, k_best, costs, Hm)


def _regions(near, far):
    """(8, K, 2) offsets: per region, the pixels one plane is taken from (padded with (0, 0))."""
    k = max(len(near), len(far))
    out = np.zeros((8, k, 2), np.int64)
    for r, (ax, sg) in enumerate(((1, -1), (1, 1), (0, -1), (0, 1))):
        for kind, offs in ((0, near), (1, far)):
            for i, (a, b) in enumerate(offs):  # a: along the axis (away from the pixel), b: across
                o = [0, 0]
                o[ax] = sg * a
                o[1 - ax] = b
                out[2 * r + kind, i] = o
    return out


#: Gipuma's neighbours, one per region: 1 and 5 pixels away in each direction (``adaptive_propagation=False``).
#: Every offset here and below has an odd sum, so it is a pixel of the other colour.
PROPAGATION = _regions([(1, 0)], [(5, 0)])
#: Adaptive checkerboard sampling (Xu & Tao, ACMH, CVPR 2019): per direction a V-shaped near region of
#: 7 pixels and a strip of 11 reaching 23 pixels; each region gives the plane of its cheapest pixel.
ADAPTIVE_PROPAGATION = _regions(
    [(1, 0), (2, -1), (2, 1), (3, -2), (3, 2), (4, -3), (4, 3)], [(a, 0) for a in range(3, 25, 2)]
)


@njit(cache=True, inline="always")
def _propagate(pb, geo, k_best, active, depth, normal, cost, y, x, lo, hi, best, costs, Hm, propagation):
    """Try at (x, y) the plane of the cheapest pixel of each region of ``propagation`` (R, K, 2);
    ``best`` = (cost, d, n0, n1, n2)."""
    H, W = active.shape
    bc, bd, b0, b1, b2 = best
    for p in range(propagation.shape[0]):
        qx, qy = -1, -1
        qc = np.inf
        for k in range(propagation.shape[1]):
            ox, oy = propagation[p, k, 0], propagation[p, k, 1]
            if ox == 0 and oy == 0:
                break
            ax, ay = x + ox, y + oy
            if ax < 0 or ay < 0 or ax >= W or ay >= H or not active[ay, ax]:
                continue
            if cost[ay, ax] < qc:
                qc, qx, qy = cost[ay, ax], ax, ay
        if qx < 0:
            continue
        m0, m1, m2 = normal[qy, qx, 0], normal[qy, qx, 1], normal[qy, qx, 2]
        dn = depth_on_plane(pb.Kinv, qx, qy, depth[qy, qx], m0, m1, m2, pb.Kinv, x, y)
        if not (lo <= dn <= hi):
            continue
        c = plane_cost(pb, geo, y, x, dn, m0, m1, m2, k_best, costs, Hm)
        if c < bc:
            bc, bd, b0, b1, b2 = c, dn, m0, m1, m2
    return bc, bd, b0, b1, b2


@njit(cache=True, inline="always")
def _refine(pb, geo, k_best, seed, it, pix, y, x, lo, hi, best, steps, fixed_normal, costs, Hm):
    """Random perturbations of the best plane at (x, y): a fresh random plane, the depth moved, the
    normal moved, both moved (``steps`` = (depth share of the range, normal offset))."""
    bc, bd, b0, b1, b2 = best
    depth_step, normal_step = steps
    r0, r1, r2 = ray_of(pb.Kinv, x, y)
    for t in range(4):
        k = 16 * t + 4
        if t == 0:
            dn = lo + rand01(seed, it, pix, k) * (hi - lo)
        elif t == 2:
            dn = bd
        else:
            dn = bd + (2.0 * rand01(seed, it, pix, k) - 1.0) * depth_step * (hi - lo)
        if not (lo <= dn <= hi):
            continue
        m0, m1, m2 = b0, b1, b2
        if fixed_normal:
            m0, m1, m2 = 0.0, 0.0, -1.0
        elif t == 0:
            m0, m1, m2 = random_normal(seed, it, pix, k + 1, r0, r1, r2)
        elif t != 1:
            m0, m1, m2 = perturb_normal(seed, it, pix, k + 1, b0, b1, b2, normal_step, r0, r1, r2)
        c = plane_cost(pb, geo, y, x, dn, m0, m1, m2, k_best, costs, Hm)
        if c < bc:
            bc, bd, b0, b1, b2 = c, dn, m0, m1, m2
    return bc, bd, b0, b1, b2


@njit(cache=True, parallel=True)
def half_sweep(
    parity, it, seed, active, near, far, depth, normal, cost, pb, geo, k_best, fixed_normal, steps, propagation
):
    """One red-black half-sweep: pixels with ``(x + y) % 2 == parity`` try their neighbours' planes
    (propagation), then random perturbations of their best plane (refinement); a plane replaces the
    current one only when its cost is lower, so every pixel's cost never increases.

    A half-sweep reads only planes of the other colour, so its pixels are independent: the rows run
    in parallel and the result does not depend on the thread count. ``steps`` = (depth perturbation as
    a share of the pixel's depth range, normal perturbation).
    """
    H, W = active.shape
    S = pb.srcs.shape[0]
    for y in prange(H):
        costs = np.empty(S)
        Hm = np.empty((3, 3))
        for x in range((y + parity) % 2, W, 2):
            if not active[y, x]:
                continue
            lo, hi = near[y, x], far[y, x]
            best = (cost[y, x], depth[y, x], normal[y, x, 0], normal[y, x, 1], normal[y, x, 2])
            best = _propagate(pb, geo, k_best, active, depth, normal, cost, y, x, lo, hi, best, costs, Hm, propagation)
            best = _refine(pb, geo, k_best, seed, it, y * W + x, y, x, lo, hi, best, steps, fixed_normal, costs, Hm)
            cost[y, x], depth[y, x] = best[0], best[1]
            normal[y, x, 0], normal[y, x, 1], normal[y, x, 2] = best[2], best[3], best[4]


@njit(cache=True, parallel=True)
def upsample_planes(depth, normal, cost, Kinv_low, Kinv_full, out_depth, out_normal, out_cost):
    """Full-resolution maps from low-resolution planes: each pixel takes the plane of the nearest
    low-resolution pixel and intersects its own ray with it (slanted surfaces stay smooth)."""
    h, w = depth.shape
    Hf, Wf = out_depth.shape
    sx, sy = w / Wf, h / Hf
    for Y in prange(Hf):
        for X in range(Wf):
            xl = min(max(int(np.floor((X + 0.5) * sx)), 0), w - 1)
            yl = min(max(int(np.floor((Y + 0.5) * sy)), 0), h - 1)
            d = depth[yl, xl]
            out_normal[Y, X, 0], out_normal[Y, X, 1], out_normal[Y, X, 2] = (
                normal[yl, xl, 0],
                normal[yl, xl, 1],
                normal[yl, xl, 2],
            )
            out_cost[Y, X] = cost[yl, xl]
            if not (d > 0):
                out_depth[Y, X] = 0.0
                continue
            dn = depth_on_plane(
                Kinv_low, xl, yl, d, normal[yl, xl, 0], normal[yl, xl, 1], normal[yl, xl, 2], Kinv_full, X, Y
            )
            # a grazing plane may run far off: fall back on the low-resolution depth
            out_depth[Y, X] = dn if (dn > 0 and abs(dn - d) < 0.05 * d) else d
