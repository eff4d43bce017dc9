#!/usr/bin/env python
"""Where PatchMatch's depth is wrong on a synthetic view: does it miss the true plane, or prefer another?

Runs PatchMatch's photometric pass (the module's own steps: hull range, source choice, working
resolution) on one view of a scene with ground truth, evaluates the same matching cost for the true
planes there (depth and normal by casting rays against the true mesh at the working resolution), and
prints, for the pixels whose depth is off by more than ``--tol`` in front of the surface and behind
it, how often the true plane costs less than the plane found. Mostly: the search misses it (more
iterations or candidates would help). About half or less: the cost itself prefers the wrong plane
(a window across a crease, too little texture), and no search fixes that. The same split for the
pixels on surfaces facing up (``--up-cos``: tier tops, seen from a ring at low elevation).

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/probe_patchmatch.py [--scene family-0] [--view 0] \\
        [--tol 0.0132] [--pm window=7 ...] [--set rig.width=640 ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_mvs import load_scene, parse_set  # noqa: E402

from mvrecon.evaluate.raycast import MeshCaster  # noqa: E402
from mvrecon.mvs import patchmatch as P  # noqa: E402
from mvrecon.mvs import pm_kernels as K  # noqa: E402
from mvrecon.mvs.neighbors import select_neighbors  # noqa: E402


def true_planes(truth, cam):
    """Camera-z depth (h, w) and unit normals (h, w, 3) in camera coordinates facing the camera; 0 = miss."""
    hit = MeshCaster(truth).cast(cam)
    n = hit["normal"].reshape(-1, 3) @ cam.R.T
    ys, xs = np.mgrid[0 : cam.height, 0 : cam.width]
    rays = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3) @ np.linalg.inv(cam.K).T
    n[(n * rays).sum(1) > 0] *= -1
    depth = hit["depth"]
    n[depth.reshape(-1) <= 0] = 0
    return depth.astype(np.float32), n.reshape(cam.height, cam.width, 3).astype(np.float32)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="family-0", help="catalogue name or family-SEED (as bench_mvs.py)")
    ap.add_argument("--view", type=int, default=0)
    ap.add_argument("--tol", type=float, default=0.0132, help="depth error counted as wrong (scene units)")
    ap.add_argument("--up-cos", type=float, default=0.9, help="surfaces whose normal's z exceeds this face up")
    ap.add_argument("--pm", action="append", help="PatchMatchOptions override key=value")
    ap.add_argument("--set", action="append", help="scene spec override key=value")
    a = ap.parse_args(argv)
    ds, truth = load_scene(a.scene, parse_set(a.set))
    if truth is None:
        ap.error(f"{a.scene} has no ground-truth mesh")
    o = P.PatchMatchOptions(**parse_set(a.pm))
    hull = P.hull_mesh(ds) if o.hull_range and o.use_mask else None
    ref = P.prepare_view(ds, a.view, o, hull)
    chosen = select_neighbors(ds, a.view, o.neighbors, max_angle=o.max_angle)
    srcs = [P.prepare_view(ds, j, o, source=True) for j in chosen]
    pb = P._problem(ref, srcs, o)
    depth, normal = true_planes(truth, ref.camera)
    ok = ref.active & (depth > 0)
    no_geo = (P._NO_GEO, 0.0, 1.0, False)
    k_best = min(o.k_best, len(srcs))
    c_true = np.zeros(depth.shape, np.float32)
    K.evaluate(ok, depth, normal, pb, no_geo, k_best, c_true)
    state, _ = P._solve(pb, ref, o)
    err = np.where(ok, state.depth - depth, 0)
    up = ok & ((normal.reshape(-1, 3) @ ref.camera.R)[:, 2].reshape(depth.shape) > a.up_cos)
    print(f"{a.scene} view {a.view}: {ok.sum()} pixels at {ref.camera.width}x{ref.camera.height}, {len(srcs)} sources")
    print("| pixels | count | share | PatchMatch cost (median) | true plane's cost | true plane cheaper |")
    print("|---|---|---|---|---|---|")
    for name, sel in (("all", ok), ("facing up", up)):
        for what, bad in (("in front", err < -a.tol), ("behind", err > a.tol), ("right", np.abs(err) <= a.tol)):
            m = sel & bad
            if not m.any():
                continue
            print(
                f"| {name}, {what} | {m.sum()} | {m.sum() / max(sel.sum(), 1):.1%} | {np.median(state.cost[m]):.4f} | "
                f"{np.median(c_true[m]):.4f} | {np.mean(c_true[m] < state.cost[m]):.0%} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
