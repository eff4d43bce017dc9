"""A real glTF client: mvrecon's GLB in three.js (GLTFLoader) in headless Chromium shows the object's colours.

The page is :func:`mvrecon.viewer.viewer_page`, the viewer the report embeds, with the vendored three.js:
no network. It reads the rendered pixels back (``data-mean-rgb``: the mean sRGB colour of the pixels the
object covers) and the test compares them with the mesh's mean vertex colour.

Needs Chromium (Debian: ``apt-get install chromium``; ``scripts/setup.sh`` installs it as root);
skipped without it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import TINY_CLI, render_scene

from mvrecon.io.mesh import load_mesh, read_gltf
from mvrecon.viewer import viewer_html, viewer_page

CLI = [sys.executable, "-m", "mvrecon.cli"]
#: WebGL without a GPU: SwiftShader through ANGLE.
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=640,480",
    "--virtual-time-budget=30000",
]


def browser() -> str:
    """Chromium's path; skips without it, unless ``MVRECON_REQUIRE_BROWSER=1`` (CI) makes that a failure."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    why = "Chromium not installed (Debian: apt-get install chromium; scripts/setup.sh does it as root)"
    if os.environ.get("MVRECON_REQUIRE_BROWSER") == "1":
        pytest.fail(why + "; MVRECON_REQUIRE_BROWSER=1 requires the browser tests to run")
    pytest.skip(why)


#: Injected first into every page: counts console.error calls, uncaught errors, failed resources and
#: unhandled rejections on the root element, where ``--dump-dom`` shows them.
CONSOLE_PROBE = """<script>(function () {
  var root = document.documentElement, msgs = [];
  root.setAttribute("data-console-errors", "0");
  function note(m) {
    msgs.push(String(m).slice(0, 200).replace(/"/g, "'"));
    root.setAttribute("data-console-errors", String(msgs.length));
    root.setAttribute("data-console-messages", msgs.join(" | "));
  }
  var error = console.error;
  console.error = function () { note([].join.call(arguments, " ")); error.apply(console, arguments); };
  window.addEventListener("error", function (e) {
    note(e.message || "failed to load " + ((e.target && (e.target.src || e.target.href)) || "a resource"));
  }, true);
  window.addEventListener("unhandledrejection", function (e) { note("unhandled rejection: " + e.reason); });
})();</script>"""


def render(page_html: str, tmp_path: Path, status: str = "rendered") -> list[dict]:
    """Open a page in headless Chromium; the data attributes of each viewer after its first frame.

    Asserts each viewer reached ``status``; for ``"rendered"`` also that every viewer holds a canvas
    and that the page logged no console error, uncaught exception or failed resource.
    """
    page = tmp_path / "viewer.html"
    head = re.search(r"<head[^>]*>", page_html)
    at = head.end() if head else 0
    page.write_text(page_html[:at] + CONSOLE_PROBE + page_html[at:])
    # Chromium's virtual time does not wait for off-thread work (the texture's decoding): on a busy
    # machine it can dump the page before a viewer has set any status. Only then is it opened again.
    for attempt in range(3):
        r = subprocess.run(
            [browser(), *FLAGS, f"--user-data-dir={tmp_path / f'profile{attempt}'}", "--dump-dom", page.as_uri()],
            capture_output=True,
            text=True,
            timeout=180,
        )
        tags = re.findall(r'<div id="[^"]+" class="mvrecon-viewer"[^>]*>', r.stdout)
        assert tags, f"no viewer in the page Chromium returned (exit {r.returncode}):\n{r.stderr[-2000:]}"
        views = [dict(re.findall(r'data-([a-z-]+)="([^"]*)"', t)) for t in tags]
        if all("status" in v for v in views):
            break
    for v in views:
        assert v.get("status") == status, f"viewer status is not {status!r}: {v}\n{r.stderr[-2000:]}"
    if status == "rendered":
        html_tag = re.search(r"<html[^>]*>", r.stdout)
        root = dict(re.findall(r'data-(console-[a-z]+)="([^"]*)"', html_tag.group(0) if html_tag else ""))
        assert root.get("console-errors") == "0", f"console errors: {root.get('console-messages')}"
        blocks = re.split(r'<div id="[^"]+" class="mvrecon-viewer"', r.stdout)[1:]
        assert len(blocks) == len(views) and all("<canvas" in b for b in blocks), "a viewer has no canvas"
    return views


