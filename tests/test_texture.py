"""Texture maps: view selection with exact visibility, gains, and PSNR on views left out of texturing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from mvrecon.camera import Camera
from mvrecon.fusion.texture import _Caster, face_scores, render_colors, texture_mesh, vertex_colors, view_gains
from mvrecon.io.mesh import save_mesh

#: dimple-box small enough for a test: 16 + 8 views at 160x120; the exact mesh at 3 cm spacing (7172 faces).
SCENE = {
    "rig.views": 16,
    "rig.second_ring_views": 8,
    "rig.width": 160,
    "rig.height": 120,
    "object.mesh_spacing": 0.03,
}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """(dataset, its exact mesh as written to ground_truth/mesh.ply, views used, views held back)."""
    from mvrecon.io import load
    from mvrecon.scenes import write_scene

    out = write_scene("dimple-box", tmp_path_factory.mktemp("tex") / "box", overrides=SCENE, progress=False)
    ds = load(out)
    mesh = trimesh.load(out / "ground_truth" / "mesh.ply", process=False)
    held = [i for i in range(len(ds)) if i % 4 == 3]  # every fourth view is left out of texturing
    used = [i for i in range(len(ds)) if i % 4 != 3]
    return ds, mesh, used, held


@pytest.fixture(scope="module")
def textured(scene):
    ds, mesh, used, _ = scene
    return texture_mesh(ds, mesh, views=used, progress=False)


def _psnr(ds, mesh, views) -> float:
    caster = _Caster(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    out = []
    for i in views:
        img, hit = render_colors(mesh, ds[i].camera, caster)
        m = ds[i].mask & hit
        out.append(10 * np.log10(1.0 / np.mean((img[m] - ds[i].image[m]) ** 2)))
    return float(np.mean(out))


def test_psnr_on_held_back_views(scene, textured):
    ds, mesh, used, held = scene
    assert len(textured.faces) == len(mesh.faces)
    tex = _psnr(ds, textured, held)
    vert = _psnr(ds, vertex_colors(ds, mesh, views=used), held)
    # measured 33.6 dB against 26.0 dB for per-vertex colours on the same 7172 faces
    assert tex >= 30.0
    assert tex >= vert + 3.0
    info = textured.metadata["texture"]
    assert 128 <= min(info.size) and max(info.size) <= 1024  # from the 160x120 views' resolution
    assert np.allclose(info.gains, 1.0, atol=0.05)  # the scene has no exposure changes


def test_occluded_views_never_paint():
    # two parallel squares, the near one (z = 1) hides the far one (z = 0) from a camera above them
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    V = np.concatenate([sq, sq * [0.5, 0.5, 1] + [0, 0, 1]])
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    cams = [
        Camera.look_at([0, 0, 5], [0, 0, 0], up=(0, 1, 0), width=200, height=200, fov_deg=60),
        Camera.look_at([4, 0, 3], [0, 0, 0], up=(0, 0, 1), width=200, height=200, fov_deg=60),
    ]
    s = face_scores(_Caster(V, F), V, F, cams, [None, None], 0.1)
    assert np.all(s[2:] > 0)  # the near square is seen by both
    assert np.all(s[:2, 0] == 0)  # the far square's faces are partly hidden from the top camera


def test_gains_recover_exposure():
    rng = np.random.default_rng(0)
    true = np.array([1.0, 1.3, 0.8])
    albedo = rng.uniform(0.2, 0.7, (200, 1, 3))
    colors = albedo * true[None, :, None]
    valid = np.ones((200, 3), bool)
    labels = rng.integers(0, 3, 200)
    g = view_gains(colors, valid, labels, reg=1e-3)
    corrected = colors * g[None]
    assert np.abs(corrected[:, 1] / corrected[:, 0] - 1).max() < 1e-2
    assert np.abs(corrected[:, 2] / corrected[:, 0] - 1).max() < 1e-2


@pytest.mark.parametrize("ext", [".glb", ".obj"])
def test_texture_round_trips(scene, textured, tmp_path, ext):
    import open3d as o3d

    ds, _, _, held = scene
    path = save_mesh(textured, tmp_path / f"tex{ext}", up="keep")
    back = trimesh.load(path, force="mesh", process=False)
    assert back.visual.kind == "texture" and back.visual.uv is not None
    img = back.visual.material.baseColorTexture if ext == ".glb" else back.visual.material.image
    assert np.array_equal(np.asarray(img.convert("RGB")), np.asarray(textured.visual.material.image))
    # the loaded mesh renders as the one written (trimesh may merge or reorder vertices)
    back.visual.material.image = img
    a, ha = render_colors(textured, ds[held[0]].camera)
    b, hb = render_colors(back, ds[held[0]].camera)
    m = ha & hb
    assert m.sum() > 0.95 * ha.sum() and np.abs(a[m] - b[m]).mean() < 2 / 255
    o = o3d.io.read_triangle_mesh(str(path), enable_post_processing=True)
    assert o.has_triangle_uvs() and o.has_textures() and len(o.triangles) == len(textured.faces)
    model = o3d.io.read_triangle_model(str(path))
    albedo = np.asarray(model.materials[model.meshes[0].material_idx].albedo_img)
    assert np.array_equal(albedo[..., :3], np.asarray(textured.visual.material.image))


def test_cli_texture(scene, tmp_path, capsys):
    from PIL import Image

    from mvrecon.cli import photos
    from mvrecon.cli.parser import Parser
    from mvrecon.errors import InputError

    ds = scene[0]
    p = Parser(prog="mvrecon")
    photos.register(p.add_subparsers(dest="command", parser_class=Parser))
    gt = str(ds.root / "ground_truth" / "mesh.ply")
    args = p.parse_args(["texture", str(ds.root), gt, "-o", str(tmp_path / "t.obj"), "--size", "128", "--quiet"])
    assert args.func(args) == 0
    assert Image.open(tmp_path / "t.png").size == (128, 128)
    assert (tmp_path / "t.mtl").is_file() and (tmp_path / "t.obj.run.json").is_file()
    args = p.parse_args(["texture", str(ds.root), gt, "-o", str(tmp_path / "t.ply")])
    with pytest.raises(InputError, match="PLY and STL hold no texture"):
        args.func(args)


def test_cli_texture_decimates_a_large_mesh_first(scene, tmp_path, capsys, monkeypatch):
    """A fused mesh of some 10^5 faces kept xatlas busy for over ten minutes: the command decimates a mesh
    above ``pipeline.TEXTURE_FACES`` to that count, unless ``--decimate`` asks for another."""
    from mvrecon import pipeline
    from mvrecon.cli import photos
    from mvrecon.cli.parser import Parser

    ds, mesh = scene[0], scene[1]
    cap = len(mesh.faces) // 4
    monkeypatch.setattr(pipeline, "TEXTURE_FACES", cap)
    p = Parser(prog="mvrecon")
    photos.register(p.add_subparsers(dest="command", parser_class=Parser))
    gt = str(ds.root / "ground_truth" / "mesh.ply")
    out = tmp_path / "t.glb"
    args = p.parse_args(["texture", str(ds.root), gt, "-o", str(out), "--size", "64", "--quiet"])
    assert args.func(args) == 0
    assert f"{len(mesh.faces)} faces decimated to {cap}" in capsys.readouterr().out
    got = trimesh.load(out, force="mesh")
    assert 0.5 * cap < len(got.faces) <= cap
    assert json.loads((tmp_path / "t.glb.run.json").read_text())["options"]["decimate"] == cap
    # an explicit --decimate wins over the cap, above it too
    u = tmp_path / "u.glb"
    args = p.parse_args(["texture", str(ds.root), gt, "-o", str(u), "--size", "64", "--decimate", str(2 * cap)])
    assert args.func(args) == 0
    assert "decimated to" not in capsys.readouterr().out
    assert cap < len(trimesh.load(u, force="mesh").faces) <= 2 * cap
