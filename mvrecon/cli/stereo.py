"""``mvrecon stereo`` (disparity of a rectified pair, or of two calibrated views) and ``mvrecon evaluate``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import atomic_paths, check_writable, write_text
from ..io.images import read_image, write_image, write_pfm
from ..provenance import run_record, sidecar, write_run
from .parser import command, output_args, positive_float, positive_int, refuse_unused

EPILOG_STEREO = """examples:
  mvrecon stereo teddy/im2.png teddy/im6.png --max-disp 64 --method sgm --fill-holes -o teddy.pfm
      # also writes teddy.png (colour map)
  mvrecon stereo im0.png im1.png --max-disp 128 --calib calib.txt -o d.pfm --depth z.pfm --points cloud.ply
  mvrecon stereo cones/im2.png cones/im6.png --max-disp 64 --method bp --fill-holes -o cones.pfm
      # global optimisers: bp (belief propagation), graphcut (alpha-expansion), cooperative
"""

#: ``stereo`` flags and the methods that use them (typed for another method: refused).
STEREO_OPTION_USERS = {
    "paths": ("sgm",),
    "curvature": ("bm", "sgm"),
    "iterations": ("bp", "graphcut", "cooperative"),
    "P1": ("sgm", "bp", "graphcut"),
    "P2": ("sgm", "bp", "graphcut"),
}


def _match_options(args) -> dict:
    """Keyword arguments of :func:`mvrecon.stereo.match` from the ``stereo`` command's flags."""
    opts = dict(fill_holes=args.fill_holes, cost=args.cost, window=args.window, aggregation=args.aggregation)
    for dest in STEREO_OPTION_USERS:
        if args.method in STEREO_OPTION_USERS[dest]:
            opts[dest] = getattr(args, dest)
    return opts


def _outputs(args) -> tuple[Path, Path]:
    """Check every output name up front: none exists (without --overwrite), none collides with another."""
    out = check_writable(args.output, args.overwrite)
    png = out.with_suffix(".png")
    if png.resolve() == out.resolve():
        raise InputError(f"{out}: the colour map is written to {png.name}; name the disparity *.pfm")
    check_writable(png, args.overwrite)
    names = {out.resolve(), png.resolve()}
    for extra in (args.depth, args.points):
        if extra is not None:
            check_writable(extra, args.overwrite)
            if extra.resolve() in names:
                raise InputError(f"{extra}: the same file as another output of this command; give another name")
            names.add(extra.resolve())
    return out, png


def _colour_map(disp: np.ndarray, max_disp: int) -> np.ndarray:
    from ..report import colormap

    return colormap(np.where(np.isfinite(disp), disp, np.nan), 0, max_disp)[0]


def _write_points(path: Path, pts: np.ndarray, cols: np.ndarray) -> None:
    import trimesh

    trimesh.PointCloud(pts, colors=cols).export(path, file_type="ply")


def _publish(args, out: Path, png: Path, disp: np.ndarray, depth, points, record: dict) -> None:
    """Write the disparity, its colour map, the optional depth and points, and run.json: all or nothing."""
    extras = [(args.depth, depth), (args.points, points)]
    extras = [(path, data) for path, data in extras if path is not None]
    with atomic_paths([out, png, *(p for p, _ in extras), sidecar(out)]) as tmps:
        write_pfm(tmps[0], disp)
        write_image(tmps[1], _colour_map(disp, args.max_disp))
        for tmp, (path, data) in zip(tmps[2:-1], extras, strict=True):
            if path == args.depth:
                write_pfm(tmp, data)
            else:
                _write_points(tmp, *data)
        write_run(tmps[-1], record)
    print(f"wrote {out} (disparity, inf = invalid) and {png} (colour map 0..{args.max_disp})")
    for path, data in extras:
        what = "depth, 0 = none" if path == args.depth else f"{len(data[0])} points"
        print(f"wrote {path} ({what})")


