#!/usr/bin/env python
"""Visual hull of dinoSparseRing: mvrecon against Open3D ``VoxelGrid.carve_silhouette``, same masks and box.

Also voxel coloring and space carving on a synthetic scene: time and voxels tested per second
(the 1997 anchor: 7.6 M voxels tested in 7 minutes), and the concavity figures against ground truth.

    .venv/bin/python scripts/bench_carving.py [--data ../shared/datasets] [--repeat 5] [--json out.json]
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


def open3d_hull(views, masks, origin, size, shape):
    import open3d as o3d

    vg = o3d.geometry.VoxelGrid.create_dense(
        origin=origin,
        color=[0.5, 0.5, 0.5],
        voxel_size=size,
        width=shape[0] * size,
        height=shape[1] * size,
        depth=shape[2] * size,
    )
    for v, m in zip(views, masks, strict=True):
        c = v.camera
        p = o3d.camera.PinholeCameraParameters()
        # carve_silhouette samples masks at integer pixel centres, as mvrecon does: K as is.
        p.intrinsic = o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.K)
        E = np.eye(4)
        E[:3, :3], E[:3, 3] = c.R, c.t
        p.extrinsic = E
        vg.carve_silhouette(o3d.geometry.Image(m), p, keep_voxels_outside_image=True)
    return vg


def o3d_occupancy(vg, shape):
    idx = np.array([v.grid_index for v in vg.get_voxels()], dtype=np.int64).reshape(-1, 3)
    occ = np.zeros(shape, bool)
    ok = np.all((idx >= 0) & (idx < np.asarray(shape)), axis=1)
    occ[idx[ok, 0], idx[ok, 1], idx[ok, 2]] = True
    return occ


def bench_hull(data: Path, repeat: int) -> list[dict]:
    import mvrecon as mv
    from mvrecon.carving import visual_hull
    from mvrecon.volume import grid_shape

    ds = mv.load(data / "middlebury-mvs" / "dinoSparseRing")
    views = ds.silhouette_views()
    masks_f32 = [v.mask.astype(np.float32) for v in views]  # Open3D carves nothing with uint8 masks
    rows = []
    for res in (128, 256):
        shape, size = grid_shape(ds.bbox, res)
        t_o3d, vg = median_time(lambda s=size, sh=shape: open3d_hull(views, masks_f32, ds.bbox[0], s, sh), repeat)
        t_mv, grid = median_time(lambda r=res: visual_hull(ds, r), repeat)
        occ_o3d = o3d_occupancy(vg, shape)
        total = int(np.prod(shape))
        assert occ_o3d.sum() < total, "Open3D carved nothing"
        inter = np.logical_and(occ_o3d, grid.occupancy).sum()
        union = np.logical_or(occ_o3d, grid.occupancy).sum()
        rows.append(
            dict(
                resolution=res,
                shape=list(shape),
                open3d_s=t_o3d,
                mvrecon_s=t_mv,
                speedup=t_o3d / t_mv,
                iou=inter / union,
                open3d_kept=int(occ_o3d.sum()),
                mvrecon_kept=int(grid.occupancy.sum()),
            )
        )
        print(
            f"visual hull {res}^3 {shape}: Open3D {t_o3d * 1000:.0f} ms, mvrecon {t_mv * 1000:.1f} ms, "
            f"ratio {t_o3d / t_mv:.1f}x, IoU {inter / union:.4f} (kept {occ_o3d.sum()} / {grid.occupancy.sum()})"
        )
    t512, g512 = median_time(lambda: visual_hull(ds, 512), max(1, repeat // 2))
    del g512
    # numpy registers its buffers with tracemalloc, so this is the grid's and the kernels' peak
    import tracemalloc

    tracemalloc.start()
    g512 = visual_hull(ds, 512)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rows.append(dict(resolution=512, shape=list(g512.shape), mvrecon_s=t512, peak_bytes=peak))
    print(f"visual hull 512^3 {g512.shape}: mvrecon {t512:.2f} s, peak array memory {peak / 2**30:.2f} GiB")
    del g512
    # silhouette IoU of the 128^3 hull mesh against the recipe masks (rays through pixel centres),
    # for the sub-voxel surface and for the binary staircase of the same grid
    from mvrecon.evaluate.volume import silhouette_iou
    from mvrecon.volume import VoxelGrid

    g = visual_hull(ds, 128)
    sub = float(np.mean(silhouette_iou(g.to_mesh(), views)))
    stair = float(np.mean(silhouette_iou(VoxelGrid(g.origin, g.size, g.occupancy).to_mesh(smooth=False), views)))
    rows.append(dict(resolution=128, silhouette_iou_subvoxel=sub, silhouette_iou_binary=stair))
    print(
        f"hull mesh 128^3, mean silhouette IoU over the good views: sub-voxel {sub:.4f}, binary staircase {stair:.4f}"
    )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    default_data = Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))
    ap.add_argument("--data", type=Path, default=default_data)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--skip-photo", action="store_true", help="only the visual hull comparison")
    args = ap.parse_args(argv)
    print(f"threads: NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}, cpus={os.cpu_count()}")
    out = {}
    if (args.data / "middlebury-mvs" / "dinoSparseRing").is_dir():
        out["visual_hull"] = bench_hull(args.data, args.repeat)
    else:
        print(f"dinoSparseRing not found under {args.data}; skipping the visual hull comparison", file=sys.stderr)
    if not args.skip_photo:
        from bench_photo import bench_photo  # noqa: PLC0415 (beside this script)

        out["photo"] = bench_photo()
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
