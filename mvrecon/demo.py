"""``mvrecon demo``: render the default scene, reconstruct it with each family of methods, report."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from .carving import CarveOptions
from .io import load
from .io.atomic import atomic_dir
from .methods import DepthFusionOptions, Method, Result, run
from .mvs.plane_sweep import SweepOptions
from .pipeline import write_result_meshes
from .provenance import run_record, write_run
from .report import write_report
from .scenes import write_scene

#: The methods the demo runs, one per family: silhouettes, photo-consistency, depth maps.
DEMO_METHODS = (Method.SILHOUETTE, Method.VOXEL_COLORING, Method.TSDF)


def _print_row(res: Result) -> None:
    m = res.metrics
    print(
        f"  {res.title:20s} {res.timings['total']:6.1f} s  accuracy {m['accuracy']:.4f}  "
        f"completeness {m['completeness']:6.1%}  F-score {m['fscore']:.3f}"
    )


def run_demo(
    out: str | Path,
    *,
    scene: str = "dimple-box",
    resolution: int = 128,
    planes: int = 96,
    progress: bool = True,
    overrides: dict | None = None,
    command: list[str] | None = None,
) -> dict:
    """Write the demo folder (replacing it): the scene, per-method meshes, the best mesh, report.html, run.json.

    Returns the ``run.json`` record.
    """
    out = Path(out)
    options = {
        Method.SILHOUETTE: CarveOptions(resolution=resolution),
        Method.VOXEL_COLORING: CarveOptions(resolution=resolution),
        Method.TSDF: DepthFusionOptions(sweep=SweepOptions(planes=planes)),
    }
    with atomic_dir(out, overwrite=True) as tmp:
        t0 = time.perf_counter()
        print(f"rendering the {scene!r} scene (synthetic, exact ground truth) ...")
        write_scene(scene, tmp / "scene", progress=progress, overrides=overrides)
        ds = load(tmp / "scene")
        results = []
        for method in DEMO_METHODS:
            res = run(method, ds, options[method], progress=progress)
            (tmp / method).mkdir()
            write_result_meshes(res, tmp / method, ds)
            results.append(res)
            _print_row(res)
        best = max(results, key=lambda r: r.metrics["fscore"])
        for name in ("mesh.ply", "mesh.glb"):
            shutil.copyfile(tmp / best.method / name, tmp / name)
        record = run_record(
            command,
            {str(k): v for k, v in options.items()},
            scene=scene,
            best=best.title,
            results={r.title: {"metrics": r.metrics, "timings_s": r.timings, "params": r.params} for r in results},
            total_s=time.perf_counter() - t0,
        )
        write_report(tmp / "report.html", ds, results, record, dataset_label=f"{out}/scene", progress=progress)
        write_run(tmp / "run.json", record)
        ds = None
    print(f"best: {best.title} (highest F-score)")
    print(
        f"wrote {out}/mesh.ply and mesh.glb (best), {out}/<method>/mesh.{{ply,glb}}, {out}/report.html, "
        f"{out}/run.json, {out}/scene/ (the rendered dataset)"
    )
    return record
