"""Property tests: the text and binary parsers give a valid result or the project's error, never another exception."""

import json
import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

import mvrecon as mv
from mvrecon.io.images import read_pfm
from mvrecon.io.middlebury import parse_par

SETTINGS = settings(
    max_examples=int(os.environ.get("MVRECON_FUZZ_EXAMPLES", 60)),
    deadline=None,
    derandomize=os.environ.get("MVRECON_FUZZ_RANDOM") is None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**6), 10**6))
tokens = st.one_of(numbers.map(str), st.text(alphabet="abc.-e/ \t", max_size=6))


@SETTINGS
@given(lines=st.lists(st.lists(tokens, max_size=24).map(" ".join), max_size=5), count=st.text(max_size=4))
def test_par_parser(tmp_path, lines, count):
    p = tmp_path / "x_par.txt"
    p.write_text(count + "\n" + "\n".join(lines))
    try:
        out = parse_par(p)
    except mv.DatasetError:
        return
    for _name, K, R, t, _ in out:
        assert K.shape == (3, 3) and R.shape == (3, 3) and t.shape == (3,)


@SETTINGS
@given(
    head=st.sampled_from([b"Pf", b"PF", b"P6", b"pf"]),
    w=st.integers(-3, 40),
    h=st.integers(-3, 40),
    scale=st.sampled_from([b"-1", b"1", b"0", b"nan", b"x"]),
    body=st.binary(max_size=600),
)
def test_pfm_parser(tmp_path, head, w, h, scale, body):
    p = tmp_path / "x.pfm"
    p.write_bytes(head + b"\n%d %d\n" % (w, h) + scale + b"\n" + body)
    try:
        a = read_pfm(p)
    except mv.DatasetError:
        return
    assert a.shape[:2] == (h, w) and a.dtype == np.float32


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=8)),
    lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)),
    max_leaves=20,
)


def _frame():
    return st.fixed_dictionaries(
        {
            "file_path": st.one_of(st.just("a.png"), st.just("../a.png"), st.text(max_size=6), numbers),
            "transform_matrix": st.one_of(st.just(np.eye(4).tolist()), json_values),
        }
    )


@SETTINGS
@given(
    meta=st.fixed_dictionaries(
        {
            "camera_angle_x": st.one_of(numbers, st.text(max_size=3)),
            "frames": st.one_of(st.lists(_frame(), max_size=3), json_values),
        }
    )
)
def test_transforms_parser(tmp_path, meta):
    d = tmp_path / "nerf"
    d.mkdir(exist_ok=True)
    Image.fromarray(np.zeros((4, 4, 4), np.uint8)).save(d / "a.png")
    (d / "transforms.json").write_text(json.dumps(meta))
    try:
        ds = mv.load(d)
    except (mv.DatasetError, mv.InputError):
        return
    assert all(v.camera.width == 4 for v in ds.views)


@SETTINGS
@given(
    views=st.one_of(
        json_values,
        st.lists(
            st.fixed_dictionaries(
                {
                    "image": st.one_of(st.just("a.png"), st.just("/etc/passwd"), st.text(max_size=5)),
                    "camera": st.one_of(
                        json_values,
                        st.just(
                            {
                                "K": [[10, 0, 2], [0, 10, 2], [0, 0, 1]],
                                "R": np.eye(3).tolist(),
                                "t": [0, 0, 1],
                                "width": 4,
                                "height": 4,
                            }
                        ),
                    ),
                }
            ),
            max_size=3,
        ),
    ),
    bbox=json_values,
)
def test_scene_json_parser(tmp_path, views, bbox):
    d = tmp_path / "nat"
    d.mkdir(exist_ok=True)
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(d / "a.png")
    (d / "scene.json").write_text(json.dumps({"format": "mvrecon-dataset", "views": views, "bbox": bbox}))
    try:
        ds = mv.load(d)
    except (mv.DatasetError, mv.InputError):
        return
    assert len(ds) >= 1
