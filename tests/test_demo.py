import json
import subprocess
import sys

import trimesh
from conftest import SMALL_CLI, scene_set_args


def test_demo_writes_meshes_report_and_replaces_its_folder(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "stale.txt").write_text("old")
    args = [
        sys.executable,
        "-m",
        "mvrecon.cli",
        "demo",
        "-o",
        str(out),
        "--quiet",
        "--resolution",
        "48",
        "--planes",
        "48",
        *scene_set_args(SMALL_CLI),
    ]
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert not (out / "stale.txt").exists()  # demo replaces its own folder
    for f in (
        "mesh.ply",
        "mesh.glb",
        "report.html",
        "run.json",
        "silhouette/mesh.glb",
        "voxel-coloring/mesh.ply",
        "tsdf/mesh.glb",
        "scene/scene.json",
    ):
        assert (out / f).is_file(), f
    run = json.loads((out / "run.json").read_text())
    assert set(run["results"]) == {"visual hull", "voxel coloring", "plane sweep + TSDF"}
    res = run["results"]
    # the photo methods beat the hull on this scene with concavities
    assert res["plane sweep + TSDF"]["metrics"]["accuracy"] < res["visual hull"]["metrics"]["accuracy"]
    assert res["voxel coloring"]["metrics"]["completeness"] > res["visual hull"]["metrics"]["completeness"]
    assert "accuracy" in r.stdout and "best:" in r.stdout and "report.html" in r.stdout
    m = trimesh.load(out / "mesh.glb", force="mesh")
    assert len(m.faces) > 1000
    report = (out / "report.html").read_text()
    # the dataset line names the published folder, never the staging one it was written in
    assert f"Dataset <code>{out}/scene</code>" in report and ".part" not in report
    assert report.count('class="mvrecon-viewer"') == 3  # one 3D view per method
    assert len(report.encode()) < 20e6
