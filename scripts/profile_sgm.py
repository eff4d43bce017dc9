#!/usr/bin/env python
"""Where two-view SGM's time goes: costs, window sums, the paths, winner-take-all, refinement.

Medians of ``--repeat`` runs after a warm-up, on a Middlebury 2003 pair (default teddy, 64
disparities), at the given numba thread count; the total is ``mvrecon.stereo.match`` with its
buffers kept, as ``scripts/bench_stereo.py`` times it. The stages call the matcher's own steps.
Then the two passes' kernel alone with one path direction per pass (horizontal, vertical,
diagonal) and with the default four: what a path costs against streaming the volumes.

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/profile_sgm.py [--pair teddy] [--threads 1] [--repeat 7]
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import numba
import numpy as np
from PIL import Image
from timing import median_time

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "datasets")
    ap.add_argument("--pair", default="teddy")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    numba.set_num_threads(a.threads)
    M = importlib.import_module("mvrecon.stereo.match")  # the module, not the function it exports
    from mvrecon.stereo.refine import wta_sum
    from mvrecon.stereo.sgm import sgm_aggregate

    p = a.data / "middlebury-stereo" / a.pair
    L, R = (np.asarray(Image.open(p / f)) for f in ("im2.png", "im6.png"))
    D = 64
    o = M._options(None, method="sgm", max_disp=D)
    buffers: dict = {}
    alloc = M._allocator(buffers)
    Lg, Rg = M._prepare_images(L, R, o)
    step = M.quantization_steps(o.cost_name) * o.window_size**2
    scale = M.COST_SCALE[o.cost_name] * step
    p1, p2 = round(0.6 * scale), round(3.0 * scale)
    C8, _ = M.quantized_cost_volume(Lg, Rg, D, o.cost_name)
    C = M._aggregate(C8, Lg, o, alloc).copy()
    S = sgm_aggregate(C, Lg, p1, p2, 0.05, o.paths)
    dl, dr = wta_sum(S, o.uniqueness, min_curv=o.curvature * o.paths * scale)
    stages = {
        "total (match)": lambda: M.match(L, R, D, "sgm", buffers=buffers),
        "costs": lambda: M.quantized_cost_volume(Lg, Rg, D, o.cost_name, out=alloc("costs", C8.shape, np.uint8)),
        "window sums": lambda: M._aggregate(C8, Lg, o, alloc),
        "paths": lambda: sgm_aggregate(
            C, Lg, p1, p2, 0.05, o.paths, out=alloc("paths", S.shape, np.uint16), alloc=alloc
        ),
        "winner-take-all": lambda: wta_sum(S, o.uniqueness, min_curv=o.curvature * o.paths * scale),
        "refinement": lambda: M._refine(dl, dr, o),
    }
    print(f"{a.pair} {L.shape[1]}x{L.shape[0]}, {D} disparities, {a.threads} thread(s), median of {a.repeat}:")
    times = {name: median_time(fn, a.repeat)[0] for name, fn in stages.items()}
    for name, t in times.items():
        print(f"  {name:16s} {1e3 * t:7.1f} ms")
    print(f"  paths per path and voxel: {1e9 * times['paths'] / (C.size * o.paths):.2f} ns")
    print("the two passes' kernel alone (both passes), by the path directions of each pass:")
    for name, down in (
        ("one, horizontal", [(0, 1)]),
        ("one, vertical", [(1, 0)]),
        ("one, diagonal", [(1, 1)]),
        ("the four of 8 paths", [(0, 1), (1, 1), (1, 0), (1, -1)]),
    ):
        print(f"  {name:20s} {1e3 * _passes_time(C, Lg, p1, p2, down, a.repeat):7.1f} ms")
    return 0


def _passes_time(C, guide, p1, p2, down, repeat) -> float:
    """Median time of :func:`mvrecon.stereo.sgm._sgm_two_passes` with ``down`` (and its reverse)."""
    from mvrecon.stereo import sgm

    down = np.array(down, np.int64)
    work = sgm.pass_work(C.shape, len(down), p1, np.empty((2, *C.shape), np.uint16))
    pen = sgm.SgmPenalties(p1, sgm.p2_table(p1, p2, 0.05))
    g8 = sgm.guide_levels(guide)
    return median_time(lambda: sgm._sgm_two_passes(C, g8, pen, down, -down, work), repeat)[0]


if __name__ == "__main__":
    raise SystemExit(main())
