"""Where voxel coloring or space carving loses the object, on one family scene.

Carves family seed ``--seed`` at 96^3 (the bench's grid) and classifies the lost voxels (centres
inside the true shape that the method removed) by the normal of the nearest face of the true mesh
(top: n_z > 0.7, bottom: n_z < -0.7, side) and by their depth below that face in voxel edges; a
false carve that cascades down a face shows as depths of several voxels. The diagnosis behind the
cross-section footprint and the quarter-voxel re-test (docs/carving.md, "The cross-section
footprint"); run it on tune seeds only.

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/probe_lost_voxels.py --seed 34 [--method space-carving]
        [--cross-section 0] [--depth-search 3] [--depth-step 0.5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_photo import method_options  # noqa: E402

import mvrecon as mv  # noqa: E402
from mvrecon.carving import photo  # noqa: E402
from mvrecon.evaluate.raycast import MeshCaster  # noqa: E402
from mvrecon.scenes import scene_shape  # noqa: E402
from mvrecon.scenes.family import cached_family_scene  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=34, help="family seed (tune seeds: 0-47)")
    ap.add_argument("--method", choices=("voxel-coloring", "space-carving"), default="voxel-coloring")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--cross-section", type=int, choices=(0, 1), help="default: photo.CROSS_SECTION")
    ap.add_argument("--depth-search", type=int, help="default: photo.DEPTH_SEARCH")
    ap.add_argument("--depth-step", type=float, help="default: photo.DEPTH_STEP")
    a = ap.parse_args(argv)
    if a.cross_section is not None:
        photo.CROSS_SECTION = bool(a.cross_section)
    if a.depth_search is not None:
        photo.DEPTH_SEARCH = a.depth_search
    if a.depth_step is not None:
        photo.DEPTH_STEP = a.depth_step
    ds, truth = cached_family_scene(a.seed)
    name = a.method.replace("-", " ")
    fn = mv.voxel_coloring if a.method == "voxel-coloring" else mv.space_carving
    g = fn(ds, a.resolution, **method_options(name, None))
    centres = g.centers().reshape(-1, 3)
    inside = scene_shape(ds).contains(centres)
    lost = inside & ~g.occupancy.reshape(-1)
    rig = ds.meta["scene"]["rig"]
    print(
        f"family-{a.seed} ({ds.meta['scene']['object']['shape']}, {len(ds)} views {rig['width']}x{rig['height']}, "
        f"ring {rig['elevation']:.1f} deg): {a.method} lost {lost.sum()} of {inside.sum()} voxels "
        f"({lost.sum() / max(inside.sum(), 1):.2%}), threshold {g.info.get('threshold', float('nan')):.4f}"
    )
    if not lost.any():
        return 0
    pts = centres[lost].astype(np.float32)
    near = MeshCaster(truth).scene.compute_closest_points(o3d.core.Tensor(pts))
    depth = np.linalg.norm(near["points"].numpy() - pts, axis=1) / g.size
    nz = np.asarray(truth.face_normals)[near["primitive_ids"].numpy(), 2]
    for label, m in (("top", nz > 0.7), ("side", np.abs(nz) <= 0.7), ("bottom", nz < -0.7)):
        if m.any():
            q = np.quantile(depth[m], [0.1, 0.5, 0.9, 1.0])
            print(
                f"  under a {label:6s} face: {m.sum():6d} ({m.mean():4.0%}); depth (voxels) "
                f"10/50/90/100 %: {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} / {q[3]:.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
