import numpy as np
import pytest
from scipy.ndimage import map_coordinates

import mvrecon as mv
from mvrecon.scenes import Renderer, Surface, build_scene, list_scenes, make_shape, write_scene


def _sphere_renderer():
    mesh = make_shape({"shape": "sphere", "radius": 0.5}).mesh()
    return Renderer([Surface(mesh, {"kind": "noise", "scale": 0.08}, True, True)], supersample=1)


def test_sphere_pole_lands_where_camera_projects_it():
    """The renderer puts an analytic point where Camera.project says, to a tenth of a pixel."""
    r = _sphere_renderer()
    cam = mv.Camera.look_at([2.2, -0.8, 1.2], [0, 0, 0.1], width=200, height=150, fov_deg=35)
    _, mask, depth = r.render(cam)
    pole = np.array([[0.0, 0.0, 0.5]])
    (u, v), z = cam.project(pole)[0][0], cam.project(pole)[1][0]
    d_at = map_coordinates(depth.astype(np.float64), [[v], [u]], order=1)[0]
    gy, gx = np.gradient(depth.astype(np.float64))
    slope = np.hypot(map_coordinates(gx, [[v], [u]], order=1)[0], map_coordinates(gy, [[v], [u]], order=1)[0])
    assert slope > 0.005  # the surface is inclined there, so a pixel shift would show in depth
    assert abs(d_at - z) / slope < 0.1
    # A renderer half a pixel off would fail the same check.
    shifted = cam.shifted(0.5)
    _, _, depth2 = r.render(shifted)
    d2 = map_coordinates(depth2.astype(np.float64), [[v], [u]], order=1)[0]
    assert abs(d2 - z) / slope > 0.3


def test_sphere_silhouette_centroid_matches_projected_contour():
    r = _sphere_renderer()
    cam = mv.Camera.look_at([0.3, -2.5, 0.9], [0.05, 0, 0], width=240, height=180, fov_deg=40)
    _, mask, _ = r.render(cam)
    # Occluding contour of the sphere: the circle of tangency seen from the camera centre.
    C = cam.center
    d = np.linalg.norm(C)
    n = C / d
    rr = 0.5
    c0 = n * rr**2 / d
    rad = rr * np.sqrt(1 - rr**2 / d**2)
    a = np.cross(n, [0, 0, 1])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    th = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    pts = c0 + rad * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)
    uv, _ = cam.project(pts)
    x, y = uv[:, 0], uv[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = cross.sum() / 2
    cx = ((x + np.roll(x, -1)) * cross).sum() / (6 * area)
    cy = ((y + np.roll(y, -1)) * cross).sum() / (6 * area)
    vv, uu = np.nonzero(mask)
    assert abs(mask.sum() - abs(area)) / abs(area) < 0.01
    assert abs(uu.mean() - cx) < 0.1 and abs(vv.mean() - cy) < 0.1


def test_rendered_colour_is_photo_consistent(small_sphere):
    """A surface point has the same colour in every view that sees it (Lambertian, world-fixed light)."""
    ds, _ = small_sphere
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(400, 3))
    X = 0.5 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    samples = [[] for _ in X]
    for v in ds.views:
        uv, z = v.camera.project(X)
        ok = v.camera.in_image(uv, margin=-2)
        d = map_coordinates(v.depth.astype(np.float64), [uv[ok, 1], uv[ok, 0]], order=1)
        vis = np.flatnonzero(ok)[np.abs(d - z[ok]) < 0.005]
        cols = np.stack([map_coordinates(v.image[..., c], [uv[vis, 1], uv[vis, 0]], order=1) for c in range(3)], 1)
        for i, c in zip(vis, cols, strict=True):
            samples[i].append(c)
    stds = [np.std(np.array(s), axis=0).max() for s in samples if len(s) >= 3]
    assert len(stds) > 200
    # Tolerance: 8-bit quantisation, bilinear sampling of a texture with ~10 px features,
    # and the 2x2 supersampling footprint that varies with foreshortening.
    assert np.median(stds) < 0.02
    assert np.percentile(stds, 90) < 0.045


def test_catalogue_lists_scenes_and_each_renders_and_loads(tmp_path):
    specs = list_scenes()
    assert len(specs) >= 5
    names = ("sphere", "dimple-box", "wedding-cake", "random-dots", "cake-stereo", "multi-baseline")
    for name in (*names, "photo-box", "photo-cake"):
        assert name in specs
    small = {"rig.width": 64, "rig.height": 48, "object.mesh_spacing": 0.02}
    for name, spec in specs.items():
        over = dict(small)
        if spec.get("generator") == "random_dots":
            over = {}
        elif spec["rig"]["kind"] == "turntable":
            over.update({"rig.views": 4, "rig.second_ring_views": 0})
        if spec.get("object", {}).get("shape") == "sphere":
            over.pop("object.mesh_spacing")
        out = write_scene(name, tmp_path / name, overrides=over, progress=False)
        ds = mv.load(out)
        assert ds.format == "native" and len(ds) >= 2
        assert ds.ground_truth["mesh"].is_file()
        assert ds.views[0].depth is not None and (ds.views[0].depth > 0).any()
        assert ds.bbox is not None


