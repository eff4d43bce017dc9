"""Reconstruction commands of the CLI: carve, depth, fuse, reconstruct, demo."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .errors import InputError

CARVE_METHODS = ("silhouette", "voxel-coloring", "space-carving")

EPILOG_CARVE = """examples:
  mvrecon carve ../shared/datasets/middlebury-mvs/dinoSparseRing --resolution 256 -o dino.ply
  mvrecon carve scene_dir --method space-carving --resolution 128 -o carved.glb --voxels carved.npz
"""


def positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {v}")
    return v


def positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {s!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {v}")
    return v


def mesh_args(p: argparse.ArgumentParser) -> None:
    """Options of the commands that write meshes."""
    p.add_argument("--up", default="auto", help="GLB up axis: auto (from the cameras), z, y, keep (default auto)")
    p.add_argument("--recenter", action="store_true", help="GLB: move the mesh centre to the origin")
    p.add_argument("--decimate", type=positive_int, metavar="FACES", help="simplify to about this many faces")


def export_mesh(mesh, path: Path, args, ds, overwrite: bool) -> Path:
    """Write a mesh with the CLI's --up / --recenter / --decimate options."""
    from .io.mesh import decimate, save_mesh

    if getattr(args, "decimate", None):
        mesh = decimate(mesh, args.decimate)
    up = getattr(args, "up", "auto")
    if up not in ("auto", "z", "y", "keep"):
        raise InputError(f"--up must be auto, z, y or keep (got {up!r})")
    return save_mesh(
        mesh, path, overwrite=overwrite, up=ds.up if up == "auto" else up, recenter=getattr(args, "recenter", False)
    )


def write_run(path: Path, args, **info) -> Path:
    """``run.json`` of a command: the command line, every option, versions, and what the command measured."""
    import json
    import sys

    from .io.atomic import write_text
    from .pipeline import versions

    opts = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "func"}
    doc = {"command": ["mvrecon", *sys.argv[1:]], "options": opts, "versions": versions(), **info}
    return write_text(path, json.dumps(doc, indent=1, default=float))


def carve_grid(
    ds,
    method: str,
    resolution: int,
    *,
    measure: str | None = None,
    threshold: float | None = None,
    progress: bool = True,
):
    """Run one carving method by its CLI name."""
    from .carving import space_carving, visual_hull, voxel_coloring

    if method not in CARVE_METHODS:
        raise InputError(f"unknown carving method {method!r}; choose one of {', '.join(CARVE_METHODS)}")
    if method == "silhouette":
        return visual_hull(ds, resolution, progress=progress)
    kw = {"progress": progress, "threshold": threshold}
    if measure:
        kw["measure"] = measure
    fn = voxel_coloring if method == "voxel-coloring" else space_carving
    return fn(ds, resolution, **kw)


def cmd_carve(args) -> int:
    from .cli import load_dataset
    from .io.atomic import check_writable
    from .io.mesh import MESH_FORMATS

    out = check_writable(args.output, args.overwrite)
    if out.suffix.lower() not in MESH_FORMATS:
        raise InputError(f"{out}: unknown mesh format {out.suffix!r}; use one of {', '.join(MESH_FORMATS)}")
    if args.voxels:
        check_writable(args.voxels, args.overwrite)
        if args.voxels.suffix.lower() not in (".npz", ".ply"):
            raise InputError(f"{args.voxels}: voxel grids are saved as .npz or .ply")
    ds = load_dataset(args)
    t = time.perf_counter()
    grid = carve_grid(
        ds, args.method, args.resolution, measure=args.measure, threshold=args.threshold, progress=not args.quiet
    )
    mesh = grid.to_mesh()
    export_mesh(mesh, out, args, ds, args.overwrite)
    print(
        f"{args.method}: {grid.shape[0]}x{grid.shape[1]}x{grid.shape[2]} voxels of {grid.size:.4g}, "
        f"{grid.occupancy.sum()} occupied, {time.perf_counter() - t:.1f} s"
    )
    print(f"wrote {out} ({len(mesh.faces)} faces)")
    if args.voxels:
        grid.save(args.voxels, overwrite=args.overwrite)
        print(f"wrote {args.voxels}")
    run = write_run(out.with_name(out.name + ".run.json"), args, info=grid.info, faces=len(mesh.faces))
    print(f"wrote {run}")
    return 0


