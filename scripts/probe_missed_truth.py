"""Where PatchMatch + fusion misses ground truth that plane sweep + TSDF covers, on one family scene.

Samples the ground truth (points seen by two views, inside the box), finds the points farther than
the completeness threshold from each method's mesh, and for the points that PatchMatch misses
prints the share that faces upwards, how many views see them, and in how many of those views the
raw PatchMatch depth, the depth kept by the fusion's agreement rules, and the sweep's depth lie
within the threshold; then the median signed error of PatchMatch's depth there (negative: in front
of the surface). The diagnosis behind the colour weight's choice (README, PatchMatch section); run
it on tune seeds only.

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/probe_missed_truth.py --seed 0 [--pm sigma_color=0.05 ...]
                                                                       [--fuse witness_agree=false ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_mvs as B  # noqa: E402

from mvrecon.evaluate.raycast import MeshCaster  # noqa: E402
from mvrecon.evaluate.surface import _distance_to, sample_surface, seen_by  # noqa: E402
from mvrecon.fusion.consistent import UNMASKED_MIN_CONF, ConsistentFuseOptions, consistent_depths  # noqa: E402
from mvrecon.mvs.patchmatch import PatchMatchOptions, patchmatch_all  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="family seed (tune seeds: 0-47)")
    ap.add_argument("--pm", action="append", help="PatchMatchOptions override key=value")
    ap.add_argument("--fuse", action="append", help="ConsistentFuseOptions override key=value")
    a = ap.parse_args(argv)
    pm, fo = B.parse_set(a.pm), ConsistentFuseOptions(**B.parse_set(a.fuse))
    ds, truth = B.load_scene(f"family-{a.seed}", {})
    res = patchmatch_all(ds, PatchMatchOptions(**pm), progress=False)
    mesh, _ = B.fuse_consistent(ds, res, fo, progress=False)
    sweep = B.compute_depths(ds, progress=False)
    smesh, _ = B.fuse_depths(ds, sweep, B.FuseOptions(), progress=False)

    lo, hi = ds.bbox
    T = sample_surface(truth, 200_000, 1)
    T = T[np.all((T >= lo) & (T <= hi), axis=1)]
    T = T[seen_by(T, ds.views)]
    thr = 0.0125 * float(np.max(truth.bounds[1] - truth.bounds[0]))  # surface_metrics' default
    miss_pm, miss_sw = _distance_to(mesh, T) > thr, _distance_to(smesh, T) > thr
    print(
        f"family-{a.seed}: completeness PatchMatch {1 - miss_pm.mean():.4f}, sweep {1 - miss_sw.mean():.4f}; "
        f"missed by PatchMatch only {(miss_pm & ~miss_sw).mean():.4f}, "
        f"by the sweep only {(miss_sw & ~miss_pm).mean():.4f}"
    )
    P = T[miss_pm]
    if len(P) == 0:
        return 0
    near = MeshCaster(truth).scene.compute_closest_points(o3d.core.Tensor(P.astype(np.float32)))
    tri = near["primitive_ids"].numpy()
    nz = truth.face_normals[tri][:, 2]
    up, side = (nz > 0.7).mean(), (np.abs(nz) < 0.3).mean()
    print(f"PatchMatch's misses facing up (normal z > 0.7): {up:.2f}, sideways {side:.2f}")

    kept = consistent_depths(ds, res, fo)
    seen, raw, fused, swept = (np.zeros(len(P), int) for _ in range(4))
    errors = []
    right = low = 0
    for i, v in enumerate(ds.views):
        uv, z = v.camera.project(P)
        u = np.clip(np.round(uv[:, 0]).astype(int), 0, v.camera.width - 1)
        w = np.clip(np.round(uv[:, 1]).astype(int), 0, v.camera.height - 1)
        g = v.depth[w, u]
        vis = v.camera.in_image(uv) & (z > 0) & (g > 0) & (np.abs(g - z) < 0.005)
        d = res.depths[i][w, u]
        seen += vis
        ok = vis & (np.abs(d - z) < thr)
        raw += ok
        right += int(ok.sum())
        low += int((ok & (res.confs[i][w, u] < UNMASKED_MIN_CONF)).sum())
        fused += vis & (kept[i][w, u] > 0) & (np.abs(kept[i][w, u] - z) < thr)
        swept += vis & (np.abs(sweep.depths[i][w, u] - z) < thr)
        errors.append((d - z)[vis & (d > 0)])
    e = np.concatenate(errors)
    print(
        f"right raw PatchMatch depths there (point-view pairs): {right}, of which {low} have a confidence "
        f"under {UNMASKED_MIN_CONF} (the fusion's floor in views without a reliable mask)"
    )
    print(
        f"views seeing them: median {np.median(seen):.0f}; views with a correct depth, mean: PatchMatch raw "
        f"{raw.mean():.2f}, after the agreement rules {fused.mean():.2f}, sweep {swept.mean():.2f}"
    )
    if len(e):
        q10, q90 = np.percentile(e, [10, 90])
        print(f"PatchMatch's signed depth error there: median {np.median(e):+.4f} (10 % {q10:+.4f}, 90 % {q90:+.4f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
