import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import SMALL_CLI, need_data, scene_set_args
from PIL import Image

import mvrecon as mv
from mvrecon.evaluate.surface import surface_metrics
from mvrecon.fusion.tsdf import TSDFVolume
from mvrecon.mvs.filtering import consistency_count
from mvrecon.scenes import Renderer, Surface, build_scene, line
from mvrecon.scenes.shapes import plane_mesh
from mvrecon.stereo import multi_baseline, plane_sweep
from mvrecon.stereo.aggregate import box_filter


def test_box_filter_matches_numpy():
    a = np.random.default_rng(0).random((23, 31)).astype(np.float32)
    got = box_filter(a, 2)
    p = np.pad(a, 2)
    ref = sum(p[2 + dy : 2 + dy + 23, 2 + dx : 2 + dx + 31] for dy in range(-2, 3) for dx in range(-2, 3))
    assert np.allclose(got, ref, atol=1e-4)


def _plane_dataset(normal, center=(0, 0, 0), views=5):
    mesh = plane_mesh(center, normal, 4.0)
    r = Renderer([Surface(mesh, {"kind": "noise", "scale": 0.03, "seed": 7}, True)], supersample=2)
    cams = line(views, 0.1, 2.5, direction=(0, 1, 0), width=160, height=120, fov=40)
    vs = []
    for i, c in enumerate(cams):
        img, m, d = r.render(c)
        vs.append(mv.View(f"{i}.png", c, image=img, depth=d))
    return mv.Dataset(vs, bbox=([-1.5, -1.0, -1.5], [1.5, 1.0, 1.5]))


@pytest.mark.parametrize("normal", [(0, -1, 0), (0.5, -1, 0.3)], ids=["fronto-parallel", "slanted"])
def test_plane_sweep_recovers_planes(normal):
    ds = _plane_dataset(normal)
    depth, conf = plane_sweep(ds, 2, [0, 1, 3, 4], 96, return_confidence=True)
    gt = ds.views[2].depth
    inner = np.zeros_like(gt, bool)
    inner[10:-10, 10:-10] = True
    rel = np.abs(depth - gt)[inner] / gt[inner]
    # planes are 1 % apart in depth here: sub-plane refinement gets well below that
    assert np.median(rel) < 0.004
    assert (rel < 0.01).mean() > 0.95
    assert conf.min() >= 0 and conf.max() <= 1


def test_best_k_handles_occlusion_better_than_sum():
    ds, _ = build_scene("multi-baseline", {"rig.width": 200, "rig.height": 150})
    ref, nb = 3, [1, 2, 4, 5]
    gt = ds.views[ref].depth
    d_sum = plane_sweep(ds, ref, nb, 96, k_best=4, use_mask=False)
    d_best = plane_sweep(ds, ref, nb, 96, k_best=2, use_mask=False)
    # band around the occluding contour of the sphere, where some neighbours see behind it
    from scipy.ndimage import binary_dilation

    m = ds.views[ref].mask
    band = binary_dilation(m, iterations=6) & ~m
    bad_sum = (np.abs(d_sum - gt) / gt > 0.02)[band].mean()
    bad_best = (np.abs(d_best - gt) / gt > 0.02)[band].mean()
    assert bad_best < 0.6 * bad_sum, (bad_best, bad_sum)


@pytest.fixture(scope="module")
def sphere_views():
    return build_scene("sphere")


def _numpy_tsdf_voxel(X, cams, depths, trunc):
    num = den = 0.0
    for c, d in zip(cams, depths, strict=True):
        (u, v), z = c.project(X[None])[0][0], c.project(X[None])[1][0]
        ui, vi = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        if z <= 0 or not (0 <= ui < c.width and 0 <= vi < c.height) or d[vi, ui] <= 0:
            continue
        dn = d[vi, ui]
        x0, y0 = int(np.floor(u)), int(np.floor(v))
        if 0 <= x0 and 0 <= y0 and x0 + 1 < c.width and y0 + 1 < c.height:
            q = d[y0 : y0 + 2, x0 : x0 + 2]
            if (q > 0).all() and (np.abs(q - dn) <= trunc).all():
                fx, fy = u - x0, v - y0
                dn = (q[0, 0] * (1 - fx) + q[0, 1] * fx) * (1 - fy) + (q[1, 0] * (1 - fx) + q[1, 1] * fx) * fy
        sdf = dn - z
        if sdf < -trunc:
            continue
        num += min(1.0, sdf / trunc)
        den += 1
    return num / den if den else None


