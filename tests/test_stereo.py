import subprocess
import sys

import numpy as np
import pytest
from conftest import need_data, scene_set_args
from PIL import Image

import mvrecon as mv
from mvrecon.errors import InputError
from mvrecon.evaluate.stereo import nonoccluded_mask, read_ground_truth, stereo_metrics
from mvrecon.io.images import read_pfm, write_pfm
from mvrecon.scenes import build_scene, random_dot_pair
from mvrecon.stereo import depth_from_disparity, match, rectify, warp_image
from mvrecon.stereo.aggregate import box_volume_into
from mvrecon.stereo.block import block_match, block_match_census
from mvrecon.stereo.cost import COSTS, census_transform, cost_volume, quantized_cost_volume
from mvrecon.stereo.refine import wta_sum
from mvrecon.stereo.sgm import p2_table, path_directions, sgm_aggregate


@pytest.fixture(scope="module")
def dots():
    left, right, dl, dr, cams = random_dot_pair(seed=3)
    return left, right, dl


@pytest.mark.parametrize("method", ["bm", "dp", "sgm"])
def test_random_dot_stereogram_recovered(dots, method):
    left, right, gt = dots
    d = match(left, right, 20, method)
    vis = nonoccluded_mask(gt) & np.isfinite(d)
    vis[:, :20] = False
    err = np.abs(d - gt)[vis]
    # integer disparities of a binary random-dot pair: nearly every visible pixel within half a pixel
    assert (err <= 0.5).mean() > 0.97, (method, (err <= 0.5).mean())
    assert np.isfinite(d)[nonoccluded_mask(gt)].mean() > 0.85


def test_left_right_check_marks_the_occluded_strip(dots):
    left, right, gt = dots
    d = match(left, right, 20, "sgm", speckle_size=0)
    occluded = ~nonoccluded_mask(gt)
    occluded[:, :20] = False
    # the background strip left of the square, hidden in the right view, is rejected
    assert (~np.isfinite(d[occluded])).mean() > 0.8
    dense = match(left, right, 20, "sgm", fill_holes=True)
    assert np.isfinite(dense).all()
    # holes filled from the background side: the strip takes the background disparity
    assert np.median(dense[occluded]) == pytest.approx(4, abs=0.5)


@pytest.fixture(scope="module")
def cake_pair():
    ds, _ = build_scene("cake-stereo")
    st = ds.views
    f = st[0].camera.K[0, 0]
    B = np.linalg.norm(st[1].camera.center - st[0].camera.center)
    gt = np.where(st[0].depth > 0, f * B / np.maximum(st[0].depth, 1e-9), 0).astype(np.float32)
    return st[0].image, st[1].image, gt


# bad > 1 over non-occluded pixels, measured 1.2 / 0.4 / 0.2 %
@pytest.mark.parametrize("method, limit", [("bm", 3.0), ("dp", 1.5), ("sgm", 1.0)])
def test_wedding_cake_pair(cake_pair, method, limit):
    left, right, gt = cake_pair
    d = match(left, right, int(np.ceil(gt.max())) + 4, method, fill_holes=True)
    m = stereo_metrics(d, gt)
    assert m["bad1_nonocc"] < limit, m


def test_subpixel_refinement_on_a_slanted_plane():
    rng = np.random.default_rng(0)
    H, W = 60, 200
    tex = rng.random((H, W + 40)).astype(np.float32)
    from scipy.ndimage import gaussian_filter

    tex = gaussian_filter(tex, 1.0)
    xs = np.arange(W, dtype=float)
    disp = 5 + 6 * xs / W  # slanted: disparity grows along x
    left = np.stack([np.interp(xs + 20, np.arange(W + 40), tex[y]) for y in range(H)]).astype(np.float32)
    right = np.stack([np.interp(xs + 20 + np.interp(xs, xs - disp, disp), np.arange(W + 40), tex[y]) for y in range(H)])
    gt = np.tile(disp, (H, 1)).astype(np.float32)
    C8, _ = quantized_cost_volume(left, right, 16, "ad")
    S = box_volume_into(C8, 3, np.empty(C8.shape, np.uint16))[None]
    d_int = wta_sum(S, np.float32(1.0), False)[0]
    d_sub = wta_sum(S, np.float32(1.0), True)[0]
    inner = np.s_[5:-5, 30:-10]
    e_int = np.abs(d_int - gt)[inner].mean()
    e_sub = np.abs(d_sub - gt)[inner].mean()
    assert e_sub < 0.6 * e_int, (e_sub, e_int)


