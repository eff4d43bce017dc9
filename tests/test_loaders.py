import json

import numpy as np
import pytest
from conftest import SMALL, need_data
from PIL import Image

import mvrecon as mv
from mvrecon.io.images import read_image
from mvrecon.io.middlebury import parse_par


# -- Middlebury multi-view ---------------------------------------------------------------
@pytest.mark.parametrize("folder,count,prefix", [("dinoSparseRing", 16, "dinoSR"), ("dinoRing", 48, "dinoR")])
def test_middlebury_dino(folder, count, prefix):
    root = need_data(f"middlebury-mvs/{folder}")
    ds = mv.load(root)
    assert ds.format == "middlebury" and len(ds) == count
    entries = parse_par(root / f"{prefix}_par.txt")
    for v, (name, K, R, t, _) in zip(ds.views, entries, strict=True):
        assert v.name == name
        assert np.array_equal(v.camera.K, K)
        assert np.allclose(v.camera.R, R, atol=1e-5)
        assert np.array_equal(v.camera.t, t)
    good = (root / f"{prefix}_good_silhouette_images.txt").read_text().split()
    assert [v.name for v in ds.silhouette_views()] == good
    v = ds.views[0]
    img = v.image
    assert img.dtype == np.float32 and img.shape == (480, 640, 3)
    assert 0 <= img.min() and img.max() <= 1
    m = v.mask
    assert m.dtype == bool and 0.05 < m.mean() < 0.8
    # The README's box, with its source.
    assert ds.bbox_source == "file (README.txt)"
    lo, hi = ds.bbox
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    centre = (lo + hi) / 2
    inside_counts = []
    for view in ds.views:
        uv, z = view.camera.project(corners)
        assert np.all(z > 0)
        inside_counts.append(view.camera.in_image(uv).sum())
        # The box centre is seen by every view, and lies inside the silhouette of reliable ones.
        c_uv, _ = view.camera.project(centre[None])
        assert view.camera.in_image(c_uv)[0]
    # The object leaves the field of view in some images: corners are mostly, not always, inside.
    assert np.mean(inside_counts) > 4


def test_middlebury_mask_recipe_options(tmp_path):
    root = need_data("middlebury-mvs/dinoSparseRing")
    wide = mv.load(root, mask_dilate=15, mask_erode=5).views[0].mask
    default = mv.load(root).views[0].mask
    assert wide.sum() > default.sum()
    # A masks/ folder wins over the recipe.
    mdir = tmp_path / "m"
    mdir.mkdir()
    Image.fromarray(np.full((480, 640), 255, np.uint8)).save(mdir / "dinoSR0001.png")
    with pytest.warns(UserWarning, match="15 of 16 views have no mask"):
        ds = mv.load(root, masks=mdir)
    assert ds.views[0].mask.all() and ds.views[1].mask is None
    assert not ds.views[1].mask_reliable


# -- COLMAP ------------------------------------------------------------------------------
def test_colmap_dense_workspace():
    import pycolmap

    root = need_data("colmap-video/dense")
    ds = mv.load(root)
    assert ds.format == "colmap" and len(ds) == 7
    rec = pycolmap.Reconstruction(str(root / "sparse"))
    by_name = {im.name: im for im in rec.images.values()}
    for v in ds.views:
        im = by_name[v.name]
        cam = rec.cameras[im.camera_id]
        fx, fy, cx, cy = cam.params
        # COLMAP's top-left pixel centre is (0.5, 0.5): the loader subtracts 0.5.
        assert np.allclose(v.camera.K, [[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]])
        assert (v.camera.width, v.camera.height) == (cam.width, cam.height)
        # A sparse point projects where COLMAP projects it, less half a pixel.
        X = np.array([rec.points3D[p.point3D_id].xyz for p in im.points2D if p.has_point3D()][:20])
        pose = im.cam_from_world()
        Xc = X @ pose.rotation.matrix().T + pose.translation
        expect = np.asarray(cam.img_from_cam(Xc)) - 0.5
        uv, _ = v.camera.project(X)
        assert np.allclose(uv, expect, atol=1e-6)
    assert v.image.shape == (v.camera.height, v.camera.width, 3)
    assert ds.bbox_source == "estimated from sparse points"
    lo, hi = ds.bbox
    inside = np.all((ds.points >= lo) & (ds.points <= hi), axis=1)
    assert inside.mean() > 0.9


