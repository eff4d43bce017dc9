"""Broken and hostile inputs: each gives the project's own error with a message naming the input.

The CLI cases check exit status 2 and one line on stderr without a traceback.
"""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

import mvrecon as mv
from mvrecon.io.images import read_image, read_pfm

PAR_LINE = "img{i}.png 100 0 16 0 100 12 0 0 1 1 0 0 0 1 0 0 0 1 0 0 2\n"


def _par(tmp_path, lines, count=None, images=True):
    d = tmp_path / "mb"
    d.mkdir()
    body = "".join(lines)
    (d / "x_par.txt").write_text(f"{len(lines) if count is None else count}\n{body}")
    if images:
        for i in range(len(lines)):
            Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(d / f"img{i}.png")
    return d


def _case_missing(tmp_path):
    return tmp_path / "nope"


def _case_empty(tmp_path):
    (tmp_path / "empty").mkdir()
    return tmp_path / "empty"


def _case_par_count(tmp_path):
    return _par(tmp_path, [PAR_LINE.format(i=0), PAR_LINE.format(i=1)], count=3)


def _case_par_nan(tmp_path):
    return _par(tmp_path, [PAR_LINE.format(i=0).replace(" 2\n", " nan\n")])


def _case_par_not_rotation(tmp_path):
    return _par(tmp_path, [PAR_LINE.format(i=0).replace("1 0 0 0 1 0 0 0 1", "1 0 0 0 1 0 0 0 1.2")])


def _case_par_missing_image(tmp_path):
    return _par(tmp_path, [PAR_LINE.format(i=0)], images=False)


def _case_par_field_count(tmp_path):
    return _par(tmp_path, ["img0.png 1 2 3\n"])


def _case_corrupt_image(tmp_path):
    d = _par(tmp_path, [PAR_LINE.format(i=0)])
    (d / "img0.png").write_bytes(b"not an image at all")
    return d


