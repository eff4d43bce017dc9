"""The reconstruction commands: ``carve``, ``depth``, ``fuse``, ``reconstruct`` and ``demo``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ..carving import CARVE_METHODS, CarveOptions, carve
from ..errors import InputError
from ..fusion.consistent import MESHERS, ConsistentFuseOptions
from ..fusion.depth_fusion import FuseOptions
from ..io.atomic import atomic_paths, check_writable, refuse_existing
from ..io.mesh import MESH_FORMATS, decimate, mesh_files
from ..methods import REGISTRY, DepthFusionOptions, Method, PatchMatchFusionOptions
from ..mvs.plane_sweep import COSTS, SweepOptions
from ..provenance import command_line, distributed_record, run_record, sidecar, write_run
from .parser import (
    DATASET_HELP,
    cluster,
    command,
    load_dataset,
    output_args,
    parse_set,
    positive_float,
    positive_int,
    print_distributed,
    refuse_unused,
    scheduler_args,
)

EPILOG_CARVE = """examples:
  mvrecon carve ../shared/datasets/middlebury-mvs/dinoSparseRing --resolution 256 -o dino.ply
  mvrecon carve scene_dir --method space-carving --resolution 128 -o carved.glb --voxels carved.npz
"""

#: ``mvrecon depth --method`` choices.
DEPTH_METHODS = ("sweep", "patchmatch")

EPILOG_DEPTH = """examples:
  mvrecon depth scene_dir -o scene_depth --planes 128
  mvrecon depth scene_dir -o scene_pm --method patchmatch
  mvrecon fuse scene_dir scene_depth -o fused.ply --voxel-size 0.005
  mvrecon fuse scene_dir scene_pm -o fused.ply --mesher poisson   # PatchMatch depth: its normals too
"""

EPILOG_RECON = """examples:
  mvrecon reconstruct scene_dir -o out/            # method chosen from the data (printed)
  mvrecon reconstruct ../shared/datasets/middlebury-mvs/dinoSparseRing -o dino/
  mvrecon reconstruct ../shared/datasets/rgbd-7scenes -o office/ --voxel-size 0.01
"""

#: ``reconstruct`` options and the methods that use them (typed for another method: refused).
RECONSTRUCT_OPTION_USERS = {
    "resolution": CARVE_METHODS,
    "planes": (Method.TSDF.value,),
    "voxel_size": (Method.TSDF.value, Method.PATCHMATCH.value),
    "mesher": (Method.PATCHMATCH.value,),
}


def _mesh_output(path: Path) -> Path:
    if path.suffix.lower() not in MESH_FORMATS:
        raise InputError(f"{path}: unknown mesh format {path.suffix!r}; use one of {', '.join(MESH_FORMATS)}")
    return path


def mesh_outputs(mesh, path: Path, args, ds) -> dict[Path, bytes]:
    """The files of a mesh output with the CLI's --up / --recenter / --decimate options, main file first."""
    if args.decimate:
        mesh = decimate(mesh, args.decimate)
    up = ds.up if args.up == "auto" else args.up
    files = mesh_files(mesh, path, up=up, recenter=args.recenter)
    for p in files:  # an OBJ's MTL and texture too
        check_writable(p, args.overwrite)
    return dict(reversed(files.items()))


def write_outputs(files: dict[Path, bytes], record: dict, main: Path, extra=None) -> None:
    """Publish ``files`` (encoded), ``extra`` (path -> writer of a temporary path) and ``<main>.run.json`` together."""
    extra = extra or {}
    with atomic_paths([*files, *extra, sidecar(main)]) as tmps:
        for tmp, data in zip(tmps, files.values(), strict=False):
            tmp.write_bytes(data)
        for tmp, write in zip(tmps[len(files) :], extra.values(), strict=False):
            write(tmp)
        write_run(tmps[-1], record)


def cmd_carve(args) -> int:
    out = _mesh_output(check_writable(args.output, args.overwrite))
    if args.voxels:
        check_writable(args.voxels, args.overwrite)
        if args.voxels.suffix.lower() not in (".npz", ".ply"):
            raise InputError(f"{args.voxels}: voxel grids are saved as .npz or .ply")
    options = CarveOptions(resolution=args.resolution, measure=args.measure, threshold=args.threshold)
    options.kwargs_for(args.method)  # refuses options the method does not use, before any work
    ds = load_dataset(args)
    t = time.perf_counter()
    grid = carve(ds, args.method, options, progress=not args.quiet)
    mesh = grid.to_mesh()
    record = run_record(None, options, info=grid.info, faces=len(mesh.faces))
    voxels = {args.voxels: lambda tmp: grid.save(tmp, overwrite=True)} if args.voxels else {}
    write_outputs(mesh_outputs(mesh, out, args, ds), record, out, voxels)
    print(
        f"{args.method}: {grid.shape[0]}x{grid.shape[1]}x{grid.shape[2]} voxels of {grid.size:.4g}, "
        f"{grid.occupancy.sum()} occupied, {time.perf_counter() - t:.1f} s"
    )
    if "threshold" in grid.info:
        source = grid.info.get("threshold_source", "given")
        print(f"photo-consistency threshold {grid.info['threshold']:.4g} at mid-grey, scaled by brightness ({source})")
    print(f"wrote {out} ({len(mesh.faces)} faces)" + (f" and {args.voxels}" if args.voxels else ""))
    print(f"wrote {sidecar(out)}")
    return 0