def test_colmap_distorted_model_is_undistorted():
    import pycolmap
    from scipy.ndimage import map_coordinates

    root = need_data("colmap-video")
    ds = mv.load(root)
    assert ds.meta.get("undistorted") == ["SIMPLE_RADIAL"]
    rec = pycolmap.Reconstruction(str(root / "sparse" / "0"))
    v = ds.views[0]
    im = next(i for i in rec.images.values() if i.name == v.name)
    cam = rec.cameras[im.camera_id]
    X = np.array([rec.points3D[p.point3D_id].xyz for p in im.points2D if p.has_point3D()])
    pose = im.cam_from_world()
    dist_uv = np.asarray(cam.img_from_cam(X @ pose.rotation.matrix().T + pose.translation)) - 0.5
    uv, _ = v.camera.project(X)
    ok = v.camera.in_image(uv, margin=-20)
    raw = read_image(root / "images" / v.name)
    und = v.image
    a = map_coordinates(und[..., 1], [uv[ok, 1], uv[ok, 0]], order=1)
    b = map_coordinates(raw[..., 1], [dist_uv[ok, 1], dist_uv[ok, 0]], order=1)
    assert ok.sum() > 50
    assert np.median(np.abs(a - b)) < 0.01
    with pytest.raises(mv.DatasetError, match="image_undistorter"):
        mv.load(root, undistort=False)


def test_colmap_text_model_convention(tmp_path):
    (tmp_path / "sparse").mkdir()
    (tmp_path / "images").mkdir()
    (tmp_path / "sparse" / "cameras.txt").write_text("1 PINHOLE 64 48 100 110 32 24\n")
    (tmp_path / "sparse" / "images.txt").write_text("1 1 0 0 0 0 0 1 1 a.png\n\n")
    (tmp_path / "sparse" / "points3D.txt").write_text("")
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "images" / "a.png")
    cam = mv.load(tmp_path).views[0].camera
    # COLMAP's principal point (32, 24) is the image centre in its (0.5, 0.5) convention.
    uv, z = cam.project([[0.0, 0.0, 1.0]])
    assert np.allclose(uv, [[31.5, 23.5]]) and np.allclose(z, [2.0])


# -- RGB-D -------------------------------------------------------------------------------
def test_rgbd_7scenes():
    root = need_data("rgbd-7scenes")
    with pytest.warns(UserWarning, match="re-orthonormalised"):
        ds = mv.load(root)
    assert ds.format == "rgbd" and len(ds) == 50
    v = ds.views[0]
    pose = np.loadtxt(root / "frames" / "frame-000150.pose.txt")
    assert np.allclose(v.camera.center, pose[:3, 3])
    assert np.allclose(v.camera.R.T, pose[:3, :3], atol=1e-3)
    d = v.depth
    assert d.dtype == np.float32 and d.shape == (480, 640)
    raw = np.asarray(Image.open(root / "frames" / "frame-000150.depth.png"))
    valid = (raw > 0) & (raw < 65535)
    assert np.allclose(d[valid], raw[valid] / 1000.0)
    assert np.all(d[~valid] == 0)
    assert 0.3 < np.median(d[valid]) < 5
    assert ds.bbox_source == "estimated from depth maps"
    # A point seen by two frames back-projects to nearly the same place (the poses agree).
    w = ds.views[1]
    uv = np.array([[320.0, 240.0]])
    X = v.camera.unproject(uv, d[240, 320])
    uv2, z2 = w.camera.project(X)
    u2, v2 = np.round(uv2[0]).astype(int)
    assert abs(w.depth[v2, u2] - z2[0]) < 0.05


# -- NeRF --------------------------------------------------------------------------------
def _write_nerf(tmp_path, frames_meta, W=40, H=30, alpha=True, name="transforms_train.json"):
    (tmp_path / "train").mkdir(exist_ok=True)
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., :3] = 200
    rgba[5:25, 10:30, 3] = 255 if alpha else 0
    if not alpha:
        rgba[..., 3] = 255
    Image.fromarray(rgba).save(tmp_path / "train" / "r_0.png")
    (tmp_path / name).write_text(json.dumps(frames_meta))