def cmd_stereo(args) -> int:
    from ..camera import Camera
    from ..io.middlebury import read_calib
    from ..stereo import depth_from_disparity, disparity_points, match

    refuse_unused(args, args.typed, STEREO_OPTION_USERS, args.method)
    out, png = _outputs(args)
    if args.pair:
        return _stereo_pair(args, out, png)
    if args.left is None or args.right is None:
        raise InputError("give LEFT and RIGHT images, or --pair DATASET VIEW_A VIEW_B")
    if (args.depth or args.points) and not args.calib:
        raise InputError("--depth and --points need --calib (Middlebury 2014 calib.txt) or --pair")
    cal = read_calib(args.calib) if args.calib else None
    left, right = read_image(args.left), read_image(args.right)
    if left.shape != right.shape:
        raise InputError(
            f"{args.left} is {left.shape[1]}x{left.shape[0]} but {args.right} is "
            f"{right.shape[1]}x{right.shape[0]}; a rectified pair has equal sizes"
        )
    t = time.perf_counter()
    disp = match(left, right, args.max_disp, args.method, **_match_options(args))
    dt = time.perf_counter() - t
    depth = points = None
    if cal is not None and args.depth:
        depth = depth_from_disparity(disp, cal["K"][0, 0], cal["baseline"], cal["doffs"])
    if cal is not None and args.points:
        cam = Camera(cal["K"], np.eye(3), np.zeros(3), left.shape[1], left.shape[0])
        points = disparity_points(disp, cam, cal["baseline"], left, cal["doffs"])
    valid = float(np.isfinite(disp).mean())
    print(f"{args.method}: {left.shape[1]}x{left.shape[0]}, {args.max_disp} disparities, {dt:.2f} s, {valid:.1%} valid")
    record = run_record(None, _match_options(args), timings_s={"match": dt}, valid=valid)
    _publish(args, out, png, disp, depth, points, record)
    return 0


def _stereo_pair(args, out: Path, png: Path) -> int:
    """``stereo --pair``: rectify two calibrated views of a dataset, match, and write disparity, depth, points."""
    from ..io import load
    from ..stereo import disparity_points, match
    from ..stereo.rectify import depth_in_view, rectified_pair

    if args.calib or args.left or args.right:
        raise InputError("--pair takes the cameras from the dataset: give no LEFT/RIGHT images and no --calib")
    root, a, b = args.pair
    ds = load(root)
    va = ds.views[ds.view_index(int(a) if a.isdigit() else a)]
    vb = ds.views[ds.view_index(int(b) if b.isdigit() else b)]
    L, R, rect = rectified_pair(va, vb)
    t = time.perf_counter()
    disp = match(L, R, args.max_disp, args.method, **_match_options(args))
    dt = time.perf_counter() - t
    pts, cols = disparity_points(disp, rect.left, rect.baseline, L)
    print(f"{args.method}: rectified {va.name} / {vb.name} (baseline {rect.baseline:.4g}), {dt:.2f} s")
    record = run_record(None, _match_options(args), timings_s={"match": dt}, baseline=rect.baseline)
    depth = depth_in_view(pts, va.camera) if args.depth else None
    _publish(args, out, png, disp, depth, (pts, cols) if args.points else None, record)
    return 0


def cmd_evaluate(args) -> int:
    import json

    from ..evaluate.stereo import read_ground_truth, stereo_metrics

    res = args.result
    suffix = res.suffix.lower()
    kind = args.kind or ("mesh" if suffix in (".ply", ".obj", ".glb", ".stl", ".off") else "disparity")
    if args.json:
        check_writable(args.json, args.overwrite)
    if kind == "mesh":
        from ..evaluate.surface import surface_metrics
        from ..io.mesh import load_mesh

        recon, truth = load_mesh(res), load_mesh(args.truth)
        if args.dataset is None:
            metrics = surface_metrics(recon, truth, threshold=args.threshold)
        else:
            from ..io import load

            ds = load(args.dataset)
            lo, hi = (np.asarray(b, float) for b in ds.bbox)
            for name, path, m in (("mesh", res, recon), ("ground truth", args.truth, truth)):
                if not np.all((m.vertices >= lo) & (m.vertices <= hi), axis=1).any():
                    raise InputError(
                        f"{path}: no part of the {name} lies inside {args.dataset}'s box; give it in the dataset's "
                        "frame (mesh.ply, not a Y-up or recentred GLB) or drop --dataset"
                    )
            # as bench_mvs, bench_methods and the report score: what the cameras could reconstruct
            metrics = surface_metrics(recon, truth, ds.views, threshold=args.threshold, region=ds.bbox)
            n = len(ds.views)
            print(f"scored inside {args.dataset}'s box, completeness over the truth seen by 2+ of its {n} views")
    else:
        if args.dataset is not None:
            raise InputError(f"--dataset {args.dataset}: for meshes only ({res} is read as a {kind}); drop --dataset")
        from ..io.images import read_depth, read_pfm

        est = read_pfm(res) if suffix == ".pfm" else read_depth(res)
        gt = read_ground_truth(args.truth, args.scale)
        if kind == "depth":
            from ..evaluate.depth import depth_metrics

            metrics = depth_metrics(est, gt)
        else:
            metrics = stereo_metrics(est, gt)
    width = max(len(k) for k in metrics)
    for k, v in metrics.items():
        print(f"{k:{width}s}  {v:.4f}" if isinstance(v, float) else f"{k:{width}s}  {v}")
    if args.json:
        doc = {"result": str(res), "truth": str(args.truth), "kind": kind, "metrics": metrics}
        if args.dataset is not None:
            doc["dataset"] = str(args.dataset)
        write_text(args.json, json.dumps(doc, indent=1), overwrite=args.overwrite)
        print(f"wrote {args.json}")
    return 0


