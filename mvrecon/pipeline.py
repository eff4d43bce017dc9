"""End-to-end recipes behind the CLI: depth maps, fusion, carving, and the reconstruct pipeline."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from .dataset import Dataset
from .errors import InputError
from .io.atomic import replace_dir
from .mvs.depthmaps import DepthResult, compute_depths, read_depths, write_depths  # noqa: F401
from .versions import versions

#: Median gradient energy (see :func:`texture_score`) above which a dataset counts as textured.
TEXTURE_THRESHOLD = 0.03


def texture_score(ds: Dataset, max_views: int = 8) -> float:
    """Median over views of the mean gradient magnitude inside the masks (or the whole image).

    Untextured objects (the Middlebury dino: about 0.01) score far below textured ones
    (the synthetic scenes: about 0.06); :data:`TEXTURE_THRESHOLD` separates them.
    """
    step = max(1, len(ds) // max_views)
    scores = []
    for v in ds.views[::step][:max_views]:
        g = v.image.mean(axis=2)
        gy, gx = np.gradient(g)
        mag = np.hypot(gx, gy)
        m = v.mask if v.mask is not None else np.ones(g.shape, bool)
        if m.sum() > 100:
            scores.append(float(mag[m].mean()))
        v.release()
    return float(np.median(scores)) if scores else 0.0


def choose_method(ds: Dataset) -> tuple[str, str]:
    """Default method for a dataset and the reason, as printed by ``mvrecon reconstruct``.

    RGB-D (sensor depth in every view) -> TSDF of the sensor depth; textured images
    (:func:`texture_score` above :data:`TEXTURE_THRESHOLD`) -> plane sweep + TSDF;
    untextured with reliable masks -> silhouette carving; otherwise plane sweep + TSDF.
    """
    if all(v.has_depth for v in ds.views) and ds.format == "rgbd":
        return "tsdf", "the views carry sensor depth: fuse it directly"
    score = texture_score(ds)
    masks = len(ds.silhouette_views()) >= 2
    if score >= TEXTURE_THRESHOLD:
        return "tsdf", f"textured images (gradient energy {score:.3f} >= {TEXTURE_THRESHOLD}): plane sweep + TSDF"
    if masks:
        return "silhouette", (
            f"little texture (gradient energy {score:.3f} < {TEXTURE_THRESHOLD}) and reliable masks: silhouette carving"
        )
    return "tsdf", f"little texture ({score:.3f}) and no masks: plane sweep + TSDF is the only option"


def default_voxel_size(ds: Dataset, voxels: int = 256) -> float:
    """Voxel size giving ``voxels`` voxels along the longest side of the box."""
    if ds.bbox is None:
        raise InputError("no bounding box: give --voxel-size and --bbox")
    return float(np.max(ds.bbox[1] - ds.bbox[0])) / voxels


def fuse(
    ds: Dataset,
    depths: DepthResult | None = None,
    *,
    voxel_size: float | None = None,
    truncation: float | None = None,
    min_conf: float = 0.1,
    min_agree: int = 2,
    progress: bool = True,
    min_component: float = 0.01,
) -> tuple[trimesh.Trimesh, dict]:
    """TSDF fusion of plane-sweep depth (filtered) or of the views' own (sensor) depth."""
    from .fusion.tsdf import TSDFVolume
    from .mvs.filtering import filter_depths

    vs = voxel_size or default_voxel_size(ds)
    box = ds.bbox
    if box is None:
        raise InputError("no bounding box for the TSDF: give --bbox")
    t = time.perf_counter()
    if depths is None:
        maps = [v.depth for v in ds.views]
        if any(m is None for m in maps):
            raise InputError("some views have no depth: run `mvrecon depth` first, or use --method with carving")
        weights = [None] * len(maps)
        filtered = maps
    else:
        filtered = filter_depths(
            depths.depths, depths.confs, ds.cameras, depths.neighbors, min_conf=min_conf, min_agree=min_agree
        )
        weights = [np.maximum(c, 0.05) for c in depths.confs]
    t_filter = time.perf_counter() - t
    vol = TSDFVolume(box, vs, truncation)
    t = time.perf_counter()
    for v, d, w in tqdm(
        list(zip(ds.views, filtered, weights, strict=True)), desc="TSDF", unit="view", disable=not progress
    ):
        vol.integrate(d, v.camera, v.image, weight=w)
        v.release()
    t_int = time.perf_counter() - t
    t = time.perf_counter()
    mesh = vol.extract_mesh(min_component=min_component)
    info = dict(
        voxel_size=vs,
        truncation=vol.truncation,
        blocks=vol.n_blocks,
        memory_bytes=vol.nbytes,
        min_conf=min_conf,
        min_agree=min_agree,
        time_filter_s=t_filter,
        time_integrate_s=t_int,
        time_extract_s=time.perf_counter() - t,
    )
    return mesh, info