EPILOG_DEPTH = """examples:
  mvrecon depth scene_dir -o scene_depth --planes 128
  mvrecon fuse scene_dir scene_depth -o fused.ply --voxel-size 0.005
"""

EPILOG_RECON = """examples:
  mvrecon reconstruct scene_dir -o out/            # method chosen from the data (printed)
  mvrecon reconstruct ../shared/datasets/middlebury-mvs/dinoSparseRing -o dino/
  mvrecon reconstruct ../shared/datasets/rgbd-7scenes -o office/ --voxel-size 0.01
"""


def cmd_depth(args) -> int:
    from .cli import load_dataset
    from .pipeline import compute_depths, write_depths

    if args.output.exists() and not args.overwrite:
        raise InputError(f"{args.output} exists; pass --overwrite to replace it")
    ds = load_dataset(args)
    res = compute_depths(
        ds, planes=args.planes, neighbors=args.neighbors, cost=args.cost, window=args.window, progress=not args.quiet
    )
    out = write_depths(ds, res, args.output, overwrite=args.overwrite)
    write_run(out / "run.json", args, timings_s={"plane sweep": res.seconds})
    print(f"plane sweep: {len(ds)} views, {args.planes} planes, {res.seconds:.1f} s")
    print(f"wrote {out}/ ({len(ds)} depth maps, confidences, depth.json)")
    return 0


def cmd_fuse(args) -> int:
    from .cli import load_dataset
    from .io.atomic import check_writable
    from .io.mesh import MESH_FORMATS
    from .pipeline import fuse, read_depths

    out = check_writable(args.output, args.overwrite)
    if out.suffix.lower() not in MESH_FORMATS:
        raise InputError(f"{out}: unknown mesh format {out.suffix!r}; use one of {', '.join(MESH_FORMATS)}")
    ds = load_dataset(args)
    depths = read_depths(ds, args.depth_dir)
    mesh, info = fuse(
        ds,
        depths,
        voxel_size=args.voxel_size,
        truncation=args.truncation,
        min_conf=args.min_conf,
        min_agree=args.min_agree,
        progress=not args.quiet,
    )
    export_mesh(mesh, out, args, ds, args.overwrite)
    print(f"TSDF: voxel {info['voxel_size']:.4g}, {info['blocks']} blocks, {info['time_integrate_s']:.1f} s")
    print(f"wrote {out} ({len(mesh.faces)} faces)")
    run = write_run(out.with_name(out.name + ".run.json"), args, info=info, faces=len(mesh.faces))
    print(f"wrote {run}")
    return 0


def _print_metrics(name: str, res: dict) -> None:
    m = res["metrics"]
    bits = [f"{name:16s}", f"{res['timings'].get('total', 0):6.1f} s"]
    if "accuracy" in m:
        bits += [f"accuracy {m['accuracy']:.4f}", f"completeness {m['completeness']:.1%}"]
    if "silhouette_iou" in m:
        bits.append(f"silhouette IoU {m['silhouette_iou']:.4f}")
    print("  ".join(bits))


def cmd_reconstruct(args) -> int:
    import sys

    from .cli import load_dataset
    from .pipeline import reconstruct

    ds = load_dataset(args)
    res = reconstruct(
        ds,
        args.output,
        method=args.method,
        resolution=args.resolution,
        voxel_size=args.voxel_size,
        planes=args.planes,
        overwrite=args.overwrite,
        progress=not args.quiet,
        command=["mvrecon", *sys.argv[1:]],
        up=None if args.up == "auto" else args.up,
        decimate_to=args.decimate,
        recenter=args.recenter,
    )
    print(f"method: {res['method']} ({res['reason']})")
    _print_metrics(res["method"], res)
    print(f"wrote {res['out']}/mesh.ply, mesh.glb, report.html, run.json")
    return 0