def test_tsdf_kernel_matches_numpy_reference(sphere_views):
    ds, _ = sphere_views
    views = ds.views[:6]
    vol = TSDFVolume(ds.bbox, 0.02)
    for v in views:
        vol.integrate(v.depth, v.camera)
    rng = np.random.default_rng(0)
    blocks = rng.choice(vol.n_blocks, 20, replace=False)
    checked = 0
    for b in blocks:
        bi = vol.order[b]
        for i, j, k in rng.integers(0, 8, (5, 3)):
            X = vol.origin + ((bi * 8 + [i, j, k]) + 0.5) * vol.voxel_size
            ref = _numpy_tsdf_voxel(X, [v.camera for v in views], [v.depth for v in views], vol.truncation)
            if ref is None:
                assert vol.weight[b, i, j, k] == 0
            else:
                assert abs(vol.tsdf[b, i, j, k] - ref) < 1e-4
                checked += 1
    assert checked > 20


def test_tsdf_of_exact_depth_is_accurate_and_a_half_pixel_shift_breaks_it(sphere_views):
    ds, mesh = sphere_views
    results = {}
    for shift in (0.0, 0.5):
        vol = TSDFVolume(ds.bbox, 0.005)
        for v in ds.views:
            vol.integrate(v.depth, v.camera.shifted(shift) if shift else v.camera, v.image)
        m = vol.extract_mesh()
        results[shift] = surface_metrics(m, mesh, ds.views, threshold=0.0125, n_points=100_000)
        if shift == 0.0:
            r = np.linalg.norm(m.vertices, axis=1)
            assert abs(np.median(r) - 0.5) < 0.001  # the sphere's radius
            assert m.visual.vertex_colors[:, :3].std() > 5  # colours were fused
            dense = np.prod(np.ceil((ds.bbox[1] - ds.bbox[0]) / vol.voxel_size)) * (4 + 4 + 12)
            assert vol.nbytes < 0.35 * dense  # blocks only near the surface
    assert results[0.0]["accuracy"] <= 0.0012
    assert results[0.0]["completeness"] >= 0.95
    assert results[0.5]["accuracy"] > 0.0012


def test_tsdf_errors():
    with pytest.raises(mv.InputError, match="voxel_size"):
        TSDFVolume(([0, 0, 0], [1, 1, 1]), 0)
    vol = TSDFVolume(([0, 0, 0], [1, 1, 1]), 0.1)
    with pytest.raises(mv.InputError, match="empty"):
        vol.extract_mesh()


def test_consistency_filter_rejects_outliers(sphere_views):
    ds, _ = sphere_views
    v0, v1, v2 = ds.views[0], ds.views[1], ds.views[2]
    d = v0.depth.copy()
    d[50:60, 50:60] *= 1.2  # wrong depths
    cnt = consistency_count(d, v0.camera, [(v1.depth, v1.camera), (v2.depth, v2.camera)])
    good = (v0.depth > 0) & (cnt >= 1)
    assert (cnt[50:60, 50:60] == 0).all()
    assert good.sum() > 0.8 * (v0.depth > 0).sum() - 100


def test_multi_baseline_beats_two_view_on_synthetic_repetition():
    # a 1-D periodic texture is ambiguous for one baseline; several baselines disambiguate it
    rng = np.random.default_rng(3)
    W, H, true_d = 160, 40, 3.25
    xs = np.arange(W + 80, dtype=float)
    row = 0.5 + 0.4 * np.sin(2 * np.pi * xs / 9.0)
    imgs = []
    for j in range(5):
        shift = true_d * j
        img = np.interp(np.arange(W) + 40 + shift, xs, row)  # view j sees ref pixel x at x - d * j
        noise = 0.02 * rng.standard_normal((H, W))  # independent image noise breaks the ties
        imgs.append((np.tile(img, (H, 1)) + noise).astype(np.float32))
    d_multi = multi_baseline(imgs, 0, 8, window=5)
    d_two = multi_baseline([imgs[0], imgs[4]], 0, 32, step=1.0, window=5) / 4
    inner = np.s_[:, 45:-10]
    assert np.median(np.abs(d_multi[inner] - true_d)) < 0.1
    assert (np.abs(d_multi[inner] - true_d) < 0.25).mean() > (np.abs(d_two[inner] - true_d) < 0.25).mean()


