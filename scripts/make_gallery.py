#!/usr/bin/env python
"""Gallery images for the README: run the demo (or reuse its folder) and render small PNGs into docs/gallery/.

.venv/bin/python scripts/make_gallery.py [--demo-dir demo_out]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    import mvrecon as mv
    from mvrecon.report import colormap, mesh_views, render_mesh

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo-dir", type=Path, default=ROOT / "demo_out")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "gallery")
    args = ap.parse_args(argv)
    if not (args.demo_dir / "run.json").is_file():
        from mvrecon.demo import run_demo

        run_demo(args.demo_dir)
    ds = mv.load(args.demo_dir / "scene")
    args.out.mkdir(parents=True, exist_ok=True)
    cam = mesh_views(ds.bbox, 4, 320, 240)[1]
    tiles = [("input view", ds.views[3].image)]
    for label, folder in (
        ("visual hull", "silhouette"),
        ("voxel coloring", "voxel-coloring"),
        ("plane sweep + TSDF", "tsdf"),
    ):
        m = mv.load_mesh(args.demo_dir / folder / "mesh.ply")
        tiles.append((label, render_mesh(m, cam)))
    from mvrecon.stereo import plane_sweep

    d = plane_sweep(ds, 3, 4, 96)
    tiles.append(("plane-sweep depth", colormap(np.where(d > 0, d, np.nan))[0]))
    for label, img in tiles:
        a = (np.clip(img, 0, 1) * 255).astype(np.uint8)
        name = label.replace(" + ", "-").replace(" ", "-") + ".png"
        Image.fromarray(a).resize((320, int(320 * a.shape[0] / a.shape[1]))).save(args.out / name, optimize=True)
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