def add_commands(sub, dataset_args, common_args) -> None:
    """Register the reconstruction commands on the ``mvrecon`` sub-parser."""
    from .mvs.plane_sweep import COSTS

    s = sub.add_parser(
        "depth",
        help="plane-sweep depth map of every view",
        epilog=EPILOG_DEPTH,
    )
    dataset_args(s)
    s.add_argument("-o", "--output", required=True, type=Path, help="output depth folder")
    s.add_argument("--planes", type=positive_int, default=128, help="planes, uniform in inverse depth (128)")
    s.add_argument("--neighbors", type=positive_int, default=4, help="neighbour views per reference (4)")
    s.add_argument("--cost", choices=tuple(COSTS), default="sad", help="matching cost (sad)")
    s.add_argument("--window", type=positive_int, default=5, help="aggregation window, odd pixels (5)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    common_args(s)
    s.set_defaults(func=cmd_depth)

    s = sub.add_parser(
        "fuse",
        help="TSDF fusion of a depth folder into a mesh",
        epilog=EPILOG_DEPTH,
    )
    dataset_args(s)
    s.add_argument("depth_dir", type=Path, help="folder written by `mvrecon depth`")
    s.add_argument("-o", "--output", required=True, type=Path, help="mesh file (.ply, .obj, .glb, .stl)")
    s.add_argument("--voxel-size", type=positive_float, help="voxel edge in scene units (default box / 256)")
    s.add_argument("--truncation", type=positive_float, help="truncation in scene units (default 4 voxels)")
    s.add_argument("--min-conf", type=float, default=0.1, help="drop depths with lower confidence (0.1)")
    s.add_argument("--min-agree", type=int, default=2, help="neighbour maps that must agree (2)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output")
    mesh_args(s)
    common_args(s)
    s.set_defaults(func=cmd_fuse)

    s = sub.add_parser(
        "reconstruct",
        help="full pipeline: mesh.ply, mesh.glb, report.html",
        epilog=EPILOG_RECON,
    )
    dataset_args(s)
    s.add_argument("-o", "--output", required=True, type=Path, help="output folder")
    s.add_argument("--method", choices=("tsdf", *CARVE_METHODS), help="default: chosen from the data (printed)")
    s.add_argument("--resolution", type=positive_int, default=128, help="carving: voxels along the longest side")
    s.add_argument("--voxel-size", type=positive_float, help="TSDF voxel edge in scene units (default box / 256)")
    s.add_argument("--planes", type=positive_int, default=128, help="plane-sweep planes (128)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    mesh_args(s)
    common_args(s)
    s.set_defaults(func=cmd_reconstruct)

    s = sub.add_parser(
        "demo",
        help="the main job on the embedded default scene",
        epilog="example:\n  mvrecon demo -o demo_out   # replaces demo_out/ (its own folder)\n",
    )
    s.add_argument("-o", "--output", type=Path, default=Path("demo_out"), help="output folder (demo_out)")
    s.add_argument("--scene", default="dimple-box", help="scene to render (dimple-box)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene spec value (smaller runs)")
    s.add_argument("--resolution", type=positive_int, default=128, help="carving resolution (128)")
    s.add_argument("--planes", type=positive_int, default=96, help="plane-sweep planes (96)")
    common_args(s)
    s.set_defaults(func=cmd_demo)

    add_stereo_commands(sub, common_args)
    s = sub.add_parser(
        "carve",
        help="visual hull, voxel coloring or space carving to a mesh",
        epilog=EPILOG_CARVE,
    )
    dataset_args(s)
    s.add_argument("--method", default="silhouette", choices=CARVE_METHODS, help="carving method (default silhouette)")
    s.add_argument("--resolution", type=positive_int, default=128, help="voxels along the longest box side")
    s.add_argument("-o", "--output", required=True, type=Path, help="mesh file (.ply, .obj, .glb, .stl)")
    s.add_argument("--voxels", type=Path, help="also write the voxel grid (.npz, or .ply point cloud)")
    s.add_argument("--measure", choices=("robust", "between", "std"), help="photo-consistency measure")
    s.add_argument("--threshold", type=positive_float, help="photo-consistency threshold (colour std, 0..1)")
    s.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    mesh_args(s)
    common_args(s)
    s.set_defaults(func=cmd_carve)


def cmd_demo(args) -> int:
    from .cli import _parse_set
    from .demo import run_demo

    run_demo(
        args.output,
        scene=args.scene,
        progress=not args.quiet,
        overrides=_parse_set(args.set),
        resolution=args.resolution,
        planes=args.planes,
    )
    return 0


EPILOG_STEREO = """examples:
  mvrecon stereo teddy/im2.png teddy/im6.png --max-disp 64 --method sgm --fill-holes -o teddy.pfm
      # also writes teddy.png (colour map)
  mvrecon stereo im0.png im1.png --max-disp 128 --calib calib.txt -o d.pfm --depth z.pfm --points cloud.ply
"""


def read_calib(path: Path) -> dict:
    """Middlebury 2014 ``calib.txt``: ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``doffs``, ``baseline`` (mm)."""
    import re

    import numpy as np

    from .errors import DatasetError

    try:
        text = Path(path).read_text()
    except OSError as e:
        raise DatasetError(f"{path}: cannot read calibration ({e.strerror})") from None
    vals = {}
    for line in text.splitlines():
        key, sep, val = line.partition("=")
        if sep:
            vals[key.strip()] = val.strip()
    try:
        nums = [float(x) for x in re.findall(r"[-+0-9.eE]+", vals["cam0"])]
        K = np.array(nums[:9]).reshape(3, 3)
        doffs = float(vals.get("doffs", 0))
        baseline = float(vals["baseline"])
    except (KeyError, ValueError, IndexError):
        raise DatasetError(
            f"{path}: expected cam0=[...], doffs=..., baseline=... (Middlebury 2014 calib.txt)"
        ) from None
    return {"K": K, "doffs": doffs, "baseline": baseline}


def _match_options(args: argparse.Namespace) -> dict:
    """Keyword arguments of :func:`mvrecon.stereo.match` from the ``stereo`` command's flags."""
    return dict(
        fill_holes=args.fill_holes,
        cost=args.cost,
        window=args.window,
        paths=args.paths,
        aggregation=args.aggregation,
        curvature=args.curvature,
    )


def cmd_stereo(args) -> int:
    import numpy as np

    from .camera import Camera
    from .io.atomic import check_writable
    from .io.images import read_image, write_image, write_pfm
    from .report import colormap
    from .stereo import depth_from_disparity, disparity_points, match

    out = check_writable(args.output, args.overwrite)
    png = check_writable(out.with_suffix(".png"), args.overwrite)
    for extra in (args.depth, args.points):
        if extra is not None:
            check_writable(extra, args.overwrite)
    if args.pair:
        return _stereo_pair(args, out, png)
    if args.left is None or args.right is None:
        raise InputError("give LEFT and RIGHT images, or --pair DATASET VIEW_A VIEW_B")
    if (args.depth or args.points) and not args.calib:
        raise InputError("--depth and --points need --calib (Middlebury 2014 calib.txt) or --pair")
    left, right = read_image(args.left), read_image(args.right)
    if left.shape != right.shape:
        raise InputError(
            f"{args.left} is {left.shape[1]}x{left.shape[0]} but {args.right} is "
            f"{right.shape[1]}x{right.shape[0]}; a rectified pair has equal sizes"
        )
    t = time.perf_counter()
    disp = match(left, right, args.max_disp, args.method, **_match_options(args))
    dt = time.perf_counter() - t
    write_pfm(out, disp, overwrite=args.overwrite)
    rgb, lo, hi = colormap(np.where(np.isfinite(disp), disp, np.nan), 0, args.max_disp)
    write_image(png, rgb, overwrite=args.overwrite)
    valid = np.isfinite(disp).mean()
    print(f"{args.method}: {left.shape[1]}x{left.shape[0]}, {args.max_disp} disparities, {dt:.2f} s, {valid:.1%} valid")
    print(f"wrote {out} (disparity, inf = invalid) and {png} (colour map 0..{args.max_disp})")
    write_run(out.with_name(out.name + ".run.json"), args, timings_s={"match": dt}, valid=float(valid))
    if args.calib:
        cal = read_calib(args.calib)
        if args.depth:
            z = depth_from_disparity(disp, cal["K"][0, 0], cal["baseline"], cal["doffs"])
            write_pfm(args.depth, z, overwrite=args.overwrite)
            print(f"wrote {args.depth} (depth in the calibration's units, 0 = none)")
        if args.points:
            import trimesh

            from .io.atomic import atomic_path

            cam = Camera(cal["K"], np.eye(3), np.zeros(3), left.shape[1], left.shape[0])
            pts, cols = disparity_points(disp, cam, cal["baseline"], left, cal["doffs"])
            with atomic_path(args.points, args.overwrite) as tmp:
                trimesh.PointCloud(pts, colors=cols).export(tmp, file_type="ply")
            print(f"wrote {args.points} ({len(pts)} points)")
    return 0


def _stereo_pair(args, out: Path, png: Path) -> int:
    """``stereo --pair``: rectify two calibrated views of a dataset, match, and write disparity, depth, points."""
    import numpy as np
    import trimesh

    from .io import load
    from .io.atomic import atomic_path
    from .io.images import write_image, write_pfm
    from .report import colormap
    from .stereo import disparity_points, match
    from .stereo.rectify import depth_in_view, rectified_pair

    root, a, b = args.pair
    ds = load(root)
    va = ds.views[ds.view_index(int(a) if a.isdigit() else a)]
    vb = ds.views[ds.view_index(int(b) if b.isdigit() else b)]
    L, R, rect = rectified_pair(va, vb)
    t = time.perf_counter()
    disp = match(L, R, args.max_disp, args.method, **_match_options(args))
    dt = time.perf_counter() - t
    write_pfm(out, disp, overwrite=args.overwrite)
    write_image(png, colormap(np.where(np.isfinite(disp), disp, np.nan), 0, args.max_disp)[0], overwrite=args.overwrite)
    print(f"{args.method}: rectified {va.name} / {vb.name} (baseline {rect.baseline:.4g}), {dt:.2f} s")
    print(f"wrote {out} (disparity in the rectified left view) and {png}")
    pts, cols = disparity_points(disp, rect.left, rect.baseline, L)
    if args.depth:
        write_pfm(args.depth, depth_in_view(pts, va.camera), overwrite=args.overwrite)
        print(f"wrote {args.depth} (depth of {va.name} in scene units, 0 = none)")
    if args.points:
        with atomic_path(args.points, args.overwrite) as tmp:
            trimesh.PointCloud(pts, colors=cols).export(tmp, file_type="ply")
        print(f"wrote {args.points} ({len(pts)} points, world coordinates)")
    write_run(out.with_name(out.name + ".run.json"), args, timings_s={"match": dt}, baseline=rect.baseline)
    return 0


def cmd_evaluate(args) -> int:
    import json

    import numpy as np

    from .evaluate.stereo import read_ground_truth, stereo_metrics
    from .io.atomic import write_text

    kind = args.kind
    res = args.result
    suffix = res.suffix.lower()
    if kind is None:
        kind = "mesh" if suffix in (".ply", ".obj", ".glb", ".stl", ".off") else "disparity"
    if kind == "mesh":
        from .evaluate.surface import surface_metrics
        from .io.mesh import load_mesh

        metrics = surface_metrics(load_mesh(res), load_mesh(args.truth), threshold=args.threshold)
    else:
        from .io.images import read_depth, read_pfm

        est = read_pfm(res) if suffix == ".pfm" else read_depth(res)
        gt = read_ground_truth(args.truth, args.scale)
        if kind == "depth":
            ok = np.isfinite(gt) & (gt > 0)
            e = np.abs(est - gt)[ok & (est > 0)]
            metrics = {
                "median_abs_error": float(np.median(e)) if e.size else float("nan"),
                "within_1pct": float((e / gt[ok & (est > 0)] < 0.01).mean()) if e.size else 0.0,
                "coverage": float((est[ok] > 0).mean()),
            }
        else:
            metrics = stereo_metrics(est, gt)
    width = max(len(k) for k in metrics)
    for k, v in metrics.items():
        print(f"{k:{width}s}  {v:.4f}" if isinstance(v, float) else f"{k:{width}s}  {v}")
    if args.json:
        write_text(
            args.json,
            json.dumps({"result": str(res), "truth": str(args.truth), "kind": kind, "metrics": metrics}, indent=1),
            overwrite=args.overwrite,
        )
        print(f"wrote {args.json}")
    return 0


def add_stereo_commands(sub, common_args) -> None:
    """The ``stereo`` and ``evaluate`` commands."""
    from .stereo.cost import COSTS
    from .stereo.match import AGGREGATIONS, METHODS

    s = sub.add_parser(
        "stereo",
        help="two-view disparity of a rectified pair",
        epilog=EPILOG_STEREO,
    )
    s.add_argument("left", type=Path, nargs="?", help="left image of a rectified pair")
    s.add_argument("right", type=Path, nargs="?", help="right image")
    s.add_argument(
        "--pair",
        nargs=3,
        metavar=("DATASET", "VIEW_A", "VIEW_B"),
        help="instead of images: two calibrated views of a dataset (index or name), rectified first",
    )
    s.add_argument("--max-disp", type=positive_int, required=True, help="disparities searched: 0 .. D-1")
    s.add_argument("--method", choices=METHODS, default="sgm", help="bm, dp or sgm (default)")
    s.add_argument("--cost", choices=COSTS, help="matching cost (default per method)")
    s.add_argument("--fill-holes", action="store_true", help="dense output (background-favouring fill)")
    s.add_argument("--window", type=positive_int, help="aggregation window side, odd, <= 15 (bm 9, dp/sgm 3)")
    s.add_argument("--paths", type=int, choices=(8, 16), default=8, help="SGM paths (default 8)")
    s.add_argument(
        "--aggregation",
        choices=AGGREGATIONS,
        default="box",
        help="box (default), shiftable (best window containing the pixel) or guided (edge-aware filter)",
    )
    s.add_argument(
        "--curvature", type=float, default=0.0, help="reject flat cost minima below this share of the cost scale"
    )
    s.add_argument("-o", "--output", type=Path, required=True, help="disparity PFM (inf = invalid)")
    s.add_argument("--calib", type=Path, help="Middlebury 2014 calib.txt (cam0, doffs, baseline)")
    s.add_argument("--depth", type=Path, help="also write depth (PFM) from --calib")
    s.add_argument("--points", type=Path, help="also write a coloured point cloud (PLY) from --calib")
    s.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    common_args(s)
    s.set_defaults(func=cmd_stereo)

    s = sub.add_parser(
        "evaluate",
        help="score a disparity map, depth map or mesh against ground truth",
        epilog="examples:\n  mvrecon evaluate teddy.pfm ../shared/datasets/middlebury-stereo/teddy/disp2.png"
        " --scale 4\n  mvrecon evaluate out/mesh.ply scene/ground_truth/mesh.ply --json m.json\n",
    )
    s.add_argument("result", type=Path, help="disparity (.pfm), depth (.pfm/.npy) or mesh (.ply/.obj/.glb/.stl)")
    s.add_argument("truth", type=Path, help="ground truth: disparity (.pfm/.png/.pgm) or mesh")
    s.add_argument("--kind", choices=("disparity", "depth", "mesh"), help="default from the file extension")
    s.add_argument("--scale", type=positive_float, help="ground-truth disparity scale (2001: 8, 2003: 4)")
    s.add_argument("--threshold", type=positive_float, help="mesh completeness distance (default 1.25 %% of size)")
    s.add_argument("--json", type=Path, help="also write the metrics as JSON")
    s.add_argument("--overwrite", action="store_true", help="replace an existing JSON")
    common_args(s)
    s.set_defaults(func=cmd_evaluate)
