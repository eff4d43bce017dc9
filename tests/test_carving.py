import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import TINY_CLI, need_data, scene_set_args
from scipy.ndimage import distance_transform_edt, map_coordinates

import mvrecon as mv
from mvrecon.carving.photo import MEASURES, inconsistent, voxel_views
from mvrecon.carving.prepare import photo_setup
from mvrecon.carving.silhouette import FAR, hull_sdf_points, silhouette_sdt
from mvrecon.carving.views import projection_stack
from mvrecon.carving.voxel_coloring import sweep_direction
from mvrecon.evaluate.surface import surface_metrics
from mvrecon.scenes import build_scene, scene_shape

#: small renders lit so that every face passes the Middlebury recipe's luminance cut (0.19)
SMALL_BRIGHT = {"rig.views": 16, "rig.second_ring_views": 0, "rig.width": 240, "rig.height": 180, "render.ambient": 0.8}


def test_chamfer_sdt_matches_euclidean_reference():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:80, 0:100]
    m = (xx - 50) ** 2 / 900 + (yy - 40) ** 2 / 400 < 1
    m |= rng.random(m.shape) > 0.995
    got = silhouette_sdt(m)
    ref = np.where(m, -(distance_transform_edt(m) - 0.5), distance_transform_edt(~m) - 0.5)
    err = np.abs(got - ref)
    assert np.all(np.sign(got) == np.where(m, -1, 1))
    assert err[np.abs(ref) < 3].max() <= 0.21
    assert np.all(err <= 0.085 * np.maximum(np.abs(ref), 1) + 0.21)


def _numpy_hull_sdf(points, views):
    """Slow reference: per view projection, bilinear sample of the SDT, scale to scene units, max."""
    best = np.full(len(points), -FAR, np.float64)
    for v in views:
        sdt = silhouette_sdt(v.mask).astype(np.float64)
        uv, z = v.camera.project(points)
        ok = (z > 0) & v.camera.in_image(uv)
        s = map_coordinates(sdt, [uv[ok, 1], uv[ok, 0]], order=1, mode="nearest")
        f = np.sqrt(v.camera.K[0, 0] * v.camera.K[1, 1])
        d = np.full(len(points), -FAR)
        d[ok] = s * z[ok] / f
        best = np.maximum(best, d)
    return best


def test_hull_kernel_matches_numpy_reference(small_sphere):
    ds, _ = small_sphere
    views = ds.silhouette_views()
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.6, 0.6, size=(3000, 3))
    P, f, wh = projection_stack(views)
    sdts = np.stack([silhouette_sdt(v.mask) for v in views])
    got = hull_sdf_points(pts, P, f, wh, sdts, FAR)
    ref = _numpy_hull_sdf(pts, views)
    assert np.allclose(got, ref, atol=1e-5)


def test_hierarchy_matches_dense_evaluation(small_sphere):
    ds, _ = small_sphere
    a = mv.visual_hull(ds, 48)
    b = mv.visual_hull(ds, 48, hierarchical=False)
    assert np.array_equal(a.occupancy, b.occupancy)
    # Voxels within a voxel of the surface (all that marching cubes interpolates) are evaluated exactly.
    near = np.abs(b.sdf) < 1.0 * a.size
    assert np.allclose(a.sdf[near], b.sdf[near], atol=1e-6)
    assert a.info["evaluated_points"] < 0.5 * a.occupancy.size


