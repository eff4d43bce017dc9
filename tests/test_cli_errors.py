"""Every command's bad inputs: exit status 2, one line on stderr naming the input, nothing written."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import scene_set_args
from PIL import Image

CLI = [sys.executable, "-m", "mvrecon.cli"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    scene = d / "scene"
    r = subprocess.run(
        [
            *CLI,
            "scene",
            "dimple-box",
            "-o",
            str(scene),
            "--quiet",
            *scene_set_args(
                {
                    "rig.views": 6,
                    "rig.second_ring_views": 0,
                    "rig.width": 64,
                    "rig.height": 48,
                    "object.mesh_spacing": 0.03,
                }
            ),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    Image.fromarray(np.zeros((40, 50, 3), np.uint8)).save(d / "a.png")
    Image.fromarray(np.zeros((40, 60, 3), np.uint8)).save(d / "b.png")
    (d / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\nthis is not really a png")
    (d / "bad.pfm").write_bytes(b"Pf\n-4 99999999\n-1\n")
    (d / "depth_empty").mkdir()
    (d / "bad.toml").write_text("this is = = not toml")
    (d / "unknown.toml").write_text("colour = 'red'\n")
    (d / "badvalue.toml").write_text("resolution = 'many'\n")
    return d


CASES = [
    ("carve_method", ["carve", "{scene}", "--method", "marching", "-o", "{out}/m.ply"], "invalid choice"),
    ("carve_resolution", ["carve", "{scene}", "--resolution", "0", "-o", "{out}/m.ply"], "must be positive"),
    ("carve_extension", ["carve", "{scene}", "--resolution", "8", "-o", "{out}/m.xyz"], "unknown mesh format"),
    ("carve_memory", ["carve", "{scene}", "--resolution", "100000", "-o", "{out}/m.ply"], "needs an estimated"),
    ("carve_missing", ["carve", "{d}/nope", "-o", "{out}/m.ply"], "no such file"),
    ("carve_bbox", ["carve", "{scene}", "--bbox", "0", "0", "0", "-1", "1", "1", "-o", "{out}/m.ply"], "bbox"),
    ("carve_masks", ["carve", "{scene}", "--masks", "{d}/none", "-o", "{out}/m.ply"], "not a folder"),
    ("stereo_sizes", ["stereo", "{d}/a.png", "{d}/b.png", "--max-disp", "8", "-o", "{out}/d.pfm"], "equal sizes"),
    ("stereo_disp0", ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "0", "-o", "{out}/d.pfm"], "must be positive"),
    ("stereo_wide", ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "64", "-o", "{out}/d.pfm"], "image width"),
    (
        "stereo_window",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "--window", "16", "-o", "{out}/d.pfm"],
        "at most 15",
    ),
    (
        "stereo_curvature",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "--curvature", "-1", "-o", "{out}/d.pfm"],
        "curvature",
    ),
    (
        "stereo_corrupt",
        ["stereo", "{d}/corrupt.png", "{d}/a.png", "--max-disp", "8", "-o", "{out}/d.pfm"],
        "corrupt.png",
    ),
    (
        "stereo_depth_no_calib",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "-o", "{out}/d.pfm", "--depth", "{out}/z.pfm"],
        "need --calib",
    ),
    ("depth_planes", ["depth", "{scene}", "--planes", "-2", "-o", "{out}/dd"], "must be positive"),
    ("depth_cost", ["depth", "{scene}", "--cost", "mi", "-o", "{out}/dd"], "invalid choice"),
    (
        "fuse_voxel",
        ["fuse", "{scene}", "{d}/depth_empty", "--voxel-size", "0", "-o", "{out}/f.ply"],
        "must be positive",
    ),
    ("fuse_no_manifest", ["fuse", "{scene}", "{d}/depth_empty", "-o", "{out}/f.ply"], "no depth.json"),
    ("reconstruct_method", ["reconstruct", "{scene}", "--method", "magic", "-o", "{out}/r"], "invalid choice"),
    ("scene_unknown", ["scene", "teapot", "-o", "{out}/s"], "unknown scene"),
    ("scene_set", ["scene", "sphere", "-o", "{out}/s", "--set", "novalue"], "KEY=VALUE"),
    ("scene_no_output", ["scene", "sphere"], "-o DIR"),
    ("info_missing", ["info", "{d}/nope"], "no such file"),
    ("evaluate_scale", ["evaluate", "{d}/bad.pfm", "{d}/a.png"], "bad.pfm"),
    ("evaluate_missing", ["evaluate", "{d}/nope.ply", "{d}/nope2.ply"], "mesh file not found"),
    ("evaluate_dataset", ["evaluate", "{d}/bad.pfm", "{d}/a.png", "--dataset", "{scene}"], "for meshes only"),
    ("threads", ["info", "{scene}", "--threads", "0"], "--threads"),
    ("unknown_option", ["info", "{scene}", "--colour", "red"], "unrecognized arguments"),
    ("up_choice", ["carve", "{scene}", "--resolution", "8", "--up", "sideways", "-o", "{out}/m.glb"], "invalid choice"),
    (
        "reconstruct_unused_option",
        ["reconstruct", "{scene}", "--method", "silhouette", "--planes", "64", "-o", "{out}/r"],
        "--planes does not apply to method silhouette",
    ),
    (
        "carve_unused_option",
        ["carve", "{scene}", "--resolution", "8", "--threshold", "0.1", "-o", "{out}/m.ply"],
        "threshold does not apply to silhouette",
    ),
    (
        "stereo_unused_option",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "--method", "bm", "--paths", "16", "-o", "{out}/d.pfm"],
        "--paths does not apply to method bm",
    ),
    ("config_toml", ["carve", "{scene}", "--config", "{d}/bad.toml", "-o", "{out}/m.ply"], "invalid TOML"),
    ("config_unknown", ["carve", "{scene}", "--config", "{d}/unknown.toml", "-o", "{out}/m.ply"], "unknown option"),
    ("config_value", ["carve", "{scene}", "--config", "{d}/badvalue.toml", "-o", "{out}/m.ply"], "resolution"),
    ("output_under_file", ["carve", "{scene}", "--resolution", "8", "-o", "{d}/a.png/m.ply"], "is a file"),
    ("fuse_min_agree", ["fuse", "{scene}", "{d}/depth_empty", "--min-agree", "-1", "-o", "{out}/f.ply"], "min_agree"),
    ("fuse_min_conf", ["fuse", "{scene}", "{d}/depth_empty", "--min-conf", "2", "-o", "{out}/f.ply"], "min_conf"),
    (
        "reconstruct_voxel_size_carving",
        ["reconstruct", "{scene}", "--method", "voxel-coloring", "--voxel-size", "0.01", "-o", "{out}/r"],
        "--voxel-size does not apply",
    ),
    (
        "carve_measure_silhouette",
        ["carve", "{scene}", "--measure", "std", "-o", "{out}/m.ply"],
        "measure does not apply to silhouette",
    ),
    ("depth_window_even", ["depth", "{scene}", "--window", "4", "-o", "{out}/dd"], "window"),
    (
        "stereo_calib_missing",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "--calib", "{d}/nope.txt", "-o", "{out}/d.pfm"],
        "cannot read calibration",
    ),
    (
        "stereo_pair_with_calib",
        ["stereo", "--pair", "{scene}", "0", "1", "--max-disp", "8", "--calib", "{d}/a.png", "-o", "{out}/d.pfm"],
        "--pair takes the cameras",
    ),
    (
        "stereo_same_outputs",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "-o", "{out}/d.pfm", "--points", "{out}/d.png"],
        "same file as another output",
    ),
    (
        "stereo_png_output",
        ["stereo", "{d}/a.png", "{d}/a.png", "--max-disp", "8", "-o", "{out}/d.png"],
        "name the disparity *.pfm",
    ),
]


ENV_CASES = [
    ("MVRECON_MEMORY_FRACTION", "abc", "MVRECON_MEMORY_FRACTION='abc': expected a number in (0, 1]"),
    ("MVRECON_MEMORY_FRACTION", "1.5", "expected a number in (0, 1]"),
    ("MVRECON_MEMORY_LIMIT", "lots", "MVRECON_MEMORY_LIMIT='lots': expected an integer"),
    ("MVRECON_MAX_PIXELS", "-5", "MVRECON_MAX_PIXELS='-5'"),
]


@pytest.mark.parametrize("var,value,message", ENV_CASES, ids=[f"{c[0]}={c[1]}" for c in ENV_CASES])
def test_malformed_environment_is_one_line(env, tmp_path, var, value, message):
    r = subprocess.run(
        [*CLI, "carve", str(env / "scene"), "--resolution", "8", "-o", str(tmp_path / "m.ply")],
        capture_output=True,
        text=True,
        env={**os.environ, var: value},
    )
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr
    assert list(tmp_path.iterdir()) == []


def test_memory_message_names_the_limit_it_applied(env, tmp_path):
    r = subprocess.run(
        [*CLI, "carve", str(env / "scene"), "--resolution", "2000", "-o", str(tmp_path / "m.ply")],
        capture_output=True,
        text=True,
        env={**os.environ, "MVRECON_MEMORY_LIMIT": str(1 << 20)},
    )
    assert r.returncode == 2 and "(MVRECON_MEMORY_LIMIT)" in r.stderr and "share" not in r.stderr, r.stderr


@pytest.mark.parametrize("name,args,message", CASES, ids=[c[0] for c in CASES])
def test_cli_bad_input(env, tmp_path, capsys, name, args, message):
    """In this process (``main`` is what ``python -m mvrecon.cli`` exits with): forty interpreter starts
    would take longer than the checks; the tests above and below run the command as a process."""
    from mvrecon.cli import main

    argv = [a.format(d=env, scene=env / "scene", out=tmp_path) for a in args]
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's usage errors: the process's exit status
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2, (rc, err)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert message in lines[0], lines[0]
    # nothing half-written
    assert list(tmp_path.iterdir()) == []


def test_existing_outputs_are_kept_and_inputs_untouched(env, tmp_path):
    out = tmp_path / "m.ply"
    out.write_text("keep me")
    before = {p: p.stat().st_mtime_ns for p in (env / "scene").rglob("*") if p.is_file()}
    r = subprocess.run(
        [*CLI, "carve", str(env / "scene"), "--resolution", "8", "-o", str(out)], capture_output=True, text=True
    )
    assert r.returncode == 2 and "--overwrite" in r.stderr
    assert out.read_text() == "keep me"
    r = subprocess.run(
        [*CLI, "carve", str(env / "scene"), "--resolution", "16", "-o", str(out), "--overwrite", "--quiet"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:3] == b"ply"
    after = {p: p.stat().st_mtime_ns for p in (env / "scene").rglob("*") if p.is_file()}
    assert before == after


def test_sigint_leaves_no_partial_output(env, tmp_path):
    out, scratch = tmp_path / "rec", tmp_path / "tmp"
    scratch.mkdir()
    p = subprocess.Popen(
        [*CLI, "scene", "wedding-cake", "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {"TMPDIR": str(scratch)},
    )
    time.sleep(4)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in err
    assert not out.exists()
    assert [f for f in tmp_path.iterdir() if f.name.startswith(".rec")] == []
    assert list(scratch.iterdir()) == []  # the depth maps' scratch folder went with the command


def test_info_check_decodes_every_file(env, tmp_path):
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(env / "scene", scene)
    r = subprocess.run([*CLI, "info", str(scene), "--check"], capture_output=True, text=True)
    assert r.returncode == 0 and "every image, mask and depth map" in r.stdout, r.stderr
    first = sorted((scene / "images").iterdir())[0]
    first.write_bytes(first.read_bytes()[:200])  # the header reads, the pixels do not
    Image.fromarray(np.zeros((5, 7), np.uint8)).save(sorted((scene / "masks").iterdir())[1])
    r = subprocess.run([*CLI, "info", str(scene)], capture_output=True, text=True)
    assert r.returncode == 0 and "not decoded" in r.stdout  # plain info reads no pixels
    r = subprocess.run([*CLI, "info", str(scene), "--check", "--quiet"], capture_output=True, text=True)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "2 unreadable or mis-sized" in lines[0] and first.name in lines[0] and "7x5" in lines[0], lines[0]
    # every bad file is listed on stdout, one line each, however many there are
    for f in sorted((scene / "images").iterdir())[1:4]:
        f.write_bytes(f.read_bytes()[:200])
    r = subprocess.run([*CLI, "info", str(scene), "--check", "--quiet"], capture_output=True, text=True)
    listed = [ln for ln in r.stdout.splitlines() if ln.startswith("bad file")]
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert len(listed) == 5 and "5 unreadable" in r.stderr and "3 more, each listed above" in r.stderr
    for f in sorted((scene / "images").iterdir())[:4]:
        assert any(f.stem in ln for ln in listed), (f, listed)


def test_mask_threshold_sets_the_middlebury_recipe_and_is_refused_elsewhere(env, tmp_path):
    import shutil

    import mvrecon as mv

    mb = mv.save_dataset(mv.load(env / "scene"), tmp_path / "mb", format="middlebury")
    shutil.rmtree(mb / "masks")
    r = subprocess.run([*CLI, "info", str(mb), "--mask-threshold", "0.05"], capture_output=True, text=True)
    assert r.returncode == 0 and "threshold recipe (luminance > 0.05," in r.stdout, r.stderr
    r = subprocess.run([*CLI, "info", str(env / "scene"), "--mask-threshold", "0.05"], capture_output=True, text=True)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "is a native dataset" in lines[0] and "--masks DIR" in lines[0]
    r = subprocess.run([*CLI, "info", str(mb), "--mask-threshold", "1.5"], capture_output=True, text=True)
    assert r.returncode == 2 and "mask threshold must be in [0, 1)" in r.stderr, r.stderr
    r = subprocess.run(
        [*CLI, "info", str(mb), "--mask-threshold", "0.05", "--masks", str(env / "scene" / "masks")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "give one of them" in r.stderr, r.stderr
    # from a config file it applies where it can: a native dataset loads
    cfg = tmp_path / "c.toml"
    cfg.write_text("mask-threshold = 0.05\n")
    r = subprocess.run([*CLI, "info", str(env / "scene"), "--config", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