def mean_rgb(view: dict) -> np.ndarray:
    assert int(view["object-pixels"]) > 2000, view  # the object fills a good part of the view
    return np.array(view["mean-rgb"].split(), float)


def read_gltf_bytes(glb: bytes) -> dict:
    """The JSON chunk of a GLB."""
    (jlen,) = struct.unpack("<I", glb[12:16])
    return json.loads(glb[20 : 20 + jlen])


def with_gltf(glb: bytes, edit) -> bytes:
    """A GLB with its JSON chunk changed by ``edit(gltf)`` (the binary chunk kept)."""
    (jlen,) = struct.unpack("<I", glb[12:16])
    gltf = read_gltf_bytes(glb)
    edit(gltf)
    js = json.dumps(gltf).encode()
    js += b" " * ((-len(js)) % 4)
    rest = glb[20 + jlen :]
    return (
        struct.pack("<4sII", b"glTF", 2, 20 + len(js) + len(rest)) + struct.pack("<II", len(js), 0x4E4F534A) + js + rest
    )


@pytest.fixture(scope="module")
def carved(tmp_path_factory) -> Path:
    """A voxel-coloured dimple box, made as a user would: ``mvrecon scene``, then ``mvrecon carve``."""
    d = tmp_path_factory.mktemp("glb")
    render_scene(d / "s", TINY_CLI)
    out = d / "box.glb"
    r = subprocess.run(
        [*CLI, "carve", str(d / "s"), "--method", "voxel-coloring", "--resolution", "32", "-o", str(out), "--quiet"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def fused(tmp_path_factory) -> Path:
    """The demo's kind of mesh (TSDF, open, colours from the images), from the scene's exact depth."""
    from conftest import SMALL

    from mvrecon.fusion.tsdf import TSDFVolume
    from mvrecon.io.mesh import save_mesh
    from mvrecon.scenes import build_scene

    ds, _ = build_scene("dimple-box", {**SMALL, "rig.views": 8, "rig.second_ring_views": 4})
    vol = TSDFVolume(ds.bbox, float(np.max(ds.bbox[1] - ds.bbox[0])) / 48)
    for v in ds.views:
        vol.integrate(v.depth, v.camera, v.image)
    return save_mesh(vol.extract_mesh(), tmp_path_factory.mktemp("tsdf") / "fused.glb", up=ds.up)


def expected_rgb(path: Path) -> np.ndarray:
    """Mean sRGB vertex colour (0-255) of a mesh file."""
    return np.asarray(load_mesh(path).visual.vertex_colors, float)[:, :3].mean(axis=0)


@pytest.mark.parametrize("which", ["carved", "fused"])
def test_threejs_renders_the_vertex_colours(which, request, tmp_path):
    path = request.getfixturevalue(which)
    want = expected_rgb(path)
    assert want.min() > 30  # a coloured object, so that "not black" means something
    glb = path.read_bytes()
    white, default = render(
        "<!DOCTYPE html><html><body style='margin:0'>"
        + viewer_html(glb, height=400, ground=(1, 1, 1))
        + viewer_html(glb, height=400, include_library=False)
        + "</body></html>",
        tmp_path,
    )
    # the target: under a white hemisphere light the object shows its own colours, within 25 %
    got = mean_rgb(white)
    assert np.all(np.abs(got - want) <= 0.25 * want), (got, want)
    # the viewer's default light is grey from below (shape cues): still the object's colours
    shaded = mean_rgb(default)
    assert np.all(np.abs(shaded - want) <= 0.25 * want), (shaded, want)


def test_the_harness_sees_the_old_failure(carved, tmp_path):
    """glTF's default material (no material in the file) and a metallic one render near black here."""
    mesh = load_mesh(carved)
    want = expected_rgb(carved)
    # what mvrecon wrote before (trimesh's exporter): the failure, on purpose
    no_material = trimesh.Scene(mesh).export(file_type="glb")  # bad-glb-on-purpose
    assert "materials" not in read_gltf_bytes(no_material)

    def metal(g):
        g["materials"][0]["pbrMetallicRoughness"]["metallicFactor"] = 1.0

    views = render(
        "<!DOCTYPE html><html><body style='margin:0'>"
        + viewer_html(no_material, height=300, ground=(1, 1, 1))
        + viewer_html(with_gltf(carved.read_bytes(), metal), height=300, include_library=False, ground=(1, 1, 1))
        + "</body></html>",
        tmp_path,
    )
    for v in views:
        assert np.all(mean_rgb(v) < 0.25 * want), (v, want)


def test_viewer_page_of_a_synthetic_sphere_matches_its_colour(tmp_path):
    """A uniform colour comes out exactly (within rounding) under the white light: the sRGB/linear chain holds."""
    from mvrecon.io.mesh import save_mesh

    sphere = trimesh.creation.icosphere(4)
    sphere.visual.vertex_colors = np.tile([200, 120, 60, 255], (len(sphere.vertices), 1)).astype(np.uint8)
    p = save_mesh(sphere, tmp_path / "sphere.glb")
    assert read_gltf(p)[0]["materials"][0]["pbrMetallicRoughness"]["metallicFactor"] == 0
    (view,) = render(viewer_page(p.read_bytes(), height=300, ground=(1, 1, 1)), tmp_path)
    assert np.allclose(mean_rgb(view), [200, 120, 60], atol=1.5), view


def test_viewer_shows_a_texture_map(tmp_path):
    """A sphere whose texture is one colour renders that colour: the viewer reads the GLB's PNG and UVs."""
    from PIL import Image

    from mvrecon.io.mesh import save_mesh

    sphere = trimesh.creation.uv_sphere(count=[32, 32])
    uv = np.c_[(sphere.vertices[:, 0] + 1) / 2, (sphere.vertices[:, 2] + 1) / 2]
    image = Image.fromarray(np.tile(np.array([60, 140, 200], np.uint8), (64, 64, 1)))
    sphere.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    p = save_mesh(sphere, tmp_path / "textured.glb")
    (view,) = render(viewer_page(p.read_bytes(), height=300, ground=(1, 1, 1)), tmp_path)
    assert np.allclose(mean_rgb(view), [60, 140, 200], atol=3), view


def test_viewer_reports_a_bad_file_on_the_page(tmp_path):
    (view,) = render(viewer_page(b"not a GLB", height=200), tmp_path, status="error")
    assert view["error"]


def main(folder: str) -> None:
    """Print, for every GLB under a demo folder, the mean rendered colour against the mean vertex colour."""
    import tempfile

    for f in sorted(Path(folder).rglob("*.glb")):
        if load_mesh(f).visual.kind != "vertex":
            print(f"{f}: no vertex colours")
            continue
        want, glb = expected_rgb(f), f.read_bytes()
        page = "<html><body>" + viewer_html(glb, ground=(1, 1, 1)) + viewer_html(glb, include_library=False)
        with tempfile.TemporaryDirectory() as tmp:
            white, default = (mean_rgb(v) for v in render(page + "</body></html>", Path(tmp)))
        print(
            f"{f}: vertex mean {want.round(1)}, white light {white.round(1)} ({(white / want).round(3)}), "
            f"default light {default.round(1)} ({(default / want).round(3)})"
        )


if __name__ == "__main__":  # .venv/bin/python tests/test_glb_browser.py demo_out
    main(sys.argv[1])
