"""The report opens in a browser with every image loaded; the GLB is a valid glTF 2.0 with colours.

Needs Chromium (Debian: ``apt-get install chromium``); skipped without it.
"""

import json
import struct
import subprocess
import sys

import pytest
import trimesh
from conftest import TINY_CLI, render_scene
from test_glb_browser import browser

CLI = [sys.executable, "-m", "mvrecon.cli"]


@pytest.fixture(scope="module")
def recon(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    render_scene(d / "s", TINY_CLI)
    r = subprocess.run(
        [*CLI, "reconstruct", str(d / "s"), "-o", str(d / "r"), "--method", "tsdf", "--planes", "48", "--quiet"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    return d / "r"


def test_report_images_load_in_headless_chromium(recon, tmp_path):
    exe = browser()
    html = (recon / "report.html").read_text()
    probe = (
        "<script>window.addEventListener('load', () => { const imgs = [...document.images];"
        "document.body.setAttribute('data-n', imgs.length);"
        "document.body.setAttribute('data-bad', imgs.filter(i => !(i.complete && i.naturalWidth > 0)).length);"
        "});</script>"
    )
    page = tmp_path / "probe.html"
    page.write_text(html.replace("</body>", probe + "</body>"))
    r = subprocess.run(
        [
            exe,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=10000",
            "--dump-dom",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    dom = r.stdout
    assert 'data-n="' in dom, r.stderr[-2000:]
    n = int(dom.split('data-n="')[1].split('"')[0])
    bad = int(dom.split('data-bad="')[1].split('"')[0])
    assert n >= 10 and bad == 0


def test_glb_is_valid_gltf_with_colours(recon):
    data = (recon / "mesh.glb").read_bytes()
    magic, version, length = struct.unpack("<4sII", data[:12])
    assert magic == b"glTF" and version == 2 and length == len(data)
    chunk_len, chunk_type = struct.unpack("<II", data[12:20])
    assert chunk_type == 0x4E4F534A  # JSON
    gltf = json.loads(data[20 : 20 + chunk_len])
    assert gltf["asset"]["version"] == "2.0"
    attrs = gltf["meshes"][0]["primitives"][0]["attributes"]
    assert "POSITION" in attrs and "COLOR_0" in attrs
    m = trimesh.load(recon / "mesh.glb", force="mesh")
    assert len(m.faces) > 500
    # Y-up: the synthetic scene's z (up) became y
    ply = trimesh.load(recon / "mesh.ply")
    assert m.extents[1] == pytest.approx(ply.extents[2], rel=1e-3)


def test_report_states_metrics(recon):
    html = (recon / "report.html").read_text()
    for word in ("accuracy", "completeness", "Timings", "Versions", "colour bar"):
        assert word in html
    run = json.loads((recon / "run.json").read_text())
    assert {"command", "params", "timings_s", "metrics", "versions"} <= set(run)


def test_report_3d_viewer_renders_in_chromium(recon, tmp_path):
    """The report's interactive viewer (vendored three.js, no network) draws the mesh: a canvas, object pixels,
    no console error; the page stays under the issue's 20 MB."""
    from test_glb_browser import render

    html = (recon / "report.html").read_text()
    assert 'class="mvrecon-viewer"' in html
    # asserts each viewer reached data-status="rendered" and holds a canvas, and no console error
    views = render(html, tmp_path)
    assert len(views) == 1 and int(views[0]["object-pixels"]) > 1000
    assert len(html) < 20e6
