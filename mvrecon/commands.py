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
    from .io.mesh import save_mesh

    out = check_writable(args.output, args.overwrite)
    if args.voxels:
        check_writable(args.voxels, args.overwrite)
    ds = load_dataset(args)
    t = time.perf_counter()
    grid = carve_grid(
        ds, args.method, args.resolution, measure=args.measure, threshold=args.threshold, progress=not args.quiet
    )
    mesh = grid.to_mesh()
    save_mesh(mesh, out, overwrite=args.overwrite)
    print(
        f"{args.method}: {grid.shape[0]}x{grid.shape[1]}x{grid.shape[2]} voxels of {grid.size:.4g}, "
        f"{grid.occupancy.sum()} occupied, {time.perf_counter() - t:.1f} s"
    )
    print(f"wrote {out} ({len(mesh.faces)} faces)")
    if args.voxels:
        grid.save(args.voxels, overwrite=args.overwrite)
        print(f"wrote {args.voxels}")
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
    print(f"plane sweep: {len(ds)} views, {args.planes} planes, {res.seconds:.1f} s")
    print(f"wrote {out}/ ({len(ds)} depth maps, confidences, depth.json)")
    return 0


def cmd_fuse(args) -> int:
    from .cli import load_dataset
    from .io.atomic import check_writable
    from .io.mesh import save_mesh
    from .pipeline import fuse, read_depths

    out = check_writable(args.output, args.overwrite)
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
    save_mesh(mesh, out, overwrite=args.overwrite)
    print(f"TSDF: voxel {info['voxel_size']:.4g}, {info['blocks']} blocks, {info['time_integrate_s']:.1f} s")
    print(f"wrote {out} ({len(mesh.faces)} faces)")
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
    )
    print(f"method: {res['method']} ({res['reason']})")
    _print_metrics(res["method"], res)
    print(f"wrote {res['out']}/mesh.ply, mesh.glb, report.html, run.json")
    return 0


def add_commands(sub, dataset_args, common_args) -> None:
    """Register the reconstruction commands on the ``mvrecon`` sub-parser."""
    from .stereo.plane_sweep import COSTS

    s = sub.add_parser(
        "depth",
        help="plane-sweep depth map of every view",
        epilog=EPILOG_DEPTH,
        formatter_class=argparse.RawDescriptionHelpFormatter,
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
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dataset_args(s)
    s.add_argument("depth_dir", type=Path, help="folder written by `mvrecon depth`")
    s.add_argument("-o", "--output", required=True, type=Path, help="mesh file (.ply, .obj, .glb, .stl)")
    s.add_argument("--voxel-size", type=positive_float, help="voxel edge in scene units (default box / 256)")
    s.add_argument("--truncation", type=positive_float, help="truncation in scene units (default 4 voxels)")
    s.add_argument("--min-conf", type=float, default=0.1, help="drop depths with lower confidence (0.1)")
    s.add_argument("--min-agree", type=int, default=2, help="neighbour maps that must agree (2)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output")
    common_args(s)
    s.set_defaults(func=cmd_fuse)

    s = sub.add_parser(
        "reconstruct",
        help="full pipeline: mesh.ply, mesh.glb, report.html",
        epilog=EPILOG_RECON,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dataset_args(s)
    s.add_argument("-o", "--output", required=True, type=Path, help="output folder")
    s.add_argument("--method", choices=("tsdf", *CARVE_METHODS), help="default: chosen from the data (printed)")
    s.add_argument("--resolution", type=positive_int, default=128, help="carving: voxels along the longest side")
    s.add_argument("--voxel-size", type=positive_float, help="TSDF voxel edge in scene units (default box / 256)")
    s.add_argument("--planes", type=positive_int, default=128, help="plane-sweep planes (128)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    common_args(s)
    s.set_defaults(func=cmd_reconstruct)

    s = sub.add_parser(
        "demo",
        help="the main job on the embedded default scene",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example:\n  mvrecon demo -o demo_out   # replaces demo_out/ (its own folder)\n",
    )
    s.add_argument("-o", "--output", type=Path, default=Path("demo_out"), help="output folder (demo_out)")
    s.add_argument("--scene", default="dimple-box", help="scene to render (dimple-box)")
    common_args(s)
    s.set_defaults(func=cmd_demo)
    s = sub.add_parser(
        "carve",
        help="visual hull, voxel coloring or space carving to a mesh",
        epilog=EPILOG_CARVE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    dataset_args(s)
    s.add_argument("--method", default="silhouette", choices=CARVE_METHODS, help="carving method (default silhouette)")
    s.add_argument("--resolution", type=positive_int, default=128, help="voxels along the longest box side")
    s.add_argument("-o", "--output", required=True, type=Path, help="mesh file (.ply, .obj, .glb, .stl)")
    s.add_argument("--voxels", type=Path, help="also write the voxel grid (.npz, or .ply point cloud)")
    s.add_argument("--measure", choices=("robust", "between", "std"), help="photo-consistency measure")
    s.add_argument("--threshold", type=positive_float, help="photo-consistency threshold (colour std, 0..1)")
    s.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    common_args(s)
    s.set_defaults(func=cmd_carve)


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.output, scene=args.scene, progress=not args.quiet)
    return 0
