#!/usr/bin/env python
"""Every registered method on the photo-like catalogue scenes, side by side, with their defaults.

The scenes (``scenes/photo-box.toml``, ``scenes/photo-cake.toml``) look like photographs: natural-image
textures, a specular part, per-view exposure and white-balance jitter, sensor noise, a loose box and
masks with boundary errors. No default was chosen on them. For each scene and method
(:class:`mvrecon.methods.Method`; ``tsdf`` is plane sweep + TSDF here, the scenes carry no sensor
depth): accuracy (90 %, scene units: the object is about 1 unit), completeness (share of the
ground-truth surface within 1 % of the object size), mean silhouette IoU against the (imperfect)
masks, and seconds, after a warm-up that compiles the numba kernels.

    .venv/bin/python scripts/bench_methods.py [--scenes photo-box photo-cake] [--methods ...] [--json out.json]
                                              [--set rig.width=320 ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mvrecon as mv  # noqa: E402
from mvrecon.cli.parser import parse_set  # noqa: E402
from mvrecon.evaluate.reconstruction import mesh_metrics  # noqa: E402
from mvrecon.evaluate.surface import surface_metrics  # noqa: E402
from mvrecon.fusion.meshing import largest_share  # noqa: E402
from mvrecon.methods import Method, run  # noqa: E402


def warm_up(methods):
    small = {"rig.views": 6, "rig.second_ring_views": 0, "rig.width": 48, "rig.height": 36}
    ds, _ = mv.scenes.build_scene("sphere", small)
    for m in methods:
        run(m, ds, progress=False, evaluate=False)


def bench(scene: str, methods, overrides) -> list[dict]:
    ds, truth = mv.scenes.build_scene(scene, overrides)
    rows = []
    for m in methods:
        t = time.perf_counter()
        res = run(m, ds, progress=False, evaluate=False)
        secs = time.perf_counter() - t
        met = surface_metrics(res.mesh, truth, ds.views, region=ds.bbox)
        met.update(mesh_metrics(ds, res.mesh))  # in memory: no ground-truth path, silhouette IoU only
        row = dict(
            scene=scene,
            method=str(m),
            accuracy=float(met["accuracy"]),
            completeness=float(met["completeness"]),
            silhouette_iou=float(met.get("silhouette_iou", float("nan"))),
            largest_component=float(largest_share(res.mesh)),
            seconds=secs,
        )
        rows.append(row)
        print(
            f"{scene:11s} {row['method']:15s} accuracy {row['accuracy']:.4f}  completeness {row['completeness']:6.1%}  "
            f"silhouette IoU {row['silhouette_iou']:.3f}  largest component {row['largest_component']:6.1%}  "
            f"{secs:6.1f} s",
            flush=True,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["photo-box", "photo-cake"])
    ap.add_argument("--methods", nargs="+", default=[str(m) for m in Method], choices=[str(m) for m in Method])
    ap.add_argument("--set", action="append", help="scene spec override key=value (all scenes)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    methods = [Method(m) for m in a.methods]
    warm_up(methods)
    rows = []
    for s in a.scenes:
        rows += bench(s, methods, parse_set(a.set))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