def _sgm_reference(C, g8, P1, lut, dirs):
    """Slow SGM: every path walked pixel by pixel with numpy, integer arithmetic."""
    H, W, D = C.shape
    total = np.zeros((H, W, D), np.int64)
    for dy, dx in dirs:
        Lr = np.zeros((H, W, D), np.int64)
        ys = range(H) if dy >= 0 else range(H - 1, -1, -1)
        xs = list(range(W)) if (dx > 0 or (dx == 0 and dy >= 0)) else list(range(W - 1, -1, -1))
        if dx < 0:
            xs = list(range(W - 1, -1, -1))
        for y in ys:
            for x in xs:
                yp, xp = y - dy, x - dx
                c = C[y, x].astype(np.int64)
                if not (0 <= yp < H and 0 <= xp < W):
                    Lr[y, x] = c
                    continue
                p = Lr[yp, xp]
                m = p.min()
                p2 = int(lut[abs(int(g8[y, x]) - int(g8[yp, xp]))])
                big = 1 << 40
                cand = np.minimum.reduce([p, np.r_[big, p[:-1]] + P1, np.r_[p[1:], big] + P1, np.full(D, m + p2)])
                Lr[y, x] = c + cand - m
        total += Lr
    return total


@pytest.mark.parametrize("paths", [8, 16])
def test_census_and_sgm_kernels_against_numpy(paths):
    rng = np.random.default_rng(1)
    img = rng.random((12, 15)).astype(np.float32)
    c = census_transform(img, 1, 1)
    for y, x in ((5, 7), (0, 0), (11, 14)):
        bits = []
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if (dy, dx) != (0, 0):
                    yy, xx = min(max(y + dy, 0), 11), min(max(x + dx, 0), 14)
                    bits.append(int(img[yy, xx] < img[y, x]))
        assert int(c[y, x]) == int("".join(map(str, bits)), 2)
    C = rng.integers(0, 300, (9, 11, 6)).astype(np.uint16)
    guide = rng.random((9, 11)).astype(np.float32)
    S = sgm_aggregate(C, guide, 20, 90, 0.05, paths)
    assert S.shape == (2, 9, 11, 6) and S.dtype == np.uint16
    down, up = path_directions(paths)
    g8 = np.rint(guide * 255).astype(np.int32)
    lut = p2_table(20, 90, 0.05)
    assert lut[0] == 90 and lut[255] == 20  # P2 falls across intensity steps, not below P1
    assert np.array_equal(S[0], _sgm_reference(C, g8, 20, lut, down))
    assert np.array_equal(S[1], _sgm_reference(C, g8, 20, lut, up))
    with pytest.raises(InputError, match="overflow"):
        sgm_aggregate(np.full((3, 3, 4), 60000, np.uint16), guide[:3, :3], 1, 2, 0.05, paths)
    # reused scratch rows: the sentinels around the path costs depend on P1 and are set on every call
    kept: dict = {}

    def alloc(name, shape, dtype):
        if name not in kept:
            kept[name] = np.empty(shape, dtype)
        return kept[name]

    for p1 in (20, 3, 40):
        lut = p2_table(p1, 90, 0.05)
        again = sgm_aggregate(C, guide, p1, 90, 0.05, paths, alloc=alloc)
        assert np.array_equal(again[0], _sgm_reference(C, g8, p1, lut, down))


def test_integer_costs_follow_the_float_costs():
    rng = np.random.default_rng(4)
    left, right = rng.random((20, 40)).astype(np.float32), rng.random((20, 40)).astype(np.float32)
    for cost in COSTS:
        f = cost_volume(left, right, 8, cost)
        q, unit = quantized_cost_volume(left, right, 8, cost)
        assert q.dtype == np.uint8
        # one step is at most half a quantum away (the ad-census tables round each of their two terms)
        assert np.abs(q / unit - f).max() <= 1.0 / unit + 1e-6, cost