def test_nerf_convention_and_alpha(tmp_path):
    W = 40
    ang = 2 * np.arctan(W / 2 / 50.0)  # fx = 50
    c2w = np.eye(4)
    c2w[:3, 3] = [1.0, 2.0, 3.0]
    _write_nerf(
        tmp_path, {"camera_angle_x": ang, "frames": [{"file_path": "./train/r_0", "transform_matrix": c2w.tolist()}]}
    )
    (tmp_path / "transforms_test.json").write_text(json.dumps({"camera_angle_x": ang, "frames": []}))
    ds = mv.load(tmp_path)
    assert ds.format == "nerf" and ds.views[0].name == "train/r_0.png"
    cam = ds.views[0].camera
    assert np.allclose(cam.K[0, 0], 50.0)
    # OpenGL camera looks down -z with y up: a point straight ahead lands on the image centre
    # ((W-1)/2, (H-1)/2 with pixel centres at integers), a point above it lands higher (smaller v).
    uv, z = cam.project([[1.0, 2.0, 1.0], [1.0, 2.2, 1.0], [1.2, 2.0, 1.0]])
    assert np.allclose(uv[0], [19.5, 14.5]) and np.allclose(z, 2.0)
    assert np.isclose(uv[1, 1], 14.5 - 50 * 0.1) and np.isclose(uv[2, 0], 19.5 + 50 * 0.1)
    m = ds.views[0].mask
    assert m.sum() == 20 * 20 and m[10, 15] and not m[0, 0]
    img = ds.views[0].image
    assert np.allclose(img[0, 0], 0) and np.allclose(img[10, 15], 200 / 255)
    assert ds.mask_source == "alpha channel"


def test_nerf_explicit_intrinsics(tmp_path):
    c2w = np.eye(4)
    meta = {
        "fl_x": 60.0,
        "fl_y": 62.0,
        "cx": 20.0,
        "cy": 15.0,
        "w": 40,
        "h": 30,
        "frames": [{"file_path": "train/r_0.png", "transform_matrix": c2w.tolist()}],
    }
    _write_nerf(tmp_path, meta, name="transforms.json")
    cam = mv.load(tmp_path / "transforms.json").views[0].camera
    assert np.allclose(cam.K, [[60, 0, 19.5], [0, 62, 14.5], [0, 0, 1]])


# -- native ------------------------------------------------------------------------------
def test_native_round_trip(tmp_path, small_sphere):
    ds, _ = small_sphere
    out = mv.save_dataset(ds, tmp_path / "s")
    back = mv.load(out)
    assert back.format == "native" and len(back) == len(ds)
    for a, b in zip(ds.views, back.views, strict=True):
        assert a.camera == b.camera
        assert np.array_equal(a.image, b.image)
        assert np.array_equal(a.mask, b.mask)
        assert np.array_equal(a.depth, b.depth)
    assert np.array_equal(back.bbox[0], ds.bbox[0]) and back.bbox_source == ds.bbox_source
    with pytest.raises(mv.InputError, match="exists"):
        mv.save_dataset(ds, out)
    # Non-8-bit images survive exactly too (stored as .npy).
    v = ds.views[0]
    odd = mv.Dataset([mv.View("x.png", v.camera, image=v.image * 0.3337)])
    again = mv.load(mv.save_dataset(odd, tmp_path / "odd"))
    assert np.array_equal(again.views[0].image, odd.views[0].image)


def test_bbox_estimated_from_masks(small_sphere):
    ds, _ = small_sphere
    est = mv.Dataset(ds.views)
    assert est.bbox is None and est.bbox_source == "unknown"  # reading the box computes nothing
    lo, hi = mv.ensure_bbox(est)
    assert est.bbox_source == "estimated from masks"
    # The sphere (radius 0.5 at the origin) is inside, and the box is not much larger.
    assert np.all(lo < -0.5) and np.all(hi > 0.5)
    assert np.all(hi - lo < 1.6)


