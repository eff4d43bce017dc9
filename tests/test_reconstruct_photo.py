"""``mvrecon reconstruct`` end to end on a photo-like scene: it picks PatchMatch and meets accuracy bounds.

The scene is a member of the seeded photo-like family (natural-image texture, noise, exposure
jitter) from the tune seeds, rendered small (12 views at 320x240) to keep the test short.
"""

import json
import subprocess
import sys

import pytest

import mvrecon as mv
from mvrecon.scenes.family import build_family_scene

CLI = [sys.executable, "-m", "mvrecon.cli"]


@pytest.fixture(scope="module")
def photo_scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("photo")
    rig = {"rig.views": 12, "rig.second_ring_views": 0, "rig.width": 320, "rig.height": 240}
    ds, mesh = build_family_scene(0, rig)
    gt = d / "gt.ply"
    mesh.export(gt)
    return mv.save_dataset(ds, d / "scene", extra={"mesh": gt})


def test_reconstruct_picks_patchmatch_and_is_accurate(photo_scene, tmp_path):
    out = tmp_path / "rec"
    argv = [*CLI, "reconstruct", str(photo_scene), "-o", str(out), "--quiet"]
    r = subprocess.run(argv, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "method: patchmatch (textured images" in r.stdout
    rec = json.loads((out / "run.json").read_text())
    m = rec["metrics"]
    # a ~1-unit object; a broken matcher (random or fronto-parallel-only depth) is far outside these
    assert m["accuracy"] < 0.02 and m["completeness"] > 0.85, m
    html = (out / "report.html").read_text()
    assert 'alt="normal ' in html and 'alt="depth ' in html  # depth and normal maps in the report
