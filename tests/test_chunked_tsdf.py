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
    """Same vertices (to ``rel_tol`` of the object size), same faces (with their orientation), same colours.

    Vertices closer than the tolerance within ``a`` (marching cubes can put two, on different grid
    edges, at one float32 position) form one class; faces are compared as multisets of class triples.
    """
    from collections import Counter

    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    assert len(a.faces) == len(b.faces) and len(a.vertices) == len(b.vertices)
    tol = rel_tol * float(np.ptp(a.vertices, axis=0).max())
    tree = cKDTree(a.vertices)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    n = len(a.vertices)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    cls = connected_components(graph, directed=False)[1]
    dist, match = tree.query(b.vertices)
    assert dist.max() <= tol, dist.max() / tol * rel_tol
    assert Counter(cls) == Counter(cls[match])  # one to one, up to coincident vertices

    def canon(f):  # the least of a face's three rotations: orientation counts
        return Counter(min(tuple(np.roll(row, -k)) for k in range(3)) for row in f.tolist())

    assert canon(cls[a.faces]) == canon(cls[match][b.faces])
    assert np.array_equal(a.visual.vertex_colors[match], b.visual.vertex_colors)


@pytest.mark.parametrize("chunk_blocks", [2, 3])
def test_chunked_equals_single_volume(ring, chunk_blocks):
    ds, res = ring
    o = FuseOptions(voxel_size=0.015)
    single, sinfo = fuse_depths(ds, res, o, progress=False)
    merged, info = fuse_chunked(ds, res, o, chunk_blocks=chunk_blocks, progress=False)
    assert info["blocks"] == sinfo["blocks"]  # the chunks allocate the single volume's blocks, once each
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
