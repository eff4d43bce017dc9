"""Texture maps against per-vertex colours on views left out of texturing (every fourth view).

    .venv/bin/python scripts/bench_texture.py [--spacing 0.03] [--size 160] [--dino] [--json out.json]

Synthetic: the dimple-box scene's exact mesh (``object.mesh_spacing`` sets its face count), textured
from three views in four; the textured mesh and a per-vertex-coloured copy (same faces) are rendered
into the held-back cameras and compared inside the mask (PSNR, dB). ``--dino``: the same on the
Middlebury dinoSparseRing (Seitz et al., CVPR 2006) with a visual hull (resolution 128) as the mesh.
Targets (issue 15): mean PSNR >= 28 dB (aim 32), >= 3 dB above per-vertex colours.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import mvrecon as mv
from mvrecon.fusion.texture import _Caster, render_colors, texture_mesh, vertex_colors

ROOT = Path(__file__).resolve().parents[1]


def psnr(ds, mesh, views) -> float:
    """Mean PSNR (dB, colours in [0, 1]) inside the views' masks where the mesh is hit."""
    caster = _Caster(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    out = []
    for i in views:
        img, hit = render_colors(mesh, ds[i].camera, caster)
        m = ds[i].mask & hit
        out.append(10 * np.log10(1.0 / np.mean((img[m] - ds[i].image[m]) ** 2)))
    return float(np.mean(out))


def compare(name, ds, mesh) -> dict:
    held = [i for i in range(len(ds)) if i % 4 == 3]
    used = [i for i in range(len(ds)) if i % 4 != 3]
    t = time.perf_counter()
    tex = texture_mesh(ds, mesh, views=used, progress=False)
    secs = time.perf_counter() - t
    info = tex.metadata["texture"]
    row = {
        "case": name,
        "faces": len(mesh.faces),
        "texture_size": list(info.size),
        "psnr_texture_db": psnr(ds, tex, held),
        "psnr_vertex_colors_db": psnr(ds, vertex_colors(ds, mesh, views=used), held),
        "seconds": secs,
    }
    print(
        f"{name}: {row['faces']} faces, texture {info.size[0]}x{info.size[1]}: PSNR {row['psnr_texture_db']:.2f} dB "
        f"(per-vertex colours {row['psnr_vertex_colors_db']:.2f} dB) on {len(held)} held-back views, {secs:.1f} s"
    )
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spacing", type=float, nargs="+", default=[0.03, 0.01], help="mesh spacings of the scene")
    p.add_argument("--size", type=int, default=160, help="image width of the synthetic views")
    p.add_argument("--dino", action="store_true", help="also the Middlebury dinoSparseRing (visual hull mesh)")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    rows = []
    for sp in a.spacing:
        ov = {"rig.views": 16, "rig.second_ring_views": 8, "rig.width": a.size, "rig.height": a.size * 3 // 4}
        ds, mesh = mv.scenes.build_scene("dimple-box", {**ov, "object.mesh_spacing": sp})
        rows.append(compare(f"dimple-box spacing {sp:g}, {a.size}px views", ds, mesh))
    if a.dino:
        ds = mv.load(ROOT.parent / "shared/datasets/middlebury-mvs/dinoSparseRing")
        mesh = mv.visual_hull(ds, resolution=128).to_mesh()
        rows.append(compare("dinoSparseRing visual hull 128", ds, mesh))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
