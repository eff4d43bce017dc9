"""``mvrecon demo``: render the default scene, reconstruct it with each family of methods, report."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

from .commands import carve_grid
from .io import load
from .io.atomic import replace_dir
from .io.mesh import save_mesh
from .pipeline import compute_depths, evaluate_mesh, fuse, versions
from .report import write_report
from .scenes import write_scene

#: (name, how) of the methods the demo runs; carving at 128^3, TSDF at 1/256 of the box.
DEMO_METHODS = (("visual hull", "silhouette"), ("voxel coloring", "voxel-coloring"), ("plane sweep + TSDF", "tsdf"))


def run_demo(
    out: str | Path,
    *,
    scene: str = "dimple-box",
    resolution: int = 128,
    planes: int = 96,
    progress: bool = True,
    overrides: dict | None = None,
) -> dict:
    """Write the demo folder (replacing it): the scene, per-method meshes, the best mesh, report.html, run.json."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        t0 = time.perf_counter()
        print(f"rendering the {scene!r} scene (synthetic, exact ground truth) ...")
        write_scene(scene, tmp / "scene", progress=progress, overrides=overrides)
        ds = load(tmp / "scene")
        results = {}
        for name, how in DEMO_METHODS:
            t = time.perf_counter()
            timings, depth_res = {}, None
            if how == "tsdf":
                depth_res = compute_depths(ds, planes=planes, progress=progress)
                timings["plane sweep"] = depth_res.seconds
                mesh, info = fuse(ds, depth_res, progress=progress)
                timings["TSDF"] = info["time_integrate_s"] + info["time_extract_s"]
                params = {**depth_res.options, **info}
            else:
                grid = carve_grid(ds, how, resolution, progress=progress)
                mesh = grid.to_mesh()
                params = {k: v for k, v in grid.info.items() if not k.startswith("time")}
            timings["total"] = time.perf_counter() - t
            metrics = evaluate_mesh(ds, mesh)
            folder = tmp / how
            folder.mkdir()
            save_mesh(mesh, folder / "mesh.ply")
            save_mesh(mesh, folder / "mesh.glb", up=ds.up)
            results[name] = {
                "mesh": mesh,
                "metrics": metrics,
                "timings": timings,
                "params": params,
                "depths": depth_res,
                "folder": how,
            }
            m = metrics
            print(
                f"  {name:20s} {timings['total']:6.1f} s  accuracy {m['accuracy']:.4f}  "
                f"completeness {m['completeness']:6.1%}  F-score {m['fscore']:.3f}"
            )
        best = max(results, key=lambda k: results[k]["metrics"]["fscore"])
        shutil.copyfile(tmp / results[best]["folder"] / "mesh.ply", tmp / "mesh.ply")
        shutil.copyfile(tmp / results[best]["folder"] / "mesh.glb", tmp / "mesh.glb")
        run = {
            "command": ["mvrecon", "demo", "-o", str(out)],
            "scene": scene,
            "best": best,
            "results": {
                k: {"metrics": r["metrics"], "timings_s": r["timings"], "params": r["params"]}
                for k, r in results.items()
            },
            "versions": versions(),
            "total_s": time.perf_counter() - t0,
        }
        write_report(tmp / "report.html", ds, results, run, progress=progress)
        (tmp / "run.json").write_text(json.dumps(run, indent=1, default=float))
        ds = None
        replace_dir(tmp, out)
        for r in results.values():
            r["folder"] = out / r["folder"]
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"best: {best} (highest F-score)")
    print(
        f"wrote {out}/mesh.ply and mesh.glb (best), {out}/<method>/mesh.{{ply,glb}}, {out}/report.html, "
        f"{out}/run.json, {out}/scene/ (the rendered dataset)"
    )
    return run
