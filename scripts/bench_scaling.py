#!/usr/bin/env python
"""Scaling of the Dask stages: depth stage on 1 and 2 local workers, fusion per chunk, bytes moved,
a cost model for 1,000 views on 50 machines, and (``--memory``) the main process's peak memory of
the full pipeline on the 16- and 48-view dino rings.

Run alone (2 cores here, shared: wrap in ``flock /tmp/mvrecon-bench.lock``):

    flock /tmp/mvrecon-bench.lock .venv/bin/python scripts/bench_scaling.py [--views 16] [--planes 64]
    flock /tmp/mvrecon-bench.lock .venv/bin/python scripts/bench_scaling.py --memory [--planes 32]

Each worker count gets its own LocalCluster (single-threaded workers, one numba thread each); a
warm-up task per worker loads the numba caches before the timed run. The depth stage is timed from
submitting the tasks to the last map written (the wall time a user waits).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))


def stages(ds, workers: int, planes: int, work: Path) -> dict:
    """On one LocalCluster of ``workers``: wall seconds of the plane-sweep stage and of the fusion.

    A warm-up (both stages on the first views) loads the workers' imports and numba caches first.
    """
    from mvrecon import distributed as D
    from mvrecon.fusion.depth_fusion import FuseOptions
    from mvrecon.mvs import SweepOptions

    o = SweepOptions(planes=planes)
    with D.connect(f"local:{workers}") as client:
        warm = ds.subset(range(max(workers, 3)))
        D.fuse(warm, D.sweep_depths(warm, client, o, work / f"warm{workers}", progress=False), None, client,
               work=work, progress=False)  # fmt: skip
        log = D.new_log(client)
        t = time.perf_counter()
        res = D.sweep_depths(ds, client, o, work / f"depth{workers}", progress=False, log=log)
        wall = time.perf_counter() - t
        flog = D.new_log(client)
        t = time.perf_counter()
        mesh, info = D.fuse(ds, res, FuseOptions(), client, work=work, progress=False, log=flog)
        fwall = time.perf_counter() - t
    fu = {"wall_s": fwall, "info": info, "waves": flog.record()["wave_seconds"], "faces": len(mesh.faces),
          "piece_bytes": len(mesh.vertices) * (24 + 3) + len(mesh.faces) * 24}  # fmt: skip
    task_wall = sum(log.task_seconds["plane sweep"]) / len(ds)
    task_cpu = sum(log.task_cpu["plane sweep"]) / len(ds)
    return {"workers": workers, "wall_s": wall, "tasks": log.record()["tasks_per_worker"], "result": res,
            "fusion": fu, "task_wall_s": task_wall, "task_cpu_s": task_cpu, "load": os.getloadavg()[0]}  # fmt: skip


def file_bytes(paths) -> float:
    sizes = [p.stat().st_size for p in paths]
    return sum(sizes) / max(len(sizes), 1)


def cost_model(m: dict) -> None:
    """1,000 views on 50 machines of 2 cores (2 single-threaded workers each: 100 workers), from ``m``:
    per-view depth and filter seconds, 2-worker efficiency, per (chunk, view) integration seconds, the
    share of views touching a chunk, the chunk count, and the bytes of a depth map and an image."""
    views, w = 1000, 50 * 2
    waves = -(-views // w)
    depth = waves * m["t_view"] / m["eff"]
    filt = waves * m["t_filter"] / m["eff"]
    print("\ncost model: 1,000 views on 50 machines x 2 single-threaded workers (100 workers)")
    print(f"  depth stage  {views} tasks, {waves} per worker x {m['t_view']:.2f} s / efficiency {m['eff']:.2f}"
          f"  -> {depth:7.1f} s")  # fmt: skip
    print(f"  filter wave  {views} tasks, {waves} per worker x {m['t_filter']:.2f} s  -> {filt:7.1f} s")
    for scale, label in ((1, "as measured"), (8, "chunks of half the side (8x as many, 1.42x the overlap)")):
        chunks = m["chunks"] * scale
        per_chunk = m["share"] * views * m["t_cv"] / scale * (1.42 if scale > 1 else 1.0)
        wall = max(-(-chunks // w) * per_chunk, per_chunk) / m["eff"]
        print(f"  chunk wave   {chunks} chunks ({label}): {m['share'] * views:.0f} views each x "
              f"{m['t_cv'] * 1000:.1f} ms  -> {wall:7.1f} s")  # fmt: skip
    mb = m["map"] / 1e6
    print(f"  file system: depth tasks read 5 images ({5 * m['image'] / 1e6:.1f} MB) and write 2 maps "
          f"({2 * mb:.1f} MB): {views * (5 * m['image'] + 2 * m['map']) / 1e9:.1f} GB; filter tasks read 8 maps "
          f"and write 2: {views * 10 * m['map'] / 1e9:.1f} GB; chunk tasks read 2 maps + an image per view: "
          f"{m['chunks'] * m['share'] * views * (2 * m['map'] + m['image']) / 1e9:.1f} GB")  # fmt: skip
    print("  scheduler: ~300 B per task summary, plus the mesh pieces (the mesh's own size); ~1 ms per task")


def scaling(args) -> None:
    import mvrecon as mv

    ds = mv.load(args.dataset)
    ds = ds.subset(range(min(args.views, len(ds))))
    print(f"{args.dataset.name}: {len(ds)} views {ds.views[0].camera.width}x{ds.views[0].camera.height}, "
          f"{args.planes} planes, 4 neighbours; {os.cpu_count()} cores")  # fmt: skip
    with tempfile.TemporaryDirectory(dir=args.work) as tmp:
        tmp = Path(tmp)
        runs = [stages(ds, w, args.planes, tmp) for w in args.workers]
        base = runs[0]["wall_s"]
        print("\nworkers  depth stage (s)  vs 1 worker  task wall / CPU (s)  load avg  tasks per worker")
        for r in runs:
            print(
                f"{r['workers']:7d}  {r['wall_s']:15.1f}  {r['wall_s'] / base:11.2f}  "
                f"{r['task_wall_s']:9.2f} / {r['task_cpu_s']:5.2f}  {r['load']:8.1f}  {sorted(r['tasks'].values())}"
            )
        print("(task wall above its CPU time: the task waited for a core; load avg: 1-minute, after the stage)")
        res = runs[-1]["result"]
        folder = Path(res.folder)
        b = {
            "map": file_bytes(folder.glob("*.conf.pfm")),
            "image": file_bytes([Path(ds.root) / v.name for v in ds.views]),
        }
        for r in runs:
            f = r["fusion"]
            print(f"fusion on {r['workers']} workers: {f['wall_s']:.1f} s (filter {f['waves']['filter']:.1f} s, "
                  f"chunks {f['waves']['TSDF chunks']:.1f} s)")  # fmt: skip
        fu = runs[-1]["fusion"]
        info = fu["info"]
        t_filter = fu["waves"]["filter"] * args.workers[-1] / len(ds)
        t_chunks = runs[0]["fusion"]["waves"]["TSDF chunks"]  # one worker: the chunk wave's serial work
        wc = fu["waves"]["TSDF chunks"]
        wf = fu["waves"]["filter"]
        print(f"\nfusion on {args.workers[-1]} workers: {fu['wall_s']:.1f} s; filter wave {wf:.1f} s "
              f"({t_filter:.2f} s per view), {info['chunks']} chunks of {info['chunk_blocks']}^3 blocks ({wc:.1f} s), "
              f"{info['chunk_views']} (chunk, view) pairs, {fu['faces']} faces")  # fmt: skip
        print(f"bytes: depth map {b['map'] / 1e6:.2f} MB, image {b['image'] / 1e6:.2f} MB per view; "
              f"mesh pieces {fu['piece_bytes'] / 1e6:.1f} MB in all")  # fmt: skip
        eff = base / runs[-1]["wall_s"] / args.workers[-1] if len(runs) > 1 else 1.0
        m = dict(t_view=base / len(ds), eff=eff, t_filter=runs[0]["fusion"]["waves"]["filter"] / len(ds),
                 t_cv=t_chunks / max(info["chunk_views"], 1), share=info["chunk_views"] / (info["chunks"] * len(ds)),
                 chunks=info["chunks"], **b)  # fmt: skip
        cost_model(m)
        if args.json:
            out = {"views": len(ds), "planes": args.planes, "bytes": b,
                   "runs": [{k: v for k, v in r.items() if k != "result"} for r in runs]}  # fmt: skip
            Path(args.json).write_text(json.dumps(out, indent=1, default=str))


PEAK = (
    "import resource, sys\n"
    "from mvrecon.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "print('PEAK_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def peak_kb(dataset: Path, out: Path, planes: int) -> tuple[float, float]:
    argv = [sys.executable, "-c", PEAK, "reconstruct", str(dataset), "-o", str(out), "--method", "tsdf",
            "--planes", str(planes), "--quiet", "--overwrite"]  # fmt: skip
    t = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(r.stderr)
    kb = next(float(line.split()[1]) for line in r.stderr.splitlines() if line.startswith("PEAK_KB"))
    return kb, time.perf_counter() - t


def memory(args) -> None:
    rings = [DATA / "middlebury-mvs" / "dinoSparseRing", DATA / "middlebury-mvs" / "dinoRing"]
    with tempfile.TemporaryDirectory(dir=args.work) as tmp:
        got = [(r.name, *peak_kb(r, Path(tmp) / r.name, args.planes)) for r in rings]
    print(f"reconstruct --method tsdf --planes {args.planes}: peak resident memory of the main process")
    for name, kb, s in got:
        print(f"  {name:15s} {kb / 1024:8.0f} MB   ({s:.0f} s)")
    print(f"  ratio 48 / 16 views: {got[1][1] / got[0][1]:.2f} (target <= 1.5)")
    _ = resource  # the child reports its own peak (ru_maxrss, kB on Linux)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=DATA / "middlebury-mvs" / "dinoSparseRing")
    p.add_argument("--views", type=int, default=16)
    p.add_argument("--planes", type=int, default=64)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--work", type=Path, default=None, help="folder for the temporary depth maps")
    p.add_argument("--memory", action="store_true", help="peak memory of the full pipeline, 16 vs 48 views")
    p.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = p.parse_args()
    memory(args) if args.memory else scaling(args)


if __name__ == "__main__":
    main()
