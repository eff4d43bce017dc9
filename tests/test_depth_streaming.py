"""Streamed depth maps: the depth stage writes each view's maps as it computes them, so its memory
does not grow with the number of views; fusion reads them back a few at a time."""

from __future__ import annotations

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
