"""The method registry: every reconstruction method registered once, by name.

Each entry holds the method's options type (a keyword-only dataclass validated in its
``__post_init__``) and a function ``run(dataset, options, progress) -> Result``.
``mvrecon reconstruct``, ``mvrecon demo``, the CLI's choices and the report all go through
:func:`run`; adding a method is one :func:`register` call.

>>> import mvrecon as mv
>>> from mvrecon.methods import Method, run
>>> res = run(Method.SILHOUETTE, mv.load("scene_dir"))        # doctest: +SKIP
>>> res.mesh, res.metrics["silhouette_iou"], res.timings       # doctest: +SKIP
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import trimesh

from .bounds import ensure_bbox
from .carving import CarveOptions, carve
from .dataset import Dataset
from .distributed import fuse as distributed_fuse
from .distributed import new_log, patchmatch_depths, sweep_depths
from .distributed.stages import work_folder
from .errors import InputError
from .evaluate.reconstruction import mesh_metrics
from .fusion.consistent import ConsistentFuseOptions, fuse_consistent
from .fusion.depth_fusion import FuseOptions, fuse_depths
from .mvs.depthmaps import DepthResult, compute_depths
from .mvs.patchmatch import PatchMatchOptions, patchmatch_all
from .mvs.plane_sweep import SweepOptions
from .volume import VoxelGrid


class Method(StrEnum):
    """Names of the reconstruction methods (the values are the CLI's ``--method`` choices)."""

    SILHOUETTE = "silhouette"
    VOXEL_COLORING = "voxel-coloring"
    SPACE_CARVING = "space-carving"
    TSDF = "tsdf"
    PATCHMATCH = "patchmatch"


@dataclass(kw_only=True)
class Result:
    """What one method made of a dataset.

    Attributes
    ----------
    method : Method
    mesh : trimesh.Trimesh
        The surface, closed where the volume is, outward normals.
    grid : VoxelGrid or None
        Carving methods: the voxel grid the mesh came from.
    depths : DepthResult or None
        Depth-map methods: the per-view depth and confidence maps.
    metrics : dict
        Scores against what the dataset knows (:func:`mvrecon.evaluate.reconstruction.mesh_metrics`).
    timings : dict
        Seconds per stage, and ``total``.
    params : dict
        The parameters the method ran with (options, and what it chose itself).
    distributed : dict
        With a Dask client: the scheduler, its workers and how many tasks each ran
        (:meth:`mvrecon.distributed.TaskLog.record`); empty in-process.
    """

    method: Method
    mesh: trimesh.Trimesh
    grid: VoxelGrid | None = None
    depths: DepthResult | None = None
    metrics: dict = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    distributed: dict = field(default_factory=dict)

    @property
    def title(self) -> str:
        """The method's display name (``"visual hull"``, ``"plane sweep + TSDF"``, ...)."""
        return REGISTRY[self.method].title


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its name, display title, options type, runner and what it needs.

    ``scales_out``: the runner takes ``client=`` and ``work=`` and runs its stages on a Dask cluster.
    """

    name: Method
    title: str
    options: type
    run: Callable[..., Result]
    needs: str
    scales_out: bool = False


REGISTRY: dict[Method, MethodSpec] = {}


def register(name: Method, title: str, options: type, needs: str, *, scales_out: bool = False):
    """Decorator: register ``run(dataset, options, progress) -> Result`` as method ``name``.

    With ``scales_out`` the runner also takes ``client`` (a :class:`distributed.Client` or None) and
    ``work`` (a folder the workers can reach, or None).
    """

    def deco(fn: Callable[..., Result]):
        REGISTRY[Method(name)] = MethodSpec(Method(name), title, options, fn, needs, scales_out)
        return fn

    return deco


def get(method: str | Method) -> MethodSpec:
    """The registered method of that name; one-line error naming the choices otherwise."""
    try:
        return REGISTRY[Method(method)]
    except ValueError:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(REGISTRY)}") from None


def run(
    method: str | Method,
    ds: Dataset,
    options=None,
    *,
    progress: bool = True,
    evaluate: bool = True,
    client=None,
    work: str | Path | None = None,
) -> Result:
    """Run one registered method on ``ds``; with ``evaluate``, score the mesh (``Result.metrics``).

    ``options`` is an instance of the method's options type (``get(method).options``); default
    its defaults. The box is estimated first when the dataset has none (:func:`~mvrecon.bounds.ensure_bbox`).
    ``client`` (a :class:`distributed.Client`) runs the depth and fusion stages of the methods that
    scale out (``tsdf``, ``patchmatch``) as Dask tasks, with temporary files in ``work`` (a folder the
    workers share; default the system's temporary folder); the carving methods run in this process
    (``Result.distributed`` then says so).
    """
    spec = get(method)
    options = spec.options() if options is None else options
    if not isinstance(options, spec.options):
        raise InputError(f"{spec.name} takes {spec.options.__name__}, not {type(options).__name__}")
    ensure_bbox(ds)
    t0 = time.perf_counter()
    if client is not None and spec.scales_out:
        res = spec.run(ds, options, progress, client=client, work=work)
    else:
        res = spec.run(ds, options, progress)
        if client is not None:
            res.distributed = {"scheduler": None, "note": f"{spec.name} runs in one process"}
    res.timings["total"] = time.perf_counter() - t0
    if evaluate:
        t = time.perf_counter()
        res.metrics = mesh_metrics(ds, res.mesh)
        res.timings["evaluation"] = time.perf_counter() - t
    return res


def _carving(name: Method):
    def run_carving(ds: Dataset, options: CarveOptions, progress: bool) -> Result:
        t = time.perf_counter()
        grid = carve(ds, name.value, options, progress=progress)
        t_carve = time.perf_counter() - t
        t = time.perf_counter()
        mesh = grid.to_mesh()
        timings = {name.value: t_carve, "mesh extraction": time.perf_counter() - t}
        params = {k: v for k, v in grid.info.items() if not k.startswith("time")}
        return Result(method=name, mesh=mesh, grid=grid, timings=timings, params=params)

    return run_carving


register(Method.SILHOUETTE, "visual hull", CarveOptions, "calibrated views with reliable masks")(
    _carving(Method.SILHOUETTE)
)
register(Method.VOXEL_COLORING, "voxel coloring", CarveOptions, "texture; cameras on one side of a plane")(
    _carving(Method.VOXEL_COLORING)
)
register(Method.SPACE_CARVING, "space carving", CarveOptions, "texture; any camera placement")(
    _carving(Method.SPACE_CARVING)
)


@dataclass(kw_only=True)
class DepthFusionOptions:
    """Options of the depth-map route: plane-sweep depth of every view, then TSDF fusion.

    Attributes
    ----------
    sweep : SweepOptions
        Plane sweep of each view (:class:`mvrecon.mvs.plane_sweep.SweepOptions`; each view picks
        ``sweep.neighbors`` neighbours of its own).
    fuse : FuseOptions
        Filtering and TSDF fusion (:class:`mvrecon.fusion.depth_fusion.FuseOptions`).
    sensor : bool, optional
        Fuse the views' own depth instead of computing it; default: when every view of an
        RGB-D dataset carries depth.
    """

    sweep: SweepOptions = field(default_factory=SweepOptions)
    fuse: FuseOptions = field(default_factory=FuseOptions)
    sensor: bool | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.sweep, SweepOptions) or not isinstance(self.fuse, FuseOptions):
            raise InputError("DepthFusionOptions takes sweep=SweepOptions(...) and fuse=FuseOptions(...)")
        if not isinstance(self.sweep.neighbors, int):
            raise InputError("DepthFusionOptions: sweep.neighbors must be a number of views (each view picks its own)")


@register(
    Method.TSDF, "plane sweep + TSDF", DepthFusionOptions, "texture and calibration, or sensor depth", scales_out=True
)
def _depth_fusion(ds: Dataset, options: DepthFusionOptions, progress: bool, client=None, work=None) -> Result:
    sensor = options.sensor
    if sensor is None:
        sensor = ds.format == "rgbd" and all(v.has_depth for v in ds.views)
    timings, params, depths = {}, {"sensor depth": bool(sensor)}, None
    log = None if client is None else new_log(client)
    if not sensor:
        if client is None:
            depths = compute_depths(ds, options=options.sweep, progress=progress)
        else:
            scratch = work_folder(work, ".mvrecon-depth-")
            depths = sweep_depths(ds, client, options.sweep, scratch.name, progress=progress, log=log)
            depths._scratch = scratch  # removed with the result
        timings["plane sweep"] = depths.seconds
        params.update(depths.options)
    if client is None:
        mesh, info = fuse_depths(ds, depths, options.fuse, progress=progress)
    else:
        mesh, info = distributed_fuse(ds, depths, options.fuse, client, work=work, progress=progress, log=log)
    timings["filter"] = info.pop("time_filter_s")
    timings["TSDF integration"] = info.pop("time_integrate_s")
    timings["mesh extraction"] = info.pop("time_extract_s")
    params.update(info)
    res = Result(method=Method.TSDF, mesh=mesh, depths=depths, timings=timings, params=params)
    res.distributed = log.record() if log is not None else {}
    return res


@dataclass(kw_only=True)
class PatchMatchFusionOptions:
    """Options of the PatchMatch route: slanted-plane PatchMatch MVS of every view, then consistent fusion.

    Attributes
    ----------
    patchmatch : PatchMatchOptions
        :class:`mvrecon.mvs.patchmatch.PatchMatchOptions` (window, iterations, views, seed, ...).
    fuse : ConsistentFuseOptions
        :class:`mvrecon.fusion.consistent.ConsistentFuseOptions`: multi-view agreement, weighted TSDF
        or screened Poisson (``mesher``), components, the visual-hull limit.
    """

    patchmatch: PatchMatchOptions = field(default_factory=PatchMatchOptions)
    fuse: ConsistentFuseOptions = field(default_factory=ConsistentFuseOptions)

    def __post_init__(self) -> None:
        if not isinstance(self.patchmatch, PatchMatchOptions) or not isinstance(self.fuse, ConsistentFuseOptions):
            raise InputError(
                "PatchMatchFusionOptions takes patchmatch=PatchMatchOptions(...) and fuse=ConsistentFuseOptions(...)"
            )


@register(Method.PATCHMATCH, "PatchMatch + fusion", PatchMatchFusionOptions, "texture and calibration", scales_out=True)
def _patchmatch(ds: Dataset, options: PatchMatchFusionOptions, progress: bool, client=None, work=None) -> Result:
    log = None if client is None else new_log(client)
    if client is None:
        depths = patchmatch_all(ds, options.patchmatch, progress=progress)
    else:  # the depth stage on the cluster; the consistent fusion here (it needs every view's maps at once)
        depths = patchmatch_depths(ds, client, options.patchmatch, work=work, progress=progress, log=log)
    mesh, info = fuse_consistent(ds, depths, options.fuse, progress=progress)
    timings = {"PatchMatch": depths.seconds}
    timings["filter"] = info.pop("time_filter_s")
    timings["fusion"] = info.pop("time_integrate_s")
    timings["mesh extraction"] = info.pop("time_extract_s")
    params = {k: v for k, v in depths.options.items() if not isinstance(v, list | tuple | dict)}
    params.update(info)
    res = Result(method=Method.PATCHMATCH, mesh=mesh, depths=depths, timings=timings, params=params)
    res.distributed = log.record() if log is not None else {}
    return res


__all__ = [
    "REGISTRY",
    "DepthFusionOptions",
    "Method",
    "MethodSpec",
    "PatchMatchFusionOptions",
    "Result",
    "get",
    "register",
    "run",
]
