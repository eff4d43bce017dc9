"""Photo-consistency carving on scenes it was not tuned on: thresholds from the data, exposure gains,
no interior cavities, concavities silhouettes cannot see (issue 13)."""

import numpy as np
import pytest
from conftest import SMALL
from scipy.ndimage import binary_fill_holes

import mvrecon as mv
from mvrecon.carving.calibrate import estimate_gains, estimate_noise, pass_thresholds
from mvrecon.carving.photo import MEASURES, inconsistent, shade_scale, weighted_median
from mvrecon.scenes import build_scene, family_spec, scene_shape
from mvrecon.scenes.family import REPORT_SEEDS, TUNE_SEEDS

RES = 64


def _render(name, **over):
    return build_scene(name, {**SMALL, **over})


@pytest.fixture(scope="module")
def jittered_box():
    return _render("dimple-box", **{"render.exposure_jitter": 0.15, "render.noise": 0.01, "render.seed": 3})


def test_noise_estimate_recovers_added_noise():
    clean, _ = _render("sphere", **{"object.mesh_spacing": 0.02})
    noisy, _ = _render("sphere", **{"object.mesh_spacing": 0.02, "render.noise": 0.03, "render.seed": 1})
    masks = [v.mask for v in noisy.views]
    s_clean = estimate_noise([v.image for v in clean.views], masks)
    s_noisy = estimate_noise([v.image for v in noisy.views], masks)
    assert s_clean < 0.01
    assert abs(s_noisy - 0.03) < 0.2 * 0.03, s_noisy


def test_exposure_gains_recovered_from_synthetic_samples():
    rng = np.random.default_rng(4)
    V, N = 12, 400
    gains = np.exp(rng.normal(0, 0.2, V))
    albedo = rng.uniform(0.2, 0.8, N)
    seen = rng.random((N, V)) < 0.6
    lum = albedo[:, None] * gains[None, :] * np.exp(rng.normal(0, 0.02, (N, V)))
    est = estimate_gains(lum, seen)
    rel = est / gains
    assert np.allclose(rel / np.exp(np.log(rel).mean()), 1, atol=0.02)


def test_weighted_median_matches_numpy():
    rng = np.random.default_rng(5)
    for n in (1, 2, 5, 8):
        v, w = rng.random(n), rng.uniform(0.1, 1, n)
        o = np.argsort(v)
        ref = v[o][np.searchsorted(np.cumsum(w[o]), 0.5 * w.sum())]
        assert weighted_median(v, w) == ref


@pytest.mark.parametrize("measure", list(MEASURES))
def test_pass_thresholds_agree_with_the_kernel(measure):
    """The calibration kernel's pass threshold of a sample is where the carving measure turns from carve to keep
    (the measure without setting highlights aside, as the calibration takes it)."""
    rng = np.random.default_rng(6)
    V = 9
    for _ in range(50):
        counts = (rng.random(V) < 0.7) * rng.integers(1, 9, V).astype(float)
        if (counts > 0).sum() < 2:
            continue
        means = rng.uniform(0.2, 0.6, (V, 3))
        var = rng.uniform(0, 0.01, V)
        wts = rng.uniform(0.1, 1, V)
        t = pass_thresholds(means[None], counts[None], var[None], wts[None], measure, 0.6)[0]
        code = MEASURES[measure]
        assert not inconsistent(means, counts, var, wts, code, t + 1e-9, 0.6)
        assert inconsistent(means, counts, var, wts, code, t - 1e-6, 0.6)