def _stereo_parser(sub) -> None:
    with command(sub, "stereo", "two-view disparity of a rectified pair", cmd_stereo, epilog=EPILOG_STEREO) as s:
        _stereo_options(s)


def _stereo_options(s) -> None:
    from ..stereo.cost import COSTS
    from ..stereo.match import AGGREGATIONS, METHODS

    s.add_argument("left", type=Path, nargs="?", help="left image of a rectified pair")
    s.add_argument("right", type=Path, nargs="?", help="right image")
    s.add_argument(
        "--pair",
        nargs=3,
        metavar=("DATASET", "VIEW_A", "VIEW_B"),
        help="instead of images: two calibrated views of a dataset (index or name), rectified first",
    )
    s.add_argument("--max-disp", type=positive_int, required=True, help="disparities searched: 0 .. D-1")
    s.add_argument("--method", choices=METHODS, default="sgm", help=f"{', '.join(METHODS)} (default sgm)")
    s.add_argument("--cost", choices=COSTS, help="matching cost (default per method)")
    s.add_argument("--fill-holes", action="store_true", help="dense output (background-favouring fill)")
    s.add_argument(
        "--window",
        type=positive_int,
        help="aggregation window side, odd, <= 15 (bm 9; dp, sgm, cooperative 3; bp, graphcut 1)",
    )
    s.add_argument("--paths", type=int, choices=(8, 16), default=8, help="SGM paths (default 8)")
    s.add_argument(
        "--iterations", type=positive_int, help="bp: rounds per pyramid level (7); graphcut: cycles (2); cooperative: 8"
    )
    s.add_argument("--P1", type=positive_float, help="sgm: small-change penalty; bp, graphcut: slope (cost units)")
    s.add_argument("--P2", type=positive_float, help="sgm: large-change penalty; bp, graphcut: truncation (cost units)")
    s.add_argument(
        "--aggregation",
        choices=AGGREGATIONS,
        default="box",
        help="box (default), shiftable (best window containing the pixel) or guided (edge-aware filter)",
    )
    s.add_argument(
        "--curvature", type=float, default=0.0, help="bm, sgm: reject flat cost minima below this share of the scale"
    )
    output_args(s, "disparity PFM (inf = invalid); a colour PNG is written beside it")
    s.add_argument("--calib", type=Path, help="Middlebury 2014 calib.txt (cam0, doffs, baseline)")
    s.add_argument("--depth", type=Path, help="also write depth (PFM) from --calib")
    s.add_argument("--points", type=Path, help="also write a coloured point cloud (PLY) from --calib")


def _evaluate_parser(sub) -> None:
    epilog = (
        "examples:\n  mvrecon evaluate teddy.pfm ../shared/datasets/middlebury-stereo/teddy/disp2.png"
        " --scale 4\n  mvrecon evaluate out/mesh.ply scene/ground_truth/mesh.ply --json m.json\n"
        "  mvrecon evaluate out/mesh.ply scene/ground_truth/mesh.ply --dataset scene   # as the benchmarks score\n"
    )
    help = "score a disparity map, depth map or mesh against ground truth"
    with command(sub, "evaluate", help, cmd_evaluate, epilog=epilog) as s:
        s.add_argument("result", type=Path, help="disparity (.pfm), depth (.pfm/.npy) or mesh (.ply/.obj/.glb/.stl)")
        s.add_argument("truth", type=Path, help="ground truth: disparity (.pfm/.png/.pgm) or mesh")
        s.add_argument("--kind", choices=("disparity", "depth", "mesh"), help="default from the file extension")
        s.add_argument(
            "--scale",
            type=positive_float,
            help="ground-truth disparity scale (2001 nine-view sets: 8, Tsukuba: 16, 2003 quarter size: 4)",
        )
        s.add_argument("--threshold", type=positive_float, help="mesh completeness distance (default 1.25 %% of size)")
        s.add_argument(
            "--dataset",
            type=Path,
            help="mesh: score only inside this dataset's box, completeness over the truth seen by 2+ of its views",
        )
        s.add_argument("--json", type=Path, help="also write the metrics as JSON")
        s.add_argument("--overwrite", action="store_true", help="replace an existing JSON")


def register(sub) -> None:
    """Add ``stereo`` and ``evaluate`` to the ``mvrecon`` sub-parsers."""
    _stereo_parser(sub)
    _evaluate_parser(sub)
