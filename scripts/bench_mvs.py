#!/usr/bin/env python
"""Multi-view depth + fusion: PatchMatch MVS + consistent fusion against plane sweep + TSDF, side by side.

Synthetic scenes (exact ground truth): accuracy (90 %), completeness, seconds per view of the depth
stage, and the whole run. The real Middlebury dinoSparseRing (16 views 640x480, README box, recipe masks):
mean silhouette IoU against the masks, the largest component's share of the faces, and times (depth,
fusion, extraction). Every method runs on the same dataset in the same process, after a warm-up call
that compiles the numba kernels.

Defaults are chosen on the family's tune seeds (0-7) and on the unit tests' planes; the default report
scenes are family seeds 100 and 101 (never tuned on).

    .venv/bin/python scripts/bench_mvs.py [--scenes family-100 family-101 wedding-cake] [--no-real] [--json out.json]
                                          [--set rig.width=640 ...] [--mesher tsdf|poisson]
                                          [--pm window=7 ...] [--fuse hull_views=1 ...] [--skip-sweep]

The window and hull-trim comparisons of the README: ``--scenes family-0 ... family-7 --no-real --pm window=7``
(tune seeds) and ``--scenes photo-cake family-0 family-1 family-2 family-3 --no-real --fuse hull_views=1``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mvrecon as mv  # noqa: E402
from mvrecon.evaluate.reconstruction import mesh_metrics  # noqa: E402
from mvrecon.evaluate.surface import surface_metrics  # noqa: E402
from mvrecon.fusion.consistent import ConsistentFuseOptions, fuse_consistent  # noqa: E402
from mvrecon.fusion.depth_fusion import FuseOptions, fuse_depths  # noqa: E402
from mvrecon.fusion.meshing import largest_share  # noqa: E402
from mvrecon.mvs import compute_depths  # noqa: E402
from mvrecon.mvs.patchmatch import PatchMatchOptions, patchmatch_all  # noqa: E402


def run_sweep(ds):
    t = time.perf_counter()
    res = compute_depths(ds, progress=False)
    t_depth = time.perf_counter() - t
    t = time.perf_counter()
    mesh, info = fuse_depths(ds, res, FuseOptions(), progress=False)
    return mesh, dict(depth_s=t_depth, fuse_s=time.perf_counter() - t, extract_s=info["time_extract_s"])


def run_patchmatch(ds, mesher="tsdf", pm=None, fuse=None):
    t = time.perf_counter()
    res = patchmatch_all(ds, PatchMatchOptions(**(pm or {})), progress=False)
    t_depth = time.perf_counter() - t
    t = time.perf_counter()
    mesh, info = fuse_consistent(ds, res, ConsistentFuseOptions(mesher=mesher, **(fuse or {})), progress=False)
    return mesh, dict(
        depth_s=t_depth, fuse_s=time.perf_counter() - t, extract_s=info["time_extract_s"], kept_share=info["kept_share"]
    )


def score(ds, mesh, times, truth=None):
    m = mesh_metrics(ds, mesh)
    if truth is not None:
        m.update(surface_metrics(mesh, truth, ds.views, region=ds.bbox))
    out = {k: float(m[k]) for k in ("accuracy", "completeness", "silhouette_iou") if k in m}
    out.update(times)
    out["faces"] = len(mesh.faces)
    out["largest_component"] = largest_share(mesh)
    out["seconds_per_view"] = times["depth_s"] / len(ds)
    out["total_s"] = times["depth_s"] + times["fuse_s"]
    return out


def warm_up():
    """Compile every kernel on a tiny scene so that the timings below measure work, not numba."""
    ds, _ = mv.scenes.build_scene(
        "sphere", {"rig.views": 6, "rig.second_ring_views": 0, "rig.width": 48, "rig.height": 36}
    )
    run_sweep(ds)
    run_patchmatch(ds)


#: The issue's photo-like setting: one ring of 24 views at 640x480 (the family draws its own rig otherwise).
FAMILY_RIG = {"rig.views": 24, "rig.second_ring_views": 0, "rig.width": 640, "rig.height": 480}


def load_scene(name, overrides):
    """A catalogue scene, or ``family-SEED``: a member of the seeded photo-like family on :data:`FAMILY_RIG`."""
    if name.startswith("family-"):
        from mvrecon.scenes.family import build_family_scene

        return build_family_scene(int(name.split("-", 1)[1]), {**FAMILY_RIG, **overrides})
    return mv.scenes.build_scene(name, overrides)


def parse_set(items):
    out = {}
    for it in items or []:
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--scenes",
        nargs="*",
        default=["family-100", "family-101"],
        help="catalogue names, or family-SEED for the seeded photo-like family (report seeds 100-115)",
    )
    ap.add_argument("--set", action="append", help="scene spec override key=value (all scenes)")
    ap.add_argument("--no-real", action="store_true", help="skip dinoSparseRing")
    ap.add_argument("--pm", action="append", help="PatchMatchOptions override key=value (e.g. window=7)")
    ap.add_argument("--fuse", action="append", help="ConsistentFuseOptions override key=value (e.g. hull_views=1)")
    ap.add_argument("--skip-sweep", action="store_true", help="PatchMatch only")
    ap.add_argument("--mesher", default="tsdf", choices=["tsdf", "poisson"], help="PatchMatch route's mesher")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "2")
    warm_up()
    pm, fuse = parse_set(a.pm), parse_set(a.fuse)
    methods = [] if a.skip_sweep else [("plane sweep + TSDF", run_sweep)]
    methods.append(("PatchMatch + fusion", lambda ds: run_patchmatch(ds, a.mesher, pm, fuse)))
    rows = []
    for name in a.scenes:
        ds, truth = load_scene(name, parse_set(a.set))
        for method, fn in methods:
            mesh, times = fn(ds)
            rows.append(dict(input=name, method=method, views=len(ds), **score(ds, mesh, times, truth)))
            print(json.dumps(rows[-1]), flush=True)
    dino = ROOT.parent / "shared" / "datasets" / "middlebury-mvs" / "dinoSparseRing"
    if not a.no_real and dino.is_dir():
        ds = mv.load(dino)
        for method, fn in methods:
            mesh, times = fn(ds)
            rows.append(dict(input="dinoSparseRing", method=method, views=len(ds), **score(ds, mesh, times)))
            print(json.dumps(rows[-1]), flush=True)
    print()
    print(
        "| input | method | accuracy (90 %) | completeness | silhouette IoU | largest comp. | s/view "
        "| extract s | total s |"
    )
    print("|" + "---|" * 9)
    for r in rows:

        def f(k, fmt, r=r):
            return format(r[k], fmt) if k in r else "—"

        print(
            f"| {r['input']} | {r['method']} | {f('accuracy', '.4f')} | {f('completeness', '.3f')} | "
            f"{f('silhouette_iou', '.3f')} | {f('largest_component', '.3f')} | {f('seconds_per_view', '.2f')} | "
            f"{f('extract_s', '.2f')} | {f('total_s', '.1f')} |"
        )
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