def _case_truncated_image(tmp_path):
    d = _par(tmp_path, [PAR_LINE.format(i=0).replace(" 16 0 100 12 ", " 160 0 100 120 ")])
    big = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    Image.fromarray(big).save(d / "img0.png")
    data = (d / "img0.png").read_bytes()
    (d / "img0.png").write_bytes(data[: len(data) // 2])
    return d


def _case_size_vs_intrinsics(tmp_path):
    # principal point at (1600, 1200) for a 32x24 image: the calibration is for another size
    return _par(tmp_path, [PAR_LINE.format(i=0).replace(" 16 0 100 12 ", " 1600 0 100 1200 ")])


def _nerf(tmp_path, frame, extra=None):
    d = tmp_path / "nerf"
    d.mkdir()
    Image.fromarray(np.zeros((8, 8, 4), np.uint8)).save(d / "a.png")
    meta = {"camera_angle_x": 0.8, "frames": [frame], **(extra or {})}
    (d / "transforms.json").write_text(json.dumps(meta))
    return d


def _case_nerf_escape(tmp_path):
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "outside.png")
    return _nerf(tmp_path, {"file_path": "../outside.png", "transform_matrix": np.eye(4).tolist()})


def _case_nerf_bad_json(tmp_path):
    d = _nerf(tmp_path, {})
    (d / "transforms.json").write_text("{not json")
    return d


def _case_nerf_size(tmp_path):
    return _nerf(tmp_path, {"file_path": "a.png", "transform_matrix": np.eye(4).tolist()}, {"w": 16, "h": 8})


def _case_nerf_bad_matrix(tmp_path):
    return _nerf(tmp_path, {"file_path": "a.png", "transform_matrix": [[1, 0], [0, 1]]})


def _case_native_escape(tmp_path):
    d = tmp_path / "nat"
    d.mkdir()
    cam = mv.Camera(np.diag([10.0, 10.0, 1.0]), np.eye(3), [0, 0, 1], 8, 8).to_dict()
    (d / "scene.json").write_text(
        json.dumps({"format": "mvrecon-dataset", "views": [{"image": "/etc/passwd", "camera": cam}]})
    )
    return d


def _case_native_size(tmp_path):
    d = tmp_path / "nat"
    (d / "images").mkdir(parents=True)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(d / "images" / "a.png")
    cam = mv.Camera(np.diag([10.0, 10.0, 1.0]), np.eye(3), [0, 0, 1], 16, 8).to_dict()
    (d / "scene.json").write_text(
        json.dumps({"format": "mvrecon-dataset", "views": [{"image": "images/a.png", "camera": cam}]})
    )
    return d


def _case_colmap_no_images(tmp_path):
    d = tmp_path / "cm"
    (d / "sparse").mkdir(parents=True)
    (d / "sparse" / "cameras.txt").write_text("1 PINHOLE 8 8 10 10 4 4\n")
    return d


def _case_rgbd_bad_pose(tmp_path):
    d = tmp_path / "rgbd"
    d.mkdir()
    (d / "camera-intrinsics.txt").write_text("500 0 4 0 500 4 0 0 1\n")
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(d / "frame-000000.color.png")
    (d / "frame-000000.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    return d


LOADER_CASES = [
    (_case_missing, "no such file"),
    (_case_empty, "no recognisable dataset"),
    (_case_par_count, "header says 3 views but the file has 2"),
    (_case_par_nan, r"x_par.txt:2: camera line has non-finite"),
    (_case_par_not_rotation, r"x_par.txt:2: matrix is not a rotation"),
    (_case_par_missing_image, "image img0.png not found"),
    (_case_par_field_count, r"x_par.txt:2: expected an image name and 21 numbers"),
    (_case_corrupt_image, "img0.png: not a readable image"),
    (_case_truncated_image, "img0.png: corrupt or truncated"),
    (_case_size_vs_intrinsics, "does not belong to this image size"),
    (_case_nerf_escape, "leaves the dataset folder"),
    (_case_nerf_bad_json, "transforms.json: not valid JSON"),
    (_case_nerf_size, "is 8x8 but the file says 16x8"),
    (_case_nerf_bad_matrix, "transform_matrix must be"),
    (_case_native_escape, "leaves the dataset folder"),
    (_case_native_size, "is 8x8 but its camera says 16x8"),
    (_case_colmap_no_images, "no images/ folder"),
    (_case_rgbd_bad_pose, r"pose.txt: expected 4x4 numbers, found 12"),
]


@pytest.mark.parametrize("make,message", LOADER_CASES, ids=[c[0].__name__[6:] for c in LOADER_CASES])
def test_loader_errors(tmp_path, make, message):
    path = make(tmp_path)
    with pytest.raises(mv.DatasetError, match=message):
        ds = mv.load(path)
        _ = ds.views[0].image  # errors found on first access count too


@pytest.mark.parametrize("make,message", LOADER_CASES[:4], ids=[c[0].__name__[6:] for c in LOADER_CASES[:4]])
def test_cli_info_errors_exit_2_one_line(tmp_path, make, message):
    path = make(tmp_path)
    r = subprocess.run([sys.executable, "-m", "mvrecon.cli", "info", str(path)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert lines[0].startswith("mvrecon info: error:")


def test_decompression_bomb_refused_before_decoding(tmp_path, monkeypatch):
    import mvrecon.io.images as images

    p = tmp_path / "big.png"
    Image.fromarray(np.zeros((200, 300), np.uint8)).save(p)
    monkeypatch.setattr(images, "MAX_PIXELS", 10_000)
    with pytest.raises(mv.DatasetError, match="over the limit"):
        read_image(p)


@pytest.mark.parametrize(
    "header,message",
    [
        (b"Pf\n-5 3\n-1\n", "invalid size"),
        (b"Pf\n100000 100000\n-1\n", "invalid size"),
        (b"Pf\n4 4\n-1\n", "truncated"),
        (b"P6\n4 4\n255\n", "not a PFM"),
        (b"Pf\n4 4\n0\n", "invalid size"),
    ],
)
def test_pfm_bad_headers(tmp_path, header, message):
    p = tmp_path / "x.pfm"
    p.write_bytes(header + b"\0" * 16)
    with pytest.raises(mv.DatasetError, match=message):
        read_pfm(p)


def test_memory_guard_refuses_with_estimate(monkeypatch):
    from mvrecon.memory import array_bytes, check_memory

    monkeypatch.setenv("MVRECON_MEMORY_LIMIT", str(1 << 20))
    n = array_bytes((512, 512, 512), np.float32)
    with pytest.raises(
        mv.MemoryLimitError, match=r"voxel grid needs an estimated 512.0 MiB, more than the limit of 1.0 MiB"
    ):
        check_memory(n, "voxel grid")
    check_memory(1000, "small")


def test_bad_bbox_and_masks_options(tmp_path):
    d = _par(tmp_path, [PAR_LINE.format(i=0)])
    with pytest.raises(mv.InputError, match="bbox must be"):
        mv.load(d, bbox=[0, 0, 0, -1, 1, 1])
    with pytest.raises(mv.InputError, match="not a folder"):
        mv.load(d, masks=tmp_path / "nomasks")
    with pytest.raises(mv.InputError, match="mask threshold"):
        mv.load(d, mask_threshold=2)
    with pytest.raises(mv.InputError, match="not understood"):
        mv.load(d, colour="blue")
    shutil.rmtree(d)


def test_imperfect_inputs_accepted_with_one_counting_warning(tmp_path):
    d = _par(tmp_path, [PAR_LINE.format(i=0), PAR_LINE.format(i=1), PAR_LINE.format(i=2)])
    for i in (0, 2):
        Image.fromarray(np.zeros((24, 32, 4), np.uint8)).save(d / f"img{i}.png")
    with pytest.warns(UserWarning, match="2 of 3 images have an alpha channel") as rec:
        ds = mv.load(d)
    assert len([w for w in rec if "alpha" in str(w.message)]) == 1
    assert ds.views[0].image.shape == (24, 32, 3)
    # depth maps with negative and non-finite pixels: one warning with the count, those pixels dropped
    from mvrecon.io.images import read_depth, write_pfm

    dep = np.ones((4, 5), np.float32)
    dep[0, 0], dep[1, 1], dep[2, 2] = -1, np.nan, np.inf
    write_pfm(tmp_path / "d.pfm", dep)
    with pytest.warns(UserWarning, match="3 negative or non-finite depth pixels ignored"):
        got = read_depth(tmp_path / "d.pfm")
    assert got[0, 0] == 0 and got[1, 1] == 0 and got[2, 2] == 0 and got[3, 3] == 1


def test_mask_size_mismatch_and_pgm_bomb(tmp_path, monkeypatch):
    import mvrecon.io.images as images

    d = _par(tmp_path, [PAR_LINE.format(i=0)])
    (d / "masks").mkdir()
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(d / "masks" / "img0.png")
    ds = mv.load(d)
    with pytest.raises(mv.DatasetError, match="mask is 10x10 but the camera says 32x24"):
        _ = ds.views[0].mask
    # a PGM header declaring a huge image is refused before decoding
    (tmp_path / "big.pgm").write_bytes(b"P5\n60000 60000\n255\n" + b"\0" * 100)
    monkeypatch.setattr(images, "MAX_PIXELS", 10**8)
    with pytest.raises(mv.DatasetError, match="over the limit"):
        read_image(tmp_path / "big.pgm")


#: ``--scheduler`` values refused at parse time: (command, value, part of the message). More forms
#: (``local:two``, a port over 65535) are checked without a process in test_distributed.
SCHEDULER_CASES = [
    ("depth", "local:0", "N in local:N must be a whole number"),
    ("fuse", "dask", "expected local:N"),
    ("reconstruct", "tcp://host-without-port", "expected local:N"),
    ("reconstruct", "local:100000", "from 1 to 256"),
]


@pytest.mark.parametrize("command,value,message", SCHEDULER_CASES, ids=[f"{c}-{v}" for c, v, _ in SCHEDULER_CASES])
def test_bad_scheduler_exit_2_one_line(tmp_path, command, value, message):
    extra = [str(tmp_path / "depth")] if command == "fuse" else []
    out = str(tmp_path / ("out.ply" if command == "fuse" else "out"))
    argv = [sys.executable, "-m", "mvrecon.cli", command, str(tmp_path), *extra, "-o", out, "--scheduler", value]
    r = subprocess.run(argv, capture_output=True, text=True)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"mvrecon {command}: error:") and message in lines[0], lines[0]
    assert not (tmp_path / "out").exists()
