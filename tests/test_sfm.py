"""Structure from motion (pycolmap, CPU): a rendered turntable's rig is recovered up to a similarity."""

from __future__ import annotations

import argparse
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("pycolmap")

import mvrecon as mv  # noqa: E402
from mvrecon.errors import DatasetError, InputError  # noqa: E402
from mvrecon.io.images import write_image  # noqa: E402
from mvrecon.sfm import is_photo_folder, rescale, rig_errors, run_sfm, similarity  # noqa: E402

#: A turntable SIFT can follow: 24 views 15 degrees apart, one ring, 320x240.
#: SIFT features per image: enough for the rig, few enough for a fast exhaustive match.
FEATURES = 512
RING = {
    "rig.views": 24,
    "rig.second_ring_views": 0,
    "rig.width": 320,
    "rig.height": 240,
    "object.mesh_spacing": 0.01,
}


@pytest.fixture(scope="module")
def turntable(tmp_path_factory):
    """(folder of the rendered photos, exact cameras by file name)."""
    from scipy.ndimage import distance_transform_edt

    from mvrecon.scenes import build_scene

    ds, _ = build_scene("dimple-box", RING)
    d = tmp_path_factory.mktemp("photos")
    masks = tmp_path_factory.mktemp("masks")
    for i, v in enumerate(ds):
        write_image(d / f"{i:03d}.png", v.image)
        # the silhouette less a 4-pixel rim: no features on the outline
        m = distance_transform_edt(v.mask) > 4
        write_image(masks / f"{i:03d}.png", m.astype(np.float32))
    return d, {f"{i:03d}.png": v.camera for i, v in enumerate(ds)}, masks


@pytest.fixture(scope="module")
def workspace(turntable, tmp_path_factory):
    ws = tmp_path_factory.mktemp("sfm") / "ws"
    report = run_sfm(turntable[0], ws, max_features=FEATURES, progress=False)
    return ws, report