def test_highlight_views_leave_the_robust_vote():
    """Dichromatic model: views that add white to a surface's colour neither agree nor disagree, so a
    point with a highlight in 4 of its 11 views (and one stray view) stays; a brighter view of another
    hue, a darker one, and a white excess within the margin still count against it."""
    rng = np.random.default_rng(8)
    V, code, thr, margin = 11, MEASURES["robust"], 0.05, 2.0
    counts, var, wts = np.full(V, 4.0), np.zeros(V), np.ones(V)
    body = np.array([0.6, 0.35, 0.2])
    means = body + rng.normal(0, 0.005, (V, 3))
    means[:4] += 0.25  # highlights: the light's (white) colour added
    means[4] = [0.1, 0.5, 0.3]  # a stray view (occlusion, a mask error)
    assert inconsistent(means, counts, var, wts, code, thr, 0.6, -1.0, -1.0)
    assert not inconsistent(means, counts, var, wts, code, thr, 0.6, -1.0, margin)
    for label, excess in (
        ("brighter in two channels only", [0.25, 0.0, 0.25]),
        ("brighter in all, but not by a common amount", [0.35, 0.25, 0.25]),
        ("darker by a common amount", [-0.15, -0.15, -0.15]),
        ("white, but within the margin", [0.07, 0.07, 0.07]),
        ("the common excess (the smallest channel's) within the margin", [0.12, 0.08, 0.08]),
    ):
        other = means.copy()
        other[:4] = body + np.array(excess)
        assert inconsistent(other, counts, var, wts, code, thr, 0.6, -1.0, margin), label
    # views set aside leave the vote: 4 agreeing of 4 + 3 strays fails, 7 of 11 (were they agreeing) passes
    vote = body + rng.normal(0, 0.005, (V, 3))
    vote[:3] += 0.25
    vote[3:6] = [[0.1, 0.5, 0.3], [0.9, 0.1, 0.1], [0.2, 0.2, 0.7]]
    vote[6] = body - 0.2
    assert inconsistent(vote, counts, var, wts, code, thr, 0.6, -1.0, margin)


@pytest.mark.parametrize("measure", list(MEASURES))
def test_threshold_scales_with_brightness(measure):
    """With a shade offset c the kernel's threshold is t * (b + c) / (0.5 + c), b the mean footprint colour:
    the same relative disagreement passes on a bright and on a dark surface."""
    rng = np.random.default_rng(7)
    V, c, code = 8, 0.1, MEASURES[measure]
    counts = np.full(V, 4.0)
    var = np.zeros(V)
    wts = np.ones(V)
    base = rng.uniform(0.9, 1.1, (V, 3))
    needs = []
    for level in (0.1, 0.4, 0.8):
        means = level * base
        b = means.mean()
        assert shade_scale(means, counts, c) == pytest.approx((b + c) / (0.5 + c))
        t = pass_thresholds(means[None], counts[None], var[None], wts[None], measure, 0.6)[0]
        # the constant threshold a voxel needs grows with its brightness; scaled, it is the same share
        t_rel = t / shade_scale(means, counts, c)
        assert not inconsistent(means, counts, var, wts, code, t_rel * 1.001, 0.6, c)
        assert inconsistent(means, counts, var, wts, code, t_rel * 0.99, 0.6, c)
        needs.append(t)
    # a constant threshold must grow in proportion to the brightness to pass the same relative spread
    assert needs[1] == pytest.approx(4 * needs[0]) and needs[2] == pytest.approx(8 * needs[0])


def _no_cavities(g):
    return np.array_equal(binary_fill_holes(g.occupancy), g.occupancy)


def test_carving_leaves_no_interior_cavity_or_inner_shell(jittered_box):
    ds, _ = jittered_box
    for fn in (mv.voxel_coloring, mv.space_carving):
        g = fn(ds, RES)
        assert _no_cavities(g), fn.__name__
        # the highlight rule is off by default (HIGHLIGHT_MARGIN, chosen on the tuning seeds)
        assert g.info["highlight_margin"] == -1.0, fn.__name__
        parts = g.to_mesh().split(only_watertight=False)
        assert sum(1 for p in parts if p.volume < 0) == 0, fn.__name__


def test_threshold_is_estimated_and_overridable(jittered_box):
    ds, _ = jittered_box
    g = mv.voxel_coloring(ds, RES)
    assert g.info["threshold_source"] == "estimated from the data"
    assert 0.005 < g.info["threshold"] < 0.3
    lo, hi = g.info["gain_range"]
    assert lo < 0.97 and hi > 1.03  # the jitter is seen
    h = mv.voxel_coloring(ds, RES, threshold=0.5)
    assert h.info["threshold"] == 0.5 and h.info["threshold_source"] == "given"
    assert h.occupancy.sum() > g.occupancy.sum()


