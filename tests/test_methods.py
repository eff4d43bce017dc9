"""The method registry, the options objects and the CLI rules built on them (config, provenance)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import TINY_CLI, render_scene

import mvrecon as mv
from mvrecon.carving import CarveOptions
from mvrecon.io import FORMATS
from mvrecon.methods import REGISTRY, DepthFusionOptions, Method, Result, get, run
from mvrecon.mvs.plane_sweep import SweepOptions

CLI = [sys.executable, "-m", "mvrecon.cli"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("methods")
    render_scene(d / "s", TINY_CLI)
    return d


def test_every_method_is_registered_once_with_an_options_type():
    assert set(REGISTRY) == set(Method)
    for name, spec in REGISTRY.items():
        assert spec.name is name and spec.title and spec.needs
        spec.options()  # the defaults are valid


def test_run_gives_a_scored_result_for_each_carving_method(tiny):
    ds = mv.load(tiny / "s")
    for method in (Method.SILHOUETTE, Method.VOXEL_COLORING):
        res = run(method, ds, CarveOptions(resolution=24), progress=False)
        assert isinstance(res, Result) and res.method is method and res.grid is not None
        assert res.mesh.volume > 0 and len(res.mesh.faces) > 100
        # 24 voxels along the 0.8-wide box (0.033 each); completeness counts within 0.01
        assert res.metrics["accuracy"] < 0.1 and res.metrics["completeness"] > 0.2
        assert 0.8 < res.mesh.volume / mv.load_mesh(ds.ground_truth["mesh"]).volume < 1.6
        assert {"total", "evaluation", "mesh extraction"} <= set(res.timings)


def test_registry_refuses_unknown_methods_and_wrong_options(tiny):
    ds = mv.load(tiny / "s")
    with pytest.raises(mv.InputError, match="unknown method 'marching'; choose one of silhouette"):
        get("marching")
    with pytest.raises(mv.InputError, match="takes CarveOptions, not DepthFusionOptions"):
        run(Method.SILHOUETTE, ds, DepthFusionOptions())
    with pytest.raises(mv.InputError, match="window"):
        SweepOptions(window=4)
    with pytest.raises(mv.InputError, match="sweep=SweepOptions"):
        DepthFusionOptions(sweep={"planes": 64})
    with pytest.raises(mv.InputError, match="resolution"):
        CarveOptions(resolution=0)


def test_every_format_module_detects_and_loads():
    for name, module in FORMATS.items():
        assert callable(module.detect) and callable(module.load), name


def test_flags_typed_on_the_command_line_win_over_the_config_even_at_their_default(tiny, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("resolution = 12\nup = 'keep'\n")
    out = tmp_path / "m.ply"
    # --resolution 128 is the default value: typed, it must still win over the file's 12.
    base = [*CLI, "carve", str(tiny / "s"), "-o", str(out), "--config", str(cfg), "--quiet"]
    r = subprocess.run([*base, "--resolution", "32"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "32x" in r.stdout or "x32" in r.stdout
    r = subprocess.run([*base, "--resolution", "128", "--overwrite"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    run_json = json.loads((tmp_path / "m.ply.run.json").read_text())
    assert run_json["options"]["resolution"] == 128
    r = subprocess.run([*base, "--overwrite"], capture_output=True, text=True)  # not typed: the file's 12
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "m.ply.run.json").read_text())["options"]["resolution"] == 12


def test_run_json_records_the_threads_used_and_the_real_command_line(tiny, tmp_path):
    out = tmp_path / "m.ply"
    argv = ["carve", str(tiny / "s"), "--resolution", "16", "-o", str(out), "--threads", "1", "--quiet"]
    r = subprocess.run([*CLI, *argv], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == ""  # --quiet: no progress bars
    rec = json.loads((tmp_path / "m.ply.run.json").read_text())
    assert rec["versions"]["threads"] == 1
    assert rec["command"] == ["mvrecon", *argv]


def test_reconstruct_report_names_the_dataset_as_given(tiny, tmp_path):
    out = tmp_path / "r"
    arg = str(tiny / "s")
    r = subprocess.run(
        [*CLI, "reconstruct", arg, "--method", "silhouette", "--resolution", "16", "-o", str(out), "--quiet"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "method: silhouette (chosen with --method)" in r.stdout
    rec = json.loads((out / "run.json").read_text())
    assert rec["dataset"] == arg and rec["params"]["method"] == "silhouette"
    assert f"<code>{arg}</code>" in (out / "report.html").read_text()
    assert not list(tmp_path.glob(".r.*.part"))  # the temporary folder is gone


def test_box_estimation_is_explicit(tiny):
    ds = mv.load(tiny / "s", estimate_bbox=False)
    assert ds.bbox is not None  # the scene file holds its box
    bare = mv.Dataset(ds.views)
    assert bare.bbox is None
    res = run(Method.SILHOUETTE, bare, CarveOptions(resolution=16), progress=False, evaluate=False)
    assert bare.bbox_source == "estimated from masks"
    assert np.all(bare.bbox[1] > bare.bbox[0]) and res.mesh.volume > 0


def test_carve_prints_the_photo_consistency_threshold_it_chose(tiny, tmp_path):
    base = [*CLI, "carve", str(tiny / "s"), "--method", "voxel-coloring", "--resolution", "16", "--quiet"]
    r = subprocess.run([*base, "-o", str(tmp_path / "a.ply")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "photo-consistency threshold" in r.stdout and "estimated from the data" in r.stdout
    r = subprocess.run([*base, "-o", str(tmp_path / "b.ply"), "--threshold", "0.07"], capture_output=True, text=True)
    assert r.returncode == 0 and "photo-consistency threshold 0.07 " in r.stdout, r.stdout
    sc = [*CLI, "carve", str(tiny / "s"), "--method", "space-carving", "--resolution", "16", "--quiet"]
    r = subprocess.run([*sc, "-o", str(tmp_path / "c.ply")], capture_output=True, text=True)
    assert r.returncode == 0 and "photo-consistency threshold" in r.stdout, r.stdout