def test_visual_hull_of_sphere(small_sphere):
    ds, _ = small_sphere
    g = mv.visual_hull(ds, 64)
    true_vol = 4 / 3 * np.pi * 0.5**3
    # A hull from 18 views is slightly larger than the sphere, never smaller.
    assert true_vol * 0.99 < g.volume < true_vol * 1.12
    mesh = g.to_mesh()
    assert mesh.is_watertight and mesh.volume > 0
    assert abs(mesh.volume - true_vol) / true_vol < 0.12
    # Never removes a voxel whose centre is inside the sphere by more than half a voxel diagonal.
    c = g.centers()
    deep = np.linalg.norm(c, axis=1) < 0.5 - 0.5 * np.sqrt(3) * g.size
    assert g.occupancy.reshape(-1)[deep].all()
    # The sub-voxel surface lies closer to the sphere than the binary staircase.
    binary = mv.VoxelGrid(g.origin, g.size, g.occupancy).to_mesh(smooth=False)
    r_sdf = np.abs(np.linalg.norm(mesh.vertices, axis=1) - 0.5).mean()
    r_bin = np.abs(np.linalg.norm(binary.vertices, axis=1) - 0.5).mean()
    assert r_sdf < r_bin


def test_carving_checks_that_the_masks_agree(small_sphere):
    """The carving commands measure how much of each mask the hull covers, and warn when the masks
    disagree (the plain ``visual_hull`` call skips the check: it is the benchmark's kernel)."""
    import warnings

    from mvrecon.carving import CarveOptions, carve

    ds, _ = small_sphere
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        g = carve(ds, "silhouette", CarveOptions(resolution=48), progress=False)
    assert not [w for w in seen if "covers only" in str(w.message)]  # consistent masks: no warning
    assert g.info["mask_coverage"][0] > 0.95
    assert "mask_coverage" not in mv.visual_hull(ds, 48).info
    # one view's mask loses its lower half (a part darker than a threshold, say): every other view's
    # hull is cut there, and the hull no longer covers their masks
    views = []
    for i, v in enumerate(ds.views):
        m = v.mask.copy()
        if i == 0:
            m[m.shape[0] // 2 :] = False
        views.append(mv.View(v.name, v.camera, image=v.image, mask=m))
    cut = mv.Dataset(views, bbox=ds.bbox)
    # a view that looks away from the object (an empty mask) has nothing to cover
    v0 = ds.views[0]
    turn = np.diag([-1.0, 1.0, -1.0])  # half a turn about the camera's y axis, same centre
    away = mv.Camera(v0.camera.K, turn @ v0.camera.R, turn @ v0.camera.t, v0.camera.width, v0.camera.height)
    blank = [*ds.views, mv.View("away.png", away, image=v0.image, mask=np.zeros_like(v0.mask))]
    g = carve(mv.Dataset(blank, bbox=ds.bbox), "silhouette", CarveOptions(resolution=48), progress=False)
    assert g.info["mask_coverage"][0] > 0.95
    # a box that cuts the hull is named as the cause
    lo, hi = (np.asarray(b) for b in ds.bbox)
    small = mv.Dataset(ds.views, bbox=(0.6 * lo, 0.6 * hi))
    with pytest.warns(UserWarning, match="reaches the border of the box, which cuts it: give a larger --bbox"):
        carve(small, "silhouette", CarveOptions(resolution=48), progress=False)
    for method, res in (("silhouette", 48), ("voxel-coloring", 32)):
        with pytest.warns(UserWarning, match=r"visual hull: it covers only \d+% of view .*the masks disagree"):
            g = carve(cut, method, CarveOptions(resolution=res), progress=False)
        if method == "silhouette":
            assert g.info["mask_coverage"][0] < 0.8


def test_mesh_has_no_degenerate_faces_and_outward_normals(small_sphere):
    ds, _ = small_sphere
    mesh = mv.visual_hull(ds, 40).to_mesh()
    assert mesh.is_watertight and mesh.volume > 0
    assert (mesh.area_faces > 0).all()
    # outward: face normals point away from the centre
    assert (np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center) > 0).mean() > 0.99


