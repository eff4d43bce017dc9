"""How well candidate statistics of the calibration samples predict each seed's safe carving threshold.

For each family seed (default: the tuning seeds, never the report seeds) and each photo method,
carving is run with fixed thresholds around its estimated one, and the threshold at which the
object loss reaches ``--loss`` is interpolated (in log threshold and log loss). A statistic of the
calibration's sample values (:class:`mvrecon.carving.calibrate.Calibration` ``values``: each
sample's pass threshold at each inward offset of ``CAL_DEPTHS``) is a good basis for the threshold
when that safe threshold is the same multiple of it on every seed: one factor then fits all seeds.
The script prints, per statistic, the ratios' minimum, median and maximum over the seeds and the
spread (standard deviation) of their logs; the factor that keeps every seed within ``--loss`` is
the largest ratio. The statistics: ``voxel qP``, the P-th percentile of the values at the voxel
itself (the rule before the depth search: P = 25), and ``least qP``, that of each sample's least
value over the offsets (the rule now: P = 75).

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/tune_carving_threshold.py [--seeds 0 1 ... 15]
        [--resolution 96] [--loss 0.015] [--calibration-depths 0 0.5 1 ...] [--save curves.pkl]
        [--load curves.pkl]

The sweep takes about a minute a seed on two cores (``--save`` keeps it for ``--load``).
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

MULTIPLIERS = (0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.45, 1.75, 2.1)
METHODS = ("voxel coloring", "space carving")


def sweep(seeds, resolution: int) -> dict:
    """Per seed and method: the estimated threshold, the calibration values and (threshold, removed, lost) rows."""
    import mvrecon.carving.prepare as prepare

    last = {}
    calibrate = prepare.calibrate

    def recording(*a, **k):
        last["cal"] = calibrate(*a, **k)
        return last["cal"]

    prepare.calibrate = recording  # the methods' own calibration, with its values kept
    try:
        return _sweep(seeds, resolution, last)
    finally:
        prepare.calibrate = calibrate


def _sweep(seeds, resolution: int, last: dict) -> dict:
    import mvrecon as mv
    from mvrecon.scenes import scene_shape
    from mvrecon.scenes.family import cached_family_scene

    fns = {"voxel coloring": mv.voxel_coloring, "space carving": mv.space_carving}
    out = {}
    for seed in seeds:
        ds, _ = cached_family_scene(seed)
        hull = mv.visual_hull(ds, resolution)
        inside = scene_shape(ds).contains(hull.centers()).reshape(hull.shape)
        excess = int((hull.occupancy & ~inside).sum())
        out[seed] = {}
        for method in METHODS:
            g = fns[method](ds, resolution)
            t0, values = g.info["threshold"], last["cal"].values
            rows = []
            for m in MULTIPLIERS:
                g = fns[method](ds, resolution, threshold=t0 * m)
                left = int((g.occupancy & ~inside).sum())
                rows.append((t0 * m, 1 - left / max(excess, 1), float((inside & ~g.occupancy).sum() / inside.sum())))
            out[seed][method] = dict(threshold=t0, values=values, rows=rows)
            print(
                f"seed {seed:3d} {method:15s} estimate {t0:.4f}: "
                + " ".join(f"{t:.4f} {r:.0%}/{lost:.1%}" for t, r, lost in rows),
                flush=True,
            )
    return out


def safe_threshold(rows, loss: float) -> tuple[float, bool]:
    """Lowest threshold above which every swept threshold loses at most ``loss``; whether it is a sweep end."""
    rows = sorted(rows)
    t = np.log([r[0] for r in rows])
    lost = np.array([r[2] for r in rows])
    bad = np.flatnonzero(lost > loss)
    if len(bad) == 0:
        return float(np.exp(t[0])), True
    i = bad[-1]
    if i == len(rows) - 1:
        return float(np.exp(t[-1])), True
    a, b = np.log(max(lost[i], 1e-6)), np.log(max(lost[i + 1], 1e-6))
    f = (a - np.log(loss)) / (a - b) if a != b else 0.0
    return float(np.exp(t[i] + f * (t[i + 1] - t[i]))), False


def statistic(values: np.ndarray, kind: str, q: float) -> float:
    """``q``-th percentile of the values at the voxel (``kind="voxel"``) or of each sample's least (``"least"``)."""
    v = values[:, 0] if kind == "voxel" else values.min(axis=1)
    return float(np.percentile(v[np.isfinite(v)], q))


def main(argv=None) -> int:
    from mvrecon.scenes.family import TUNE_SEEDS

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(TUNE_SEEDS))
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--loss", type=float, default=0.015, help="object loss that defines the safe threshold")
    ap.add_argument("--calibration-depths", type=float, nargs="+", metavar="D", help="default: calibrate.CAL_DEPTHS")
    ap.add_argument("--save", type=Path)
    ap.add_argument("--load", type=Path)
    args = ap.parse_args(argv)
    if args.load:
        if args.calibration_depths:
            ap.error("--calibration-depths applies to a new sweep, not to --load")
        data = pickle.loads(args.load.read_bytes())
    else:
        from mvrecon.carving import calibrate

        if args.calibration_depths:
            if min(args.calibration_depths) != 0:
                ap.error("--calibration-depths: offsets are >= 0 and include 0 (the voxel itself)")
            calibrate.CAL_DEPTHS = tuple(sorted(set(args.calibration_depths)))
        print(f"CAL_DEPTHS={calibrate.CAL_DEPTHS}, resolution {args.resolution}, seeds {args.seeds}")
        data = sweep(args.seeds, args.resolution)
        if args.save:
            args.save.write_bytes(pickle.dumps(data))
    for method in METHODS:
        print(f"\n{method}: safe threshold (object loss {args.loss:.1%}) over the statistic, over {len(data)} seeds")
        print("| statistic | min | median | max | spread of logs | seeds at a sweep end |")
        print("|---|---|---|---|---|---|")
        for kind in ("voxel", "least"):
            for q in (10, 25, 50, 60, 75, 85):
                ratios, ends = [], 0
                for rec in data.values():
                    r = rec[method]
                    t, end = safe_threshold(r["rows"], args.loss)
                    ends += end
                    ratios.append(t / statistic(r["values"], kind, q))
                ratios = np.array(ratios)
                print(
                    f"| {kind} q{q} | {ratios.min():.2f} | {np.median(ratios):.2f} | {ratios.max():.2f} | "
                    f"{np.std(np.log(ratios)):.2f} | {ends} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
