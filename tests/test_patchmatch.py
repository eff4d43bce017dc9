"""PatchMatch MVS (mvrecon.mvs.patchmatch), its kernels against numpy references, and the fusion that
uses it (agreement filter, box margin of the TSDF, components, visual-hull trim, Poisson)."""

import numba
import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_erosion

import mvrecon as mv
from mvrecon.errors import InputError
from mvrecon.evaluate.surface import surface_metrics
from mvrecon.fusion.consistent import ConsistentFuseOptions, consistent_depths, hull_trim
from mvrecon.fusion.meshing import face_components, keep_components, largest_share, poisson_mesh
from mvrecon.fusion.tsdf import TSDFVolume
from mvrecon.mvs import patchmatch as P
from mvrecon.mvs import pm_kernels as K
from mvrecon.mvs.depthmaps import DepthResult
from mvrecon.mvs.filtering import agreement_and_witnesses, agreement_count
from mvrecon.scenes import Renderer, Surface, build_scene, line
from mvrecon.scenes.shapes import plane_mesh

FAST = dict(scale=1.0, iterations=4, window=11, window_step=2, hull_range=False)


def _plane_dataset(normal, views=5, w=96, h=72, seed=7):
    mesh = plane_mesh((0, 0, 0), normal, 6.0)
    r = Renderer([Surface(mesh, {"kind": "noise", "scale": 0.03, "seed": seed}, True)], supersample=2)
    cams = line(views, 0.15, 2.5, direction=(0, 1, 0), width=w, height=h, fov=40)
    vs = []
    for i, c in enumerate(cams):
        img, _, d = r.render(c)
        vs.append(mv.View(f"{i}.png", c, image=img, depth=d))
    return mv.Dataset(vs, bbox=([-1.5, -1.5, -1.5], [1.5, 1.5, 1.5]))