def test_shapes_are_closed_with_outward_normals():
    for spec in (
        {"shape": "sphere", "radius": 0.5},
        {"shape": "dimple_box", "mesh_spacing": 0.01},
        {"shape": "wedding_cake", "mesh_spacing": 0.01},
    ):
        s = make_shape(spec)
        m = s.mesh()
        assert m.is_watertight and m.volume > 0
        # The analytic inside test agrees with the mesh volume (Monte Carlo).
        rng = np.random.default_rng(0)
        lo, hi = s.bounds
        P = rng.uniform(lo, hi, size=(200_000, 3))
        vol = s.contains(P).mean() * np.prod(hi - lo)
        assert abs(vol - m.volume) / m.volume < 0.02


def test_random_dots_pair_is_exact():
    ds, mesh = build_scene("random-dots")
    left, right = ds.views[0].image[..., 0], ds.views[1].image[..., 0]
    f, B = ds.meta["stereo"]["focal"], ds.meta["stereo"]["baseline"]
    disp = f * B / ds.views[0].depth
    H, W = left.shape
    vv, uu = np.mgrid[0:H, 0:W]
    d = np.round(disp).astype(int)
    ok = uu - d >= 0
    # Every left pixel equals its match in the right image unless occluded by the square there.
    match = left[ok] == right[vv[ok], (uu - d)[ok]]
    assert match.mean() > 0.97
    assert set(np.unique(d)) == {4, 12}


def test_unknown_scene_is_refused():
    with pytest.raises(mv.InputError, match="unknown scene"):
        build_scene("no-such-scene")


def test_specular_highlight_is_added_and_view_dependent():
    """The Blinn-Phong part only adds light, and where it peaks moves with the viewpoint."""
    mesh = make_shape({"shape": "sphere", "radius": 0.5}).mesh()
    tex = {"kind": "noise", "scale": 0.08}
    matte = Renderer([Surface(mesh, tex, True, True)], supersample=1)
    glossy = Renderer([Surface(mesh, tex, True, True)], supersample=1, specular=0.4, shininess=30)
    peaks = []
    for eye in ([2.5, 0.0, 0.6], [0.0, 2.5, 0.6]):
        cam = mv.Camera.look_at(eye, [0, 0, 0], width=96, height=72, fov_deg=35)
        a, mask, _ = matte.render(cam)
        b, _, _ = glossy.render(cam)
        extra = (b - a).mean(axis=2)
        assert extra[mask].min() > -2.0 / 255  # 8-bit rounding only: never darker
        assert extra.max() > 0.15  # a visible highlight
        # the highlight's surface point: the back-projected pixel of the strongest extra light
        v, u = np.unravel_index(np.argmax(extra), extra.shape)
        o, d = cam.rays(np.array([[u, v]], float))
        _, depth, _ = matte.render(cam)
        peaks.append(o[0] + depth[v, u] * d[0])
    assert np.linalg.norm(peaks[0] - peaks[1]) > 0.2


def test_photo_scene_effects_loose_box_and_imperfect_masks():
    over = {"rig.width": 96, "rig.height": 72, "rig.views": 4, "object.mesh_spacing": 0.02}
    exact_spec = {**mv.scenes.get_spec("photo-box")}
    exact_spec.pop("masks")
    exact_spec["box"] = {"pad": 0.05}
    ds, _ = build_scene("photo-box", over)
    ex, _ = build_scene(exact_spec, over)
    lo, hi = (np.asarray(b, float) for b in mv.scenes.scene_shape(ds).bounds)
    blo, bhi = ds.bbox
    # loose: contains the object, more than the tight 5 % pad on some side, still stands on the floor
    assert (blo <= lo + 1e-9).all() and (bhi >= hi - 1e-9).all()
    ext = float(np.max(hi - lo))
    assert max((lo - blo).max(), (bhi - hi).max()) > 0.1 * ext
    assert abs(blo[2] - lo[2]) < 1e-9
    assert "loose" in ds.bbox_source and "boundary errors" in ds.mask_source
    from scipy.ndimage import distance_transform_edt

    for v, e in zip(ds.views, ex.views, strict=True):
        assert (v.image == e.image).all()  # masks and box come from their own random stream
        wrong = v.mask != e.mask
        assert 0 < wrong.mean() < 0.05
        # errors sit at the boundary: within a few error scales of the exact contour
        dist = np.minimum(distance_transform_edt(e.mask), distance_transform_edt(~e.mask))
        assert dist[wrong].max() <= 8
        assert v.mask.sum() > e.mask.sum()  # the positive bias grows the mask on balance
    # white balance: the channel ratios of the object vary across views beyond what noise explains
    ratios = [v.image[v.mask][:, 0].mean() / v.image[v.mask][:, 2].mean() for v in ex.views]
    assert np.std(ratios) > 0.01
