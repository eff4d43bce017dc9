#!/usr/bin/env python
"""Plane-sweep depth accuracy and time per view on synthetic scenes, against a straightforward
homography-warp sweep (OpenCV warpPerspective per plane, box-filtered SAD: the peer), and
multi-baseline SSSD against two-view block matching on the Middlebury 2001 nine-view sets.

Plane-sweep times are medians of ``--repeat`` calls after a warm-up, for both sides.

    .venv/bin/python scripts/bench_depth.py [--json out.json] [--repeat 3]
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


def opencv_sweep(ds, ref, nbr, planes, window=5):
    """The peer: warpPerspective of each neighbour per plane, SAD, box filter, best-k, WTA (no sub-plane step)."""
    import cv2

    from mvrecon.mvs.plane_sweep import depth_bounds, plane_homographies

    near, far = depth_bounds(ds, ref)
    inv = np.linspace(1 / near, 1 / far, planes)
    rv = ds.views[ref]
    Hs = plane_homographies(rv.camera, [ds.views[i].camera for i in nbr], 1 / inv)
    H, W = rv.camera.height, rv.camera.width
    best = np.full((H, W), np.inf, np.float32)
    arg = np.zeros((H, W), np.int32)
    k = max(1, len(nbr) // 2)
    for d in range(planes):
        costs = []
        for n, i in enumerate(nbr):
            warped = cv2.warpPerspective(
                ds.views[i].image,
                Hs[d, n],
                (W, H),
                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                borderValue=(np.nan, np.nan, np.nan),
            )
            c = np.minimum(np.abs(warped - rv.image).mean(axis=2), 0.25)
            c = np.where(np.isnan(c), 0.25, c)
            costs.append(cv2.boxFilter(c, -1, (window, window)))
        c = np.sort(np.stack(costs), axis=0)[:k].mean(axis=0)
        better = c < best
        best[better] = c[better]
        arg[better] = d
    return 1 / inv[arg]


def bench_sweep(rows, repeat: int = 3):
    from mvrecon.scenes import build_scene
    from mvrecon.stereo import plane_sweep, select_neighbors

    for name in ("dimple-box", "wedding-cake", "multi-baseline"):
        ds, _ = build_scene(name)
        refs = [0, len(ds) // 3] if name != "multi-baseline" else [3]
        for ref in refs:
            nb = select_neighbors(ds, ref, 4)
            t_mv, d = median_time(lambda ds=ds, r=ref, n=nb: plane_sweep(ds, r, n, 128, use_mask=False), repeat)
            t_cv, d_cv = median_time(lambda ds=ds, r=ref, n=nb: opencv_sweep(ds, r, n, 128), repeat)
            gt = ds.views[ref].depth
            m = gt > 0
            e_mv = np.abs(d - gt)[m] / gt[m]
            e_cv = np.abs(d_cv - gt)[m] / gt[m]
            row = dict(
                scene=name,
                ref=ref,
                mvrecon_s=t_mv,
                opencv_s=t_cv,
                speedup=t_cv / t_mv,
                mvrecon_within_1pct=float((e_mv < 0.01).mean()),
                opencv_within_1pct=float((e_cv < 0.01).mean()),
                mvrecon_median_rel=float(np.median(e_mv)),
                opencv_median_rel=float(np.median(e_cv)),
            )
            rows.append(row)
            print(
                f"plane sweep {name} view {ref}: mvrecon {t_mv:.2f} s, {row['mvrecon_within_1pct']:.1%} within 1 %, "
                f"median {row['mvrecon_median_rel']:.4f} | OpenCV warp sweep {t_cv:.2f} s, "
                f"{row['opencv_within_1pct']:.1%}, median {row['opencv_median_rel']:.4f} | ratio {row['speedup']:.1f}x"
            )


def bench_multibaseline(data: Path, rows):
    from PIL import Image

    from mvrecon.stereo import multi_baseline

    root = data / "middlebury-stereo-2001"
    if not root.is_dir():
        print(f"{root} not found: skipping multi-baseline", file=sys.stderr)
        return
    for name in ("sawtooth", "barn1", "bull"):
        ims = [np.asarray(Image.open(root / name / f"im{i}.ppm")).astype(np.float32) / 255 for i in range(9)]
        gt = np.asarray(Image.open(root / name / "disp2.pgm")).astype(np.float32) / 8
        valid = gt > 0
        mx = gt.max() / 4 * 1.2
        out = {"set": name}
        for label, kw in (("sssd", dict(k_best=8)), ("sssd_best6", {})):
            dm = multi_baseline(ims, 2, mx, window=5, **kw)
            out[label] = float((np.abs(4 * dm - gt) > 1)[valid].mean())
        d2 = multi_baseline([ims[2], ims[6]], 0, 4 * mx, step=1.0, window=5)
        out["two_view_bm"] = float((np.abs(d2 - gt) > 1)[valid].mean())
        rows.append(out)
        print(
            f"multi-baseline {name}: bad>1 (im2-im6 scale, all pixels with ground truth): two-view BM "
            f"{out['two_view_bm']:.2%}, SSSD of 9 views {out['sssd']:.2%} ({out['sssd'] / out['two_view_bm']:.2f}x), "
            f"best 6 of 8 {out['sssd_best6']:.2%} ({out['sssd_best6'] / out['two_view_bm']:.2f}x)"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--data", type=Path, default=Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))
    )
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeat", type=int, default=3, help="timed calls per plane sweep, after a warm-up (3)")
    args = ap.parse_args(argv)
    rows = []
    bench_multibaseline(args.data, rows)
    bench_sweep(rows, args.repeat)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
