"""The memory guard's estimates against measured peak resident memory, for carving, SGM and TSDF.

Each case runs in a fresh process: it warms up on a small input and then on the large one (numba
compiles, libraries load, first-touch page faults settle), resets the kernel's peak-RSS counter
(``/proc/self/clear_refs``), records its resident set size, runs the large input again and reports how
far the peak (``VmHWM``) rose above it, next to the largest estimate the guard was asked to check
(``mvrecon.memory.check_memory``). ``tracemalloc`` would not see numba's allocations; ``VmHWM`` does.
A single measured run was not enough: a compilation triggered only by the large input (a numba
cache entry invalidated by an earlier process) added LLVM's memory to the peak. glibc's malloc is
pinned to mmap anything above 64 KiB, so memory freed by the warm-up run is returned to the system
and the measured run cannot reuse it unseen.

    .venv/bin/python scripts/check_memory.py            # all cases, a table
    .venv/bin/python scripts/check_memory.py sgm        # one case (the tests call measure())
"""

from __future__ import annotations

import gc
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

CASES = ("carving", "sgm", "tsdf")


def _peak() -> int:
    """Peak resident set size since the last :func:`_reset_peak` (bytes)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _reset_peak() -> None:
    """Reset the kernel's high-water mark of this process's resident set (Linux >= 4.0)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _current() -> int:
    """Resident set size now (the warm-up's transients, numba's compiler among them, are gone)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _record_estimates() -> list[tuple[str, int]]:
    import mvrecon.memory as memory

    seen: list[tuple[str, int]] = []
    check = memory.check_memory

    def recording(nbytes: int, what: str, hint: str = "use a coarser resolution") -> None:
        seen.append((what, int(nbytes)))
        check(nbytes, what, hint)

    memory.check_memory = recording  # modules bind it when they are first imported, below
    return seen


#: Scenes the cases read (rendered once, by the parent process, into a temporary folder: rendering's
#: own memory never enters the measuring process).
SCENES = {
    "carving": {"rig.views": 12, "rig.second_ring_views": 0, "rig.width": 160, "rig.height": 120},
    "tsdf": {"rig.views": 8, "rig.second_ring_views": 0, "rig.width": 320, "rig.height": 240},
}


def _carving(scene: str, big: bool) -> None:
    import mvrecon as mv

    # the warm-up uses the same coarse-to-fine block size (16 above 128 voxels): no compilation later
    mv.visual_hull(mv.load(scene), resolution=400 if big else 144)


def _sgm(scene: str, big: bool) -> None:
    import numpy as np

    import mvrecon as mv

    rng = np.random.default_rng(0)
    h, w, d = (900, 1200, 160) if big else (60, 80, 16)
    left = rng.integers(0, 256, (h, w), dtype=np.uint8)
    mv.stereo.match(left, np.roll(left, -5, axis=1), d, "sgm")


def _tsdf(scene: str, big: bool) -> None:
    import mvrecon as mv

    ds = mv.load(scene)
    vol = mv.TSDFVolume(ds.bbox, voxel_size=0.002 if big else 0.02)
    for v in ds.views:
        vol.integrate(v.depth, v.camera, v.image)
    vol.extract_mesh()


def run_case(name: str, scene: str) -> dict:
    """Measure one case in this process: estimate and peak growth in bytes."""
    seen = _record_estimates()
    fn = {"carving": _carving, "sgm": _sgm, "tsdf": _tsdf}[name]
    fn(scene, False)
    fn(scene, True)
    gc.collect()
    _reset_peak()
    base = _current()
    seen.clear()
    fn(scene, True)
    grown = _peak() - base
    what, est = max(seen, key=lambda s: s[1]) if seen else ("(none)", 0)
    return {"case": name, "estimate": est, "estimate_of": what, "measured": grown, "ratio": grown / max(est, 1)}


def measure(name: str) -> dict:
    """Render the case's scene, then run :func:`run_case` in a fresh process (nothing earlier raises its peak)."""
    with tempfile.TemporaryDirectory() as tmp:
        scene = str(Path(tmp) / "scene")
        if name in SCENES:
            sets = [a for k, v in SCENES[name].items() for a in ("--set", f"{k}={v}")]
            argv = [sys.executable, "-m", "mvrecon.cli", "scene", "sphere", "-o", scene, "--quiet", *sets]
            subprocess.run(argv, check=True, capture_output=True)
        argv = [sys.executable, __file__, "--child", name, scene]
        env = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "65536"}
        r = subprocess.run(argv, capture_output=True, text=True, check=True, env=env)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cases", nargs="*", metavar="CASE", help=f"some of {', '.join(CASES)} (default: all)")
    # the measuring child process (see measure): one case on a rendered scene, a JSON line out
    ap.add_argument("--child", nargs=2, metavar=("CASE", "SCENE"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(run_case(*a.child)))
        return
    unknown = [c for c in a.cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case {unknown[0]!r} (choose from {', '.join(CASES)})")
    names = a.cases or CASES
    print(f"{'case':8s} {'estimate':>10s} {'measured':>10s} {'measured/est':>12s}  estimate of")
    for name in names:
        m = measure(name)
        print(
            f"{name:8s} {m['estimate'] / 2**20:8.0f} MB {m['measured'] / 2**20:8.0f} MB {m['ratio']:12.2f}  "
            f"{m['estimate_of']}"
        )


if __name__ == "__main__":
    main()