def test_multi_baseline_on_middlebury_2001():
    root = need_data("middlebury-stereo-2001")
    for name in ("sawtooth", "barn1", "bull"):
        ims = [np.asarray(Image.open(root / name / f"im{i}.ppm")).astype(np.float32) / 255 for i in range(9)]
        gt = np.asarray(Image.open(root / name / "disp2.pgm")).astype(np.float32) / 8
        valid = gt > 0
        mx = gt.max() / 4 * 1.2
        dm = multi_baseline(ims, 2, mx, window=5)
        d2 = multi_baseline([ims[2], ims[6]], 0, 4 * mx, step=1.0, window=5)
        bad_m = (np.abs(4 * dm - gt) > 1)[valid].mean()
        bad_2 = (np.abs(d2 - gt) > 1)[valid].mean()
        assert bad_m <= 0.8 * bad_2, (name, bad_m, bad_2)


def test_multi_baseline_errors():
    with pytest.raises(mv.InputError, match="differ in size"):
        multi_baseline([np.zeros((4, 5)), np.zeros((4, 6))], 0, 2)
    with pytest.raises(mv.InputError, match="max_disp"):
        multi_baseline([np.zeros((4, 5)), np.zeros((4, 5))], 0, 0)


def _run(*args):
    return subprocess.run([sys.executable, "-m", "mvrecon.cli", *args], capture_output=True, text=True)


SMALL = scene_set_args(SMALL_CLI)


@pytest.fixture(scope="module")
def small_scene_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene") / "box"
    r = _run("scene", "dimple-box", "-o", str(d), "--quiet", *SMALL)
    assert r.returncode == 0, r.stderr
    return d


