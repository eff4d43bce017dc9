#!/usr/bin/env python
"""Two-view stereo: mvrecon's bm / dp / sgm / bp / graphcut / cooperative against OpenCV StereoBM and
StereoSGBM (MODE_SGBM, MODE_SGBM_3WAY, MODE_HH, MODE_HH4), at 1 and at 2 threads each; multi-baseline
stereo on the 2001 nine-view sets against two-view bm.

Pairs: Middlebury 2003 teddy and cones (quarter size, 64 disparities, ground truth x4), the 2001 sets
sawtooth / barn1 / bull (im2 / im6, ground truth x8), and scikit-image's Motorcycle (2014, quarter size).
Every method's output is made dense the same way, outside the timing (mvrecon's background-favouring
fill + 3x3 median), then scored: bad > 1 over non-occluded pixels (mask from the left ground truth by a
z-buffer on x - d, as the official masks are not at hand) and over all pixels with ground truth.

Threads: mvrecon and OpenCV get the same number (``numba.set_num_threads`` / ``cv2.setNumThreads``);
OpenCV's MODE_SGBM and MODE_HH are single-threaded by design, MODE_SGBM_3WAY and MODE_HH4 and
StereoBM run in parallel. Times are medians of ``--repeat`` runs after a warm-up (``--slow-repeat``
for graph cuts, whose one run takes seconds), grey or colour images in, disparities out.

"OpenCV BM checked" has OpenCV parameters equivalent to mvrecon bm's checks:
  - left-right check, ``lr_tol`` 1 px            -> ``disp12MaxDiff = 1``
  - uniqueness 0.97 (reject c1 > 0.97 c2, runner-up more than one disparity away)
                                                 -> ``uniquenessRatio = 3`` (reject c2 < c1 (1 + 3 %) ~ c1 / 0.97)
  - speckles: regions < 100 px, neighbours within 1 px
                                                 -> ``speckleWindowSize = 100``, ``speckleRange = 16``
                                                    (StereoBM compares its 16x fixed-point disparities unscaled)
  - no texture / curvature check (``curvature = 0``) -> ``textureThreshold = 0``
The SGBM runs keep OpenCV's usual settings (P1 = 8 * 3 * 25, P2 = 32 * 3 * 25, uniquenessRatio 10,
speckles 100 px within 2 px: SGBM scales speckleRange by 16 itself).

    flock /tmp/mvrecon-bench.lock .venv/bin/python scripts/bench_stereo.py [--json out.json] [--pairs teddy,cones]
        [--methods sgm,bp] [--threads 1,2] [--bp-iterations 8]   (BP's rounds were chosen on teddy among 4-8)
    (needs the bench extra: opencv-python-headless)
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
    ("mvrecon bp", "bp", {}),
    ("mvrecon graphcut", "graphcut", {}),
    ("mvrecon cooperative", "cooperative", {}),
]
#: mvrecon methods timed with ``--slow-repeat`` runs
SLOW = ("mvrecon graphcut",)
SGBM_MODES = ("SGBM", "SGBM_3WAY", "HH", "HH4")


def opencv_methods(max_disp):
    import cv2

    nd = max_disp
    out = {"OpenCV BM": ("gray", cv2.StereoBM_create(numDisparities=nd, blockSize=9))}
    # the checks of mvrecon bm, parameter by parameter (see the module docstring)
    checked = cv2.StereoBM_create(numDisparities=nd, blockSize=9)
    checked.setDisp12MaxDiff(1)
    checked.setUniquenessRatio(3)
    checked.setSpeckleWindowSize(100)
    checked.setSpeckleRange(16)
    checked.setTextureThreshold(0)
    out["OpenCV BM checked"] = ("gray", checked)
    for mode in SGBM_MODES:
        out[f"OpenCV SGBM {mode}"] = (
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
                mode=getattr(cv2, f"STEREO_SGBM_MODE_{mode}"),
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


def set_threads(n: int) -> None:
    """The same thread count for numba's parallel loops and OpenCV's."""
    import cv2
    import numba

    numba.set_num_threads(n)
    cv2.setNumThreads(n)


def time_pair(L, R, nd, threads, args, only):
    """Per method: {threads: median seconds} and the disparity of the last run."""
    from mvrecon.stereo import StereoMatcher

    times, disps = {}, {}
    for n in threads:
        set_threads(n)
        for label, method, opts in MVRECON:
            if only and method not in only:
                continue
            # a matcher object, like OpenCV's, so both keep their work buffers between the timed calls
            matcher = StereoMatcher(nd, method, **opts)
            rep = args.slow_repeat if label in SLOW else args.repeat
            t, d = median_time(lambda m=matcher, a=L, b=R: m.compute(a, b), rep)
            times.setdefault(label, {})[n], disps[label] = t, d
        for label, (kind, matcher) in opencv_methods(nd).items():
            t, d = median_time(lambda k=kind, m=matcher, a=L, b=R: run_opencv(k, m, a, b), args.repeat)
            times.setdefault(label, {})[n], disps[label] = t, d
    return times, disps


def print_ratios(times, threads):
    """The ratios the README quotes, at each thread count."""
    for n in threads:
        t = {k: v[n] for k, v in times.items()}
        parts = []
        if "mvrecon sgm" in t:
            parts.append(f"sgm / SGBM_3WAY {t['mvrecon sgm'] / t['OpenCV SGBM SGBM_3WAY']:.2f}x")
            parts.append(f"sgm / SGBM HH4 {t['mvrecon sgm'] / t['OpenCV SGBM HH4']:.2f}x")
            if "mvrecon bp" in t:
                parts.append(f"bp / sgm {t['mvrecon bp'] / t['mvrecon sgm']:.2f}x")
        if "mvrecon bm" in t:
            parts.append(f"bm / BM {t['mvrecon bm'] / t['OpenCV BM']:.2f}x")
            parts.append(f"bm / BM checked {t['mvrecon bm'] / t['OpenCV BM checked']:.2f}x")
        print(f"  {n} thread{'s' * (n > 1)}: " + ", ".join(parts))


def two_view(args, threads, rows) -> None:
    from mvrecon.evaluate.stereo import stereo_metrics
    from mvrecon.stereo.refine import fill_background, median3

    only = set(args.methods.split(",")) if args.methods else None
    for name, L, R, gt, nd in pairs(args.data):
        if args.pairs and name not in args.pairs.split(","):
            continue
        times, disps = time_pair(L, R, nd, threads, args, only)
        cols = "".join(f"  {n} thr (ms)" for n in threads)
        print(f"{name} ({L.shape[1]}x{L.shape[0]}, {nd} disparities)\n  {'method':21s} bad>1 nonocc    all{cols}")
        for label, d in disps.items():
            m = stereo_metrics(median3(fill_background(d)), gt)
            ts = times[label]
            rows.append(dict(pair=name, method=label, **{f"time_s_{n}thr": ts[n] for n in threads}, **m))
            tcol = "".join(f"  {ts[n] * 1000:11.1f}" for n in threads)
            print(f"  {label:21s} {m['bad1_nonocc']:8.2f} % {m['bad1_all']:6.2f} %{tcol}")
        print_ratios(times, threads)


#: the multi-baseline defaults were chosen on sawtooth; barn1 and bull are held out
MB_TUNED = ("sawtooth",)


def multi_baseline_sets(args, rows) -> None:
    from PIL import Image

    from mvrecon.evaluate.stereo import read_ground_truth, stereo_metrics
    from mvrecon.stereo import match, multi_baseline
    from mvrecon.stereo.multibaseline import BASELINE_COSTS

    print("multi-baseline (nine views, reference im2, disparity x4 against disp2) vs two-view bm on im2/im6")
    for name in ("sawtooth", "barn1", "bull"):
        p = args.data / "middlebury-stereo-2001" / name
        if not p.is_dir():
            continue
        ims = [np.asarray(Image.open(p / f"im{i}.ppm")) for i in range(9)]
        gt = read_ground_truth(p / "disp2.pgm", 8)
        nd = int(np.ceil(np.nanmax(gt) / 16 + 1) * 16)
        bm = stereo_metrics(match(ims[2], ims[6], nd, "bm", fill_holes=True), gt)["bad1_nonocc"]
        role = "tuning set" if name in MB_TUNED else "held out"
        print(f"  {name} ({role}): two-view bm {bm:.2f} %")
        for cost in BASELINE_COSTS:
            t, d = median_time(lambda c=cost, v=ims, n=nd: multi_baseline(v, 2, n / 4, cost=c, fill_holes=True), 1)
            m = stereo_metrics(4 * d, gt)["bad1_nonocc"]
            rows.append(dict(pair=name, method=f"multi-baseline {cost}", bad1_nonocc=m, time_s=t, bm=bm))
            default = " (default)" if cost == "census" else ""
            print(f"    {cost:10s} {m:6.2f} %  {m / bm:5.2f}x bm  {t:6.2f} s{default}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--data", type=Path, default=Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))
    )
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--slow-repeat", type=int, default=1, help="timed runs of graph cuts (default 1)")
    ap.add_argument("--threads", default="1,2", help="thread counts, comma-separated (default 1,2)")
    ap.add_argument("--pairs", help="only these pairs (comma-separated names)")
    ap.add_argument("--methods", help="only these mvrecon methods (comma-separated; OpenCV's always run)")
    ap.add_argument("--no-multi-baseline", action="store_true")
    ap.add_argument("--bp-iterations", type=int, help="BP's rounds per level (default: the matcher's, 7)")
    args = ap.parse_args(argv)
    if args.bp_iterations is not None:
        for i, (label, method, opts) in enumerate(MVRECON):
            if method == "bp":
                MVRECON[i] = (label, method, {**opts, "iterations": args.bp_iterations})
    try:
        import cv2  # noqa: F401
    except ImportError:
        print("opencv-python-headless is not installed: pip install -e '.[bench]'", file=sys.stderr)
        return 2
    threads = [int(t) for t in args.threads.split(",")]
    rows: list[dict] = []
    two_view(args, threads, rows)
    if not args.no_multi_baseline:
        set_threads(max(threads))
        multi_baseline_sets(args, rows)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
