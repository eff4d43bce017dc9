#!/usr/bin/env python
"""Voxel coloring from a Middlebury folder without masks: the recipe's silhouette margin kept or taken off.

Each family seed (or catalogue scene) is rendered with the given ambient share, written as a Middlebury
folder (``save_dataset(..., format="middlebury")``) whose ``masks/`` are then removed, so that loading
falls back to the dataset authors' threshold recipe (luminance > 0.19, dilate 10, erode 7 px). Voxel
coloring then starts from the hull of the recipe's masks with ``RECIPE_MARGIN_KEPT`` pixels of its
3 px margin (``mvrecon.carving.prepare``). Printed per seed: the recipe hull's own object loss, and for
each margin the share of the recipe hull's excess removed and the object lost.

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/bench_recipe_masks.py [--seeds 0 1 ... 7] [--scenes dimple-box]
        [--ambient 0.75] [--resolution 96] [--margins 3 0]

The default (margin 0) was chosen on the tuning seeds 0-7; ``--seeds 100 ... 107`` are the report seeds.
"""

from __future__ import annotations

import argparse
import importlib
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np


def run(ds, shape, folder: Path, resolution: int, margins) -> dict:
    import mvrecon as mv

    prepare = importlib.import_module("mvrecon.carving.prepare")
    out = mv.save_dataset(ds, folder, format="middlebury")
    shutil.rmtree(out / "masks", ignore_errors=True)
    (out / "scene_good_silhouette_images.txt").unlink(missing_ok=True)
    recipe = mv.load(out)
    hull = mv.visual_hull(recipe, resolution)
    inside = shape.contains(hull.centers()).reshape(hull.shape)
    excess = hull.occupancy & ~inside
    row = {"hull_lost": float((inside & ~hull.occupancy).sum() / inside.sum())}
    saved = prepare.RECIPE_MARGIN_KEPT
    try:
        for kept in margins:
            prepare.RECIPE_MARGIN_KEPT = kept
            g = mv.voxel_coloring(recipe, resolution)
            row[kept] = (
                float((excess & ~g.occupancy).sum() / max(excess.sum(), 1)),
                float((inside & ~g.occupancy).sum() / inside.sum()),
            )
    finally:
        prepare.RECIPE_MARGIN_KEPT = saved
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="*", default=list(range(8)), help="family seeds (default 0-7)")
    ap.add_argument("--scenes", nargs="*", default=[], help="catalogue scenes (24 views at 640x480)")
    ap.add_argument("--ambient", type=float, default=0.75, help="ambient share of the renders' light")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--margins", type=float, nargs="+", default=[3.0, 0.0], help="pixels of the margin kept")
    a = ap.parse_args(argv)
    from mvrecon.scenes import build_scene, scene_shape
    from mvrecon.scenes.family import build_family_scene

    inputs = [(f"family-{s}", lambda s=s: build_family_scene(s, {"render.ambient": a.ambient})) for s in a.seeds]
    rig = {"rig.views": 24, "rig.second_ring_views": 0, "rig.width": 640, "rig.height": 480}
    inputs += [(n, lambda n=n: build_scene(n, {**rig, "render.ambient": a.ambient})) for n in a.scenes]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, build) in enumerate(inputs):
            ds, _ = build()
            row = run(ds, scene_shape(ds), Path(tmp) / f"s{i}", a.resolution, a.margins)
            rows.append(row)
            cells = "  ".join(f"margin {k:g}: removed {row[k][0]:6.1%} lost {row[k][1]:6.2%}" for k in a.margins)
            print(f"{name:16s} recipe hull lost {row['hull_lost']:6.2%}  {cells}", flush=True)
    for k in a.margins:
        rem = np.array([r[k][0] for r in rows])
        lost = np.array([r[k][1] for r in rows])
        print(
            f"margin {k:g}: removed median {np.median(rem):.1%} (worst {rem.min():.1%}), "
            f"lost median {np.median(lost):.2%} (worst {lost.max():.2%})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