def evaluate_mesh(ds: Dataset, mesh: trimesh.Trimesh) -> dict:
    """Surface metrics against the dataset's ground-truth mesh (synthetic scenes), or silhouette IoU."""
    from .evaluate.surface import surface_metrics
    from .evaluate.volume import silhouette_iou
    from .scenes import ground_truth_mesh

    out = {}
    gt = ground_truth_mesh(ds)
    if gt is not None:
        out.update(surface_metrics(mesh, gt, ds.views, region=ds.bbox))
    sil = ds.silhouette_views()
    if sil:
        ious = silhouette_iou(mesh, sil)
        out["silhouette_iou"] = float(np.mean(ious))
    return out


def reconstruct(
    ds: Dataset,
    out: str | Path,
    *,
    method: str | None = None,
    resolution: int = 128,
    voxel_size: float | None = None,
    planes: int = 128,
    overwrite: bool = False,
    progress: bool = True,
    command: list[str] | None = None,
    up=None,
    decimate_to: int | None = None,
    recenter: bool = False,
) -> dict:
    """The full pipeline: writes ``mesh.ply``, ``mesh.glb``, ``report.html`` and ``run.json`` in ``out``.

    ``up`` is the GLB up direction (default: estimated from the cameras, :attr:`Dataset.up`);
    ``decimate_to`` simplifies the mesh to about that many faces after evaluation.
    """
    from .commands import CARVE_METHODS, carve_grid
    from .io.mesh import decimate, save_mesh
    from .report import write_report

    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError(f"{out} exists; pass --overwrite to replace it")
    reason = "chosen with --method"
    if method is None:
        method, reason = choose_method(ds)
    if method not in ("tsdf", *CARVE_METHODS):
        raise InputError(f"unknown method {method!r}; choose tsdf or one of {', '.join(CARVE_METHODS)}")
    timings, params, extra = {}, {"method": method, "reason": reason}, {}
    t0 = time.perf_counter()
    depth_res = None
    if method == "tsdf":
        sensor = ds.format == "rgbd" and all(v.has_depth for v in ds.views)
        if not sensor:
            depth_res = compute_depths(ds, planes=planes, progress=progress)
            timings["plane sweep"] = depth_res.seconds
            params.update(depth_res.options)
        mesh, info = fuse(ds, depth_res, voxel_size=voxel_size, progress=progress)
        timings["filter"] = info.pop("time_filter_s")
        timings["TSDF integration"] = info.pop("time_integrate_s")
        timings["mesh extraction"] = info.pop("time_extract_s")
        params.update(info)
    else:
        t = time.perf_counter()
        grid = carve_grid(ds, method, resolution, progress=progress)
        timings[method] = time.perf_counter() - t
        t = time.perf_counter()
        mesh = grid.to_mesh()
        timings["mesh extraction"] = time.perf_counter() - t
        params.update({k: v for k, v in grid.info.items() if not k.startswith("time")})
        extra["grid"] = grid
    t = time.perf_counter()
    if progress:
        print("evaluating the mesh ...", flush=True)
    metrics = evaluate_mesh(ds, mesh)
    timings["evaluation"] = time.perf_counter() - t
    if decimate_to:
        mesh = decimate(mesh, decimate_to)
        params["decimated_to"] = decimate_to
    timings["total"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    try:
        save_mesh(mesh, tmp / "mesh.ply")
        save_mesh(mesh, tmp / "mesh.glb", up=ds.up if up is None else up, recenter=recenter)
        run = {
            "command": command or [],
            "dataset": str(ds.root),
            "params": params,
            "timings_s": timings,
            "metrics": metrics,
            "versions": versions(),
            "faces": int(len(mesh.faces)),
        }
        write_report(
            tmp / "report.html",
            ds,
            {method: {"mesh": mesh, "metrics": metrics, "timings": timings, "params": params, "depths": depth_res}},
            run,
            progress=progress,
        )
        (tmp / "run.json").write_text(json.dumps(run, indent=1, default=float))
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"method": method, "reason": reason, "metrics": metrics, "timings": timings, "mesh": mesh, "out": out}