def test_calibration_sees_through_a_shell_of_free_space(jittered_box, monkeypatch):
    """The consistent spread is each sample's least value over points further in along its normal: a
    starting volume 2-3 voxels too large gives the same estimate, where the values at the voxel alone
    take the free space's inconsistency for the object's spread."""
    from scipy.ndimage import binary_dilation

    from mvrecon.carving import calibrate as cal
    from mvrecon.carving.prepare import lattice, photo_setup
    from mvrecon.volume import VoxelGrid

    ds, _ = jittered_box
    hull = mv.visual_hull(ds, RES)
    va = photo_setup(ds, "robust", None, True).views

    def spreads():
        out = []
        for grow in (0, 2, 3):
            occ = binary_dilation(hull.occupancy, iterations=grow) if grow else hull.occupancy
            g = VoxelGrid(hull.origin, hull.size, occ)
            out.append(cal.calibrate(ds, g, va, lattice(g), "robust", 0.6, 1.0).spread)
        return np.array(out)

    searched = spreads()
    assert np.all(np.abs(searched / searched[0] - 1) < 0.1), searched
    monkeypatch.setattr(cal, "CAL_DEPTHS", (0.0,))
    at_voxel = spreads()
    assert np.all(at_voxel[1:] / at_voxel[0] > 1.2), at_voxel  # measured: 1.34 and 1.42
    assert searched[0] < 0.5 * at_voxel[0]  # the hull's own excess inflates the voxel-only values too


def _dimple_removed(ds, g):
    """Share of the hull's excess inside the dimple's sphere that carving removed."""
    shape = scene_shape(ds)
    p = shape.params
    half = np.asarray(p["size"]) / 2
    c = np.array([0.1 * p["size"][0], 0.0, half[2] + p["dimple_radius"] - p["dimple_depth"]])
    hull = mv.visual_hull(ds, RES)
    x = hull.centers()
    dimple = (np.linalg.norm(x - c, axis=1) < p["dimple_radius"]) & (x[:, 2] < half[2]) & ~shape.contains(x)
    dimple = dimple.reshape(hull.shape) & hull.occupancy
    assert dimple.sum() > 20
    return 1 - (g.occupancy & dimple).sum() / dimple.sum()


def _removed_lost(ds, g):
    shape = scene_shape(ds)
    hull = mv.visual_hull(ds, RES)
    inside = shape.contains(hull.centers()).reshape(hull.shape)
    excess = (hull.occupancy & ~inside).sum()
    return 1 - (g.occupancy & ~inside).sum() / excess, (~g.occupancy & inside).sum() / inside.sum()


def test_exposure_jitter_still_removes_most_of_the_excess(jittered_box):
    """With per-view gains of up to +-30 % the carving removes about what it removes without them."""
    ds, _ = jittered_box
    steady, _ = _render("dimple-box", **{"render.noise": 0.01, "render.seed": 3})
    removed, lost = _removed_lost(ds, mv.voxel_coloring(ds, RES))
    removed0, _ = _removed_lost(steady, mv.voxel_coloring(steady, RES))
    # the estimated threshold is set for photo-like captures (imperfect masks, highlights), so on this
    # small clean render it removes about a quarter of the excess; the jitter must not cost much of it
    assert removed >= 0.8 * removed0 and removed >= 0.2, (removed, removed0)
    assert lost <= 0.02


def test_top_face_seen_from_a_low_ring_is_not_carved_in():
    """A ring 15 degrees above a box sees its top face at grazing angles, where a surface voxel whose
    centre lies a little off the surface samples points about a voxel apart from view to view: the
    inward test (photo.INWARD_TEST) keeps it. Without that test this scene lost 6.4 % of the object
    (voxel coloring) and 3.8 % (space carving); with it 1.7 and 1.5 % at first, 1.7 and 2.2 % just
    before the cross-section footprint and the quarter-voxel re-test, 1.0 and 1.7 % with them."""
    ds, _ = _render(
        "dimple-box",
        **{"rig.views": 24, "rig.second_ring_views": 0, "rig.elevation": 15.0, "render.noise": 0.003},
        **{"render.seed": 4, "texture.seed": 4},
    )
    for fn in (mv.voxel_coloring, mv.space_carving):
        removed, lost = _removed_lost(ds, fn(ds, RES))
        assert lost <= 0.025 and removed >= 0.3, (fn.__name__, removed, lost)


