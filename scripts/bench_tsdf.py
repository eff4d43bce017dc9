#!/usr/bin/env python
"""TSDF integration: mvrecon's TSDFVolume against Open3D's VoxelBlockGrid (CPU), same frames, voxel and truncation.

Frames: the synthetic 'sphere' turntable (exact depth, 36 views 320x240, 5 mm voxels) and the 50 real
Kinect frames of ../shared/datasets/rgbd-7scenes (1 cm voxels). Prints the per-frame integration time
of each (median of several repetitions after a warm-up), their ratio, and the two meshes compared:
accuracy against ground truth (synthetic) and against each other (both ways).

    .venv/bin/python scripts/bench_tsdf.py [--repeat 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
from timing import median_time

ROOT = Path(__file__).resolve().parents[1]


def open3d_fuse(frames, voxel, trunc, with_color=True):
    import open3d as o3d
    import open3d.core as o3c

    dev = o3c.Device("CPU:0")
    names, dtypes, chans = ["tsdf", "weight"], [o3c.float32, o3c.float32], [1, 1]
    if with_color:
        names.append("color")
        dtypes.append(o3c.float32)
        chans.append(3)
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=names,
        attr_dtypes=dtypes,
        attr_channels=chans,
        voxel_size=voxel,
        block_resolution=8,
        block_count=100_000,
        device=dev,
    )
    mult = trunc / voxel
    for depth, image, cam in frames:
        # Open3D puts the top-left pixel centre at (0.5, 0.5): shift the principal point by +0.5.
        K = o3c.Tensor(cam.shifted(0.5).K, o3c.float64)
        E = np.eye(4)
        E[:3, :3], E[:3, 3] = cam.R, cam.t
        E = o3c.Tensor(E, o3c.float64)
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, np.float32)))
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(image, np.float32)))
        blocks = vbg.compute_unique_block_coordinates(d, K, E, 1.0, 100.0, mult)
        vbg.integrate(blocks, d, c, K, K, E, 1.0, 100.0, mult)
    return vbg


def o3d_mesh(vbg):
    import trimesh

    m = vbg.extract_triangle_mesh().to_legacy()
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=False)


def mv_fuse(frames, voxel, trunc, bbox):
    from mvrecon.fusion.tsdf import TSDFVolume

    vol = TSDFVolume(bbox, voxel, trunc)
    for depth, image, cam in frames:
        vol.integrate(depth, cam, image)
    return vol


def compare(name, frames, voxel, trunc, bbox, truth, repeat):
    from mvrecon.evaluate.surface import surface_metrics

    t_o3d, vbg = median_time(lambda: open3d_fuse(frames, voxel, trunc), repeat)
    t_mv, vol = median_time(lambda: mv_fuse(frames, voxel, trunc, bbox), repeat)
    m_mv = vol.extract_mesh()
    m_o3d = o3d_mesh(vbg)
    n = len(frames)
    row = dict(
        scene=name,
        frames=n,
        voxel=voxel,
        truncation=trunc,
        open3d_ms_per_frame=1000 * t_o3d / n,
        mvrecon_ms_per_frame=1000 * t_mv / n,
        speedup=t_o3d / t_mv,
    )
    mv_vs_o3d = surface_metrics(m_mv, m_o3d, threshold=voxel, n_points=100_000)
    o3d_vs_mv = surface_metrics(m_o3d, m_mv, threshold=voxel, n_points=100_000)
    row["mvrecon_to_open3d_accuracy"] = mv_vs_o3d["accuracy"]
    row["open3d_to_mvrecon_accuracy"] = o3d_vs_mv["accuracy"]
    if truth is not None:
        a = surface_metrics(m_mv, truth, threshold=0.0125)
        b = surface_metrics(m_o3d, truth, threshold=0.0125)
        row.update(
            mvrecon_accuracy=a["accuracy"],
            mvrecon_completeness=a["completeness"],
            open3d_accuracy=b["accuracy"],
            open3d_completeness=b["completeness"],
        )
    print(
        f"{name}: {n} frames, voxel {voxel}: Open3D {row['open3d_ms_per_frame']:.1f} ms/frame, mvrecon "
        f"{row['mvrecon_ms_per_frame']:.1f} ms/frame, ratio {row['speedup']:.2f}x"
    )
    print(
        f"   meshes agree: mvrecon->Open3D 90% {row['mvrecon_to_open3d_accuracy']:.4f}, "
        f"Open3D->mvrecon 90% {row['open3d_to_mvrecon_accuracy']:.4f}"
    )
    if truth is not None:
        print(
            f"   vs ground truth: mvrecon accuracy {row['mvrecon_accuracy']:.5f} completeness "
            f"{row['mvrecon_completeness']:.3f}; Open3D accuracy {row['open3d_accuracy']:.5f} completeness "
            f"{row['open3d_completeness']:.3f}"
        )
    return row


def main(argv=None) -> int:
    import mvrecon as mv
    from mvrecon.scenes import build_scene

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--data", type=Path, default=Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))
    )
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rows = []
    ds, truth = build_scene("sphere")
    frames = [(v.depth, v.image, v.camera) for v in ds.views]
    rows.append(compare("synthetic sphere", frames, 0.005, 0.02, ds.bbox, truth, args.repeat))
    p = args.data / "rgbd-7scenes"
    if p.is_dir():
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rd = mv.load(p)
        frames = [(v.depth, v.image, v.camera) for v in rd.views]
        rows.append(compare("7-Scenes (50 Kinect frames)", frames, 0.01, 0.04, rd.bbox, None, args.repeat))
    else:
        print(f"{p} not found: skipping the real RGB-D frames", file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
