"""The sweep family's shared kernels (mvrecon.kernels) against slow numpy references."""

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

import mvrecon as mv
from mvrecon.kernels.costs import COST_CODES, INVALID, CostParams, best_k_mean, canonical_cost, census_transform
from mvrecon.kernels.sampling import bilinear_pixel
from mvrecon.kernels.sweep import _scratch, view_cost
from mvrecon.kernels.wta import wta_volume
from mvrecon.stereo.refine import subpixel_disparity, wta_sum


def _wta_reference(vol):
    """Slow winner-take-all + parabola + confidence (the definition in mvrecon.kernels.wta)."""
    D, H, W = vol.shape
    best = np.full((H, W), -1)
    off = np.zeros((H, W))
    conf = np.zeros((H, W), np.float32)
    for y in range(H):
        for x in range(W):
            c = vol[:, y, x].astype(np.float64)
            b = int(np.argmin(c))
            if c[b] >= INVALID:
                continue
            best[y, x] = b
            if 0 < b < D - 1 and c[b - 1] < INVALID and c[b + 1] < INVALID:
                den = c[b - 1] - 2 * c[b] + c[b + 1]
                off[y, x] = np.clip(0.5 * (c[b - 1] - c[b + 1]) / den, -0.5, 0.5) if den > 0 else 0.0
            peaks = [
                c[d]
                for d in range(D)
                if abs(d - b) > 1 and (d == 0 or c[d] <= c[d - 1]) and (d == D - 1 or c[d] <= c[d + 1])
            ]
            c2 = min(peaks, default=np.inf)
            if c2 >= INVALID:
                conf[y, x] = 1.0 if 0 < b < D - 1 else 0.0
            else:
                conf[y, x] = np.clip(1 - (c[b] + 1e-6) / (c2 + 1e-6), 0, 1)
    return best, off, conf


def test_wta_volume_against_numpy():
    rng = np.random.default_rng(0)
    vol = rng.random((12, 9, 11)).astype(np.float32)
    vol[:, 0, 0] = INVALID  # no valid hypothesis
    vol[3:, 1, 1] = np.inf  # np.inf counts as invalid too
    vol[:, 2, 2] = np.linspace(1, 0, 12)  # winner at the end of the range, no rival: confidence 0
    vol[:, 2, 3] = (np.arange(12) - 5.3) ** 2  # one convex valley: confidence 1
    vol[4, 3, 3] = vol[5, 3, 3] = -1  # a tie: the smaller index wins
    best, off, conf = np.empty((9, 11), np.int32), np.empty((9, 11)), np.empty((9, 11), np.float32)
    wta_volume(vol, best, off, conf)
    rb, ro, rc = _wta_reference(vol)
    assert np.array_equal(best, rb)
    assert np.allclose(off, ro, atol=1e-6)
    assert np.allclose(conf, rc, atol=1e-6)
    assert best[0, 0] == -1 and conf[0, 0] == 0 and conf[2, 2] == 0 and conf[2, 3] == 1 and best[3, 3] == 4
    assert off[2, 3] == pytest.approx(0.3, abs=1e-6)


def test_uniqueness_is_the_confidence_thresholded():
    """Two-view uniqueness rejects c1 > u * c2 with c2 the best cost more than one disparity away."""
    rng = np.random.default_rng(1)
    S = rng.integers(0, 4000, (1, 7, 30, 9)).astype(np.uint16)
    u = 0.7
    dl, _ = wta_sum(S, u, subpixel=False)
    c = S[0].astype(np.int64)
    b = np.argmin(c, axis=2)
    d = np.arange(9)
    c2 = np.where(np.abs(d - b[..., None]) > 1, c, 1 << 40).min(axis=2)
    c1 = np.take_along_axis(c, b[..., None], 2)[..., 0]
    keep = c1 <= np.float32(u) * c2
    assert 0.1 < keep.mean() < 0.9
    assert np.array_equal(np.isfinite(dl), keep)
    assert np.array_equal(dl[keep], b[keep])


def test_subpixel_disparity_against_numpy():
    rng = np.random.default_rng(2)
    C = rng.integers(0, 3000, (5, 8, 6)).astype(np.uint16)
    d = rng.integers(0, 6, (5, 8)).astype(np.int32)
    out = subpixel_disparity(C, d)
    c = C.astype(np.float64)
    for y in range(5):
        for x in range(8):
            b = d[y, x]
            expect = float(b)
            if 0 < b < 5:
                c0, c1, c2 = c[y, x, b - 1 : b + 2]
                den = c0 - 2 * c1 + c2
                expect += np.clip(0.5 * (c0 - c2) / den, -0.5, 0.5) if den > 0 else 0
            assert out[y, x] == pytest.approx(expect, abs=1e-5)