def test_grid_voxel_views_samples_the_footprint_it_is_told(jittered_box):
    """grid_voxel_views with ``cross`` samples the voxel's cross-section across its outward normal,
    without it the image square: as voxel_views given that normal, or zeros, over the facing views."""
    from mvrecon.carving.photo import facing_views, grid_voxel_views, on_surface_mask, outward_normal, voxel_views
    from mvrecon.carving.prepare import lattice, photo_setup

    ds, _ = jittered_box
    hull = mv.visual_hull(ds, 24)
    va, lat = photo_setup(ds, "robust", None, True).views, lattice(hull)
    V, dummy, every = len(ds), np.zeros((1, 1, 1), bool), np.ones(len(ds), bool)
    cos_min = np.cos(np.radians(80))
    differ = 0
    for ijk in np.argwhere(on_surface_mask(hull.occupancy))[::11]:
        x = hull.origin + (ijk + 0.5) * hull.size
        nrm = outward_normal(hull.occupancy, *ijk)
        use, w = np.zeros(V, bool), np.zeros(V)
        facing_views(*x, nrm, va.centers, cos_min, every, use, w)
        got = {}
        for cross, fp in ((True, nrm), (False, (0.0, 0.0, 0.0))):
            _, m, n, _, _ = grid_voxel_views(hull.occupancy, *ijk, lat, va, cos_min, 0, dummy, False, every, cross)
            m0, n0, v0 = np.zeros((V, 3)), np.zeros(V), np.zeros(V)
            voxel_views(*x, 0.5 * hull.size, fp, va, dummy, False, use, m0, n0, v0)
            np.testing.assert_array_equal(n, n0)
            np.testing.assert_allclose(m[n > 0], m0[n0 > 0])
            got[cross] = n
        differ += not np.array_equal(got[True], got[False])
    assert differ > 0  # the two footprints are not the same pixels


def test_cross_section_footprint_makes_grazing_views_of_a_top_face_agree():
    """Seen from a ring 15 degrees above, an image-square footprint covers a strip of the top face
    some four voxels long along each view's own direction; the voxel's cross-section in the face's
    plane (voxel_views given the normal) is the same patch in every view, so the views' colours of a
    point on the face agree better (here, with the voxel 5 pixels wide, the spread was about 0.7 of
    the square's)."""
    from mvrecon.carving.photo import voxel_views
    from mvrecon.carving.prepare import photo_setup

    ds, truth = _render(
        "dimple-box",
        **{"rig.views": 24, "rig.second_ring_views": 0, "rig.elevation": 15.0, "render.noise": 0.003},
        **{"rig.width": 320, "rig.height": 240, "render.seed": 4, "texture.seed": 4},
    )
    va = photo_setup(ds, "robust", None, True).views
    centres = truth.triangles_center
    top = np.flatnonzero((truth.face_normals[:, 2] > 0.999) & (centres[:, 2] > truth.bounds[1, 2] - 1e-6))
    points = centres[np.random.default_rng(0).choice(top, 60, replace=False)]
    V, half = len(ds), 0.0134
    spread, pixels = {}, {}
    for nrm in ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)):
        s, c = [], []
        for X in points:
            m, n, var = np.zeros((V, 3)), np.zeros(V), np.zeros(V)
            voxel_views(*X, half, nrm, va, np.zeros((1, 1, 1), bool), False, np.ones(V, bool), m, n, var)
            s.append(np.std(m[n > 0].mean(1)))
            c.append(np.median(n[n > 0]))
        spread[nrm], pixels[nrm] = np.median(s), np.median(c)
    assert spread[(0.0, 0.0, 1.0)] < 0.85 * spread[(0.0, 0.0, 0.0)], spread
    # a patch of several pixels, a quarter or so of the square's (4 voxels of face against 1), not one
    assert 3 <= pixels[(0.0, 0.0, 1.0)] <= 0.5 * pixels[(0.0, 0.0, 0.0)], pixels


