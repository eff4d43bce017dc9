#!/usr/bin/env python
"""Two-view stereo: mvrecon's bm / dp / sgm against OpenCV StereoBM and StereoSGBM (MODE_SGBM, MODE_HH).

Pairs: Middlebury 2003 teddy and cones (quarter size, 64 disparities, ground truth x4), the 2001 sets
sawtooth / barn1 / bull (im2 / im6, ground truth x8), and scikit-image's Motorcycle (2014, quarter size).
Every method's output is made dense the same way, outside the timing (mvrecon's background-favouring
fill + 3x3 median), then scored: bad > 1 over non-occluded pixels (mask from the left ground truth by a
z-buffer on x - d, as the official masks are not at hand) and over all pixels with ground truth. Times
are medians of 5 after a warm-up (grey or colour images in, disparities out); ratios: mvrecon sgm to
OpenCV SGBM MODE_HH, mvrecon bm to OpenCV StereoBM (defaults) and to StereoBM with the same checks as
mvrecon's bm (left-right, uniqueness, speckles).

    .venv/bin/python scripts/bench_stereo.py [--json out.json]      (needs the bench extra: opencv-python-headless)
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


def pairs(data: Path):
    from PIL import Image

    from mvrecon.evaluate.stereo import read_ground_truth

    for name in ("teddy", "cones"):
        p = data / "middlebury-stereo" / name
        if p.is_dir():
            yield (
                name,
                np.asarray(Image.open(p / "im2.png")),
                np.asarray(Image.open(p / "im6.png")),
                read_ground_truth(p / "disp2.png", 4),
                64,
            )
    for name in ("sawtooth", "barn1", "bull"):
        p = data / "middlebury-stereo-2001" / name
        if p.is_dir():
            gt = read_ground_truth(p / "disp2.pgm", 8)
            yield (
                name,
                np.asarray(Image.open(p / "im2.ppm")),
                np.asarray(Image.open(p / "im6.ppm")),
                gt,
                int(np.ceil(np.nanmax(gt) / 16 + 1) * 16),
            )
    from skimage.data import stereo_motorcycle

    L, R, gt = stereo_motorcycle()
    gt = np.where(np.isfinite(gt), gt, np.nan).astype(np.float32)
    yield "motorcycle", L, R, gt, int(np.ceil(np.nanmax(gt) / 16 + 1) * 16)


MVRECON = [
    ("mvrecon bm", "bm", {}),
    ("mvrecon dp", "dp", {}),
    ("mvrecon sgm", "sgm", {}),
    # the edge-aware option: AD-census costs filtered by a guided filter of the left image
    ("mvrecon bm guided", "bm", {"aggregation": "guided", "cost": "ad-census"}),
]


def opencv_methods(max_disp):
    import cv2

    nd = max_disp
    out = {"OpenCV BM": ("gray", cv2.StereoBM_create(numDisparities=nd, blockSize=9))}
    # the same checks as mvrecon's bm and as the SGBM runs below: left-right, uniqueness, speckles
    checked = cv2.StereoBM_create(numDisparities=nd, blockSize=9)
    checked.setDisp12MaxDiff(1)
    checked.setUniquenessRatio(10)
    checked.setSpeckleWindowSize(100)
    checked.setSpeckleRange(2)
    out["OpenCV BM checked"] = ("gray", checked)
    for label, mode in (("OpenCV SGBM", cv2.STEREO_SGBM_MODE_SGBM), ("OpenCV SGBM HH", cv2.STEREO_SGBM_MODE_HH)):
        out[label] = (
            "color",
            cv2.StereoSGBM_create(
                minDisparity=0,
                numDisparities=nd,
                blockSize=5,
                P1=8 * 3 * 25,
                P2=32 * 3 * 25,
                disp12MaxDiff=1,
                uniquenessRatio=10,
                speckleWindowSize=100,
                speckleRange=2,
                mode=mode,
            ),
        )
    return out


def run_opencv(kind, matcher, L, R):
    import cv2

    if kind == "gray":
        L = cv2.cvtColor(L, cv2.COLOR_RGB2GRAY) if L.ndim == 3 else L
        R = cv2.cvtColor(R, cv2.COLOR_RGB2GRAY) if R.ndim == 3 else R
    d = matcher.compute(L, R).astype(np.float32) / 16
    d[d < 0] = np.inf
    return d


def main(argv=None) -> int:
    from mvrecon.evaluate.stereo import stereo_metrics
    from mvrecon.stereo import StereoMatcher
    from mvrecon.stereo.refine import fill_background, median3

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--data", type=Path, default=Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))
    )
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    try:
        import cv2  # noqa: F401
    except ImportError:
        print("opencv-python-headless is not installed: pip install -e '.[bench]'", file=sys.stderr)
        return 2
    rows = []
    for name, L, R, gt, nd in pairs(args.data):
        results = {}
        for label, method, opts in MVRECON:
            # a matcher object, like OpenCV's, so both keep their work buffers between the timed calls
            matcher = StereoMatcher(nd, method, **opts)
            t, d = median_time(lambda m=matcher, a=L, b=R: m.compute(a, b), args.repeat)
            results[label] = (t, d)
        for label, (kind, matcher) in opencv_methods(nd).items():
            t, d = median_time(lambda k=kind, m=matcher, a=L, b=R: run_opencv(k, m, a, b), args.repeat)
            results[label] = (t, d)
        t_hh = results["OpenCV SGBM HH"][0]
        print(f"{name} ({L.shape[1]}x{L.shape[0]}, {nd} disparities; bad>1 nonocc / all; time; ratio to SGBM HH)")
        for label, (t, d) in results.items():
            m = stereo_metrics(median3(fill_background(d)), gt)
            rows.append(dict(pair=name, method=label, time_s=t, ratio_to_sgbm_hh=t / t_hh, **m))
            print(
                f"  {label:17s} {m['bad1_nonocc']:6.2f} % {m['bad1_all']:6.2f} %  {t * 1000:7.1f} ms  {t / t_hh:5.2f}x"
            )
        t_bm = results["mvrecon bm"][0]
        print(
            f"  mvrecon bm / OpenCV BM {t_bm / results['OpenCV BM'][0]:.2f}x,"
            f" / OpenCV BM checked {t_bm / results['OpenCV BM checked'][0]:.2f}x;"
            f" mvrecon sgm / SGBM HH {results['mvrecon sgm'][0] / t_hh:.2f}x"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