def test_reconstruct_end_to_end(small_scene_dir, tmp_path):
    out = tmp_path / "rec"
    r = _run("reconstruct", str(small_scene_dir), "-o", str(out), "--method", "tsdf", "--planes", "64", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "method: tsdf (chosen with --method)" in r.stdout
    for f in ("mesh.ply", "mesh.glb", "report.html", "run.json"):
        assert (out / f).is_file()
    run = json.loads((out / "run.json").read_text())
    assert run["metrics"]["accuracy"] < 0.03 and run["metrics"]["completeness"] > 0.75
    g = trimesh.load(out / "mesh.glb", force="mesh")
    assert len(g.faces) > 1000
    r = _run("reconstruct", str(small_scene_dir), "-o", str(out))
    assert r.returncode == 2 and "exists" in r.stderr


def test_depth_then_fuse_and_mismatched_depth_folder(small_scene_dir, tmp_path):
    dd = tmp_path / "depth"
    r = _run("depth", str(small_scene_dir), "-o", str(dd), "--planes", "48", "--quiet")
    assert r.returncode == 0, r.stderr
    meta = json.loads((dd / "depth.json").read_text())
    assert len(meta["views"]) == 15 and (dd / "images_000.pfm").is_file() and (dd / "images_000.conf.pfm").is_file()
    r = _run("fuse", str(small_scene_dir), str(dd), "-o", str(tmp_path / "f.ply"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert len(trimesh.load(tmp_path / "f.ply").faces) > 1000
    # plane-sweep depth has no normals: Poisson is refused in one line
    r = _run("fuse", str(small_scene_dir), str(dd), "-o", str(tmp_path / "p.ply"), "--mesher", "poisson")
    assert r.returncode == 2 and "needs normal maps" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # a depth folder from another dataset (other view names) is refused with one line
    meta["views"] = meta["views"][:3]
    (dd / "depth.json").write_text(json.dumps(meta))
    r = _run("fuse", str(small_scene_dir), str(dd), "-o", str(tmp_path / "g.ply"))
    assert r.returncode == 2 and "no depth map for 12 of the dataset's 15 views" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "g.ply").exists()


def test_patchmatch_folder_carries_normals_and_fuses_with_poisson(small_scene_dir, tmp_path):
    dd = tmp_path / "pm"
    r = _run("depth", str(small_scene_dir), "-o", str(dd), "--method", "patchmatch", "--iterations", "1", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "normals" in r.stdout
    views = json.loads((dd / "depth.json").read_text())["views"]
    assert all(e["normal"] == Path(e["depth"]).stem + ".normal.pfm" and (dd / e["normal"]).is_file() for e in views)
    out = tmp_path / "p.ply"
    r = _run("fuse", str(small_scene_dir), str(dd), "-o", str(out), "--mesher", "poisson", "--voxel-size", "0.02")
    assert r.returncode == 0, r.stderr
    assert "Poisson:" in r.stdout and len(trimesh.load(out).faces) > 1000
    rec = json.loads(Path(f"{out}.run.json").read_text())
    # the consistent fusion's defaults (the sweep's fusion has no witness rule and a confidence floor of 0.1)
    assert rec["options"]["mesher"] == "poisson" and rec["options"]["witness_agree"] is True
    assert rec["options"]["min_conf"] is None


def test_sweep_costs_share_one_vocabulary_and_options():
    from mvrecon.mvs import SweepOptions, compute_depths

    ds = _plane_dataset((0, -1, 0))
    nb = [0, 1, 3, 4]
    gt = ds.views[2].depth
    inner = np.zeros_like(gt, bool)
    inner[10:-10, 10:-10] = True
    for old, new in (("ad", "sad"), ("sd", "ssd")):
        assert np.array_equal(plane_sweep(ds, 2, nb, 48, cost=old), plane_sweep(ds, 2, nb, 48, cost=new))
    for cost in ("census", "zncc", "ssd", "variance"):
        d, c = plane_sweep(ds, 2, nb, 96, cost=cost, return_confidence=True)
        rel = np.abs(d - gt)[inner] / gt[inner]
        assert (rel < 0.01).mean() > 0.9, cost
        assert 0 <= c.min() and c.max() <= 1
        # same input, same output (planes run in parallel, each with its own buffers)
        assert np.array_equal(d, plane_sweep(ds, 2, nb, 96, cost=cost)), cost
    o = SweepOptions(planes=48, cost="census", window=7, k_best=3)
    assert np.array_equal(
        plane_sweep(ds, 2, nb, options=o), plane_sweep(ds, 2, nb, 48, cost="census", window=7, k_best=3)
    )
    for bad, message in ((dict(cost="mi"), "unknown cost"), (dict(window=4), "odd"), (dict(planes=1), "planes")):
        with pytest.raises(mv.InputError, match=message):
            SweepOptions(**bad)
    res = compute_depths(ds, options=SweepOptions(planes=32, neighbors=2), progress=False)
    again = compute_depths(ds, planes=32, neighbors=2, progress=False)
    assert all(np.array_equal(a, b) for a, b in zip(res.depths, again.depths, strict=True))
    assert res.options["planes"] == 32 and res.options["cost"] == "sad"


def test_multi_baseline_costs_and_confidence():
    from mvrecon.stereo import MultiBaselineOptions

    rng = np.random.default_rng(7)
    H, W, d = 30, 90, 1.5
    tex = rng.random((H, W + 40)).astype(np.float32)
    xs = np.arange(W + 40, dtype=np.float64)
    imgs = [
        np.stack([np.interp(np.arange(W) + 20 - j * d, xs, row) for row in tex]).astype(np.float32) for j in range(4)
    ]
    # view j sees the point of view 0's pixel x at x + j d: camera moving right means x - d b, so flip the sign
    imgs = imgs[::-1]
    ref_d = {}
    for cost in ("ssd", "sad", "zncc", "census"):
        disp, conf = multi_baseline(imgs, 3, 4, cost=cost, return_confidence=True)
        inner = disp[5:-5, 25:-10]
        assert np.median(np.abs(inner - d)) < 0.1, cost
        assert 0 <= conf.min() and conf.max() <= 1
        ref_d[cost] = disp
    assert np.array_equal(multi_baseline(imgs, 3, 4, cost="sd"), ref_d["ssd"])
    assert np.array_equal(multi_baseline(imgs, 3, options=MultiBaselineOptions(max_disp=4, cost="ad")), ref_d["sad"])
    with pytest.raises(mv.InputError, match="unknown cost"):
        multi_baseline(imgs, 0, 4, cost="variance")


def test_surface_metrics_of_a_mesh_outside_the_region_are_the_worst_not_an_error():
    """A mesh with no sample in the scored region (another frame, another dataset) scores the worst
    values instead of failing on an empty percentile."""
    truth = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    away = truth.copy().apply_translation((10.0, 0.0, 0.0))
    m = surface_metrics(away, truth, region=((-1, -1, -1), (1, 1, 1)), n_points=2000)
    assert m["accuracy"] == np.inf and m["completeness"] == 0.0 and m["fscore"] == 0.0
    same = surface_metrics(truth, truth, region=((-1, -1, -1), (1, 1, 1)), n_points=2000)
    assert same["completeness"] > 0.99 and same["accuracy"] < 0.01