def _numpy_footprint_pixels(v, X, half, nrm):
    """The pixels (x, y) of a voxel's footprint in view v, as photo.voxel_views defines it: the image
    square of half size ``half`` projected (no normal, or a cross-section within 3 degrees of
    edge-on), or the voxel's square cross-section in the plane normal to ``nrm`` projected affinely,
    each pair of sides at least a pixel apart, within the voxel's circumscribed image (possibly no
    pixel)."""
    uv, z = v.camera.project(X[None])
    u, vv = uv[0]
    r = half * np.sqrt(v.camera.K[0, 0] * v.camera.K[1, 1]) / z[0]
    if np.any(nrm):
        n = np.asarray(nrm, float)
        t1 = np.cross([0.0, 0.0, 1.0], n) if abs(n[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], n)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        ends, _ = v.camera.project(np.array([X + half * t1, X + half * t2]))
        A = (ends - uv[0]).T  # columns: the images a, b of the two half sides
        a, b = A[:, 0], A[:, 1]
        if abs(a[0] * b[1] - a[1] * b[0]) > 0.05 * np.linalg.norm(a) * np.linalg.norm(b):
            corners = np.array([s * a + t * b for s in (-1, 1) for t in (-1, 1)])

            def width_across(side):  # extent of the corners along the unit normal of ``side``
                p = corners @ (np.array([-side[1], side[0]]) / np.linalg.norm(side))
                return p.max() - p.min()

            e = np.array([max(1.0, 1.0 / width_across(b)), max(1.0, 1.0 / width_across(a))])
            cap = max(np.sqrt(3) * r, 1.0)
            out = [
                (x, y)
                for y in range(int(np.ceil(vv - cap)), int(np.floor(vv + cap)) + 1)
                for x in range(int(np.ceil(u - cap)), int(np.floor(u + cap)) + 1)
                if (np.abs(np.linalg.solve(A, [x - u, y - vv])) <= e + 1e-9).all()
            ]
            return out
    if r < 0.5:
        return [(int(np.floor(u + 0.5)), int(np.floor(vv + 0.5)))]
    xs = range(int(np.ceil(u - r)), int(np.floor(u + r)) + 1)
    ys = range(int(np.ceil(vv - r)), int(np.floor(vv + r)) + 1)
    return [(x, y) for y in ys for x in xs]


def _numpy_footprint_means(X, half, views, valid, active, nrm=(0.0, 0.0, 0.0)):
    out = {}
    for k, v in enumerate(views):
        if not active[k]:
            continue
        px = [
            v.image[y, x]
            for x, y in _numpy_footprint_pixels(v, X, half, nrm)
            if 0 <= x < v.camera.width and 0 <= y < v.camera.height and valid[k, y, x]
        ]
        if px:
            out[k] = np.mean(px, axis=0)
    return out


