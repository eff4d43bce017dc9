"""Reconstruction commands of the CLI (carve, ...)."""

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


def add_commands(sub, dataset_args, common_args) -> None:
    """Register the reconstruction commands on the ``mvrecon`` sub-parser."""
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
