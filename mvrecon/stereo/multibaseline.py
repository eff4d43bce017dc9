"""Multiple-baseline stereo (Okutomi & Kanade 1993): SSSD in inverse depth.

For rectified views equally spaced along a baseline, the disparity of a point in
view ``j`` relative to the reference is ``d * b_j``, with ``b_j`` the baseline in
steps (negative before the reference) and ``d`` the disparity per step, which is
proportional to inverse depth. Summing the windowed SSD of all views as a function
of ``d`` (the SSSD) removes the ambiguity of any single baseline: repeated texture
that matches at a wrong disparity for one baseline does not for the others, while
the true minimum is shared. Short baselines keep the search unambiguous, long ones
make it precise, so the search runs at sub-pixel steps (a quarter pixel per step or
finer by default) with a parabola through the SSSD minimum.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import InputError
from ..memory import array_bytes, check_memory
from .aggregate import box_sum


@njit(cache=True, parallel=True)
def sssd_volume(images, ref, positions, disps, radius, k_best, out):
    """SSSD (D, H, W): windowed SSD at disparity ``d * b_j``, averaged over the best ``k_best`` views per pixel.

    ``k_best`` >= the number of other views gives Okutomi & Kanade's plain sum (as a mean).
    """
    V, H, W, C = images.shape
    D = disps.shape[0]
    for di in prange(D):
        d = disps[di]
        per = np.full((V, H, W), np.inf, np.float32)
        c = np.empty((H, W), np.float32)
        valid = np.empty((H, W), np.float32)
        tmp = np.empty((H, W), np.float32)
        sc = np.empty((H, W), np.float32)
        sv = np.empty((H, W), np.float32)
        for j in range(V):
            b = positions[j] - positions[ref]
            if b == 0:
                continue
            shift = d * b
            for y in range(H):
                for x in range(W):
                    xs = x - shift
                    if xs < 0 or xs > W - 1:
                        c[y, x] = 0.0
                        valid[y, x] = 0.0
                        continue
                    x0 = int(np.floor(xs))
                    f = xs - x0
                    x1 = min(x0 + 1, W - 1)
                    e = 0.0
                    for ch in range(C):
                        s = images[j, y, x0, ch] * (1 - f) + images[j, y, x1, ch] * f
                        e += (images[ref, y, x, ch] - s) ** 2
                    c[y, x] = e / C
                    valid[y, x] = 1.0
            box_sum(c, radius, sc, tmp)
            box_sum(valid, radius, sv, tmp)
            for y in range(H):
                for x in range(W):
                    if sv[y, x] > 0:
                        # mean over the valid part of the window, so border pixels are not favoured
                        per[j, y, x] = sc[y, x] / sv[y, x]
        best = np.empty(V, np.float32)
        for y in range(H):
            for x in range(W):
                n = 0
                for j in range(V):
                    if np.isfinite(per[j, y, x]):
                        best[n] = per[j, y, x]
                        n += 1
                if n == 0:
                    out[di, y, x] = np.inf
                    continue
                srt = np.sort(best[:n])
                k = min(k_best, n)
                out[di, y, x] = srt[:k].sum() / k


@njit(cache=True, parallel=True)
def argmin_subpixel(vol, disps, disp, conf):
    """Minimum over the first axis with a parabola through its neighbours; peak-ratio confidence."""
    D, H, W = vol.shape
    step = disps[1] - disps[0] if D > 1 else 1.0
    for y in prange(H):
        for x in range(W):
            b = 0
            cb = vol[0, y, x]
            for d in range(1, D):
                if vol[d, y, x] < cb:
                    cb = vol[d, y, x]
                    b = d
            if not np.isfinite(cb):
                disp[y, x] = np.inf
                conf[y, x] = 0.0
                continue
            off = 0.0
            if 0 < b < D - 1:
                c0, c2 = vol[b - 1, y, x], vol[b + 1, y, x]
                den = c0 - 2 * cb + c2
                if den > 0 and np.isfinite(c0) and np.isfinite(c2):
                    off = min(max(0.5 * (c0 - c2) / den, -0.5), 0.5)
            disp[y, x] = disps[b] + off * step
            c2nd = np.inf
            for d in range(D):
                if abs(d - b) > 2 and vol[d, y, x] < c2nd:
                    c2nd = vol[d, y, x]
            conf[y, x] = 0.0 if not np.isfinite(c2nd) else min(max(1 - (cb + 1e-6) / (c2nd + 1e-6), 0.0), 1.0)


def multi_baseline(
    images,
    ref: int = 0,
    max_disp: float = 16,
    *,
    positions=None,
    step: float = 0.25,
    window: int = 5,
    min_disp: float = 0.0,
    k_best: int | None = None,
    return_confidence: bool = False,
):
    """Disparity per baseline step of ``images[ref]`` by SSSD over all views.

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) arrays
        Rectified views along the baseline, in order, camera moving right.
    ref : int
        Reference view.
    max_disp : float
        Largest disparity per ONE baseline step (pixels).
    positions : sequence of float, optional
        Baseline position of each view in steps (default ``0, 1, 2, ...``).
    step : float
        Disparity sampling per baseline step (default a quarter pixel).
    window : int
        SSD window side (odd, pixels).
    k_best : int, optional
        Average only the ``k_best`` smallest per-view SSDs at each pixel (occlusion-robust,
        Kang, Szeliski & Chai 2001): default three quarters of the other views; ``len(images) - 1``
        gives Okutomi & Kanade's plain SSSD.

    Returns
    -------
    disp : (H, W) float32
        Disparity per baseline step; multiply by ``b`` for the disparity between views ``b`` steps apart.
    conf : (H, W) float32, with ``return_confidence``

    References
    ----------
    M. Okutomi and T. Kanade, "A Multiple-Baseline Stereo", PAMI 15(4), 1993.
    """
    imgs = [np.asarray(a, np.float32) for a in images]
    if len(imgs) < 2:
        raise InputError("multi_baseline needs at least two images")
    shapes = {a.shape for a in imgs}
    if len(shapes) != 1:
        raise InputError(f"multi_baseline: images differ in size ({sorted(shapes)})")
    stack = np.stack([a if a.ndim == 3 else a[..., None] for a in imgs])
    if stack.dtype != np.float32 or stack.max() > 1.5:
        stack = stack / 255.0
    if not 0 <= ref < len(imgs):
        raise InputError(f"ref must index the images (0..{len(imgs) - 1}), got {ref}")
    if not max_disp > min_disp:
        raise InputError(f"max_disp must be larger than min_disp (got {max_disp})")
    if not 0 < step <= 1:
        raise InputError(f"step must be in (0, 1] pixels (got {step})")
    if window < 1 or window % 2 == 0:
        raise InputError(f"window must be odd (got {window})")
    pos = np.arange(len(imgs), dtype=np.float64) if positions is None else np.asarray(positions, np.float64)
    if len(pos) != len(imgs):
        raise InputError("positions must give one baseline position per image")
    disps = np.arange(min_disp, max_disp + 1e-9, step)
    H, W = stack.shape[1:3]
    check_memory(
        array_bytes((len(disps), H, W), np.float32),
        f"SSSD volume {len(disps)}x{W}x{H}",
        "use a coarser step or a smaller max_disp",
    )
    vol = np.empty((len(disps), H, W), np.float32)
    k = max(1, int(np.ceil(0.75 * (len(imgs) - 1)))) if k_best is None else int(k_best)
    if k < 1:
        raise InputError(f"k_best must be >= 1 (got {k_best})")
    sssd_volume(np.ascontiguousarray(stack, np.float32), int(ref), pos, disps, window // 2, k, vol)
    disp = np.empty((H, W), np.float32)
    conf = np.empty((H, W), np.float32)
    argmin_subpixel(vol, disps, disp, conf)
    return (disp, conf) if return_confidence else disp
