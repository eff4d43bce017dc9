"""Chunked TSDF fusion equals the single volume on the same depth maps (seam-free merge)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mvrecon.errors import InputError
from mvrecon.fusion.chunked import chunk_ranges, fuse_chunked
from mvrecon.fusion.depth_fusion import FuseOptions, fuse_depths
from mvrecon.mvs import SweepOptions, compute_depths
from mvrecon.scenes import build_scene


@pytest.fixture(scope="module")
def ring():
    ds, _ = build_scene("sphere", {"rig.views": 8, "rig.second_ring_views": 0, "rig.width": 96, "rig.height": 72})
    return ds, compute_depths(ds, options=SweepOptions(planes=16, neighbors=2), progress=False)


def assert_same_mesh(a, b, rel_tol=1e-6):
    """Same vertices (to ``rel_tol`` of the object size, one to one), same faces, same colours."""
    assert len(a.faces) == len(b.faces) and len(a.vertices) == len(b.vertices)
    size = float(np.ptp(a.vertices, axis=0).max())
    dist, match = cKDTree(a.vertices).query(b.vertices)
    assert dist.max() <= rel_tol * size, dist.max() / size
    assert len(np.unique(match)) == len(match)  # one to one

    # faces as sets of (rotation-normalised, so orientation counts) vertex triples
    def canon(f):
        r = np.argmin(f, axis=1)
        return {tuple(np.roll(row, -k)) for row, k in zip(f, r, strict=True)}

    assert canon(a.faces) == canon(match[b.faces])
    assert np.array_equal(a.visual.vertex_colors[match], b.visual.vertex_colors)


@pytest.mark.parametrize("chunk_blocks", [2, 3])
def test_chunked_equals_single_volume(ring, chunk_blocks):
    ds, res = ring
    o = FuseOptions(voxel_size=0.015)
    single, _ = fuse_depths(ds, res, o, progress=False)
    merged, info = fuse_chunked(ds, res, o, chunk_blocks=chunk_blocks, progress=False)
    # several chunks hold surface, so faces meet at chunk borders
    assert info["chunks_with_surface"] >= 8 and len(single.faces) > 1000
    assert_same_mesh(single, merged)


def test_chunked_sensor_depth_and_a_dropped_seam_face_is_seen(ring):
    ds, _ = ring
    o = FuseOptions(voxel_size=0.02, min_component=0.0)
    single, _ = fuse_depths(ds, None, o, progress=False)
    merged, _ = fuse_chunked(ds, None, o, chunk_blocks=2, progress=False)
    assert_same_mesh(single, merged)
    merged.update_faces(np.arange(len(merged.faces)) != 5)  # the comparison catches one missing face
    with pytest.raises(AssertionError):
        assert_same_mesh(single, merged)


def test_chunk_ranges_tile_the_grid():
    ranges = chunk_ranges((5, 3, 2), 2)
    cover = np.zeros((5, 3, 2), int)
    for lo, hi in ranges:
        cover[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] += 1
    assert len(ranges) == 3 * 2 * 1 and (cover == 1).all()
    with pytest.raises(InputError):
        chunk_ranges((4, 4, 4), 0)