def test_block_and_window_sums_against_numpy():
    rng = np.random.default_rng(5)
    C = rng.integers(0, 255, (13, 17, 5)).astype(np.uint8)
    r = 2
    pad = np.pad(C.astype(np.int64), ((r, r), (r, r), (0, 0)))
    ref = sum(pad[dy : dy + 13, dx : dx + 17] for dy in range(2 * r + 1) for dx in range(2 * r + 1))
    assert np.array_equal(box_volume_into(C, r, np.empty(C.shape, np.uint16)), ref)
    dl, dr = block_match(C, r, 1.0, subpixel=False)
    assert np.array_equal(dl, np.argmin(ref, axis=2))
    # right image: each left winner claims the right pixel x - d, the cheapest claim wins
    expect = np.full((13, 17), np.inf)
    cost = np.full((13, 17), np.inf)
    win = np.argmin(ref, axis=2)
    for y in range(13):
        for x in range(17):
            t, c = x - win[y, x], ref[y, x, win[y, x]]
            if t >= 0 and (c, win[y, x]) < (cost[y, t], expect[y, t]):
                cost[y, t], expect[y, t] = c, win[y, x]
    assert np.array_equal(dr, expect)
    # the census matcher without a volume equals block matching of the census volume
    L, R = rng.random((13, 40)).astype(np.float32), rng.random((13, 40)).astype(np.float32)
    cv, _ = quantized_cost_volume(L, R, 6, "census")
    a = block_match(cv, 2, 0.9)
    b = block_match_census(census_transform(L, 3, 3), census_transform(R, 3, 3), 6, 2, 0.9)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # 16-bit sums: windows wider than 15 and non-uint16 parts are refused
    with pytest.raises(InputError, match="16-bit"):
        block_match(cv, 8, 0.9)
    with pytest.raises(InputError, match="16-bit"):
        box_volume_into(cv, 8, np.empty(cv.shape, np.uint16))
    with pytest.raises(InputError, match="uint16"):
        wta_sum(cv[None].astype(np.float32), 0.9)


def test_rectification_makes_epipolar_lines_horizontal():
    cl = mv.Camera.look_at([0, -3, 0.2], [0, 0, 0], width=200, height=150, fov_deg=40)
    cr = mv.Camera.look_at([0.4, -2.9, 0.35], [0.1, 0, 0.05], width=200, height=150, fov_deg=45)
    rect = rectify(cl, cr)
    rng = np.random.default_rng(2)
    X = rng.uniform(-0.5, 0.5, (50, 3))
    ul, _ = rect.left.project(X)
    ur, _ = rect.right.project(X)
    assert np.abs(ul[:, 1] - ur[:, 1]).max() < 1e-6
    assert np.all(ul[:, 0] - ur[:, 0] > 0)  # positive disparity: the right camera is to the right
    # the homographies map original projections to rectified ones
    ol, _ = cl.project(X)
    p = rect.H_left @ np.vstack([ol.T, np.ones(len(ol))])
    assert np.allclose((p[:2] / p[2]).T, ul, atol=1e-6)
    img = np.random.default_rng(0).random((150, 200)).astype(np.float32)
    assert warp_image(img, rect.H_left, 200, 150).shape == (150, 200)
    # depth from disparity: Z = f B / (d + doffs)
    d = (ul[:, 0] - ur[:, 0]).astype(np.float32)
    z = depth_from_disparity(d, rect.left.K[0, 0], rect.baseline)
    assert np.allclose(z, rect.left.project(X)[1], rtol=1e-6)


def test_pfm_round_trip(tmp_path):
    a = np.random.default_rng(0).random((7, 9)).astype(np.float32)
    a[0, 0] = np.inf
    write_pfm(tmp_path / "a.pfm", a)
    assert np.array_equal(read_pfm(tmp_path / "a.pfm"), a)
    rgb = np.random.default_rng(1).random((4, 5, 3)).astype(np.float32)
    write_pfm(tmp_path / "b.pfm", rgb)
    assert np.array_equal(read_pfm(tmp_path / "b.pfm"), rgb)
    # big-endian files (positive scale) read too, rows bottom-up
    (tmp_path / "c.pfm").write_bytes(b"Pf\n2 2\n1.0\n" + np.array([[3, 4], [1, 2]], ">f4").tobytes())
    assert np.array_equal(read_pfm(tmp_path / "c.pfm"), [[1, 2], [3, 4]])


def test_match_errors():
    a = np.zeros((10, 20), np.float32)
    with pytest.raises(mv.InputError, match="differ in size"):
        match(a, np.zeros((10, 21), np.float32), 4)
    with pytest.raises(mv.InputError, match="positive integer"):
        match(a, a, 0)
    with pytest.raises(mv.InputError, match="not smaller than the image width"):
        match(a, a, 20)
    with pytest.raises(mv.InputError, match="unknown stereo method"):
        match(a, a, 4, "gc")