@pytest.mark.parametrize("seed", [5, 17])
def test_dimple_invisible_to_silhouettes_is_carved(seed):
    ds, _ = _render("dimple-box", **{"texture.seed": seed, "render.seed": seed, "render.noise": 0.005})
    # a large part of the dimple at 160x120 and 64^3 (0.39-0.45 of its volume with the outward re-test
    # reaching 1.5 voxels, 0.43-0.47 with half a voxel, both with the highlight rule; the hull keeps
    # all of it)
    assert _dimple_removed(ds, mv.voxel_coloring(ds, RES)) >= 0.35


def test_family_is_seeded_and_split():
    assert not set(TUNE_SEEDS) & set(REPORT_SEEDS)
    assert family_spec(3) == family_spec(3) and family_spec(3) != family_spec(4)
    specs = [family_spec(s) for s in TUNE_SEEDS + REPORT_SEEDS]
    assert {s["object"]["shape"] for s in specs} == {"dimple_box", "wedding_cake"}
    assert {s["texture"]["kind"] for s in specs} == {"noise", "image"}
    n = [s["rig"]["views"] + s["rig"]["second_ring_views"] for s in specs]
    assert min(n) >= 12 and max(n) <= 48


def _numpy_blocked(occ, origin, size, x, c):
    d = c - x
    L = np.linalg.norm(d)
    d = d / L
    t = 2.0 * size
    while t < L:
        ijk = np.floor((x + t * d - origin) / size).astype(int)
        if np.any(ijk < 0) or np.any(ijk >= occ.shape):
            return False
        if occ[tuple(ijk)]:
            return True
        t += 0.5 * size
    return False


def test_sample_views_matches_numpy_reference(jittered_box):
    """Calibration samples: facing views whose ray leaves the hull unobstructed, footprint means as voxel_views
    at the voxel and at the inward offsets along its normal, with the views chosen at the voxel."""
    from mvrecon.carving.calibrate import sample_views
    from mvrecon.carving.photo import on_surface_mask, outward_normal, voxel_views
    from mvrecon.carving.prepare import lattice, photo_setup

    ds, _ = jittered_box
    hull = mv.visual_hull(ds, 24)
    s = photo_setup(ds, "robust", None, True)
    lat, va = lattice(hull), s.views
    cells = np.ascontiguousarray(np.argwhere(on_surface_mask(hull.occupancy))[::7], np.int64)
    N, V = len(cells), len(ds)
    depths = np.array([0.0, 1.5])
    means, counts, var = np.zeros((N, 2, V, 3)), np.zeros((N, 2, V)), np.zeros((N, 2, V))
    wts = np.ones((N, V))
    cos_min = np.cos(np.radians(60))
    sample_views(hull.occupancy, cells, lat, va, cos_min, depths, means, counts, var, wts, True)
    dummy = np.zeros((1, 1, 1), bool)
    for n, ijk in enumerate(cells):
        x = hull.origin + (ijk + 0.5) * hull.size
        nrm = np.array(outward_normal(hull.occupancy, *ijk))
        visible = np.zeros(V, bool)
        for k, c in enumerate(ds.centers):
            ray = (c - x) / np.linalg.norm(c - x)
            facing = not nrm.any() or ray @ nrm >= cos_min
            visible[k] = facing and not _numpy_blocked(hull.occupancy, hull.origin, hull.size, x, c)
            if not visible[k]:
                assert (counts[n, :, k] == 0).all()
            if nrm.any():
                assert np.isclose(wts[n, k], max(ray @ nrm, 0.05))
        for d, depth in enumerate(depths):
            m, cnt, vr = np.zeros((V, 3)), np.zeros(V), np.zeros(V)
            xs = x - depth * hull.size * nrm  # inward: against the outward normal
            voxel_views(*xs, 0.5 * hull.size, tuple(nrm), va, dummy, False, visible, m, cnt, vr)
            np.testing.assert_allclose(means[n, d], m)
            np.testing.assert_array_equal(counts[n, d], cnt)
    assert (counts[:, 1] != counts[:, 0]).any()  # the offset footprints differ from the voxel's
    assert (counts[:, 0] > 0).sum() > N  # most samples are seen by several views