#: ``depth`` / ``reconstruct`` options and the methods that use them (typed for another method: refused).
DEPTH_OPTION_USERS = {"planes": ("sweep",), "cost": ("sweep",), "iterations": ("patchmatch",)}


def depth_options(args, method: str):
    """Plane-sweep or PatchMatch options from the ``depth`` flags (``--window``: each method's default)."""
    from ..mvs.patchmatch import PatchMatchOptions

    if method == "patchmatch":
        given = {"neighbors": args.neighbors, "window": args.window, "iterations": args.iterations}
        return PatchMatchOptions(**{k: v for k, v in given.items() if v is not None})
    given = {"planes": args.planes, "neighbors": args.neighbors, "cost": args.cost, "window": args.window}
    return SweepOptions(**{k: v for k, v in given.items() if v is not None})


def _depth_stage(ds, args, options, client, folder: Path):
    """Depth of every view into ``folder`` (in this process, or one Dask task per view); the result and its task log."""
    from .. import distributed as dist
    from ..mvs.depthmaps import compute_depths
    from ..mvs.patchmatch import patchmatch_all

    progress = not args.quiet
    if client is None:
        if args.method == "patchmatch":
            return patchmatch_all(ds, options, progress=progress, folder=folder), None
        return compute_depths(ds, options=options, progress=progress, folder=folder), None
    log = dist.new_log(client, str(args.scheduler))
    if args.method == "patchmatch":
        res = dist.patchmatch_depths(ds, client, options, folder, work=folder.parent, progress=progress, log=log)
    else:
        res = dist.sweep_depths(ds, client, options, folder, progress=progress, log=log)
    return res, log.record()


def cmd_depth(args) -> int:
    from ..io.atomic import atomic_dir
    from ..mvs.depthmaps import fill_depth_folder

    refuse_unused(args, args.typed, DEPTH_OPTION_USERS, args.method)
    refuse_existing(args.output, args.overwrite)
    options = depth_options(args, args.method)
    ds = load_dataset(args)
    # maps are written straight into the output's temporary folder as they are computed
    with cluster(args) as client, atomic_dir(args.output, args.overwrite) as tmp:
        res, tasks = _depth_stage(ds, args, options, client, tmp)
        record = run_record(
            None,
            options,
            method=args.method,
            timings_s={args.method: res.seconds},
            distributed=distributed_record(tasks),
        )
        fill_depth_folder(ds, res, tmp, extra={"run.json": json.dumps(record, indent=1, default=float)})
    print(f"{args.method}: {len(ds)} views, {res.seconds:.1f} s")
    print_distributed(tasks)
    normals = ", normals" if res.normals is not None else ""
    print(f"wrote {args.output}/ ({len(ds)} depth maps, confidences{normals}, depth.json, run.json)")
    return 0


#: Fusion flags that are None unless given: each fusion then takes its own default.
FUSE_FLAGS = ("voxel_size", "truncation", "min_conf", "min_agree")


def _given(args, names=FUSE_FLAGS) -> dict:
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}


def _fuse_options(args) -> FuseOptions:
    return FuseOptions(**_given(args))


def _fuse_folder(ds, depths, args, out: Path):
    """Mesh, info, options and task log of ``mvrecon fuse``: PatchMatch depth (``depth.json`` says so) is
    fused as ``reconstruct --method patchmatch`` fuses it (:func:`~mvrecon.fusion.consistent.fuse_consistent`:
    agreement, confidence x normal weights, ``--mesher``), other depth by the TSDF route of ``--method tsdf``."""
    from .. import distributed as dist
    from ..fusion.consistent import fuse_consistent
    from ..fusion.depth_fusion import fuse_depths

    progress = not args.quiet
    if depths.options.get("method") == "patchmatch":
        options = ConsistentFuseOptions(mesher=args.mesher, **_given(args))
        # as in `reconstruct`: the agreement rule reads every view's maps at once, so no cluster is started
        note = {"scheduler": None, "note": "consistent fusion runs in one process"} if args.scheduler else None
        return (*fuse_consistent(ds, depths, options, progress=progress), options, note)
    if args.mesher == "poisson":
        raise InputError(
            f"{args.depth_dir}: --mesher poisson needs normal maps and this plane-sweep folder has none; "
            "write one with `mvrecon depth --method patchmatch`"
        )
    options = _fuse_options(args)
    with cluster(args) as client:
        if client is None:
            return (*fuse_depths(ds, depths, options, progress=progress), options, None)
        log = dist.new_log(client, str(args.scheduler))
        mesh, info = dist.fuse(ds, depths, options, client, work=out.parent, progress=progress, log=log)
    return mesh, info, options, log.record()


