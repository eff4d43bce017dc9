"""The reconstruct recipe: choose a method from the data, run it, and write the output folder.

``reconstruct`` writes ``mesh.ply``, ``mesh.glb``, ``report.html`` and ``run.json`` into a
temporary folder and swaps it in at the end, so an interrupted run leaves nothing half-written.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .dataset import Dataset
from .io.atomic import atomic_dir, refuse_existing
from .io.mesh import decimate, save_mesh
from .methods import Method, Result, get, run
from .provenance import distributed_record, run_record, write_run
from .report import write_report

#: Faces of the mesh that ``reconstruct --texture`` textures (the UV atlas's time grows fast with faces).
TEXTURE_FACES = 40_000

#: Fine-texture contrast (see :func:`texture_score`) above which a dataset counts as textured.
TEXTURE_THRESHOLD = 0.028


def texture_score(ds: Dataset, max_views: int = 8) -> float:
    """Fine-texture contrast: median over views of ``mean |I - G_2 * I| / mean I`` inside the masks.

    ``G_2 * I`` is the grey image blurred by a Gaussian of 2 pixels, so smooth shading (which an
    untextured object shows, and which gives plane sweeps and PatchMatch nothing to match) is
    removed; dividing by the mean brightness makes the score independent of exposure. Masks are
    eroded by 6 pixels first, so the silhouette's own edge does not count. The Middlebury dino
    (matte ceramic) scores 0.023-0.024; the project's textured scenes 0.034-0.12.
    :data:`TEXTURE_THRESHOLD` was set between those (on dinoSparseRing, dinoRing, the catalogue
    scenes and the photo-like family's tune seeds 0-5).
    """
    from scipy.ndimage import binary_erosion, gaussian_filter

    step = max(1, len(ds) // max_views)
    scores = []
    for v in ds.views[::step][:max_views]:
        g = v.image.mean(axis=2)
        m = v.mask if v.mask is not None else np.ones(g.shape, bool)
        m = binary_erosion(m, iterations=6)
        if m.sum() > 100:
            detail = np.abs(g - gaussian_filter(g, 2.0))[m].mean()
            scores.append(float(detail / max(float(g[m].mean()), 1e-3)))
        v.release()
    return float(np.median(scores)) if scores else 0.0


def choose_method(ds: Dataset) -> tuple[Method, str]:
    """Default method for a dataset and the reason, as printed by ``mvrecon reconstruct``.

    RGB-D (sensor depth in every view) -> TSDF of the sensor depth; textured images
    (:func:`texture_score` above :data:`TEXTURE_THRESHOLD`) -> PatchMatch MVS + consistent fusion
    (more accurate and faster than plane sweep + TSDF on the photo-like scene family and the real
    ring: ``scripts/bench_mvs.py``); untextured with reliable masks -> silhouette carving; otherwise
    PatchMatch, the only option left.
    """
    if all(v.has_depth for v in ds.views) and ds.format == "rgbd":
        return Method.TSDF, "the views carry sensor depth: fuse it directly"
    score = texture_score(ds)
    if score >= TEXTURE_THRESHOLD:
        return Method.PATCHMATCH, (
            f"textured images (fine-texture contrast {score:.3f} >= {TEXTURE_THRESHOLD}): PatchMatch MVS + fusion"
        )
    if len(ds.silhouette_views()) >= 2:
        return Method.SILHOUETTE, (
            f"little texture (fine-texture contrast {score:.3f} < {TEXTURE_THRESHOLD}) and reliable masks: "
            "silhouette carving"
        )
    return Method.PATCHMATCH, f"little texture ({score:.3f}) and no masks: PatchMatch MVS is the only option"


def write_result_meshes(res: Result, folder: Path, ds: Dataset, *, up=None, recenter: bool = False) -> None:
    """``mesh.ply`` (dataset axes) and ``mesh.glb`` (viewer-ready: Y-up, optionally recentred) in ``folder``."""
    save_mesh(res.mesh, folder / "mesh.ply")
    save_mesh(res.mesh, folder / "mesh.glb", up=ds.up if up is None else up, recenter=recenter)


def reconstruct(
    ds: Dataset,
    out: str | Path,
    *,
    method: str | Method | None = None,
    options=None,
    overwrite: bool = False,
    progress: bool = True,
    command: list[str] | None = None,
    up=None,
    decimate_to: int | None = None,
    recenter: bool = False,
    dataset_label: str | None = None,
    texture: bool = False,
    client=None,
) -> tuple[Result, str]:
    """The full pipeline: writes ``mesh.ply``, ``mesh.glb``, ``report.html`` and ``run.json`` in ``out``.

    Parameters
    ----------
    method : str or Method, optional
        Default: :func:`choose_method`.
    options : optional
        The method's options object (``mvrecon.methods.get(method).options``); default its defaults.
    up : {"z", "y", "keep"} or (3,) vector, optional
        GLB up direction; default estimated from the cameras (:attr:`Dataset.up`).
    decimate_to : int, optional
        Simplify the mesh to about that many faces after evaluation.
    dataset_label : str, optional
        The dataset as the user named it, for the report and run.json (default ``ds.root``).
    texture : bool
        Also write ``mesh_textured.glb``: the mesh (decimated to :data:`TEXTURE_FACES` faces unless
        ``decimate_to`` is smaller) with a texture atlas from the views (:func:`mvrecon.fusion.texture.texture_mesh`).
    client : distributed.Client or str, optional
        Run the depth and fusion stages on a Dask cluster: a Client, or a scheduler string
        (``"local:N"``, ``"tcp://HOST:PORT"``; :func:`mvrecon.distributed.connect`). Temporary files
        go beside ``out`` (the workers must share that file system). run.json records the scheduler,
        the workers and the tasks each ran.

    Returns
    -------
    result : Result
    reason : str
        Why the method was chosen.
    """
    out = refuse_existing(out, overwrite)
    reason = "chosen with --method"
    if method is None:
        method, reason = choose_method(ds)
    spec = get(method)
    if client is None or not spec.scales_out:  # no cluster is started for a method that would not use it
        res = run(spec.name, ds, options, progress=progress)
        if client is not None:
            res.distributed = {"scheduler": None, "note": f"{spec.name} runs in one process"}
    else:
        from .distributed import connect

        with connect(client) as c:
            res = run(spec.name, ds, options, progress=progress, client=c, work=Path(out).parent)
        if res.distributed.get("scheduler") and not hasattr(client, "submit"):
            res.distributed["scheduler"] = str(client)  # as the user named it (local:N), not its address
    res.params.update(method=str(spec.name), reason=reason)
    if decimate_to:
        t = time.perf_counter()
        res.mesh = decimate(res.mesh, decimate_to)
        res.timings["decimation"] = time.perf_counter() - t
        res.params["decimated_to"] = decimate_to
    textured = None
    if texture:
        from .fusion.texture import texture_mesh

        t = time.perf_counter()
        faces = min(decimate_to or TEXTURE_FACES, TEXTURE_FACES)
        textured = texture_mesh(ds, decimate(res.mesh, faces), progress=progress)
        res.timings["texture"] = time.perf_counter() - t
        res.params["texture"] = str(textured.metadata.get("texture", ""))
    label = dataset_label if dataset_label is not None else str(ds.root)
    record = run_record(
        command,
        options,
        dataset=label,
        params=res.params,
        timings_s=res.timings,
        metrics=res.metrics,
        faces=int(len(res.mesh.faces)),
        distributed=distributed_record(res.distributed),
        **({"sfm": ds.meta["sfm"]} if "sfm" in ds.meta else {}),
    )
    with atomic_dir(out, overwrite) as tmp:
        write_result_meshes(res, tmp, ds, up=up, recenter=recenter)
        if textured is not None:
            save_mesh(textured, tmp / "mesh_textured.glb", up=ds.up if up is None else up, recenter=recenter)
        write_report(tmp / "report.html", ds, [res], record, dataset_label=label, textured=textured, progress=progress)
        write_run(tmp / "run.json", record)
    return res, reason