def test_best_k_mean_against_numpy():
    rng = np.random.default_rng(3)
    per = rng.random((5, 6, 7)).astype(np.float32)
    per[rng.random(per.shape) < 0.3] = INVALID
    per[:, 0, 0] = INVALID
    for k in (1, 2, 3, 5, 8):
        out = np.empty((6, 7), np.float32)
        best_k_mean(per, k, np.empty(k, np.float32), out)
        for y in range(6):
            for x in range(7):
                v = np.sort(per[:, y, x][per[:, y, x] < INVALID])[:k]
                expect = v.astype(np.float64).mean() if len(v) else INVALID
                assert out[y, x] == pytest.approx(expect, rel=1e-6), (k, y, x)


def test_bilinear_against_scipy():
    rng = np.random.default_rng(4)
    img = rng.random((20, 30, 3)).astype(np.float32)
    pts = rng.uniform(-1, 31, (200, 2))
    out = np.empty((1, 3))
    for x, y in pts:
        ok = bilinear_pixel(img, 30, 20, x, y, 0.5, out, 0)
        assert ok == (-0.5 <= x <= 29.5 and -0.5 <= y <= 19.5)
        if ok:
            ref = [map_coordinates(img[..., c], [[y], [x]], order=1, mode="nearest")[0] for c in range(3)]
            assert np.allclose(out[0], ref, atol=1e-5)
    assert not bilinear_pixel(img, 30, 20, -0.2, 3.0, 0.0, out, 0)  # margin 0: only between pixel centres


def _box(a, r):
    """Window sums over (2r+1)^2 windows clipped at the borders."""
    H, W = a.shape
    return np.array(
        [[a[max(y - r, 0) : y + r + 1, max(x - r, 0) : x + r + 1].sum() for x in range(W)] for y in range(H)]
    )


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the reference divides by empty windows
@pytest.mark.parametrize("cost", ["sad", "ssd", "zncc", "census"])
def test_view_cost_against_numpy(cost):
    rng = np.random.default_rng(5)
    H, W, r = 14, 17, 2
    ref = rng.random((H, W, 3)).astype(np.float32)
    img = np.clip(ref + rng.normal(0, 0.2, ref.shape), 0, 1).astype(np.float32)
    shift = 2.5  # the view seen through x' = x - shift: the left 2 columns and a half fall outside
    hom = np.array([[1.0, 0, -shift], [0, 1, 0], [0, 0, 1]])
    p = CostParams(COST_CODES[cost], r, 0.25, 0.5 * (2 * r + 1) ** 2)
    cr = census_transform(ref.mean(axis=2).astype(np.float32), 3, 3)
    out = np.empty((H, W), np.float32)
    view_cost(ref, cr, img, np.array([W, H]), hom, 0.0, _scratch(H, W, 3, p.cost), p, out)
    xs = np.arange(W) - shift
    v = np.broadcast_to(xs >= 0, (H, W))
    warped = np.stack(
        [
            map_coordinates(img[..., c], np.mgrid[0:H, 0:W] - np.array([0, shift])[:, None, None], order=1)
            for c in range(3)
        ],
        -1,
    )
    warped[~v] = 0
    grey_r, grey_w = ref.mean(axis=2), warped.mean(axis=2)
    nv = _box(v.astype(np.float64), r)
    if cost == "zncc":
        s1, s2, s11, s22, s12 = (
            _box(np.where(v, a, 0), r) / nv for a in (grey_r, grey_w, grey_r**2, grey_w**2, grey_r * grey_w)
        )
        var = np.maximum(s11 - s1**2, 1e-6) * np.maximum(s22 - s2**2, 1e-6)
        expect = 1 - (s12 - s1 * s2) / np.sqrt(var)
    else:
        if cost == "census":
            cw = census_transform(grey_w.astype(np.float32), 3, 3)
            bits = [bin(int(a) ^ int(b)).count("1") for a, b in zip(cr.ravel(), cw.ravel(), strict=True)]
            c = np.array(bits).reshape(H, W) / 48
        elif cost == "sad":
            c = np.minimum(np.abs(ref - warped).mean(axis=2), 0.25)
        else:
            c = np.minimum(((ref - warped) ** 2).mean(axis=2), 0.25**2)
        expect = _box(np.where(v, c, 0), r) / nv
    expect = np.where(nv >= p.min_valid, expect, INVALID)
    assert (out >= INVALID).any() and (out < INVALID).mean() > 0.5
    assert np.allclose(out, expect, rtol=1e-4, atol=1e-4), cost


def test_cost_vocabulary_and_aliases():
    assert canonical_cost("ad", ("sad", "ssd"), "x") == "sad" and canonical_cost("sd", ("sad", "ssd"), "x") == "ssd"
    with pytest.raises(mv.InputError, match="choose one of sad, ssd, ad, sd"):
        canonical_cost("mi", ("sad", "ssd"), "x")
    from mvrecon.mvs.plane_sweep import COSTS as SWEEP
    from mvrecon.stereo.cost import COSTS as STEREO
    from mvrecon.stereo.multibaseline import COSTS as BASELINE

    for name in ("sad", "ssd", "zncc", "census", "ad", "sd"):
        assert name in SWEEP and name in STEREO and name in BASELINE