def test_box_from_masks_is_tight_for_a_narrow_lens():
    """An 8-degree lens 12 units out: the cameras' box is 12 times the sphere's, and one coarse hull in
    it spans the sphere by a few voxels (measured box 2.0 wide); hulls inside the box tighten it (1.16-1.27)."""
    from mvrecon.scenes import build_scene

    small = {k: v for k, v in SMALL.items() if k != "object.mesh_spacing"}
    ds, _ = build_scene("sphere", {**small, "rig.fov": 8.0, "rig.radius": 12.0})
    lo, hi = mv.ensure_bbox(mv.Dataset(ds.views))
    assert np.all(lo < -0.5) and np.all(hi > 0.5)
    assert np.all(hi - lo < 1.35)


def test_detect_format_errors(tmp_path):
    with pytest.raises(mv.DatasetError, match="no such file"):
        mv.load(tmp_path / "missing")
    with pytest.raises(mv.DatasetError, match="no recognisable dataset"):
        mv.load(tmp_path)
    # a stereo pair's folder says what to run instead
    for n in ("im2.png", "im6.png"):
        Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / n)
    with pytest.raises(mv.DatasetError, match=r"rectified stereo pair: mvrecon stereo \S*im2\.png \S*im6\.png"):
        mv.load(tmp_path)


# -- format variants other datasets of the same kinds come in --------------------------------
def _tiny_middlebury(root, names=("v1.png", "v2.png", "v3.png"), header="", K="100 0 16 0 100 12 0 0 1"):
    """A par-file folder of 32x24 images: a bright square in the middle of each; returns the par path."""
    root.mkdir(parents=True, exist_ok=True)
    img = np.zeros((24, 32, 3), np.uint8)
    img[8:16, 12:20] = 200
    lines = [header + str(len(names))]
    for i, n in enumerate(names):
        Image.fromarray(img).save(root / n)
        lines.append(f"{n} {K} 1 0 0 0 1 0 0 0 1 {0.1 * i} 0 2")
    par = root / "tiny_par.txt"
    par.write_text("\n".join(lines) + "\n")
    return par


def test_middlebury_par_variants(tmp_path):
    # a byte-order mark, Windows line ends and whole-line comments load
    par = _tiny_middlebury(tmp_path / "a", header="# written by hand\n")
    par.write_bytes(b"\xef\xbb\xbf" + par.read_bytes().replace(b"\n", b"\r\n"))
    ds = mv.load(tmp_path / "a")
    assert len(ds) == 3 and ds.views[0].camera.K[0, 0] == 100
    # a camera that is not valid names its file and line
    par = _tiny_middlebury(tmp_path / "b", K="0 0 16 0 100 12 0 0 1")
    with pytest.raises(mv.DatasetError, match=rf"{par}:2: camera focal lengths must be positive"):
        mv.load(tmp_path / "b")
    # a par file holds no image size: a principal point far off the image centre is pointed out
    par = _tiny_middlebury(tmp_path / "c", K="100 0 30 0 100 12 0 0 1")
    with pytest.warns(UserWarning, match=rf"{par}:2: principal point \(30.0, 12.0\) lies outside the central half"):
        mv.load(tmp_path / "c")


def test_middlebury_good_list_and_masks_folder_variants(tmp_path):
    root = tmp_path / "d"
    _tiny_middlebury(root)
    # the list may leave the extensions out, and start with a byte-order mark
    (root / "tiny_good_silhouette_images.txt").write_text("\ufeffv1\nv3\n", encoding="utf-8")
    assert [v.name for v in mv.load(root).silhouette_views()] == ["v1.png", "v3.png"]
    (root / "tiny_good_silhouette_images.txt").write_text("other1.png\n")
    with pytest.warns(UserWarning, match="none of its 1 names is a view"):
        assert mv.load(root).silhouette_views() == []
    (root / "tiny_good_silhouette_images.txt").unlink()
    # masks stored as 0 / 1 (a label image) are the object, not empty
    (root / "masks").mkdir()
    lab = np.zeros((24, 32), np.uint8)
    lab[6:18, 10:22] = 1
    for n in ("v1.png", "v2.png", "v3.png"):
        Image.fromarray(lab).save(root / "masks" / n)
    ds = mv.load(root)
    assert np.array_equal(ds.views[0].mask, lab == 1)
    # a masks/ folder nobody asked for that fits no view: a warning and the threshold recipe
    for n in ("v1.png", "v2.png", "v3.png"):
        (root / "masks" / n).rename(root / "masks" / f"x_{n}")
    with pytest.warns(UserWarning, match=r"found beside the par file\): no mask matches.*threshold recipe"):
        ds = mv.load(root)
    assert ds.mask_source.startswith("threshold recipe") and ds.views[0].mask[12, 16]
    with pytest.raises(mv.InputError, match=r"^--masks .*: no mask matches any image name"):
        mv.load(root, masks=root / "masks")