@pytest.mark.parametrize("measure", list(MEASURES))
def test_photo_kernels_match_numpy_reference(small_dimple_box, measure):
    ds, _ = small_dimple_box
    s = photo_setup(ds, measure, None, True)
    rng = np.random.default_rng(2)
    V = len(ds)
    occl = np.zeros(s.views.valid.shape, bool)
    for _ in range(20):
        X = rng.uniform(-0.4, 0.4, 3)
        active = rng.random(V) > 0.3
        means, counts, var = np.zeros((V, 3)), np.zeros(V), np.zeros(V)
        # no normal (the image square), and a random one (the voxel's cross-section across it)
        g = rng.normal(size=3)
        nrm = (0.0, 0.0, 0.0) if rng.random() < 0.4 else tuple(g / np.linalg.norm(g))
        voxel_views(*X, 0.02, nrm, s.views, occl, True, active, means, counts, var)
        ref = _numpy_footprint_means(X, 0.02, ds.views, s.views.valid, active, nrm)
        assert set(np.flatnonzero(counts > 0)) == set(ref)
        for k, m in ref.items():
            assert np.allclose(means[k], m, atol=1e-5)
        if len(ref) >= 2:
            M = np.array(list(ref.values()))
            if measure == "between":
                expect = np.sqrt(((M - M.mean(0)) ** 2).mean()) > 0.05
            elif measure == "robust":
                # weighted median with equal weights: the lower middle value
                med = np.sort(M, axis=0)[(len(M) - 1) // 2]
                expect = (np.abs(M - med).max(axis=1) <= 0.05).sum() < max(2, 0.6 * len(M))
            else:
                continue  # pooled std needs the pixels: checked through the between/robust paths
            assert inconsistent(means, counts, var, np.ones(V), MEASURES[measure], 0.05) == expect


def test_sweep_direction_for_rings():
    root = need_data("middlebury-mvs/dinoSparseRing")
    ds = mv.load(root)
    n, ok, margin = sweep_direction(ds.centers, ds.bbox)
    assert ok.all() and margin > 0
    assert abs(n[2]) < 0.9  # the dino's cameras are not above the world z axis


def test_voxel_coloring_refuses_surrounding_cameras():
    cams = mv.scenes.turntable(8, 3.0, 0.0, second_ring_views=8, second_ring_elevation=-60, width=32, height=24)
    views = [mv.View(f"{i}.png", c, image=np.zeros((24, 32, 3), np.float32)) for i, c in enumerate(cams)]
    ds = mv.Dataset(views, bbox=([-0.5] * 3, [0.5] * 3))
    with pytest.raises(mv.ConfigurationError, match="space carving"):
        mv.voxel_coloring(ds, 16, subset=False)


@pytest.fixture(scope="module")
def cake():
    over = {
        "rig.views": 12,
        "rig.second_ring_views": 6,
        "rig.width": 160,
        "rig.height": 120,
        "object.mesh_spacing": 0.008,
    }
    return build_scene("wedding-cake", over)


def test_photo_methods_carve_concavities_the_hull_cannot(cake):
    """Voxel coloring and space carving remove most of the hull's excess and keep the object."""
    ds, mesh = cake
    shape = scene_shape(ds)
    res = 64
    hull = mv.visual_hull(ds, res)
    inside = shape.contains(hull.centers()).reshape(hull.shape)
    excess = (hull.occupancy & ~inside).sum()
    obj = inside.sum()
    hm = surface_metrics(hull.to_mesh(), mesh, ds.views, n_points=40_000)
    # the mechanism, with fixed thresholds (at mid-grey; the kernels scale them with brightness; the estimated
    # defaults are checked on other scenes in test_carving_photo.py)
    for fn, kw in (
        (mv.voxel_coloring, dict(threshold=0.07, min_views=2)),
        (mv.space_carving, dict(threshold=0.1, min_views=4)),
    ):
        g = fn(ds, res, **kw)
        removed = 1 - (g.occupancy & ~inside).sum() / excess
        lost = (~g.occupancy & inside).sum() / obj
        m = surface_metrics(g.to_mesh(), mesh, ds.views, n_points=40_000)
        # space carving: 0.49 since views are weighted by foreshortening and gains normalised
        assert removed >= (0.5 if fn is mv.voxel_coloring else 0.45), (fn.__name__, removed)
        assert lost <= 0.03, (fn.__name__, lost)
        assert m["accuracy"] <= hm["accuracy"] + g.size
        assert m["completeness"] > hm["completeness"]
        # surface voxels that cameras see are coloured (the floor of the box is never seen)
        assert g.colors[g.surface_mask()].any(axis=-1).mean() > 0.3


def test_space_carving_rounds_from_the_hull(cake, monkeypatch):
    """From the hull: at most two rounds; a round that erodes (carves more than half of the round
    before) is undone, which leaves exactly the one-round result."""
    import importlib

    sc = importlib.import_module("mvrecon.carving.space_carving")
    ds, _ = cake
    g = mv.space_carving(ds, 32)
    assert g.info["start"] == "visual hull" and 1 <= g.info["rounds"] <= 2
    one = mv.space_carving(ds, 32, max_rounds=1)
    real, counts = sc._carve_round, []

    def eroding(occ, *args):
        tested, carved, vis, slot = real(occ, *args)
        counts.append(carved)
        if len(counts) == 2:  # the second round also eats a slab of the object
            idx = np.argwhere(occ)[: max(counts[0], 10)]
            occ[tuple(idx.T)] = False
            carved += len(idx)
        return tested, carved, vis, slot

    monkeypatch.setattr(sc, "_carve_round", eroding)
    g = mv.space_carving(ds, 32, max_rounds=5)
    assert len(counts) == 2 and "undone" in g.info["stopped"] and g.info["rounds"] == 1
    assert np.array_equal(g.occupancy, one.occupancy) and np.array_equal(g.colors, one.colors)


def test_carving_is_deterministic(cake):
    ds, _ = cake
    a = mv.space_carving(ds, 32)
    b = mv.space_carving(ds, 32)
    assert np.array_equal(a.occupancy, b.occupancy) and np.array_equal(a.colors, b.colors)


def test_voxel_grid_exports(tmp_path, small_sphere):
    ds, _ = small_sphere
    g = mv.visual_hull(ds, 32)
    g.save(tmp_path / "g.npz")
    back = mv.VoxelGrid.load(tmp_path / "g.npz")
    assert np.array_equal(back.occupancy, g.occupancy) and np.array_equal(back.sdf, g.sdf)
    g.save(tmp_path / "s.ply")
    pc = trimesh.load(tmp_path / "s.ply")
    assert len(pc.vertices) == g.surface_mask().sum()
    for ext in (".ply", ".obj", ".glb", ".stl"):
        mv.save_mesh(g.to_mesh(), tmp_path / f"m{ext}")
        m = trimesh.load(tmp_path / f"m{ext}", force="mesh")
        assert len(m.faces) > 100


def test_memory_guard_refuses_huge_grid(small_sphere, monkeypatch):
    ds, _ = small_sphere
    monkeypatch.setenv("MVRECON_MEMORY_LIMIT", str(50 << 20))
    with pytest.raises(mv.MemoryLimitError, match=r"visual hull 2048x2048x\d+ needs an estimated [0-9.]+ GiB"):
        mv.visual_hull(ds, 2048)


def test_cli_carve_end_to_end(tmp_path):
    d = tmp_path / "scene"
    base = [sys.executable, "-m", "mvrecon.cli"]
    sets = scene_set_args(TINY_CLI)
    r = subprocess.run([*base, "scene", "dimple-box", "-o", str(d), "--quiet", *sets], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "hull.glb"
    r = subprocess.run(
        [*base, "carve", str(d), "--resolution", "32", "-o", str(out), "--quiet"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert f"wrote {out}" in r.stdout
    m = trimesh.load(out, force="mesh")
    assert len(m.faces) > 100
    # scored as the benchmarks score: inside the box, completeness over the truth two views see
    ds = mv.load(d)
    truth = ds.ground_truth["mesh"]
    j = tmp_path / "m.json"
    r = subprocess.run(
        [*base, "evaluate", str(out), str(truth), "--dataset", str(d), "--json", str(j)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    got = json.loads(j.read_text())["metrics"]
    want = surface_metrics(mv.load_mesh(out), mv.load_mesh(truth), ds.views, region=ds.bbox)
    assert got == pytest.approx(want, rel=1e-6)
    assert got != pytest.approx(surface_metrics(mv.load_mesh(out), mv.load_mesh(truth)), rel=1e-3)
    away = tmp_path / "away.ply"  # a mesh in another frame (a recentred GLB, another dataset's mesh)
    mv.load_mesh(out).apply_translation((100.0, 0.0, 0.0)).export(away)
    r = subprocess.run([*base, "evaluate", str(away), str(truth), "--dataset", str(d)], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "no part of the mesh lies inside" in r.stderr and "drop --dataset" in r.stderr
    # existing output is kept without --overwrite; bad values give one line and status 2
    r = subprocess.run([*base, "carve", str(d), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "exists" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(
        [*base, "carve", str(d), "--resolution", "-3", "-o", str(tmp_path / "x.ply")], capture_output=True, text=True
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.ply").exists()


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"resolution": -3}, "resolution"),
        ({"resolution": 1.5}, "resolution"),
        ({"measure": "nope"}, "measure"),
        ({"threshold": 0.0}, "threshold"),
        ({"threshold": float("nan")}, "threshold"),
        ({"agree": 1.5}, "agree"),
        ({"max_angle": -1}, "max_angle"),
        ({"min_views": 0}, "min_views"),
        ({"max_rounds": 0}, "max_rounds"),
        ({"use_hull": "yes"}, "use_hull"),
    ],
)
def test_carve_options_refuse_bad_values_in_one_line(kw, name):
    with pytest.raises(mv.InputError) as e:
        mv.carving.CarveOptions(**kw)
    msg = str(e.value)
    assert name in msg and "must be" in msg and "\n" not in msg


def test_carve_dispatches_and_refuses_options_a_method_does_not_use(small_dimple_box):
    from mvrecon.carving import CARVE_METHODS, CarveOptions, carve

    ds, _ = small_dimple_box
    assert CARVE_METHODS == ("silhouette", "voxel-coloring", "space-carving")
    with pytest.raises(mv.InputError, match="threshold does not apply to silhouette"):
        carve(ds, "silhouette", CarveOptions(resolution=16, threshold=0.1))
    with pytest.raises(mv.InputError, match="max_rounds does not apply to voxel-coloring"):
        carve(ds, "voxel-coloring", CarveOptions(resolution=16, max_rounds=2))
    with pytest.raises(mv.InputError, match="unknown carving method 'hull'"):
        carve(ds, "hull")
    a = carve(ds, "voxel-coloring", CarveOptions(resolution=20, min_views=3), progress=False)
    b = mv.voxel_coloring(ds, 20, min_views=3)
    assert np.array_equal(a.occupancy, b.occupancy)
    h = carve(ds, "silhouette", CarveOptions(resolution=20), progress=False)
    assert h.info["method"] == "silhouette"
    with pytest.raises(mv.InputError, match="measure"):
        mv.space_carving(ds, 16, measure="median")  # the functions validate through CarveOptions


def test_photo_methods_start_inside_the_recipe_margin(tmp_path, monkeypatch):
    """A Middlebury folder without masks gets the recipe's silhouettes, 3 px wider than the object on
    purpose (a hull must not cut it); the photo methods start from the recipe's closing instead: a shell of
    free space that close to the surface is hard to tell from it."""
    import shutil

    import mvrecon.carving.prepare as prepare

    ds, _ = build_scene("dimple-box", {**SMALL_BRIGHT})
    out = mv.save_dataset(ds, tmp_path / "mb", format="middlebury")
    shutil.rmtree(out / "masks")
    (out / "scene_good_silhouette_images.txt").unlink()
    rc = mv.load(out)
    shape = scene_shape(ds)
    hull = mv.visual_hull(rc, 48)
    inside = shape.contains(hull.centers()).reshape(hull.shape)
    excess = hull.occupancy & ~inside
    res = {}
    for kept in (3.0, 0.0):
        monkeypatch.setattr(prepare, "RECIPE_MARGIN_KEPT", kept)
        g = mv.voxel_coloring(rc, 48)
        res[kept] = ((excess & ~g.occupancy).sum() / excess.sum(), (inside & ~g.occupancy).sum() / inside.sum())
    assert "without its 3 px margin" in g.info["start_masks"]
    # from the closing: most of the wide hull's excess goes and the object stays; from the wide hull
    # less of it goes (with the inward test, photo.INWARD_TEST, measured: 48.6 % removed and 0.08 %
    # lost, against 52.9 % and 0.14 % from the closing; before that test the wide start also ate
    # into the object, 1.2-4.1 % against 0.3-0.7 %)
    assert res[0.0][0] > 0.5 and res[0.0][1] < 0.02, res
    assert res[0.0][0] > res[3.0][0] + 0.02 and res[3.0][1] < 0.02, res
