"""PatchMatch fusion with and without a confidence floor on a dataset without masks, against its sparse points.

Runs PatchMatch once, fuses its depth with each ``--min-conf`` value given, and prints per value the
mesh's faces and connected components, the share of depth the fusion kept, the share of the
dataset's sparse points (COLMAP's, inside the box) within 0.5 % and 1 % of the box diagonal of the
mesh, and the distance from every 20th mesh vertex to the nearest sparse point (median and 90 %, in
box diagonals). Without masks, neither the masks' drop nor the hull trim removes background depth;
this is the check behind ``ConsistentFuseOptions.min_conf``'s default keeping
:data:`~mvrecon.fusion.consistent.UNMASKED_MIN_CONF` in views without a reliable mask.

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/probe_unmasked_fusion.py ../shared/datasets/colmap-video/dense
        [--min-conf 0.2 0]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

import mvrecon as mv
from mvrecon.evaluate.surface import _distance_to
from mvrecon.fusion.consistent import ConsistentFuseOptions, fuse_consistent
from mvrecon.mvs.patchmatch import PatchMatchOptions, patchmatch_all


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", help="a dataset with sparse points (a COLMAP model)")
    ap.add_argument("--min-conf", type=float, nargs="+", default=[0.2, 0.0])
    a = ap.parse_args(argv)
    ds = mv.load(a.dataset)
    if ds.points is None:
        raise SystemExit(f"{a.dataset}: no sparse points to compare against")
    lo, hi = (np.asarray(b, float) for b in ds.bbox)
    P = np.asarray(ds.points, float)[:, :3]
    P = P[np.all((P >= lo) & (P <= hi), axis=1)]
    diag = float(np.linalg.norm(hi - lo))
    v0 = ds.views[0]
    print(
        f"{a.dataset}: {len(ds)} views {v0.camera.width}x{v0.camera.height}, reliable masks "
        f"{sum(v.mask is not None and v.mask_reliable for v in ds.views)}, {len(P)} sparse points in the box"
    )
    res = patchmatch_all(ds, PatchMatchOptions(), progress=False)
    tree = cKDTree(P)
    for mc in a.min_conf:
        mesh, info = fuse_consistent(ds, res, ConsistentFuseOptions(min_conf=mc), progress=False)
        d = _distance_to(mesh, P)
        dv = tree.query(np.asarray(mesh.vertices)[::20])[0] / diag
        print(
            f"min_conf {mc}: faces {len(mesh.faces)}, components {len(mesh.split(only_watertight=False))}, "
            f"kept {info['kept_share']:.4f}; sparse points within 0.5 % / 1 % of the diagonal "
            f"{np.mean(d < 0.005 * diag):.4f} / {np.mean(d < 0.01 * diag):.4f}; vertices to the nearest sparse "
            f"point: median {np.median(dv):.5f}, 90 % {np.percentile(dv, 90):.5f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
