"""Plane-sweep depth for any calibrated views (Collins 1996).

Planes fronto-parallel to the reference camera are sampled uniformly in inverse
depth between near and far bounds (from the bounding box, or the sparse points).
For each plane every neighbour is warped into the reference view by the plane's
homography ``H = K_n (R_rel + t_rel e_z^T / z) K_r^-1`` (bilinear), a per-pixel cost
is aggregated over a window, and the neighbours' costs are combined: the plain sum,
or the sum of the best ``k`` of ``N`` (Kang, Szeliski & Chai 2001), which ignores
neighbours where the point is occluded. The depth is the winner-take-all plane,
refined to sub-plane precision by a parabola through the costs around it; the
confidence compares the best cost with the second-best minimum.

Costs (``cost=``): ``"sad"`` and ``"ssd"`` (colour differences, truncated),
``"zncc"`` (zero-mean normalised cross-correlation of grey windows, cost ``1 - ncc``),
``"variance"`` (variance of the reference and all warped views around their mean:
the sweep's mean composite / variance error image).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..dataset import Dataset
from ..errors import InputError
from ..memory import array_bytes, check_memory
from ..stereo.aggregate import box_sum
from .neighbors import depth_bounds, select_neighbors

COSTS = {"sad": 0, "ssd": 1, "zncc": 2, "variance": 3}
_INF = np.float32(1e30)


@njit(cache=True, inline="always")
def _sample(img, w, h, x, y, c):
    """Bilinear sample of channel c at (x, y); NaN outside the pixel extents."""
    if x < -0.5 or y < -0.5 or x > w - 0.5 or y > h - 0.5:
        return np.nan
    x0 = int(np.floor(x))
    y0 = int(np.floor(y))
    fx = x - x0
    fy = y - y0
    x1 = min(max(x0 + 1, 0), w - 1)
    y1 = min(max(y0 + 1, 0), h - 1)
    x0 = min(max(x0, 0), w - 1)
    y0 = min(max(y0, 0), h - 1)
    top = img[y0, x0, c] * (1 - fx) + img[y0, x1, c] * fx
    bot = img[y1, x0, c] * (1 - fx) + img[y1, x1, c] * fx
    return top * (1 - fy) + bot * fy


@njit(cache=True, parallel=True)
def sweep_cost_volume(ref, nbrs, nbr_wh, Hs, cost, radius, k_best, trunc, out):
    """Cost of every plane at every reference pixel into ``out`` (D, H, W).

    Parameters
    ----------
    ref : (H, W, 3) float32
    nbrs : (N, Hn, Wn, 3) float32, zero-padded neighbour images
    nbr_wh : (N, 2) int64 neighbour sizes (W, H)
    Hs : (D, N, 3, 3) float64 homographies, reference pixel -> neighbour pixel
    cost : int, see COSTS
    radius : int, aggregation window radius
    k_best : int, neighbours combined per pixel (best k of N)
    trunc : float, truncation of per-pixel colour differences
    """
    H, W = ref.shape[0], ref.shape[1]
    D, N = Hs.shape[0], Hs.shape[1]
    for d in prange(D):
        agg = np.empty((N, H, W), np.float32)
        c = np.zeros((H, W), np.float32)
        valid = np.zeros((H, W), np.float32)
        tmp = np.empty((H, W), np.float32)
        s_c = np.empty((H, W), np.float32)
        s_v = np.empty((H, W), np.float32)
        # Buffers of the other costs are allocated small (numba needs every variable defined on all paths).
        hv, wv = (H, W) if cost == 3 else (1, 1)
        m1 = np.zeros((hv, wv, 3), np.float32)
        m2 = np.zeros((hv, wv, 3), np.float32)
        cnt = np.zeros((hv, wv), np.float32)
        hz, wz = (H, W) if cost == 2 else (1, 1)
        sr = np.zeros((hz, wz), np.float32)
        sw = np.zeros((hz, wz), np.float32)
        srr = np.zeros((hz, wz), np.float32)
        sww = np.zeros((hz, wz), np.float32)
        srw = np.zeros((hz, wz), np.float32)
        for n in range(N):
            h = Hs[d, n]
            wn, hn = nbr_wh[n, 0], nbr_wh[n, 1]
            for y in range(H):
                for x in range(W):
                    zz = h[2, 0] * x + h[2, 1] * y + h[2, 2]
                    ok = zz > 0
                    if ok:
                        xn = (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / zz
                        yn = (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / zz
                        s0 = _sample(nbrs[n], wn, hn, xn, yn, 0)
                        ok = not np.isnan(s0)
                    if not ok:
                        c[y, x] = 0.0
                        valid[y, x] = 0.0
                        if cost == 2:
                            sr[y, x] = sw[y, x] = srr[y, x] = sww[y, x] = srw[y, x] = 0.0
                        continue
                    s1 = _sample(nbrs[n], wn, hn, xn, yn, 1)
                    s2 = _sample(nbrs[n], wn, hn, xn, yn, 2)
                    valid[y, x] = 1.0
                    r0, r1, r2 = ref[y, x, 0], ref[y, x, 1], ref[y, x, 2]
                    if cost == 0:
                        c[y, x] = min((abs(r0 - s0) + abs(r1 - s1) + abs(r2 - s2)) / 3.0, trunc)
                    elif cost == 1:
                        c[y, x] = min(((r0 - s0) ** 2 + (r1 - s1) ** 2 + (r2 - s2) ** 2) / 3.0, trunc * trunc)
                    elif cost == 2:
                        gr = (r0 + r1 + r2) / 3.0
                        gw = (s0 + s1 + s2) / 3.0
                        sr[y, x] = gr
                        sw[y, x] = gw
                        srr[y, x] = gr * gr
                        sww[y, x] = gw * gw
                        srw[y, x] = gr * gw
                    else:
                        m1[y, x, 0] += s0
                        m1[y, x, 1] += s1
                        m1[y, x, 2] += s2
                        m2[y, x, 0] += s0 * s0
                        m2[y, x, 1] += s1 * s1
                        m2[y, x, 2] += s2 * s2
                        cnt[y, x] += 1.0
            if cost == 3:
                continue
            box_sum(valid, radius, s_v, tmp)
            area = (2 * radius + 1) ** 2
            if cost == 2:
                box_sum(sr, radius, sr, tmp)
                box_sum(sw, radius, sw, tmp)
                box_sum(srr, radius, srr, tmp)
                box_sum(sww, radius, sww, tmp)
                box_sum(srw, radius, srw, tmp)
                for y in range(H):
                    for x in range(W):
                        nv = s_v[y, x]
                        if nv < 0.5 * area:
                            agg[n, y, x] = _INF
                            continue
                        mr = sr[y, x] / nv
                        mw = sw[y, x] / nv
                        vr = srr[y, x] / nv - mr * mr
                        vw = sww[y, x] / nv - mw * mw
                        cv = srw[y, x] / nv - mr * mw
                        den = np.sqrt(max(vr, 1e-6) * max(vw, 1e-6))
                        agg[n, y, x] = 1.0 - cv / den
            else:
                box_sum(c, radius, s_c, tmp)
                for y in range(H):
                    for x in range(W):
                        nv = s_v[y, x]
                        agg[n, y, x] = s_c[y, x] / nv if nv >= 0.5 * area else _INF
        if cost == 3:
            for y in range(H):
                for x in range(W):
                    n1 = cnt[y, x] + 1.0
                    if cnt[y, x] < 1:
                        c[y, x] = 1.0
                        continue
                    v = 0.0
                    for ch in range(3):
                        mu = (m1[y, x, ch] + ref[y, x, ch]) / n1
                        v += (m2[y, x, ch] + ref[y, x, ch] ** 2) / n1 - mu * mu
                    c[y, x] = max(v / 3.0, 0.0)
            box_sum(c, radius, s_c, tmp)
            area = (2 * radius + 1) ** 2
            for y in range(H):
                for x in range(W):
                    out[d, y, x] = s_c[y, x] / area
            continue
        # best k of N per pixel
        kk = min(k_best, N)
        best = np.empty(kk, np.float32)
        for y in range(H):
            for x in range(W):
                for t in range(kk):
                    best[t] = _INF
                for n in range(N):
                    v = agg[n, y, x]
                    if v < best[kk - 1]:
                        t = kk - 1
                        while t > 0 and best[t - 1] > v:
                            best[t] = best[t - 1]
                            t -= 1
                        best[t] = v
                s = 0.0
                m = 0
                for t in range(kk):
                    if best[t] < _INF:
                        s += best[t]
                        m += 1
                out[d, y, x] = s / m if m > 0 else _INF


@njit(cache=True, parallel=True)
def wta_subpixel(vol, inv_near, inv_far, depth, conf):
    """Winner-take-all over planes with parabola refinement (in inverse depth) and a peak-ratio confidence."""
    D, H, W = vol.shape
    step = (inv_far - inv_near) / (D - 1) if D > 1 else 0.0
    for y in prange(H):
        for x in range(W):
            b = -1
            cb = _INF
            for d in range(D):
                v = vol[d, y, x]
                if v < cb:
                    cb = v
                    b = d
            if b < 0 or cb >= _INF:
                depth[y, x] = 0.0
                conf[y, x] = 0.0
                continue
            off = 0.0
            if 0 < b < D - 1:
                c0 = vol[b - 1, y, x]
                c2 = vol[b + 1, y, x]
                den = c0 - 2 * cb + c2
                if den > 0 and c0 < _INF and c2 < _INF:
                    off = 0.5 * (c0 - c2) / den
                    off = min(max(off, -0.5), 0.5)
            inv = inv_near + (b + off) * step
            depth[y, x] = 1.0 / inv if inv > 0 else 0.0
            # second-best local minimum away from the winner
            c2nd = _INF
            for d in range(D):
                if abs(d - b) > 1:
                    v = vol[d, y, x]
                    if v < c2nd and (d == 0 or v <= vol[d - 1, y, x]) and (d == D - 1 or v <= vol[d + 1, y, x]):
                        c2nd = v
            if c2nd >= _INF:
                conf[y, x] = 1.0 if b > 0 and b < D - 1 else 0.0
            else:
                conf[y, x] = min(max(1.0 - (cb + 1e-6) / (c2nd + 1e-6), 0.0), 1.0)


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


def plane_sweep(
    ds: Dataset,
    ref: int | str = 0,
    neighbors: int | list[int] = 4,
    planes: int = 128,
    *,
    cost: str = "sad",
    window: int = 5,
    k_best: int | None = None,
    depth_range: tuple[float, float] | None = None,
    use_mask: bool = True,
    return_confidence: bool = False,
):
    """Depth map of one view by a plane sweep through the others.

    Parameters
    ----------
    ds : Dataset
    ref : int or str
        Reference view (index or name).
    neighbors : int or list of int
        How many neighbour views to pick (:func:`select_neighbors`), or their indices.
    planes : int
        Number of fronto-parallel planes, uniform in inverse depth.
    cost : {"sad", "ssd", "zncc", "variance"}
    window : int
        Aggregation window side (odd, pixels).
    k_best : int, optional
        Combine the best ``k`` neighbour costs per pixel (occlusion-robust); default half the neighbours
        (at least 1). ``k_best = N`` is the plain sum.
    depth_range : (near, far), optional
        Default from the bounding box.
    use_mask : bool
        Where the reference view has a mask, pixels outside it get no depth.
    return_confidence : bool
        Also return the confidence map in [0, 1].

    Returns
    -------
    depth : (H, W) float32, 0 where unknown
    conf : (H, W) float32, with ``return_confidence``

    References
    ----------
    R. T. Collins, "A Space-Sweep Approach to True Multi-Image Matching", CVPR 1996.
    S. B. Kang, R. Szeliski and J. Chai, "Handling Occlusions in Dense Multi-view Stereo", CVPR 2001.
    """
    if cost not in COSTS:
        raise InputError(f"unknown cost {cost!r}; choose one of {', '.join(COSTS)}")
    if not isinstance(planes, int | np.integer) or planes < 2:
        raise InputError(f"planes must be an integer >= 2 (got {planes!r})")
    if window < 1 or window % 2 == 0:
        raise InputError(f"window must be an odd positive number of pixels (got {window})")
    r = ds.view_index(ref)
    nbr = select_neighbors(ds, r, neighbors) if isinstance(neighbors, int | np.integer) else list(neighbors)
    if not nbr:
        raise InputError(f"view {ds.views[r].name}: no neighbour view with a usable baseline and angle")
    near, far = depth_range if depth_range is not None else depth_bounds(ds, r)
    if not 0 < near < far:
        raise InputError(f"depth range must satisfy 0 < near < far (got {near}, {far})")
    rv = ds.views[r]
    H, W = rv.camera.height, rv.camera.width
    check_memory(
        array_bytes((planes, H, W), np.float32) + 2 * array_bytes((len(nbr) + 6, H, W), np.float32),
        f"plane-sweep cost volume {planes}x{W}x{H}",
        "use fewer planes or smaller images",
    )
    inv = np.linspace(1.0 / near, 1.0 / far, planes)
    Hs = plane_homographies(rv.camera, [ds.views[i].camera for i in nbr], 1.0 / inv)
    hn = max(ds.views[i].camera.height for i in nbr)
    wn = max(ds.views[i].camera.width for i in nbr)
    imgs = np.zeros((len(nbr), hn, wn, 3), np.float32)
    wh = np.zeros((len(nbr), 2), np.int64)
    for j, i in enumerate(nbr):
        v = ds.views[i]
        imgs[j, : v.camera.height, : v.camera.width] = v.image
        wh[j] = (v.camera.width, v.camera.height)
    k = max(1, len(nbr) // 2) if k_best is None else int(k_best)
    vol = np.empty((planes, H, W), np.float32)
    sweep_cost_volume(np.ascontiguousarray(rv.image), imgs, wh, Hs, COSTS[cost], window // 2, k, 0.25, vol)
    depth = np.zeros((H, W), np.float32)
    conf = np.zeros((H, W), np.float32)
    wta_subpixel(vol, float(inv[0]), float(inv[-1]), depth, conf)
    if use_mask and rv.mask is not None:
        depth[~rv.mask] = 0
        conf[~rv.mask] = 0
    return (depth, conf) if return_confidence else depth