def cmd_fuse(args) -> int:
    from ..mvs.depthmaps import read_depths

    out = _mesh_output(check_writable(args.output, args.overwrite))
    _fuse_options(args)  # a bad value is refused before any file is read, whichever route the folder takes
    ds = load_dataset(args)
    depths = read_depths(ds, args.depth_dir)
    mesh, info, options, tasks = _fuse_folder(ds, depths, args, out)
    record = run_record(None, options, info=info, faces=len(mesh.faces), distributed=distributed_record(tasks))
    write_outputs(mesh_outputs(mesh, out, args, ds), record, out)
    if info.get("mesher") == "poisson":
        print(f"Poisson: {info['points']} oriented points, {info['time_extract_s']:.1f} s")
    else:
        print(f"TSDF: voxel {info['voxel_size']:.4g}, {info['blocks']} blocks, {info['time_integrate_s']:.1f} s")
    print_distributed(tasks)
    print(f"wrote {out} ({len(mesh.faces)} faces) and {sidecar(out)}")
    return 0


def method_options(method: Method, args):
    """The options object of ``method`` from the ``reconstruct`` flags."""
    if method == Method.TSDF:
        return DepthFusionOptions(sweep=SweepOptions(planes=args.planes), fuse=_fuse_options(args))
    if method == Method.PATCHMATCH:
        fuse = ConsistentFuseOptions(mesher=args.mesher, voxel_size=args.voxel_size)
        return PatchMatchFusionOptions(fuse=fuse)
    return CarveOptions(resolution=args.resolution)


def cmd_reconstruct(args) -> int:
    from ..pipeline import choose_method, reconstruct

    refuse_existing(args.output, args.overwrite)
    ds = _photos_or_dataset(args)
    method, reason = (Method(args.method), "chosen with --method") if args.method else choose_method(ds)
    refuse_unused(args, args.typed, RECONSTRUCT_OPTION_USERS, method.value)
    print(f"method: {method} ({reason})")
    res, _ = reconstruct(
        ds,
        args.output,
        method=method,
        options=method_options(method, args),
        texture=args.texture,
        overwrite=args.overwrite,
        progress=not args.quiet,
        command=command_line(),
        up=None if args.up == "auto" else args.up,
        decimate_to=args.decimate,
        recenter=args.recenter,
        dataset_label=str(args.dataset),
        client=args.scheduler,
    )
    print_distributed(res.distributed)
    m = res.metrics
    bits = [f"{method.value:16s}", f"{res.timings.get('total', 0):6.1f} s"]
    if "accuracy" in m:
        bits += [f"accuracy {m['accuracy']:.4f}", f"completeness {m['completeness']:.1%}"]
    if "silhouette_iou" in m:
        bits.append(f"silhouette IoU {m['silhouette_iou']:.4f}")
    print("  ".join(bits))
    textured = " (untextured), mesh_textured.glb" if args.texture else ""
    print(f"wrote {args.output}/mesh.ply, mesh.glb{textured}, report.html, run.json")
    return 0


def _photos_or_dataset(args):
    """The dataset; for a folder of plain photos, structure from motion first (workspace ``<output>_sfm``)."""
    from ..sfm import is_photo_folder, sfm_dataset

    if not is_photo_folder(args.dataset):
        return load_dataset(args)
    workspace = args.output.with_name(args.output.name + "_sfm")
    print(f"{args.dataset}: plain photos without calibration: structure from motion first, into {workspace}/")
    ds, report = sfm_dataset(
        args.dataset, workspace, masks=args.masks, overwrite=args.overwrite, progress=not args.quiet
    )
    if args.quiet:  # otherwise run_sfm has printed the summary as its last line
        print(f"structure from motion: {report.summary()}")
    if args.bbox is not None:
        ds.set_bbox((args.bbox[:3], args.bbox[3:]), "given")
    return ds


def cmd_demo(args) -> int:
    from ..demo import run_demo

    run_demo(
        args.output,
        scene=args.scene,
        progress=not args.quiet,
        overrides=parse_set(args.set),
        resolution=args.resolution,
        planes=args.planes,
        command=command_line(),
    )
    return 0