def _camera_normal(ds, i, normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    nc = ds.views[i].camera.R @ n
    return -nc if nc[2] > 0 else nc


@pytest.fixture(scope="module")
def slanted():
    normal = (1.2, -1.0, 0.4)  # about 55 degrees from the reference's viewing direction
    return _plane_dataset(normal), normal


def _inner(a, m=8):
    return a[m:-m, m:-m]


def test_slanted_plane_depth_and_normal_where_fronto_parallel_cannot(slanted):
    ds, normal = slanted
    gt = ds.views[2].depth
    # this plane's texture is white noise at the pixel scale, matched best with wide colour weights
    # (median depth error 0.23 % at sigma_color 0.1, 0.42 % at the default 0.03, chosen on photo-like scenes)
    d, n, c = P.patchmatch(ds, 2, [0, 1, 3, 4], sigma_color=0.1, **FAST)
    rel = _inner(np.abs(d - gt) / np.maximum(gt, 1e-6))
    ang = np.degrees(np.arccos(np.clip(n @ _camera_normal(ds, 2, normal), -1, 1)))
    # stated tolerances (a 55-degree slant, 96x72 pixels): median depth error 0.35 %, 88 % of the pixels
    # within 1 %; median normal error 8 degrees
    assert np.median(rel) < 0.0035, np.median(rel)
    assert (rel < 0.01).mean() > 0.88
    assert np.median(_inner(ang)) < 8.0, np.median(_inner(ang))
    assert d.dtype == np.float32 and n.shape == (*gt.shape, 3) and c.min() >= 0 and c.max() <= 1
    assert np.allclose(np.linalg.norm(n, axis=2), 1, atol=1e-4)
    df, nf, _ = P.patchmatch(ds, 2, [0, 1, 3, 4], fronto_parallel=True, sigma_color=0.1, **FAST)
    rel_f = _inner(np.abs(df - gt) / np.maximum(gt, 1e-6))
    # fronto-parallel windows on the same slant: about twice the depth error, and no normal
    assert np.median(rel_f) > 1.8 * np.median(rel), (np.median(rel_f), np.median(rel))
    assert (rel_f < 0.01).mean() < 0.8
    assert np.allclose(nf[..., 2], -1)


def test_full_resolution_iterations_recover_what_half_resolution_blurs(slanted):
    """At half resolution the plane's fine noise texture blurs; one full-resolution iteration from the
    half-resolution planes (``fine_iterations``) brings the depth error down (measured 0.50 % -> 0.32 %)."""
    ds, _ = slanted
    o = P.PatchMatchOptions(scale=0.5, iterations=3, geom_iterations=1, hull_range=False, sigma_color=0.1)
    coarse = P.patchmatch_all(ds, o, progress=False)
    fine = P.patchmatch_all(ds, P.PatchMatchOptions(**{**o.__dict__, "fine_iterations": 1}), progress=False)
    gt = ds.views[2].depth
    err = [np.median(_inner(np.abs(r.depths[2] - gt) / np.maximum(gt, 1e-6))) for r in (coarse, fine)]
    assert err[1] < 0.75 * err[0], err
    assert fine.options["fine_iterations"] == 1 and fine.depths[2].shape == gt.shape
    # without a coarser working scale there is nothing to refine: the same maps
    same = P.patchmatch_all(ds, P.PatchMatchOptions(**{**FAST, "iterations": 1, "fine_iterations": 1}), progress=False)
    base = P.patchmatch_all(ds, P.PatchMatchOptions(**{**FAST, "iterations": 1}), progress=False)
    assert all(np.array_equal(a, b) for a, b in zip(same.depths, base.depths, strict=True))
    with pytest.raises(InputError, match="fine_window"):
        P.PatchMatchOptions(fine_window=4)


def test_propagation_and_refinement_reduce_the_cost_monotonically(slanted):
    ds, _ = slanted
    o = P.PatchMatchOptions(**{**FAST, "iterations": 4})
    view = P._prepare(ds, 2, o)
    pb = P._problem(view, [P._prepare(ds, s, o) for s in (1, 3)], o)
    state, history = P._solve(pb, view, o)
    assert all(b <= a + 1e-9 for a, b in zip(history, history[1:], strict=False)), history
    assert history[-1] < 0.5 * history[0]
    # every pixel's cost is that of its final plane
    again = np.zeros_like(state.cost)
    K.evaluate(view.active, state.depth, state.normal, pb, (P._NO_GEO, 0.3, 3.0, False), 2, again)
    assert np.allclose(again, state.cost, atol=1e-5)


@pytest.mark.parametrize("adaptive", [True, False])
def test_adaptive_propagation_reaches_the_cheapest_plane_along_a_row(slanted, adaptive):
    """ACMH's sampling tries, per region, the plane of the region's cheapest pixel: a true plane 15 pixels
    along the row reaches a pixel whose neighbours all hold a wrong one; Gipuma's fixed neighbours at 1
    and 5 pixels do not reach it."""
    ds, normal = slanted
    o = P.PatchMatchOptions(**FAST, sigma_color=0.1)  # this plane's white-noise texture (see above)
    view = P._prepare(ds, 2, o)
    pb = P._problem(view, [P._prepare(ds, s, o) for s in (1, 3)], o)
    gt = ds.views[2].depth
    h, w = gt.shape
    depth = (gt * 1.1).astype(np.float32)  # everywhere a wrong fronto-parallel plane
    nmap = np.zeros((h, w, 3), np.float32)
    nmap[..., 2] = -1
    y, x, q = 36, 40, 55  # q - x = 15: the other colour, in the strip to the right
    depth[y, q], nmap[y, q] = gt[y, q], _camera_normal(ds, 2, normal)
    geo = (P._NO_GEO, 0.3, 3.0, False)
    cost = np.zeros((h, w), np.float32)
    K.evaluate(view.active, depth, nmap, pb, geo, 2, cost)
    assert cost[y, q] < cost[y, q - 2] - 0.1
    pattern = K.ADAPTIVE_PROPAGATION if adaptive else K.PROPAGATION
    before = cost[y, x]
    K.half_sweep((x + y) % 2, 1, 0, view.active, view.near, view.far, depth, nmap, cost, pb, geo, 2, False,
                 (1e-4, 1e-4), pattern)  # fmt: skip
    err = abs(depth[y, x] - gt[y, x]) / gt[y, x]
    if adaptive:
        assert err < 0.005 and cost[y, x] < before - 0.1, (err, cost[y, x], before)
    else:
        assert err > 0.05, err
    # the patterns: 8 regions, every offset a pixel of the other colour (odd sum), 7 + 11 per direction
    offs = K.ADAPTIVE_PROPAGATION.reshape(-1, 2)
    offs = offs[np.any(offs != 0, axis=1)]
    assert K.ADAPTIVE_PROPAGATION.shape[0] == 8 and len(offs) == 4 * (7 + 11) == len(np.unique(offs, axis=0))
    assert np.all(np.abs(offs).sum(1) % 2 == 1) and np.abs(offs).max() == 23
    assert sorted(map(tuple, K.PROPAGATION[:, 0])) == sorted([(0, -1), (0, 1), (-1, 0), (1, 0), (0, -5), (0, 5),
                                                               (-5, 0), (5, 0)])  # fmt: skip


def test_adaptive_propagation_is_the_option_that_switches_the_pattern(slanted):
    ds, _ = slanted
    runs = {}
    for adaptive in (True, False):
        o = P.PatchMatchOptions(**{**FAST, "iterations": 1}, adaptive_propagation=adaptive)
        view = P._prepare(ds, 2, o)
        runs[adaptive] = P._solve(P._problem(view, [P._prepare(ds, s, o) for s in (1, 3)], o), view, o)[1]
    # one iteration from the same random planes: the adaptive sampling reaches cheaper planes sooner
    assert runs[True][0] == runs[False][0] and runs[True][-1] < runs[False][-1], runs
    assert P.PatchMatchOptions().adaptive_propagation is True
    with pytest.raises(InputError, match="adaptive_propagation must be true or false"):
        P.PatchMatchOptions(adaptive_propagation="False")


def test_geometric_pass_removes_an_injected_outlier(slanted):
    ds, _ = slanted
    # this plane's white-noise texture is matched best with wide colour weights (see above): at the
    # default 0.03 only about 77 % of the photometric depths lie within 1 %, and the block recovers to that
    o = P.PatchMatchOptions(**FAST, sigma_color=0.1)
    views = [P._prepare(ds, i, o) for i in range(len(ds))]
    srcs = {i: [j for j in range(len(ds)) if j != i] for i in range(len(ds))}
    states = [P._solve(P._problem(views[i], [views[j] for j in srcs[i]], o), views[i], o)[0] for i in range(len(ds))]
    gt = ds.views[2].depth
    # inject an outlier: a block of view 2 moved 8 % away, fronto-parallel; a patch of repeated texture
    # or a specular highlight does this to a photometric match
    bad = states[2]
    blk = (slice(25, 45), slice(35, 60))
    bad.depth[blk] = gt[blk] * 1.08
    bad.normal[blk] = (0, 0, -1)
    pb = P._problem(views[2], [views[j] for j in srcs[2]], o)
    geo = [states[j].depth for j in srcs[2]]
    fixed, _ = P._solve(pb, views[2], o, init=bad, geo=geo, iterations=2)
    rel = np.abs(fixed.depth[blk] - gt[blk]) / gt[blk]
    assert (rel < 0.01).mean() > 0.97, (rel < 0.01).mean()  # measured 0.992 (Gipuma's propagation: 0.990)
    # and the geometric term is what refutes it: the outlier's own reprojection error is large
    X = views[2]
    err = K.geometric_error(pb.Kinv, pb.Ks[0], pb.Rs[0], pb.ts[0], geo[0], 96, 72, 47, 35, gt[35, 47] * 1.08, 3.0)
    assert err > 1.0 and X.active[35, 47]


def test_outlier_view_fails_the_agreement_filter(slanted):
    ds, _ = slanted
    # the filter under test, on good maps: this plane's pixel-scale white-noise texture is matched best
    # with wide colour weights (median depth error 0.23 % at sigma_color 0.1, 0.42 % at the default 0.03)
    res = P.patchmatch_all(ds, P.PatchMatchOptions(**FAST, geom_iterations=1, sigma_color=0.1), progress=False)
    gt = [v.depth for v in ds.views]
    res.depths[0] = (gt[0] * 1.05).astype(np.float32)  # a view whose depth is off everywhere
    res.neighbors = [[j for j in range(len(ds)) if j != i] for i in range(len(ds))]
    kept = consistent_depths(ds, res, ConsistentFuseOptions(min_conf=0.0))
    assert (kept[0] > 0).mean() < 0.02
    good = [(_inner(kept[i]) > 0).mean() for i in range(1, len(ds))]
    assert min(good) > 0.8, good
    for i in range(1, len(ds)):
        ok = _inner(kept[i]) > 0
        assert np.median(np.abs(_inner(kept[i])[ok] - _inner(gt[i])[ok]) / _inner(gt[i])[ok]) < 0.003


def test_determinism_seed_and_threads(slanted):
    ds, _ = slanted
    kw = dict(FAST, iterations=1)
    a = P.patchmatch(ds, 2, [1, 3], seed=3, **kw)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        b = P.patchmatch(ds, 2, [1, 3], seed=3, **kw)
    finally:
        numba.set_num_threads(threads)
    c = P.patchmatch(ds, 2, [1, 3], seed=4, **kw)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_options_are_validated():
    with pytest.raises(InputError, match="window"):
        P.PatchMatchOptions(window=4)
    with pytest.raises(InputError, match="scale"):
        P.PatchMatchOptions(scale=0)
    with pytest.raises(InputError, match="k_best"):
        P.PatchMatchOptions(k_best=0)
    with pytest.raises(InputError, match="unknown PatchMatch option 'planes'"):
        P._options(None, {"planes": 3})
    with pytest.raises(InputError, match="mesher"):
        ConsistentFuseOptions(mesher="marching")


# -- kernels against numpy references ------------------------------------------------------------


def _numpy_cost(ref, src, H, x, y, offsets, sc, ss):
    r0 = ref[y, x]
    wts, rv, sv = [], [], []
    for dx, dy in offsets:
        qx, qy = x + dx, y + dy
        if not (0 <= qx < ref.shape[1] and 0 <= qy < ref.shape[0]):
            continue
        h = H @ [qx, qy, 1.0]
        u, v = h[0] / h[2], h[1] / h[2]
        x0, y0 = int(np.floor(u)), int(np.floor(v))
        fx, fy = u - x0, v - y0
        q = src[y0 : y0 + 2, x0 : x0 + 2]
        s = (q[0, 0] * (1 - fx) + q[0, 1] * fx) * (1 - fy) + (q[1, 0] * (1 - fx) + q[1, 1] * fx) * fy
        wts.append(np.exp(-((ref[qy, qx] - r0) ** 2) / (2 * sc**2) - (dx * dx + dy * dy) / (2 * ss**2)))
        rv.append(ref[qy, qx])
        sv.append(s)
    w, r, s = (np.array(a, float) for a in (wts, rv, sv))
    w /= w.sum()
    mr, ms = (w * r).sum(), (w * s).sum()
    cov = (w * (r - mr) * (s - ms)).sum()
    return 1 - cov / np.sqrt((w * (r - mr) ** 2).sum() * (w * (s - ms) ** 2).sum())


def test_cost_kernels_match_numpy(slanted):
    ds, normal = slanted
    o = P.PatchMatchOptions(**FAST)
    ref, src = P._prepare(ds, 2, o), P._prepare(ds, 3, o)
    pb = P._problem(ref, [src], o)
    rng = np.random.default_rng(1)
    n = _camera_normal(ds, 2, normal)
    for _ in range(10):
        x, y = int(rng.integers(30, 66)), int(rng.integers(25, 47))
        d = float(ds.views[2].depth[y, x]) * rng.uniform(0.99, 1.01)
        Hm = np.zeros((3, 3))
        ray = np.linalg.inv(ref.camera.K) @ [x, y, 1.0]
        assert K._homography(pb.As[0], pb.bs[0], pb.Kinv, d, *n, *ray, Hm)
        # the homography maps the plane's points where the camera projects them
        X = ray * d
        q = src.camera.K @ (pb.Rs[0] @ X + pb.ts[0])
        assert np.allclose(Hm @ [x, y, 1.0] / (Hm @ [x, y, 1.0])[2], q / q[2], atol=1e-6)
        got = K.source_cost(pb.ref, pb.stats, pb.weights, pb.offsets, y, x, pb.srcs[0], 96, 72, Hm)
        want = _numpy_cost(ref.gray.astype(float), src.gray.astype(float), Hm, x, y, pb.offsets, o.sigma_color, 5.5)
        assert abs(got - want) < 1e-4, (got, want)


def test_geometric_error_and_agreement_match_numpy(slanted):
    ds, _ = slanted
    c0, c1 = ds.views[2].camera, ds.views[3].camera
    d1 = ds.views[3].depth
    R = c1.R @ c0.R.T
    t = c1.t - R @ c0.t
    rng = np.random.default_rng(2)
    for _ in range(10):
        x, y = int(rng.integers(10, 86)), int(rng.integers(10, 62))
        d = float(ds.views[2].depth[y, x]) * rng.uniform(0.98, 1.02)
        got = K.geometric_error(np.linalg.inv(c0.K), c1.K, R, t, d1, 96, 72, x, y, d, 3.0)
        X = c0.unproject([[x, y]], [d])
        uv, _ = c1.project(X)
        ui, vi = np.floor(uv[0] + 0.5).astype(int)
        Y = c1.unproject([[ui, vi]], [d1[vi, ui]])
        back, _ = c0.project(Y)
        assert abs(got - min(np.linalg.norm(back[0] - [x, y]), 3.0)) < 1e-6
    # agreement of exact depth maps: every inner pixel agrees with both neighbours; off by 5 %: none
    nb = [(ds.views[j].depth, ds.views[j].camera) for j in (1, 3)]
    cnt = agreement_count(ds.views[2].depth, c0, nb, 1.0, 0.01)
    assert (_inner(cnt, 12) == 2).mean() > 0.98
    assert (agreement_count(ds.views[2].depth * 1.05, c0, nb) == 0).all()


def test_witnesses_are_the_neighbours_not_occluded_at_the_point(slanted):
    ds, _ = slanted
    c0 = ds.views[2].camera
    gt = ds.views[2].depth
    near = (ds.views[1].depth * 0.5, ds.views[1].camera)  # an occluder in front of the plane in view 1
    far = (ds.views[3].depth, ds.views[3].camera)
    cnt, seen = agreement_and_witnesses(gt, c0, [near, far], 1.0, 0.01)
    # view 1 sees the occluder, not the plane: the plane agrees with view 3 alone, its one witness
    assert (_inner(cnt, 12) == 1).mean() > 0.98 and (_inner(seen, 12) == 1).mean() > 0.98
    nb = [(ds.views[j].depth, ds.views[j].camera) for j in (1, 3)]
    # a point in front of the surface: both neighbours see through it (witnesses that disagree)
    cnt, seen = agreement_and_witnesses(gt * 0.95, c0, nb, 1.0, 0.01)
    assert (cnt == 0).all() and (_inner(seen, 12) == 2).mean() > 0.98
    # behind it: hidden from both, no witness
    cnt, seen = agreement_and_witnesses(gt * 1.05, c0, nb, 1.0, 0.01)
    assert (cnt == 0).all() and (seen == 0).all()
    # a view with no depth where the point lands is no witness: masks err at the boundary, and a point of
    # the surface landing just outside another view's mask must not count as seen through
    empty = (np.zeros_like(ds.views[1].depth), ds.views[1].camera)
    cnt, seen = agreement_and_witnesses(gt, c0, [empty, far], 1.0, 0.01)
    assert (_inner(cnt, 12) == 1).mean() > 0.98 and (_inner(seen, 12) == 1).mean() > 0.98
    # a numpy reference at random pixels and depths, a hole in one neighbour
    rng = np.random.default_rng(5)
    d = (gt * rng.uniform(0.97, 1.03, gt.shape)).astype(np.float32)
    holed = ds.views[1].depth.copy()
    holed[20:50, 30:60] = 0
    nb = [(holed, ds.views[1].camera), far]
    _, seen = agreement_and_witnesses(d, c0, nb, 1.0, 0.01)
    # each neighbour's agreement alone (a neighbour that agrees is a witness even where its forward depth
    # lies more than 1 % in front)
    agrees = [agreement_count(d, c0, [n], 1.0, 0.01) for n in nb]
    for _ in range(40):
        x, y = int(rng.integers(0, 96)), int(rng.integers(0, 72))
        X = c0.unproject([[x, y]], [d[y, x]])
        want = 0
        for (dn, c), a in zip(nb, agrees, strict=True):
            uv, z = c.project(X)
            ui, vi = np.floor(uv[0] + 0.5).astype(int)
            inside = 0 <= ui < c.width and 0 <= vi < c.height
            if inside and (dn[vi, ui] >= 0.99 * z[0] > 0 or a[y, x] == 1):
                want += 1
        assert seen[y, x] == want, (x, y)


def test_witness_rule_keeps_a_surface_that_one_other_view_sees(slanted):
    ds, _ = slanted
    gt = [v.depth.astype(np.float32) for v in ds.views]
    depths = [g.copy() for g in gt]
    depths[1] = gt[1] * 0.5  # view 1 sees an occluder in front of the plane
    depths[2] = gt[2] * 0.95  # and view 2 a floater in front of it
    res = DepthResult(depths, [np.ones_like(g) for g in gt], [[1, 3], [0, 2], [1, 3], [2, 4], [3, 2]])
    kept = consistent_depths(ds, res, ConsistentFuseOptions(min_conf=0.0, witness_agree=False))
    # view 0's plane: view 1 cannot see it and view 3 agrees, one of the two required
    assert (_inner(kept[0], 12) > 0).mean() < 0.02
    kept = consistent_depths(ds, res, ConsistentFuseOptions(min_conf=0.0, witness_agree=True))
    # with the rule, one agreeing witness is enough for it (where view 3 sees it); view 3 sees through view
    # 2's floater, which goes
    in3 = agreement_count(gt[0], ds.views[0].camera, [(gt[3], ds.views[3].camera)]) == 1
    assert in3.mean() > 0.5
    assert (kept[0][in3] > 0).mean() > 0.98 and (kept[0][~in3] > 0).mean() < 0.01
    assert (kept[2] > 0).mean() < 0.01

    # PatchMatch's confidence there is near 0 (its cost is the mean over the best two sources, one of which
    # cannot see the plane): the default keeps such depth for the agreement rules to judge, a floor drops it
    # in views with reliable masks; without them (this scene) the floor of UNMASKED_MIN_CONF stays
    def full_masks(reliable):
        views = [
            mv.View(v.name, v.camera, image=v.image, mask=np.ones(gt[0].shape, bool), mask_reliable=reliable)
            for v in ds.views
        ]
        return mv.Dataset(views, bbox=ds.bbox)

    # a mask the dataset marks unusable (as Middlebury views outside the good-silhouette list) is no mask here
    masked, unreliable = full_masks(True), full_masks(False)
    for c in (0.0, 0.05):  # PatchMatch clips its confidence at 0
        low = DepthResult(depths, [np.full_like(g, c) for g in gt], res.neighbors)
        assert (consistent_depths(masked, low, ConsistentFuseOptions())[0][in3] > 0).mean() > 0.98
        assert not (consistent_depths(masked, low, ConsistentFuseOptions(min_conf=0.2))[0] > 0).any()
        assert not (consistent_depths(ds, low, ConsistentFuseOptions())[0] > 0).any()
        assert not (consistent_depths(unreliable, low, ConsistentFuseOptions())[0] > 0).any()
        assert (consistent_depths(ds, low, ConsistentFuseOptions(min_conf=0.0))[0][in3] > 0).mean() > 0.98
    # where view 1 sees through the plane instead (its depth behind it), it is a witness that disagrees:
    # one of two agreeing is not enough, with the rule too
    depths[1] = gt[1] * 1.5
    res = DepthResult(depths, res.confs, res.neighbors)
    kept = consistent_depths(ds, res, ConsistentFuseOptions(min_conf=0.0, witness_agree=True))
    assert (_inner(kept[0], 12) > 0).mean() < 0.02
    with pytest.raises(InputError, match="witness_agree"):
        ConsistentFuseOptions(witness_agree="False")


def test_bilateral_window_rand_and_upsampling_match_numpy():
    rng = np.random.default_rng(0)
    img = rng.random((12, 14)).astype(np.float32)
    offs = np.array([(dx, dy) for dy in (-2, 0, 2) for dx in (-2, 0, 2)], np.int64)
    w = np.zeros((12, 14, 9), np.float32)
    st = np.zeros((12, 14, 3))
    K.bilateral_window(img, offs, 0.1, 2.0, w, st)
    y, x = 5, 6
    ws = np.array(
        [np.exp(-((img[y + dy, x + dx] - img[y, x]) ** 2) / 0.02 - (dx * dx + dy * dy) / 8) for dx, dy in offs]
    )
    assert np.allclose(w[y, x], ws, atol=1e-6)
    vals = np.array([img[y + dy, x + dx] for dx, dy in offs])
    mean = (ws * vals).sum() / ws.sum()
    assert np.allclose(st[y, x], [ws.sum(), mean, (ws * (vals - mean) ** 2).sum() / ws.sum()], atol=1e-6)
    assert w[0, 0, 0] == 0  # outside the image
    u = np.array([K.rand01(5, 1, p, 0) for p in range(4000)])
    assert 0 <= u.min() and u.max() < 1 and abs(u.mean() - 0.5) < 0.02
    assert K.rand01(5, 1, 7, 0) == K.rand01(5, 1, 7, 0) != K.rand01(5, 2, 7, 0)
    # a plane at low resolution gives the exact depth of that plane at full resolution
    cam = mv.Camera.look_at((0, -2.5, 0), (0, 0, 0), width=40, height=30, fov_deg=40)
    low = cam.scaled(0.5)
    n = np.array([0.3, -0.2, -0.93])
    n /= np.linalg.norm(n)
    Kl = np.linalg.inv(low.K)
    d0 = 2.0
    dl = np.array([[K.depth_on_plane(Kl, 10, 7, d0, *n, Kl, xx, yy) for xx in range(20)] for yy in range(15)])
    out = np.zeros((30, 40), np.float32), np.zeros((30, 40, 3), np.float32), np.zeros((30, 40), np.float32)
    K.upsample_planes(
        dl.astype(np.float32),
        np.broadcast_to(n, (15, 20, 3)).astype(np.float32),
        np.zeros((15, 20), np.float32),
        Kl,
        np.linalg.inv(cam.K),
        *out,
    )
    Kf = np.linalg.inv(cam.K)
    want = np.array([[K.depth_on_plane(Kl, 10, 7, d0, *n, Kf, xx, yy) for xx in range(40)] for yy in range(30)])
    assert np.allclose(out[0], want, rtol=1e-5)


# -- fusion ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tight_box():
    ds, mesh = build_scene(
        "dimple-box",
        {"rig.views": 10, "rig.second_ring_views": 5, "rig.width": 128, "rig.height": 96, "object.mesh_spacing": 0.01},
    )
    obj = mesh
    ds.set_bbox(obj.bounds, "the object's exact bounds")  # faces lie on the box
    return ds, obj


def test_box_faces_on_the_bbox_are_extracted(tight_box):
    ds, mesh = tight_box
    comp = {}
    for pad in (None, 0.0):
        vol = TSDFVolume(ds.bbox, 0.005, pad=pad)
        for v in ds.views:
            vol.integrate(v.depth, v.camera)
        m = vol.extract_mesh()
        comp[pad] = surface_metrics(m, mesh, ds.views, threshold=0.0125, n_points=50_000)["completeness"]
    assert comp[None] >= 0.95, comp
    assert comp[0.0] < comp[None] - 0.05, comp  # without the margin the faces on the box are lost


def test_components_hull_trim_and_poisson(tight_box):
    ds, mesh = tight_box
    a = trimesh.creation.icosphere(3, 0.3)
    b = trimesh.creation.icosphere(1, 0.02)
    b.apply_translation([2, 0, 0])
    two = trimesh.util.concatenate([a, b])
    labels = face_components(two.faces, len(two.vertices))
    assert len(np.unique(labels)) == 2
    assert abs(largest_share(two) - len(a.faces) / len(two.faces)) < 1e-9
    kept = keep_components(two.copy(), share_of_largest=0.1)
    assert len(kept.faces) == len(a.faces)
    # a floater outside the object is outside the visual hull: trimmed
    floater = trimesh.creation.icosphere(1, 0.03)
    floater.apply_translation(ds.bbox[1] + [0.0, 0.0, 0.2])
    both = trimesh.util.concatenate([mesh.copy(), floater])
    trimmed = hull_trim(both, ds, 2.0)
    assert len(trimmed.faces) >= 0.97 * len(mesh.faces) and trimmed.bounds[1][2] < ds.bbox[1][2] + 0.01
    # one view's mask cut 6 px into the object (a segmentation error): the one-view rule loses surface
    # there, the default two-view rule keeps it and still trims the floater, which is outside them all
    cut = mv.Dataset(
        [
            mv.View(v.name, v.camera, image=v.image, mask=binary_erosion(v.mask, iterations=6) if i == 0 else v.mask)
            for i, v in enumerate(ds.views)
        ],
        bbox=ds.bbox,
    )
    one = hull_trim(both.copy(), cut, 2.0, min_views=1)
    two = hull_trim(both.copy(), cut, 2.0, min_views=ConsistentFuseOptions().hull_views)
    assert len(one.faces) < 0.97 * len(mesh.faces), len(one.faces) / len(mesh.faces)
    assert len(two.faces) >= 0.97 * len(mesh.faces) and two.bounds[1][2] < ds.bbox[1][2] + 0.01
    # Poisson on exact oriented points of a sphere
    pts, fid = trimesh.sample.sample_surface(trimesh.creation.icosphere(4, 0.5), 20000, seed=0)
    m = poisson_mesh(pts, pts / 0.5, depth=7, density_quantile=0.0)
    assert abs(np.median(np.linalg.norm(m.vertices, axis=1)) - 0.5) < 0.005
    with pytest.raises(InputError):
        poisson_mesh(pts[:5], pts[:5])


# -- the per-view API and depth folders ------------------------------------------------------------

SMALL_PM = dict(iterations=2, geom_iterations=1, seed=5, fine_iterations=0)  # scale 0.5 and the hull range


@pytest.fixture(scope="module")
def ring6():
    ds, _ = build_scene("sphere", {"rig.views": 6, "rig.second_ring_views": 0, "rig.width": 64, "rig.height": 48})
    # 64x48 views: the wider colour weights keep a surface of a few hundred faces for the comparisons
    o = P.PatchMatchOptions(**SMALL_PM, sigma_color=0.1)
    return ds, o, P.patchmatch_all(ds, o, progress=False)


def test_per_view_api_is_patchmatch_all_bit_for_bit(ring6, tmp_path):
    from mvrecon.mvs.depthmaps import DepthMaps
    from mvrecon.mvs.neighbors import select_neighbors

    ds, o_coarse, ref_coarse = ring6
    # with the full-resolution iterations too: every step runs
    o = P.PatchMatchOptions(**{**o_coarse.__dict__, "fine_iterations": 1})
    ref = P.patchmatch_all(ds, o, progress=False)
    hull = P.hull_mesh(ds)
    srcs = [select_neighbors(ds, i, o.neighbors, max_angle=o.max_angle) for i in range(len(ds))]
    assert all(srcs)

    def sources(i):  # each view prepared on its own, as a Dask task does
        return P.prepare_view(ds, i, o, hull), [P.prepare_view(ds, s, o, source=True) for s in srcs[i]]

    photo = [P.solve_view(*sources(i), o)[0] for i in range(len(ds))]
    coarse = []
    for i in range(len(ds)):
        geo = [photo[s].depth for s in srcs[i]]
        state, _ = P.solve_view(*sources(i), o, init=photo[i], source_depths=geo)
        coarse.append(P.view_maps(state, ds.views[i].camera, o))
    assert P.has_fine_pass(o)  # the full-resolution iterations run too
    for i in range(len(ds)):
        d, n, c = P.fine_view(ds, i, srcs[i], o, hull, coarse[i][:2], [coarse[s][0] for s in srcs[i]])
        assert np.array_equal(d, ref.depths[i]) and np.array_equal(c, ref.confs[i])
        assert np.array_equal(n, ref.normals[i]) and not n[d <= 0].any()
        assert np.allclose(np.linalg.norm(n[d > 0], axis=1), 1, atol=1e-5) and (n[d > 0][:, 2] < 0).mean() > 0.99
    assert (ref.depths[0] > 0).mean() > 0.2
    # streamed to a folder: the same maps, read back on access
    got = P.patchmatch_all(ds, o, progress=False, folder=tmp_path / "pm")
    assert isinstance(got.normals, DepthMaps) and got.cost_history == ref.cost_history
    for kind in ("depths", "confs", "normals"):
        assert all(np.array_equal(a, b) for a, b in zip(getattr(ref, kind), getattr(got, kind), strict=True)), kind
    with pytest.raises(InputError, match="no source views"):
        P.solve_view(sources(0)[0], [], o)


def test_folder_fuse_equals_in_process_fusion(ring6, tmp_path):
    """``mvrecon fuse`` of a PatchMatch folder = ``reconstruct --method patchmatch``'s fusion: TSDF bit for bit
    (the maps are the same float32 both ways; the normals differ only where there is no depth, never read);
    Poisson within 1e-5 scene units (Open3D's threaded solver varies by ~2e-6 between two runs on the same
    points, and by a face or two)."""
    from scipy.spatial import cKDTree

    from mvrecon.fusion.consistent import fuse_consistent
    from mvrecon.methods import PatchMatchFusionOptions, run

    ds, o, ref = ring6
    folder = mv.mvs.write_depths(ds, ref, tmp_path / "dep")
    back = mv.mvs.read_depths(ds, folder)
    assert back.options["method"] == "patchmatch" and back.normals is not None
    fo = ConsistentFuseOptions(voxel_size=0.03, min_agree=1)  # a tiny ring: one agreeing view keeps a surface
    here = run("patchmatch", ds, PatchMatchFusionOptions(patchmatch=o, fuse=fo), progress=False, evaluate=False).mesh
    there, _ = fuse_consistent(ds, back, fo, progress=False)
    assert len(here.faces) > 200 and np.array_equal(here.faces, there.faces)
    assert np.array_equal(here.vertices, there.vertices)
    fo = ConsistentFuseOptions(mesher="poisson", voxel_size=0.03, min_agree=1)
    here, _ = fuse_consistent(ds, ref, fo, progress=False)
    there, _ = fuse_consistent(ds, back, fo, progress=False)
    assert len(here.faces) > 1000 and abs(len(here.faces) - len(there.faces)) <= 0.001 * len(here.faces)
    gap = max(
        cKDTree(there.vertices).query(here.vertices)[0].max(), cKDTree(here.vertices).query(there.vertices)[0].max()
    )
    assert gap < 1e-5, gap
