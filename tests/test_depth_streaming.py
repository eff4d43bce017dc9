"""Streamed depth maps: the depth stage writes each view's maps as it computes them, so its memory
does not grow with the number of views; fusion reads them back a few at a time."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest

from mvrecon.fusion.depth_fusion import FuseOptions, filtered_view, fuse_depths
from mvrecon.mvs import SweepOptions, compute_depths, read_depths, write_depths
from mvrecon.mvs.depthmaps import DepthMaps, DepthResult
from mvrecon.mvs.filtering import filter_depths
from mvrecon.scenes import build_scene

OPTS = SweepOptions(planes=16, neighbors=2)


def _ring(views: int):
    ds, _ = build_scene("sphere", {"rig.views": views, "rig.second_ring_views": 0, "rig.width": 96, "rig.height": 72})
    return ds


def _peak_bytes(ds, folder) -> int:
    tracemalloc.start()
    try:
        res = compute_depths(ds, options=OPTS, progress=False, folder=folder)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(res.depths) == len(ds)
    return peak


def test_depth_stage_memory_does_not_grow_with_views(tmp_path):
    small, large = _ring(6), _ring(24)
    compute_depths(small.subset([0, 1, 2]), options=OPTS, progress=False)  # numba compiled before measuring
    p_small = _peak_bytes(small, tmp_path / "small")
    p_large = _peak_bytes(large, tmp_path / "large")
    # Holding the 18 extra views' depth + confidence maps (the old list) would add this much:
    held = 18 * 2 * 96 * 72 * 4
    assert p_large - p_small < 0.1 * held, (p_small, p_large)
    assert len(list((tmp_path / "large").glob("*.conf.pfm"))) == 24
    # the measurement sees the sweep's maps: keeping them in a list (the old way) shows the growth
    from mvrecon.mvs.depthmaps import sweep_view

    tracemalloc.start()
    try:
        kept = [sweep_view(large, i, OPTS)[:2] for i in range(len(large))]
        p_list = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(kept) == 24 and p_list - p_small > 0.8 * held, (p_small, p_list)


def test_streamed_maps_match_the_sweep_and_round_trip(tmp_path):
    ds = _ring(6)
    res = compute_depths(ds, options=OPTS, progress=False)
    assert isinstance(res.depths, DepthMaps) and res.folder is not None and res.folder.is_dir()
    from mvrecon.mvs.depthmaps import sweep_view

    d2, c2, nb2 = sweep_view(ds, 2, OPTS)
    assert np.array_equal(res.depths[2], d2) and np.array_equal(res.confs[-4], c2) and res.neighbors[2] == nb2
    out = write_depths(ds, res, tmp_path / "dep")
    back = read_depths(ds, out)
    assert all(np.array_equal(a, b) for a, b in zip(res.depths, back.depths, strict=True))
    assert back.neighbors == res.neighbors and back.options["planes"] == 16
    # editing a map writes it (callers that adjust a result's maps keep working)
    back.depths[0] = np.zeros_like(back.depths[0])
    assert not read_depths(ds, out).depths[0].any()
    with pytest.raises(ValueError):
        back.depths[1][0, 0] = 1.0  # cached maps are shared: read-only


def test_per_view_filter_equals_the_list_filter_and_fusion_is_unchanged():
    ds = _ring(8)
    res = compute_depths(ds, options=OPTS, progress=False)
    lists = DepthResult(list(res.depths), list(res.confs), res.neighbors)
    ref = filter_depths(lists.depths, lists.confs, ds.cameras, lists.neighbors, min_conf=0.1, min_agree=2)
    for i in range(len(ds)):
        assert np.array_equal(filtered_view(res, ds.cameras, i, 0.1, 2), ref[i])
    o = FuseOptions(voxel_size=0.03)
    m1, _ = fuse_depths(ds, res, o, progress=False)
    m2, _ = fuse_depths(ds, lists, o, progress=False)
    assert len(m1.faces) > 100 and np.array_equal(m1.faces, m2.faces) and np.array_equal(m1.vertices, m2.vertices)


def _with_normals(ds, res: DepthResult) -> DepthResult:
    """``res`` with random camera-frame unit normals (NaN and junk where there is no depth)."""
    rng = np.random.default_rng(1)
    depths, normals = [], []
    for d in res.depths:
        d = np.array(d)
        n = rng.normal(size=(*d.shape, 3)).astype(np.float32)
        n /= np.linalg.norm(n, axis=2, keepdims=True)
        none = d <= 0
        n[none] = np.nan
        n[none & (np.indices(d.shape).sum(axis=0) % 2 == 0)] = 5.0  # not a unit vector: dropped too
        depths.append(d)
        normals.append(n)
    return DepthResult(depths, list(res.confs), res.neighbors, {"method": "patchmatch"}, 0.0, None, normals)


def test_folder_with_normals_round_trips_values_and_no_depth_pattern(tmp_path):
    from mvrecon.errors import DatasetError
    from mvrecon.io.images import read_pfm, write_pfm

    ds = _ring(6)
    res = _with_normals(ds, compute_depths(ds, options=OPTS, progress=False))
    assert all((d <= 0).any() and (d > 0).any() for d in res.depths)  # both kinds of pixel are tested
    out = write_depths(ds, res, tmp_path / "dep")
    meta = json.loads((out / "depth.json").read_text())
    assert [e["normal"] for e in meta["views"]] == [f"{v.stem}.normal.pfm" for v in ds.views]
    back = read_depths(ds, out)
    assert isinstance(back.normals, DepthMaps) and len(back.normals) == len(ds)
    for i, v in enumerate(ds.views):
        have = res.depths[i] > 0
        got = back.normals[i]
        assert got.shape == (*res.depths[i].shape, 3) and got.dtype == np.float32
        assert np.array_equal(got[have], res.normals[i][have])  # bit-exact where there is depth
        on_disk = read_pfm(out / f"{v.stem}.normal.pfm")
        assert np.array_equal(np.any(on_disk != 0, axis=2), have)  # (0, 0, 0) exactly where no depth
    # a folder copied from a streamed result keeps its normals (files copied, not re-encoded)
    again = read_depths(ds, write_depths(ds, back, tmp_path / "copy"))
    assert all(np.array_equal(a, b) for a, b in zip(back.normals, again.normals, strict=True))
    # another tool's NaN for "no normal" reads as 0
    write_pfm(out / f"{ds.views[0].stem}.normal.pfm", np.full((*res.depths[0].shape, 3), np.nan, np.float32))
    assert not read_depths(ds, out).normals[0].any()
    # normal maps for only some views, or of the wrong shape: one-line refusals
    meta["views"][1].pop("normal")
    (out / "depth.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="normal maps for 5 of 6 views"):
        read_depths(ds, out)
    meta["views"][1]["normal"] = meta["views"][1]["depth"]
    (out / "depth.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"normal map is 96x72x1, its view needs 96x72x3"):
        read_depths(ds, out)


def test_folder_without_normals_still_reads_and_fuses(tmp_path):
    from mvrecon.errors import InputError
    from mvrecon.fusion.consistent import ConsistentFuseOptions, fuse_consistent

    ds = _ring(6)
    res = _with_normals(ds, compute_depths(ds, options=OPTS, progress=False))
    out = write_depths(ds, res, tmp_path / "dep")
    # a folder written before normals were kept: no "normal" entries, no normal files
    meta = json.loads((out / "depth.json").read_text())
    for e in meta["views"]:
        (out / e.pop("normal")).unlink()
    (out / "depth.json").write_text(json.dumps(meta))
    old = read_depths(ds, out)
    assert old.normals is None and np.array_equal(old.depths[3], res.depths[3])
    o = ConsistentFuseOptions(voxel_size=0.03, min_agree=1)
    mesh, _ = fuse_consistent(ds, old, o, progress=False)
    plain = DepthResult(list(res.depths), list(res.confs), res.neighbors)  # weighted by confidence alone
    ref, _ = fuse_consistent(ds, plain, o, progress=False)
    assert len(mesh.faces) > 100 and np.array_equal(mesh.vertices, ref.vertices)
    with pytest.raises(InputError, match="needs normal maps"):
        fuse_consistent(ds, old, ConsistentFuseOptions(mesher="poisson", voxel_size=0.03), progress=False)
    ot = FuseOptions(voxel_size=0.03)  # the plane-sweep route reads it too
    tsdf, _ = fuse_depths(ds, old, ot, progress=False)
    assert len(tsdf.faces) > 0 and np.array_equal(tsdf.faces, fuse_depths(ds, plain, ot, progress=False)[0].faces)