def _depth_parser(sub) -> None:
    help = "depth map of every view: plane sweep or PatchMatch"
    with command(sub, "depth", help, cmd_depth, epilog=EPILOG_DEPTH, dataset=True) as s:
        output_args(s, "output depth folder")
        s.add_argument("--method", choices=DEPTH_METHODS, default="sweep", help="plane sweep (default) or patchmatch")
        s.add_argument("--planes", type=positive_int, help="sweep: planes, uniform in inverse depth (128)")
        s.add_argument("--neighbors", type=positive_int, help="neighbour views per reference (4)")
        s.add_argument("--cost", choices=tuple(COSTS), help="sweep: matching cost (sad)")
        s.add_argument("--window", type=positive_int, help="matching window, odd pixels (sweep 5, patchmatch 11)")
        s.add_argument("--iterations", type=positive_int, help="patchmatch: propagation iterations (3)")
        scheduler_args(s)


def _fuse_parser(sub) -> None:
    help = "fusion of a depth folder into a mesh (TSDF; PatchMatch depth: consistent TSDF or Poisson)"
    with command(sub, "fuse", help, cmd_fuse, epilog=EPILOG_DEPTH, dataset=True, mesh=True) as s:
        s.add_argument("depth_dir", type=Path, help="folder written by `mvrecon depth`")
        output_args(s, "mesh file (.ply, .obj, .glb, .gltf, .stl)")
        s.add_argument("--voxel-size", type=positive_float, help="voxel edge in scene units (default box / 256)")
        s.add_argument("--truncation", type=positive_float, help="truncation in scene units (default 4 voxels)")
        s.add_argument(
            "--min-conf",
            type=float,
            help="drop depths with lower confidence (0.1; patchmatch: 0 where masks are reliable, else 0.2)",
        )
        s.add_argument(
            "--min-agree",
            type=int,
            help="neighbour maps that must agree (2; patchmatch depth: fewer where fewer views can see the point)",
        )
        s.add_argument("--mesher", choices=MESHERS, default="tsdf", help="patchmatch depth: TSDF (default) or Poisson")
        scheduler_args(s)


def _reconstruct_parser(sub) -> None:
    help = "full pipeline: mesh.ply, mesh.glb, report.html"
    dataset = DATASET_HELP[:-1] + "), or a folder of plain photos (structure from motion runs first)"
    with command(sub, "reconstruct", help, cmd_reconstruct, epilog=EPILOG_RECON, dataset=dataset, mesh=True) as s:
        output_args(s, "output folder")
        s.add_argument("--method", choices=tuple(REGISTRY), help="default: chosen from the data (printed)")
        s.add_argument("--resolution", type=positive_int, default=128, help="carving: voxels along the longest side")
        s.add_argument("--voxel-size", type=positive_float, help="TSDF voxel edge in scene units (default box / 256)")
        s.add_argument("--planes", type=positive_int, default=128, help="plane-sweep planes (128)")
        s.add_argument("--mesher", choices=MESHERS, default="tsdf", help="patchmatch: TSDF (default) or Poisson")
        s.add_argument("--texture", action="store_true", help="also write mesh_textured.glb (a texture atlas)")
        scheduler_args(s)


def _carve_parser(sub) -> None:
    help = "visual hull, voxel coloring or space carving to a mesh"
    with command(sub, "carve", help, cmd_carve, epilog=EPILOG_CARVE, dataset=True, mesh=True) as s:
        s.add_argument("--method", default="silhouette", choices=CARVE_METHODS, help="default silhouette")
        s.add_argument("--resolution", type=positive_int, default=128, help="voxels along the longest box side")
        output_args(s, "mesh file (.ply, .obj, .glb, .gltf, .stl)")
        s.add_argument("--voxels", type=Path, help="also write the voxel grid (.npz, or .ply point cloud)")
        s.add_argument("--measure", choices=("robust", "between", "std"), help="photo-consistency measure")
        s.add_argument("--threshold", type=positive_float, help="photo-consistency threshold (colour 0..1 at mid-grey)")


def _demo_parser(sub) -> None:
    epilog = "example:\n  mvrecon demo -o demo_out   # replaces demo_out/ (its own folder)\n"
    with command(sub, "demo", "the main job on the embedded default scene", cmd_demo, epilog=epilog) as s:
        s.add_argument("-o", "--output", type=Path, default=Path("demo_out"), help="output folder (demo_out)")
        s.add_argument("--scene", default="dimple-box", help="scene to render (dimple-box)")
        s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene spec value")
        s.add_argument("--resolution", type=positive_int, default=128, help="carving resolution (128)")
        s.add_argument("--planes", type=positive_int, default=96, help="plane-sweep planes (96)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the reconstruction commands to the ``mvrecon`` sub-parsers."""
    _depth_parser(sub)
    _fuse_parser(sub)
    _reconstruct_parser(sub)
    _demo_parser(sub)
    _carve_parser(sub)