# the targets (bad > 1, non-occluded, dense); measured 6.34 / 3.05 with integer costs,
# which make the result the same on every machine
@pytest.mark.parametrize("name,limit", [("teddy", 6.5), ("cones", 3.5)])
def test_middlebury_2003_sgm(name, limit):
    root = need_data(f"middlebury-stereo/{name}")
    L = np.asarray(Image.open(root / "im2.png"))
    R = np.asarray(Image.open(root / "im6.png"))
    gt = read_ground_truth(root / "disp2.png", 4)
    d = match(L, R, 64, "sgm", fill_holes=True)
    m = stereo_metrics(d, gt)
    assert m["bad1_nonocc"] < limit, m


def test_cli_stereo_writes_pfm_and_png(tmp_path, dots):
    left, right, gt = dots
    Image.fromarray((left * 255).astype(np.uint8)).save(tmp_path / "l.png")
    Image.fromarray((right * 255).astype(np.uint8)).save(tmp_path / "r.png")
    out = tmp_path / "d.pfm"
    base = [sys.executable, "-m", "mvrecon.cli", "stereo", str(tmp_path / "l.png"), str(tmp_path / "r.png")]
    r = subprocess.run([*base, "--max-disp", "20", "-o", str(out), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.is_file() and out.with_suffix(".png").is_file()
    d = read_pfm(out)
    assert (np.abs(d - gt)[np.isfinite(d)] <= 0.5).mean() > 0.9
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "small.png")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "mvrecon.cli",
            "stereo",
            str(tmp_path / "l.png"),
            str(tmp_path / "small.png"),
            "--max-disp",
            "8",
            "-o",
            str(tmp_path / "x.pfm"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "equal sizes" in r.stderr and not (tmp_path / "x.pfm").exists()


def test_cli_stereo_pair_of_calibrated_views(tmp_path):
    base = [sys.executable, "-m", "mvrecon.cli"]
    d = tmp_path / "cs"
    r = subprocess.run(
        [
            *base,
            "scene",
            "cake-stereo",
            "-o",
            str(d),
            "--quiet",
            *scene_set_args({"rig.width": 160, "rig.height": 120, "object.mesh_spacing": 0.01}),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [
            *base,
            "stereo",
            "--pair",
            str(d),
            "0",
            "1",
            "--max-disp",
            "32",
            "--fill-holes",
            "-o",
            str(tmp_path / "d.pfm"),
            "--depth",
            str(tmp_path / "z.pfm"),
            "--points",
            str(tmp_path / "p.ply"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    gt = mv.load(d).views[0].depth
    z = read_pfm(tmp_path / "z.pfm")
    m = (gt > 0) & (z > 0)
    assert m.mean() > 0.7
    assert (np.abs(z - gt)[m] / gt[m] < 0.02).mean() > 0.9
    import trimesh

    assert len(trimesh.load(tmp_path / "p.ply").vertices) > 5000


def test_difference_of_boxes_prefilter_cancels_a_brightness_change(dots):
    from mvrecon.stereo.cost import dob_prefilter

    left, right, gt = dots
    # band-pass: a brightness offset between the cameras disappears, a gain only scales the result
    a = dob_prefilter(right)
    assert np.allclose(dob_prefilter(right + 0.3), a, atol=1e-5)
    assert np.allclose(dob_prefilter(0.5 * right), 0.5 * a, atol=1e-5)
    # and matching on the filtered pair still recovers the stereogram under such a change
    d = match(left, np.clip(0.6 * right + 0.3, 0, 1), 20, "bm", cost="sd", prefilter=True)
    vis = nonoccluded_mask(gt)
    vis[:, :20] = False
    assert (np.abs(d - gt)[vis] <= 0.5).mean() > 0.95


def test_median3_against_scipy():
    from scipy.ndimage import median_filter

    from mvrecon.stereo.refine import median3

    rng = np.random.default_rng(6)
    for shape in ((7, 9), (1, 5), (5, 1), (2, 2)):
        a = rng.random(shape).astype(np.float32)
        a[rng.random(shape) < 0.2] = np.inf
        assert np.array_equal(median3(a), median_filter(a, size=3, mode="nearest")), shape


def test_shiftable_windows_stop_foreground_fattening():
    from scipy.ndimage import binary_dilation, minimum_filter

    from mvrecon.stereo.aggregate import shiftable_windows

    S = np.random.default_rng(7).integers(0, 999, (9, 12, 4)).astype(np.uint16)
    assert np.array_equal(shiftable_windows(S, 2), minimum_filter(S, size=(5, 5, 1), mode="nearest"))
    for seed in (3, 4):
        left, right, gt, _, _ = random_dot_pair(seed=seed)
        fg = gt > 8
        near = binary_dilation(fg, iterations=4) & ~fg & nonoccluded_mask(gt)  # background beside the square
        near[:, :20] = False
        fattened = []
        for aggregation in ("box", "shiftable"):
            d = match(left, right, 20, "bm", cost="ad", aggregation=aggregation, lr_tol=0, uniqueness=1, speckle_size=0)
            fattened.append((np.abs(d - gt.max()) < 1.5)[near].mean())
            assert (np.abs(d - gt) <= 0.5)[nonoccluded_mask(gt)].mean() > 0.97
        # centred 9x9 windows drag the square's disparity onto the background next to it
        assert fattened[0] > 0.01 and fattened[1] < 0.2 * fattened[0], fattened


def test_curvature_check_rejects_textureless_pixels():
    rng = np.random.default_rng(8)
    H, W, d = 60, 160, 6
    scene = rng.random((H, W + d)).astype(np.float32)
    scene[15:45, 40:120] = 0.5  # a flat patch: every disparity matches equally well
    left, right = scene[:, :W], scene[:, d:]  # left x shows what right x - d shows
    # left pixels whose windows (census + box: 7 px) see only the patch at every disparity
    flat = np.zeros((H, W), bool)
    flat[23:37, 58:104] = True
    plain = match(left, right, 16, "bm", lr_tol=0, uniqueness=1, speckle_size=0)
    checked = match(left, right, 16, "bm", lr_tol=0, uniqueness=1, speckle_size=0, curvature=0.05)
    textured = np.ones((H, W), bool)
    textured[7:53, 12:140] = False
    textured[:, :20] = False
    assert np.isfinite(plain[flat]).all()
    assert (~np.isfinite(checked[flat])).mean() > 0.9
    assert np.isfinite(checked[textured]).mean() > 0.95
    assert (np.abs(checked - d) <= 0.5)[textured].mean() > 0.95
    # SGM carries the surrounding disparity into the patch: its path costs have a sharp minimum there
    sgm = match(left, right, 16, "sgm", lr_tol=0, uniqueness=1, speckle_size=0, curvature=0.05)
    assert (np.abs(sgm - d) <= 0.5)[flat].mean() > 0.9


def test_stereo_matcher_reuses_buffers_with_the_same_result(dots, cake_pair):
    left, right, _ = dots
    m = mv.stereo.StereoMatcher(20, "sgm", fill_holes=True)
    first = m.compute(left, right)
    held = {k: v.ctypes.data for k, v in m._buffers.items()}
    assert {"costs", "windows", "paths", "sgm rows"} <= set(held)
    again = m.compute(left, right)
    assert {k: v.ctypes.data for k, v in m._buffers.items()} == held  # same memory, no new allocation
    assert np.array_equal(first, again) and np.array_equal(first, match(left, right, 20, "sgm", fill_holes=True))
    # another size: buffers replaced, result still that of a fresh call
    cl, cr, _ = cake_pair
    assert np.array_equal(m.compute(cl, cr), match(cl, cr, 20, "sgm", fill_holes=True))
    for method in ("bm", "dp"):
        opts = dict(cost="ad", aggregation="shiftable")
        mm = mv.stereo.StereoMatcher(20, method, **opts)
        assert np.array_equal(mm.compute(left, right), match(left, right, 20, method, **opts))
        assert np.array_equal(mm.compute(left, right), match(left, right, 20, method, **opts))


def test_guided_windows_against_numpy_and_at_a_depth_edge():
    from scipy.ndimage import binary_dilation, uniform_filter

    from mvrecon.stereo.aggregate import guided_windows

    rng = np.random.default_rng(9)
    C = rng.integers(0, 255, (14, 19, 3)).astype(np.uint8)
    guide = rng.random((14, 19)).astype(np.float32)
    r, eps = 2, 1e-3

    def mean(a):  # window means over the clipped windows
        k = 2 * r + 1
        return uniform_filter(a, k, mode="constant") / uniform_filter(np.ones_like(a), k, mode="constant")

    ref = np.empty(C.shape)
    for d in range(3):
        p = C[..., d].astype(np.float64)
        g = guide.astype(np.float64)
        a = (mean(g * p) - mean(g) * mean(p)) / (mean(g * g) - mean(g) ** 2 + eps)
        b = mean(p) - a * mean(g)
        ref[..., d] = (mean(a) * g + mean(b)) * (2 * r + 1) ** 2
    got = guided_windows(C, guide, r, eps)
    assert got.dtype == np.uint16 and np.abs(got - np.clip(ref, 0, None)).max() <= 1.0
    # a bright square in front of a dark background: box windows drag its disparity onto the
    # background beside it, windows that follow the grey edges do not
    H, W, x0, x1, y0, y1 = 100, 160, 60, 110, 30, 70
    bg = 0.45 * rng.random((H, W + 20)).astype(np.float32)
    fg = 0.55 + 0.45 * rng.random((H, 60)).astype(np.float32)
    left, right = bg[:, :W].copy(), bg[:, 4 : W + 4].copy()
    left[y0:y1, x0:x1] = fg[y0:y1, : x1 - x0]
    right[y0:y1, x0 - 12 : x1 - 12] = fg[y0:y1, : x1 - x0]
    square = np.zeros((H, W), bool)
    square[y0:y1, x0:x1] = True
    near = binary_dilation(square, iterations=4) & ~square
    near[:, x0 - 12 : x0] = False  # background hidden in the right view
    fattened = {}
    for aggregation in ("box", "guided"):
        d = match(left, right, 20, "bm", cost="ad", aggregation=aggregation, lr_tol=0, uniqueness=1, speckle_size=0)
        fattened[aggregation] = (np.abs(d - 12) < 1.5)[near].mean()
    assert fattened["box"] > 0.1 and fattened["guided"] < 0.3 * fattened["box"], fattened


@pytest.mark.parametrize("method", ["bm", "dp", "sgm"])
def test_tiny_disparity_ranges_and_options(method):
    a = np.random.default_rng(10).random((20, 30)).astype(np.float32)
    for aggregation in ("box", "shiftable", "guided"):
        for D in (1, 2, 3):
            d = match(a, a, D, method, aggregation=aggregation, curvature=0.1, fill_holes=True)
            assert np.isfinite(d).all() and np.all(np.abs(d) <= 0.5), (aggregation, D)  # same image: d = 0
    assert np.all(np.abs(match(a, a, 5, method, paths=16, window=1, fill_holes=True)) <= 0.5)
    with pytest.raises(mv.InputError, match="aggregation"):
        match(a, a, 4, method, aggregation="cross")


def test_match_options_validate_once_and_old_cost_names_are_aliases(dots):
    from dataclasses import fields

    from mvrecon.stereo import MatchOptions
    from mvrecon.stereo.cost import COSTS, STEREO_COSTS

    left, right, _ = dots
    # the sweep family's vocabulary: ad / sd are the old names of sad / ssd, with identical results
    for old, new in (("ad", "sad"), ("sd", "ssd")):
        assert old in COSTS and new in STEREO_COSTS
        for method in ("bm", "sgm"):
            assert np.array_equal(match(left, right, 20, method, cost=old), match(left, right, 20, method, cost=new))
    assert MatchOptions(cost="ad").cost == "sad"
    # one options object serves match and StereoMatcher; keywords replace its fields
    o = MatchOptions(max_disp=20, method="bm", cost="zncc", uniqueness=0.9)
    ref = match(left, right, 20, "bm", cost="zncc", uniqueness=0.9)
    assert np.array_equal(match(left, right, options=o), ref)
    assert np.array_equal(mv.stereo.StereoMatcher(options=o).compute(left, right), ref)
    assert np.array_equal(
        match(left, right, options=o, uniqueness=1.0), match(left, right, 20, "bm", cost="zncc", uniqueness=1.0)
    )
    assert np.array_equal(
        match(left, right, 20, "bm", options=MatchOptions(method="sgm", cost="zncc", uniqueness=0.9)), ref
    )
    for bad, message in (
        (dict(cost="mi"), "unknown cost 'mi'"),
        (dict(window=4), "odd"),
        (dict(window=17), "at most 15"),
        (dict(paths=4), "paths"),
        (dict(uniqueness=0), "uniqueness"),
        (dict(speckle_size=-1), "speckle_size"),
        (dict(max_disp=40000), "16-bit"),
        (dict(method="gc"), "unknown stereo method"),
    ):
        with pytest.raises(mv.InputError, match=message):
            MatchOptions(**bad)
    with pytest.raises(mv.InputError, match="window"):
        mv.stereo.StereoMatcher(20, "bm", window=2)  # refused when the matcher is made
    # every field documents itself for the command line
    assert all(f.metadata.get("help") for f in fields(MatchOptions))
