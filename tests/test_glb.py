"""Mesh files as viewers need them: GLB/glTF with a non-metallic material, normals and linear colours;
OBJ with a plain diffuse MTL; PLY with normals. Read back with trimesh and as raw glTF JSON.

The rendering check (three.js in headless Chromium) is in ``test_glb_browser.py``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import ROOT, SMALL

import mvrecon as mv
from mvrecon.io.mesh import (
    Z_UP_TO_Y_UP,
    area_weighted_normals,
    gltf_accessor,
    linear_to_srgb,
    load_mesh,
    read_gltf,
    save_mesh,
    srgb_to_linear,
)


def _coloured(mesh: trimesh.Trimesh, seed: int = 0) -> trimesh.Trimesh:
    rgb = np.random.default_rng(seed).integers(0, 256, (len(mesh.vertices), 3)).astype(np.uint8)
    mesh.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return mesh


def _primitive(gltf: dict) -> dict:
    (mesh,) = gltf["meshes"]
    (prim,) = mesh["primitives"]
    return prim


def check_gltf_file(path: Path, source: trimesh.Trimesh, *, up="z") -> dict:
    """Assert what every glTF mvrecon writes must hold; return its JSON."""
    gltf, data = read_gltf(path)
    assert gltf["asset"]["version"] == "2.0" and gltf["asset"]["generator"].startswith("mvrecon")
    prim = _primitive(gltf)
    attrs = prim["attributes"]
    assert {"POSITION", "NORMAL"} <= set(attrs) and prim.get("mode", 4) == 4
    (mat,) = gltf["materials"]
    assert prim["material"] == 0
    pbr = mat["pbrMetallicRoughness"]
    assert pbr["metallicFactor"] == 0 and 0.8 <= pbr["roughnessFactor"] <= 1
    coloured = source.visual.kind in ("vertex", "texture")
    grey = float(srgb_to_linear(0.8))  # uncoloured: light grey, so that lit faces do not saturate
    assert pbr["baseColorFactor"] == pytest.approx([1, 1, 1, 1] if coloured else [grey, grey, grey, 1])
    closed = source.is_watertight
    assert mat["doubleSided"] is (not closed)
    # normals: unit, area-weighted, from the file's own (Y-up) positions
    pos = gltf_accessor(gltf, data, attrs["POSITION"]).astype(float)
    faces = gltf_accessor(gltf, data, prim["indices"]).reshape(-1, 3)
    normals = gltf_accessor(gltf, data, attrs["NORMAL"]).astype(float)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-5)
    T = Z_UP_TO_Y_UP if up == "z" else np.eye(4)
    exact = trimesh.transform_points(source.vertices, T)  # float64: the file's positions are float32
    assert np.allclose(pos, exact, atol=1e-5)
    assert np.allclose(normals, area_weighted_normals(exact, faces), atol=1e-5)
    written = trimesh.Trimesh(pos, faces, process=False)
    if closed:
        assert written.volume > 0  # outward winding, so the normals point out
    # colours: linear in the file, sRGB again through load_mesh
    if source.visual.kind == "vertex":
        acc = gltf["accessors"][attrs["COLOR_0"]]
        assert acc["componentType"] == 5126 and acc["type"] == "VEC3"
        srgb = np.asarray(source.visual.vertex_colors)[:, :3]
        assert np.allclose(gltf_accessor(gltf, data, attrs["COLOR_0"]), srgb_to_linear(srgb / 255), atol=1e-6)
        back = load_mesh(path)
        assert np.array_equal(np.asarray(back.visual.vertex_colors)[:, :3], srgb)
    # trimesh reads it: same triangles, the normals, a non-metallic PBR material
    (tm,) = trimesh.load(path, process=False).geometry.values()  # (force="mesh" recomputes normals)
    assert len(tm.faces) == len(source.faces)
    assert np.allclose(tm.vertex_normals, normals, atol=1e-5)
    assert tm.visual.material.metallicFactor == 0
    return gltf


def test_srgb_round_trip_is_exact_for_8_bit():
    v = np.arange(256) / 255
    lin = srgb_to_linear(v)
    assert np.array_equal(np.round(linear_to_srgb(lin.astype(np.float32)) * 255), np.arange(256))
    assert lin[0] == 0 and lin[-1] == 1 and lin[128] == pytest.approx(0.2158605, abs=1e-6)


def test_area_weighted_normals_point_outward():
    sphere = trimesh.creation.icosphere(3)
    n = area_weighted_normals(sphere.vertices, sphere.faces)
    radial = sphere.vertices - sphere.vertices.mean(axis=0)
    assert (np.einsum("ij,ij->i", n, radial) > 0).all()
    assert (np.einsum("ij,ij->i", n, sphere.vertex_normals) > 0.999).all()
    # area weighting, written out directly: each face's normal times its area
    box = trimesh.creation.box((1, 2, 3))
    box.vertices[0] += (0.1, 0.2, 0.05)  # uneven faces, so area and angle weights differ
    acc = np.zeros((len(box.vertices), 3))
    for f, fn, area in zip(box.faces, box.face_normals, box.area_faces, strict=True):
        acc[f] += fn * area
    acc /= np.linalg.norm(acc, axis=1, keepdims=True)
    assert np.allclose(area_weighted_normals(box.vertices, box.faces), acc, atol=1e-6)
    # a vertex in no face still gets a unit normal (glTF requires it)
    lone = area_weighted_normals(np.vstack([box.vertices, [9, 9, 9]]), box.faces)
    assert np.allclose(np.linalg.norm(lone, axis=1), 1)


@pytest.fixture(scope="module")
def method_meshes():
    """The meshes of every method on a small dimple box: hull, voxel coloring, space carving, TSDF."""
    from mvrecon.fusion.tsdf import TSDFVolume
    from mvrecon.scenes import build_scene

    ds, _ = build_scene("dimple-box", {**SMALL, "rig.views": 8, "rig.second_ring_views": 4})
    vol = TSDFVolume(ds.bbox, float(np.max(ds.bbox[1] - ds.bbox[0])) / 40)
    for v in ds.views:
        vol.integrate(v.depth, v.camera, v.image)
    return {
        "silhouette": mv.visual_hull(ds, 24).to_mesh(),
        "voxel-coloring": mv.voxel_coloring(ds, 24).to_mesh(),
        "space-carving": mv.space_carving(ds, 20).to_mesh(),
        "tsdf": vol.extract_mesh(),
    }


@pytest.mark.parametrize("method", ["silhouette", "voxel-coloring", "space-carving", "tsdf"])
def test_every_method_glb_has_material_and_normals(method_meshes, method, tmp_path):
    mesh = method_meshes[method]
    assert len(mesh.faces) > 100
    if method != "silhouette":
        assert mesh.visual.kind == "vertex"
    check_gltf_file(save_mesh(mesh, tmp_path / "m.glb"), mesh)
    check_gltf_file(save_mesh(mesh, tmp_path / "m.gltf", up="keep"), mesh, up="keep")


def test_open_mesh_is_double_sided_and_inward_closed_mesh_is_turned_outward(tmp_path):
    cap = _coloured(trimesh.creation.icosphere(2))
    cap.update_faces(cap.triangles_center[:, 2] > 0)  # the upper half: open
    cap.remove_unreferenced_vertices()
    assert not cap.is_watertight
    gltf = check_gltf_file(save_mesh(cap, tmp_path / "cap.glb"), cap)
    assert gltf["materials"][0]["doubleSided"] is True
    inward = _coloured(trimesh.creation.icosphere(2))
    inward.invert()
    assert inward.volume < 0
    p = save_mesh(inward, tmp_path / "in.glb", up="keep")
    gltf, data = read_gltf(p)
    prim = _primitive(gltf)
    pos = gltf_accessor(gltf, data, prim["attributes"]["POSITION"])
    normals = gltf_accessor(gltf, data, prim["attributes"]["NORMAL"])
    assert gltf["materials"][0]["doubleSided"] is False
    assert (np.einsum("ij,ij->i", normals, pos) > 0).all()  # the sphere is centred on the origin
    assert trimesh.Trimesh(pos, gltf_accessor(gltf, data, prim["indices"]).reshape(-1, 3)).volume > 0


def test_obj_has_plain_diffuse_mtl_normals_and_colours(tmp_path):
    mesh = _coloured(trimesh.creation.icosphere(2))
    p = save_mesh(mesh, tmp_path / "m.obj")
    text = p.read_text()
    assert "mtllib m.mtl" in text and "usemtl m" in text
    assert text.count("\nvn ") == len(mesh.vertices)
    mtl = (tmp_path / "m.mtl").read_text().splitlines()
    assert "Kd 1 1 1" in mtl and "Ks 0 0 0" in mtl and "illum 1" in mtl
    back = load_mesh(p)
    assert np.array_equal(np.asarray(back.visual.vertex_colors)[:, :3], np.asarray(mesh.visual.vertex_colors)[:, :3])
    vn = np.array([line.split()[1:] for line in text.splitlines() if line.startswith("vn ")], float)
    assert np.allclose(vn, area_weighted_normals(mesh.vertices, mesh.faces), atol=1e-5)
    # without overwrite, an existing MTL beside the OBJ is not replaced either
    (tmp_path / "m.obj").unlink()
    with pytest.raises(mv.InputError, match="m.mtl exists"):
        save_mesh(mesh, p, overwrite=False)


def test_ply_keeps_colours_and_gains_normals(tmp_path):
    mesh = _coloured(trimesh.creation.icosphere(2))
    p = save_mesh(mesh, tmp_path / "m.ply")
    header = p.read_bytes().split(b"end_header")[0].decode()
    assert all(f"property float {c}" in header for c in ("nx", "ny", "nz"))
    assert "property uchar red" in header
    back = trimesh.load(p, process=False)  # (force="mesh", as in load_mesh, recomputes normals)
    assert np.allclose(back.vertex_normals, area_weighted_normals(mesh.vertices, mesh.faces), atol=1e-6)
    assert np.array_equal(np.asarray(load_mesh(p).visual.vertex_colors), np.asarray(mesh.visual.vertex_colors))


def test_textured_glb_uses_the_texture_as_base_colour(tmp_path):
    from PIL import Image

    box = trimesh.creation.box()
    uv = np.random.default_rng(1).random((len(box.vertices), 2))
    img = Image.fromarray(np.random.default_rng(2).integers(0, 256, (8, 8, 3), dtype=np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    p = save_mesh(box, tmp_path / "t.glb")
    gltf = check_gltf_file(p, box)
    prim = _primitive(gltf)
    assert "TEXCOORD_0" in prim["attributes"] and "COLOR_0" not in prim["attributes"]
    assert gltf["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] == {"index": 0}
    back = trimesh.load(p, force="mesh", process=False)
    assert np.allclose(back.visual.uv, uv, atol=1e-6)
    assert np.array_equal(np.asarray(back.visual.material.baseColorTexture.convert("RGB")), np.asarray(img))
    files = {f.name for f in tmp_path.iterdir()}
    save_mesh(box, tmp_path / "t.obj")
    assert {f.name for f in tmp_path.iterdir()} - files == {"t.obj", "t.mtl", "t.png"}
    assert "map_Kd t.png" in (tmp_path / "t.mtl").read_text()


def test_foreign_glb_colours_are_read_as_trimesh_reads_them(tmp_path):
    mesh = _coloured(trimesh.creation.icosphere(1))
    p = tmp_path / "foreign.glb"
    p.write_bytes(trimesh.Scene(mesh).export(file_type="glb"))  # trimesh's exporter, not ours: bad-glb-on-purpose
    assert np.array_equal(np.asarray(load_mesh(p).visual.vertex_colors), np.asarray(mesh.visual.vertex_colors))


def test_no_other_mesh_writer_in_the_project():
    """Every GLB/glTF/OBJ goes through save_mesh: no `.export(` of those formats elsewhere.

    Tests that build a bad file in memory, to show the failure, mark the line ``# bad-glb-on-purpose``.
    """
    bad = []
    for sub in ("mvrecon", "scripts", "tests"):
        for f in (ROOT / sub).rglob("*.py"):
            if f in (ROOT / "mvrecon" / "io" / "mesh.py", Path(__file__).resolve()):  # the writer, this guard
                continue
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if "bad-glb-on-purpose" in line:
                    continue
                if re.search(r"\.export\(|export_glb|export_gltf|export_obj", line) and re.search(
                    r"glb|gltf|obj\b", line, re.I
                ):
                    bad.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "write meshes with mvrecon.save_mesh:\n" + "\n".join(bad)


def test_vendored_three_js_is_packaged():
    from importlib import resources

    import mvrecon.viewer as viewer

    files = resources.files("mvrecon.viewer").joinpath("three")
    names = {f.name for f in files.iterdir()}
    assert {"LICENSE", "three.core.min.js", "three.module.min.js", "GLTFLoader.js", "OrbitControls.js"} <= names
    for f in files.iterdir():
        assert len(f.read_bytes()) < 2 << 20, f.name
    assert "MIT License" in viewer.vendored_file("LICENSE")
    rev = viewer.THREE_VERSION.split(".")[1]
    assert f'"{rev}"' in viewer.vendored_file("three.core.min.js")[:4000]
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert '"mvrecon.viewer" = ["three/*"]' in pyproject
    html = viewer.viewer_html(b"glTF")
    imports = json.loads(html.split('<script type="importmap">')[1].split("</script>")[0])
    assert all(u.startswith("data:text/javascript") for u in imports["imports"].values())
    assert "http://" not in html.split("</script>")[-2] and "https://" not in html.split("</script>")[-2]