def test_similarity_exact():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(10, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + [1.0, -2.0, 0.5]
    s, R2, t = similarity(src, dst)
    assert s == pytest.approx(2.5) and np.allclose(R2, R) and np.allclose(t, [1.0, -2.0, 0.5])


@pytest.mark.parametrize("align", ["centers", "rotations", "joint"])
def test_rig_errors_vanish_under_an_exact_similarity(align):
    """A rig moved by a known similarity (and noise-free) is aligned back exactly by either rule."""
    rng = np.random.default_rng(3)
    ref = mv.scenes.turntable(8, 3.0, 20.0, width=64, height=48)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    s, t = 0.4, np.array([0.3, -1.0, 2.0])
    # the recovered model's X_rec = (R^T (X - t)) / s: centres map so, world-to-camera rotations become R_c R
    moved = [mv.Camera(c.K, c.R @ R, -(c.R @ R) @ (R.T @ (c.center - t) / s), c.width, c.height) for c in ref]
    err = rig_errors(moved, ref, align=align)
    assert err.scale == pytest.approx(s)
    assert err.center.max() < 1e-9 * err.diameter and err.rotation_deg.max() < 1e-5
    with pytest.raises(InputError, match="align must be one of"):
        rig_errors(moved, ref, align="points")


def test_joint_alignment_balances_centres_and_rotations():
    """With noisy centres and a common camera-frame tilt, the joint similarity has the lowest combined
    cost of the three rules (each rule minimises a different cost; the joint one minimises this one)."""
    rng = np.random.default_rng(5)
    ref = mv.scenes.turntable(12, 3.0, 20.0, width=64, height=48)
    tilt = Rotation.from_rotvec([np.radians(0.8), 0.0, 0.0]).as_matrix()
    moved = [
        mv.Camera(c.K, tilt @ c.R, -(tilt @ c.R) @ (c.center + rng.normal(scale=0.02, size=3)), c.width, c.height)
        for c in ref
    ]

    def cost(e):
        return np.sum((e.center / (0.01 * e.diameter)) ** 2) + np.sum(e.rotation_deg**2)

    costs = {a: cost(rig_errors(moved, ref, align=a)) for a in ("centers", "rotations", "joint")}
    assert costs["joint"] <= min(costs["centers"], costs["rotations"]) + 1e-9
    assert costs["joint"] < 0.99 * max(costs["centers"], costs["rotations"])


def test_sfm_recovers_the_turntable(turntable, workspace):
    ws, report = workspace
    assert report.registered == report.images == 24
    assert report.mapper == "incremental" and report.models == 1  # complete: no global SfM
    # a 30-degree lens (f = 1.9 x the width) keeps the default radial model
    assert report.camera_model == "SIMPLE_RADIAL" and report.camera_note == "a wide lens"
    assert report.mean_reprojection_error < 1.0
    assert "similarity" in report.scale_note
    ds = mv.load(ws)  # the workspace is a COLMAP dataset
    assert ds.format == "colmap" and len(ds) == 24
    err = rig_errors([v.camera for v in ds], [turntable[1][v.name] for v in ds])
    # measured 0.28 % and 0.37 degrees
    assert err.max_center_fraction < 0.01
    assert err.rotation_deg.max() < 1.0
    assert not is_photo_folder(ws) and is_photo_folder(turntable[0])


def test_scale_and_baseline(workspace):
    import pycolmap

    rec = pycolmap.Reconstruction(str(workspace[0] / "sparse" / "0"))
    ds = mv.load(workspace[0])
    d0 = np.linalg.norm(ds[0].camera.center - ds[1].camera.center)
    factor, note = rescale(rec, baseline=(ds[0].name, ds[1].name, 0.5))
    assert factor == pytest.approx(0.5 / d0, rel=1e-6) and "baseline" in note
    c = {rec.images[i].name: rec.images[i].cam_from_world() for i in rec.reg_image_ids()}
    centre = {n: -p.rotation.matrix().T @ p.translation for n, p in c.items()}
    assert np.linalg.norm(centre[ds[0].name] - centre[ds[1].name]) == pytest.approx(0.5, rel=1e-6)
    factor, _ = rescale(rec, scale=2.0)
    assert factor == 2.0


def test_disagreement_of_two_models(workspace):
    """The check that lets a global model replace incremental ones: blind to a similarity, not to a wrong pose."""
    import pycolmap

    from mvrecon.sfm.colmap_sfm import _disagreement

    path = str(workspace[0] / "sparse" / "0")
    rec, moved = pycolmap.Reconstruction(path), pycolmap.Reconstruction(path)
    moved.transform(pycolmap.Sim3d(3.0, pycolmap.Rotation3d(np.array([0.1, -0.2, 0.3])), np.array([1.0, 2.0, -1.0])))
    deg, centre = _disagreement(moved, rec)
    assert deg < 1e-4 and centre < 1e-9
    ids = sorted(moved.reg_image_ids())
    a, b = moved.images[ids[0]], moved.images[ids[len(ids) // 2]]
    a.name, b.name = b.name, a.name  # two opposite views swapped: a wrong model
    deg, centre = _disagreement(moved, rec)
    assert deg > 90 and centre > 0.3


def test_mapper_is_checked(tmp_path, turntable):
    with pytest.raises(InputError, match="mapper must be one of auto, incremental, global"):
        run_sfm(turntable[0], tmp_path / "ws", mapper="glomap", progress=False)
    with pytest.raises(InputError, match="camera_model must be one of auto, SIMPLE_RADIAL"):
        run_sfm(turntable[0], tmp_path / "ws", camera_model="FISHEYE", progress=False)


def test_narrow_lens_rule():
    """``camera_model="auto"`` gives up the radial term above 2 x the image size, or when nothing registered."""
    import types

    import pycolmap

    from mvrecon.sfm.colmap_sfm import _narrow_lens

    def model(f):
        cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[f, 320, 240, 0.0])
        return types.SimpleNamespace(cameras={1: cam})

    assert _narrow_lens([model(1200.0)]) is None
    assert "5.2 x the image size" in _narrow_lens([model(3310.0)])  # the Middlebury dino lens
    assert "11 degree" in _narrow_lens([model(3310.0)])
    assert "registered no images" in _narrow_lens([])


@pytest.mark.slow  # 24 renders and three SfM runs: about 15 s
def test_narrow_lens_turntable_maps_with_a_pinhole(tmp_path):
    """A 12-degree lens: SIMPLE_RADIAL leaves the ring in fragments (measured 9 of 24 views in 7 models),
    ``auto`` sees the narrow lens in that model's focal length and maps with SIMPLE_PINHOLE."""
    from mvrecon.scenes import build_scene

    narrow = {**RING, "rig.fov": 12.0, "rig.radius": 7.5}  # the box fills the view as at 30 degrees
    ds, _ = build_scene("dimple-box", narrow)
    d = tmp_path / "photos"
    d.mkdir()
    for i, v in enumerate(ds):
        write_image(d / f"{i:03d}.png", v.image)
    # one matching thread: with two, the matches' order varies with the load (the suite runs on two workers),
    # and once in a loaded CI run the radial model registered enough views not to fail
    with pytest.raises(DatasetError, match="of 24 images registered"):
        run_sfm(d, tmp_path / "radial", max_features=256, camera_model="SIMPLE_RADIAL", threads=1, progress=False)
    report = run_sfm(d, tmp_path / "ws", max_features=256, threads=1, progress=False)
    assert report.camera_model == "SIMPLE_PINHOLE" and "narrow lens" in report.camera_note
    assert report.registered == 24
    rec = mv.load(tmp_path / "ws")
    err = rig_errors([v.camera for v in rec], [ds[int(v.name[:3])].camera for v in rec])
    # measured 0.38 % and 0.52 degrees
    assert err.max_center_fraction < 0.01 and err.rotation_deg.max() < 1.0


def _noise_folder(d, n):
    d.mkdir()
    rng = np.random.default_rng(1)
    for i in range(n):  # independent noise: nothing matches between images
        write_image(d / f"{i}.png", rng.random((120, 160, 3)).astype(np.float32))
    return d


def test_too_few_images_register(tmp_path):
    d = _noise_folder(tmp_path / "noise", 4)
    with pytest.raises(DatasetError, match=r"only 0 of 4 images registered.*overlapping"):
        run_sfm(d, tmp_path / "ws", progress=False)
    assert not (tmp_path / "ws").exists()  # nothing half-written


def test_too_few_images_given(tmp_path, turntable):
    d = tmp_path / "two"
    d.mkdir()
    for name in ("000.png", "001.png"):
        shutil.copy(turntable[0] / name, d / name)
    with pytest.raises(DatasetError, match="2 images; structure from motion needs at least 3"):
        run_sfm(d, tmp_path / "ws", progress=False)


def test_cli_sfm_error_is_one_line(tmp_path, capsys):
    from mvrecon.cli import photos
    from mvrecon.cli.parser import Parser

    d = _noise_folder(tmp_path / "noise", 3)
    p = Parser(prog="mvrecon")
    photos.register(p.add_subparsers(dest="command", parser_class=Parser))
    args = p.parse_args(["sfm", str(d), "-o", str(tmp_path / "ws"), "--quiet"])
    with pytest.raises(DatasetError) as e:
        args.func(args)
    assert "\n" not in str(e.value) and "of 3 images registered" in str(e.value)
    with pytest.raises(SystemExit):
        p.parse_args(["sfm", str(d), "-o", "x", "--scale", "1", "--baseline", "a", "b", "1"])
    assert isinstance(args, argparse.Namespace)


@pytest.mark.slow  # a second SfM run: about 30 s on 2 busy cores
def test_masks_keep_features_inside(turntable, workspace, tmp_path):
    import pycolmap

    from mvrecon.io.images import read_mask

    report = run_sfm(turntable[0], tmp_path / "ws", masks=turntable[2], max_features=FEATURES, progress=False)
    assert report.registered == 24
    assert report.points < workspace[1].points
    rec = pycolmap.Reconstruction(str(tmp_path / "ws" / "sparse" / "0"))
    for iid in rec.reg_image_ids():  # every observation lies inside its image's mask
        im = rec.images[iid]
        m = read_mask(turntable[2] / im.name)
        xy = np.array([p.xy for p in im.points2D if p.has_point3D()])
        c, r = np.floor(xy).astype(int).T  # COLMAP pixel (i, j) spans [i, i + 1)
        assert len(xy) and m[r, c].all()


def test_reconstruct_plain_photos_runs_sfm_first_and_textures(turntable, tmp_path):
    """``mvrecon reconstruct IMAGES_DIR`` on uncalibrated photos: SfM, then the method, then a textured GLB."""
    import json
    import subprocess
    import sys

    import trimesh

    photos, _, masks = turntable
    out = tmp_path / "rec"
    argv = [sys.executable, "-m", "mvrecon.cli", "reconstruct", str(photos), "-o", str(out), "--masks", str(masks)]
    r = subprocess.run(
        [*argv, "--method", "silhouette", "--resolution", "32", "--texture", "--quiet"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert "structure from motion first" in r.stdout and "registered" in r.stdout
    assert f"wrote {out}/mesh.ply, mesh.glb (untextured), mesh_textured.glb, report.html, run.json" in r.stdout
    assert (tmp_path / "rec_sfm" / "sparse" / "0").is_dir()
    rec = json.loads((out / "run.json").read_text())
    assert rec["metrics"]["silhouette_iou"] > 0.8 and "texture" in rec["timings_s"]
    assert rec["sfm"]["registered"] == rec["sfm"]["images"] == 24 and rec["sfm"]["mean_reprojection_error_px"] < 1
    tm = trimesh.load(out / "mesh_textured.glb", force="mesh")
    assert tm.visual.kind == "texture" and tm.visual.uv is not None and len(tm.visual.uv) == len(tm.vertices)
    report = (out / "report.html").read_text()
    assert "Structure from motion" in report and "24 / 24" in report
    # the method's mesh and the texture-mapped one each get a 3D view
    assert report.count('class="mvrecon-viewer"') == 2 and "Texture-mapped mesh" in report


@pytest.mark.slow  # re-verification and global SfM of the turntable's pairs: about 9 s on 2 busy cores
def test_global_model_in_a_wrong_minimum_is_refused(workspace, tmp_path):
    """The box's flat faces make most pairs homographies (planar or panoramic): global positioning then
    collapses the ring (measured 147 to 177 degrees off the incremental model), and the check refuses it."""
    import pycolmap

    from mvrecon.sfm.colmap_sfm import _global_model

    ws = workspace[0]
    parts = [pycolmap.Reconstruction(str(ws / "sparse" / "0"))]
    level, pycolmap.logging.minloglevel = pycolmap.logging.minloglevel, 2  # COLMAP logs every pair at INFO
    try:
        rec = _global_model(pycolmap, ws / "database.db", ws / "images", tmp_path, parts, "SIMPLE_RADIAL", 2)
    finally:
        pycolmap.logging.minloglevel = level
    assert rec is None