def _colmap_text(root, camera_line, names=("a.png",), size=(64, 48), margin=4):
    """A text COLMAP workspace: one camera, images near the origin looking down +z, each a bright
    rectangle ``W / margin`` and ``H / margin`` in from the borders."""
    (root / "sparse").mkdir(parents=True)
    (root / "images").mkdir()
    (root / "sparse" / "cameras.txt").write_text(camera_line + "\n")
    rows = "".join(f"{i + 1} 1 0 0 0 {0.1 * i} 0 1 1 {n}\n\n" for i, n in enumerate(names))
    (root / "sparse" / "images.txt").write_text(rows)
    (root / "sparse" / "points3D.txt").write_text("")
    W, H = size
    img = np.zeros((H, W, 3), np.uint8)
    img[H // margin : H - H // margin, W // margin : W - W // margin] = 220
    for n in names:
        Image.fromarray(img).save(root / "images" / n)
    return img


def test_colmap_camera_models_by_their_own_parameters(tmp_path):
    # SIMPLE_DIVISION: f, cx, cy, k (one focal length, like SIMPLE_RADIAL)
    _colmap_text(tmp_path / "div", "1 SIMPLE_DIVISION 64 48 90 31 23 0.0")
    K = mv.load(tmp_path / "div").views[0].camera.K
    assert np.allclose(K, [[90, 0, 30.5], [0, 90, 22.5], [0, 0, 1]])
    # OPENCV: fx, fy, cx, cy, k1, k2, p1, p2
    _colmap_text(tmp_path / "cv", "1 OPENCV 64 48 90 95 31 23 0 0 0 0")
    assert np.allclose(mv.load(tmp_path / "cv").views[0].camera.K, [[90, 0, 30.5], [0, 95, 22.5], [0, 0, 1]])
    _colmap_text(tmp_path / "eq", "1 EQUIRECTANGULAR 64 48 64 48")
    with pytest.raises(mv.DatasetError, match="EQUIRECTANGULAR is not a perspective projection"):
        mv.load(tmp_path / "eq")


def test_colmap_masks_named_as_colmap_and_undistorted_with_the_images(tmp_path):
    from mvrecon.io.masks import threshold_mask

    root = tmp_path / "w"
    _colmap_text(root, "1 SIMPLE_RADIAL 64 48 60 32 24 0.5", names=("a.jpg.png",), margin=8)
    raw = read_image(root / "images" / "a.jpg.png")
    # COLMAP's own mask naming: the image's name plus .png
    (tmp_path / "m").mkdir()
    Image.fromarray((threshold_mask(raw, 0.5, 0, 0) * 255).astype(np.uint8)).save(tmp_path / "m" / "a.jpg.png.png")
    v = mv.load(root, masks=tmp_path / "m").views[0]
    # the mask goes through the undistortion the image goes through: it still fits the image's object
    fit = threshold_mask(v.image, 0.5, 0, 0)
    assert (v.mask & fit).sum() / (v.mask | fit).sum() > 0.95
    # (the distorted mask as it was does not: the distortion moves the rectangle's corners by pixels)
    seen = threshold_mask(raw, 0.5, 0, 0)
    assert (seen & fit).sum() / (seen | fit).sum() < 0.9


def _seven_scenes_seq(folder, frames, K=True, size=(8, 6)):
    folder.mkdir(parents=True)
    w, h = size
    for f in frames:
        Image.fromarray(np.full((h, w, 3), 90, np.uint8)).save(folder / f"frame-{f:06d}.color.png")
        Image.fromarray(np.full((h, w), 1500, np.uint16)).save(folder / f"frame-{f:06d}.depth.png")
        pose = np.eye(4)
        pose[0, 3] = f * 0.01
        np.savetxt(folder / f"frame-{f:06d}.pose.txt", pose)
    if K:
        np.savetxt(folder.parent / "camera-intrinsics.txt", [[5.0, 0, 4], [0, 5.0, 3], [0, 0, 1]])


def test_rgbd_scene_folder_loads_every_sequence(tmp_path):
    _seven_scenes_seq(tmp_path / "chess" / "seq-01", [0, 1])
    _seven_scenes_seq(tmp_path / "chess" / "seq-02", [0, 1, 2])
    ds = mv.load(tmp_path / "chess")
    assert len(ds) == 5 and ds.meta["sequences"] == ["seq-01", "seq-02"]
    assert ds.views[2].name == "seq-02/frame-000000.color.png"
    assert np.allclose(ds.views[4].camera.center, [0.02, 0, 0]) and np.isclose(ds.views[4].depth[0, 0], 1.5)
    # one flat masks folder for two sequences' frames of the same names is refused, not shared
    (tmp_path / "m").mkdir()
    Image.fromarray(np.full((6, 8), 255, np.uint8)).save(tmp_path / "m" / "frame-000000.color.png")
    with pytest.raises(mv.InputError, match="matches both 'seq-01/frame-000000.color.png' and 'seq-02/"):
        mv.load(tmp_path / "chess", masks=tmp_path / "m")
    # the intrinsics of one sequence serve its siblings (one camera per scene)
    _seven_scenes_seq(tmp_path / "fire" / "seq-01", [0], K=False)
    _seven_scenes_seq(tmp_path / "fire" / "seq-02", [0], K=False)
    np.savetxt(tmp_path / "fire" / "seq-02" / "camera-intrinsics.txt", [[7.0, 0, 4], [0, 7.0, 3], [0, 0, 1]])
    assert [v.camera.K[0, 0] for v in mv.load(tmp_path / "fire").views] == [7.0, 7.0]
    # the original release has no camera-intrinsics.txt: its published Kinect intrinsics, with a
    # warning, for its 640x480 frames only
    _seven_scenes_seq(tmp_path / "office" / "seq-01", [0], K=False, size=(640, 480))
    with pytest.warns(UserWarning, match="published Kinect intrinsics"):
        ds = mv.load(tmp_path / "office")
    assert np.allclose(ds.views[0].camera.K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    _seven_scenes_seq(tmp_path / "other" / "seq-01", [0], K=False)
    with pytest.raises(mv.DatasetError, match="the images are 8x6, not 7-Scenes' 640x480"):
        mv.load(tmp_path / "other")


def test_folder_of_links_loads_but_names_may_not_leave_it(tmp_path):
    src = tmp_path / "src"
    par = _tiny_middlebury(src)
    linked = tmp_path / "linked"
    linked.mkdir()
    for f in src.iterdir():
        (linked / f.name).symlink_to(f)
    assert len(mv.load(linked)) == 3
    par.write_text(par.read_text().replace("v2.png", "../v2.png", 1))
    (tmp_path / "v2.png").write_bytes((src / "v1.png").read_bytes())
    with pytest.raises(mv.DatasetError, match=r"'\.\./v2\.png' leaves the dataset folder"):
        mv.load(src)


def test_middlebury_recipe_comes_from_the_readme_unless_given(tmp_path):
    """A Middlebury folder without masks whose README.txt states its silhouette recipe (as the
    dino's does) gets that recipe; an argument still wins, step by step."""
    import shutil

    from mvrecon.io.masks import threshold_mask
    from mvrecon.io.middlebury import parse_readme_recipe
    from mvrecon.scenes import build_scene

    ds, _ = build_scene("dimple-box", {**SMALL, "rig.second_ring_views": 0, "rig.views": 3})
    out = mv.save_dataset(ds, tmp_path / "mb", format="middlebury")
    shutil.rmtree(out / "masks")
    readme = out / "README.txt"
    readme.write_text(
        readme.read_text() + "\nTo extract silhouettes we\n  1. thresholded at 0.4 (where color values range"
        " from 0 to 1),\n  2. dilated by 2 pixels\n  3. eroded by 1 pixel\n"
    )
    assert parse_readme_recipe(readme) == {"threshold": 0.4, "dilate": 2.0, "erode": 1.0}
    stated = mv.load(out)
    assert "luminance > 0.4, dilate 2 px, erode 1 px" in stated.mask_source
    assert "threshold, dilate and erode as README.txt states" in stated.mask_source
    img = stated.views[0].image
    assert np.array_equal(stated.views[0].mask, threshold_mask(img, 0.4, 2, 1))
    given = mv.load(out, mask_threshold=0.1)
    assert np.array_equal(given.views[0].mask, threshold_mask(img, 0.1, 2, 1))
    assert "dilate and erode as README.txt states" in given.mask_source
    # an 8-bit threshold is read on 0..255; a README without a recipe leaves the defaults
    readme.write_text("thresholded at 51 and dilated by 4 px")
    assert parse_readme_recipe(readme) == {"threshold": 0.2, "dilate": 4.0}
    readme.write_text("no recipe here")
    plain = mv.load(out)
    assert plain.mask_source == "threshold recipe (luminance > 0.19, dilate 10 px, erode 7 px)"


def test_scene_written_in_middlebury_format_loads_and_carves_like_the_native_one(tmp_path):
    """The Middlebury writer and reader agree on the conventions (a projected point lands on the same
    pixel), and a dataset that went through the format carves as the in-memory one does."""
    from mvrecon.scenes import build_scene, scene_shape

    ds, _ = build_scene("dimple-box", {**SMALL, "rig.second_ring_views": 0})
    out = mv.save_dataset(ds, tmp_path / "mb", format="middlebury")
    assert (out / "scene_par.txt").is_file() and (out / "masks" / "scene0001.png").is_file()
    back = mv.load(out)
    assert back.format == "middlebury" and len(back) == len(ds) and back.bbox_source == "file (README.txt)"
    assert np.allclose(back.bbox[0], ds.bbox[0]) and np.allclose(back.bbox[1], ds.bbox[1])
    X = np.array([[0.1, -0.2, 0.05], [0.3, 0.2, 0.25]])
    for a, b in zip(ds.views, back.views, strict=True):
        assert np.allclose(a.camera.project(X)[0], b.camera.project(X)[0], atol=1e-9)
        assert np.array_equal(a.mask, b.mask) and np.abs(a.image - b.image).max() <= 0.5 / 255 + 1e-6
    # without masks/ the loader falls back to the recipe, which fits the renders' black background
    out2 = mv.save_dataset(ds, tmp_path / "mb2", format="middlebury")
    import shutil

    shutil.rmtree(out2 / "masks")
    (out2 / "scene_good_silhouette_images.txt").unlink()
    recipe = mv.load(out2)
    assert recipe.mask_source.startswith("threshold recipe")
    for a, b in zip(ds.views, recipe.views, strict=True):
        # the recipe's masks are 3 px wider than what passes its threshold (dilated by 10, eroded by 7):
        # they cover the object but its darkest shaded faces
        assert (a.mask & b.mask).sum() >= 0.97 * a.mask.sum()
        assert (a.mask & b.mask).sum() / (a.mask | b.mask).sum() > 0.8
    shape = scene_shape(ds)
    kept = []
    for d in (ds, back):
        g = mv.voxel_coloring(d, 48)
        kept.append(g.occupancy & ~shape.contains(g.centers()).reshape(g.shape))
    assert abs(int(kept[0].sum()) - int(kept[1].sum())) <= 0.05 * max(int(kept[0].sum()), 1)
    with pytest.raises(mv.InputError, match="format must be 'native' or 'middlebury'"):
        mv.save_dataset(ds, tmp_path / "x", format="colmap")
    # masks that are not reliable stay so through the format (an empty good-silhouette list)
    unsure = mv.Dataset([mv.View(v.name, v.camera, image=v.image, mask=v.mask, mask_reliable=False) for v in ds.views])
    unsure.set_bbox(ds.bbox, "given")
    back = mv.load(mv.save_dataset(unsure, tmp_path / "unsure", format="middlebury"))
    assert back.views[0].has_mask and back.silhouette_views() == []
