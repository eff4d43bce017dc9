#!/usr/bin/env python
"""Visual hull of dinoSparseRing: mvrecon against Open3D ``VoxelGrid.carve_silhouette``, same masks and box.

Open3D is timed on the carving calls only (the dense grid is built before the clock starts);
mvrecon with one and with two numba threads. Then voxel coloring and space carving on the
report seeds of the scene family (:mod:`mvrecon.scenes.family`; never the tuning seeds):
per seed and as median and worst over the seeds, the share of the visual hull's excess
volume removed (also of the excess beyond one voxel of the object's surface: about a third of the
excess lies in voxels the surface cuts, whose footprints see the surface itself and which no
photo-consistency test carves), the share of the object lost, accuracy (90 %) and completeness against
ground truth, and the time. ``--scenes`` adds the project's own dimple-box and wedding-cake.

    .venv/bin/python scripts/bench_carving.py [--data ../shared/datasets] [--repeat 5] [--json out.json]
        [--skip-hull] [--skip-family] [--seeds 100 101 ...] [--family-resolution 96] [--max-rounds N] [--scenes]
        [--scene-resolution 128]
        [--depth-search N] [--depth-step S] [--cross-section 0|1] [--inward-test F]
        [--highlight-margin METHOD=M ...] [--max-angle METHOD=A ...]
        [--spread-factor METHOD=F ...] [--spread-quantile Q] [--calibration-depths D ...]
        [--scene-set [SCENE:]KEY=VALUE ...] [--middlebury]

``--depth-search``, ``--depth-step``, ``--cross-section``, ``--inward-test`` and ``--highlight-margin``
replace ``mvrecon.carving.photo.DEPTH_SEARCH``, ``DEPTH_STEP``, ``CROSS_SECTION``, ``INWARD_TEST`` and a
method's ``HIGHLIGHT_MARGIN`` (negative: off) for the run, ``--max-angle`` a method's largest view
angle, ``--spread-factor`` its ``calibrate.SPREAD_FACTOR``, ``--spread-quantile`` and ``--calibration-depths``
``calibrate.SPREAD_QUANTILE`` and ``CAL_DEPTHS``: the settings the defaults were chosen among on the
tuning seeds (``--seeds 0 1 ... 47``; docs/carving.md). ``--scene-set`` and ``--middlebury`` shape the
``--scenes`` runs: the issue-13 set-up is ``--scenes dimple-box wedding-cake --scene-set rig.views=24
rig.second_ring_views=0 rig.width=640 rig.height=480 wedding-cake:object.round=true --middlebury``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numba
import numpy as np
from timing import median_time

ROOT = Path(__file__).resolve().parents[1]


def open3d_hull(views, masks, origin, size, shape):
    import open3d as o3d

    vg = o3d.geometry.VoxelGrid.create_dense(
        origin=origin,
        color=[0.5, 0.5, 0.5],
        voxel_size=size,
        width=shape[0] * size,
        height=shape[1] * size,
        depth=shape[2] * size,
    )
    _carve_into(vg, views, masks)
    return vg


def _carve_into(vg, views, masks):
    import open3d as o3d

    for v, m in zip(views, masks, strict=True):
        c = v.camera
        p = o3d.camera.PinholeCameraParameters()
        # carve_silhouette samples masks at integer pixel centres, as mvrecon does: K as is.
        p.intrinsic = o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.K)
        E = np.eye(4)
        E[:3, :3], E[:3, 3] = c.R, c.t
        p.extrinsic = E
        vg.carve_silhouette(o3d.geometry.Image(m), p, keep_voxels_outside_image=True)


def _open3d_carve_time(views, masks, origin, size, shape, repeat):
    """Median time of Open3D's carving calls alone: each repeat builds a fresh dense grid before the clock."""
    import time

    ts, vg = [], None
    for _ in range(repeat + 1):  # the first is a warm-up
        vg = open3d_hull([], [], origin, size, shape)
        t = time.perf_counter()
        _carve_into(vg, views, masks)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts[1:])), vg


def _with_threads(n, fn):
    """Run ``fn`` with numba limited to ``n`` threads."""
    old = numba.get_num_threads()
    numba.set_num_threads(min(n, old))
    try:
        return fn()
    finally:
        numba.set_num_threads(old)


def o3d_occupancy(vg, shape):
    idx = np.array([v.grid_index for v in vg.get_voxels()], dtype=np.int64).reshape(-1, 3)
    occ = np.zeros(shape, bool)
    ok = np.all((idx >= 0) & (idx < np.asarray(shape)), axis=1)
    occ[idx[ok, 0], idx[ok, 1], idx[ok, 2]] = True
    return occ


def bench_hull(data: Path, repeat: int) -> list[dict]:
    import mvrecon as mv
    from mvrecon.carving import visual_hull
    from mvrecon.volume import grid_shape

    ds = mv.load(data / "middlebury-mvs" / "dinoSparseRing")
    views = ds.silhouette_views()
    masks_f32 = [v.mask.astype(np.float32) for v in views]  # Open3D carves nothing with uint8 masks
    rows = []
    for res in (128, 256):
        shape, size = grid_shape(ds.bbox, res)
        t_o3d, vg = _open3d_carve_time(views, masks_f32, ds.bbox[0], size, shape, repeat)
        t_mv1, _ = _with_threads(1, lambda r=res: median_time(lambda: visual_hull(ds, r), repeat))
        t_mv, grid = median_time(lambda r=res: visual_hull(ds, r), repeat)
        occ_o3d = o3d_occupancy(vg, shape)
        total = int(np.prod(shape))
        assert occ_o3d.sum() < total, "Open3D carved nothing"
        inter = np.logical_and(occ_o3d, grid.occupancy).sum()
        union = np.logical_or(occ_o3d, grid.occupancy).sum()
        rows.append(
            dict(
                resolution=res,
                shape=list(shape),
                open3d_carve_s=t_o3d,
                mvrecon_s=t_mv,
                mvrecon_1thread_s=t_mv1,
                threads=numba.get_num_threads(),
                speedup=t_o3d / t_mv,
                speedup_1thread=t_o3d / t_mv1,
                iou=inter / union,
                open3d_kept=int(occ_o3d.sum()),
                mvrecon_kept=int(grid.occupancy.sum()),
            )
        )
        print(
            f"visual hull {res}^3 {shape}: Open3D carve_silhouette {t_o3d * 1000:.0f} ms (grid built outside the "
            f"timing), mvrecon {t_mv * 1000:.1f} ms with {numba.get_num_threads()} threads ({t_o3d / t_mv:.1f}x), "
            f"{t_mv1 * 1000:.1f} ms with 1 thread ({t_o3d / t_mv1:.1f}x), IoU {inter / union:.4f} "
            f"(kept {occ_o3d.sum()} / {grid.occupancy.sum()})"
        )
    t512, g512 = median_time(lambda: visual_hull(ds, 512), max(1, repeat // 2))
    del g512
    # numpy registers its buffers with tracemalloc, so this is the grid's and the kernels' peak
    import tracemalloc

    tracemalloc.start()
    g512 = visual_hull(ds, 512)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rows.append(dict(resolution=512, shape=list(g512.shape), mvrecon_s=t512, peak_bytes=peak))
    print(f"visual hull 512^3 {g512.shape}: mvrecon {t512:.2f} s, peak array memory {peak / 2**30:.2f} GiB")
    del g512
    # silhouette IoU of the 128^3 hull mesh against the recipe masks (rays through pixel centres),
    # for the sub-voxel surface and for the binary staircase of the same grid
    from mvrecon.evaluate.volume import silhouette_iou
    from mvrecon.volume import VoxelGrid

    g = visual_hull(ds, 128)
    sub = float(np.mean(silhouette_iou(g.to_mesh(), views)))
    stair = float(np.mean(silhouette_iou(VoxelGrid(g.origin, g.size, g.occupancy).to_mesh(smooth=False), views)))
    rows.append(dict(resolution=128, silhouette_iou_subvoxel=sub, silhouette_iou_binary=stair))
    print(
        f"hull mesh 128^3, mean silhouette IoU over the good views: sub-voxel {sub:.4f}, binary staircase {stair:.4f}"
    )
    return rows


def far_excess(g, truth, shape) -> np.ndarray:
    """The hull excess that lies beyond the voxels cut by the object's surface: voxels outside the object
    whose centre is at least one voxel edge from its surface (a voxel whose centre is nearer is cut by the
    surface, and its footprints see the surface itself, so photo-consistency keeps it)."""
    import open3d as o3d

    inside = shape.contains(g.centers()).reshape(g.shape)
    out = g.occupancy & ~inside
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(truth.vertices, np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(truth.faces, np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    pts = g.centers().reshape(-1, 3)[out.reshape(-1)].astype(np.float32)
    far = np.zeros(g.shape, bool)
    far[out] = scene.compute_distance(o3d.core.Tensor(pts)).numpy() >= g.size
    return far


def carve_metrics(g, truth, shape, views, hull_excess: int | None, far=None) -> dict:
    """Excess removed (against ``hull_excess``; beyond one voxel of the surface: of ``far``, from
    :func:`far_excess`), object lost, accuracy, completeness, interior shells of a grid."""
    from mvrecon.evaluate.surface import surface_metrics

    inside = shape.contains(g.centers()).reshape(g.shape)
    excess = int((g.occupancy & ~inside).sum())
    mesh = g.to_mesh()
    m = surface_metrics(mesh, truth, views)
    parts = mesh.split(only_watertight=False)
    return dict(
        excess=excess,
        excess_removed=0.0 if not hull_excess else 1 - excess / hull_excess,
        far_removed=0.0 if far is None or not far.any() else float(1 - (g.occupancy & far).sum() / far.sum()),
        object_lost=float((~g.occupancy & inside).sum() / max(inside.sum(), 1)),
        accuracy=float(m["accuracy"]),
        completeness=float(m["completeness"]),
        inner_shells=int(sum(1 for q in parts if q.volume < 0)),
    )


def bench_family(seeds, resolution: int, max_rounds: int | None = None, max_angle: dict | None = None) -> dict:
    """Hull, voxel coloring and space carving on family seeds; per-seed rows and median / worst summaries.

    ``max_angle``: ``{method: degrees}`` given to the photo methods in place of their default.
    """
    import time

    from bench_photo import method_options  # noqa: PLC0415 (beside this script)

    import mvrecon as mv
    from mvrecon.scenes import scene_shape
    from mvrecon.scenes.family import cached_family_scene

    rows = []
    for seed in seeds:
        ds, truth = cached_family_scene(seed)
        shape = scene_shape(ds)
        spec = ds.meta["scene"]
        r = spec["rig"]
        what = (
            f"{spec['object']['shape']}, {spec['texture']['kind']} {spec['texture'].get('name', '')}, "
            f"{len(ds)} views {r['width']}x{r['height']}, noise {spec['render']['noise']:.3f}, "
            f"exposure jitter {spec['render']['exposure_jitter']:.3f}"
        )
        base = far = None
        for method, fn in (
            ("visual hull", mv.visual_hull),
            ("voxel coloring", mv.voxel_coloring),
            ("space carving", mv.space_carving),
        ):
            kw = method_options(method, max_angle, **({"max_rounds": max_rounds} if fn is mv.space_carving else {}))
            t = time.perf_counter()
            g = fn(ds, resolution, **kw)
            dt = time.perf_counter() - t
            row = dict(seed=seed, scene=what, method=method, time_s=dt, threshold=g.info.get("threshold"))
            if far is None:
                far = far_excess(g, truth, shape)
            row.update(carve_metrics(g, truth, shape, ds.views, base, far))
            base = row["excess"] if base is None else base
            rows.append(row)
            print(
                f"seed {seed:3d} {method:15s} {dt:6.1f} s  excess removed {row['excess_removed']:6.1%} "
                f"(beyond 1 voxel {row['far_removed']:6.1%}, {far.sum() / max(base, 1):.0%} of it)  "
                f"object lost {row['object_lost']:5.2%}  accuracy {row['accuracy']:.4f}  completeness "
                f"{row['completeness']:.3f}  inner shells {row['inner_shells']}"
                + (f"  threshold {row['threshold']:.4f}" if row["threshold"] else "")
                + (f"   [{what}]" if method == "visual hull" else ""),
                flush=True,
            )
    return dict(rows=rows, summary=_family_summary(rows, resolution))


def _family_summary(rows, resolution) -> list[dict]:
    hull = {r["seed"]: r for r in rows if r["method"] == "visual hull"}
    out = []
    print(f"\nfamily seeds {sorted(hull)} at {resolution}^3: median (worst)")
    print("| method | hull excess removed | beyond 1 voxel | object lost | accuracy (90 %) | completeness | time |")
    print("|---|---|---|---|---|---|---|")
    for method in ("visual hull", "voxel coloring", "space carving"):
        rs = [r for r in rows if r["method"] == method]
        col = {
            k: np.array([r[k] for r in rs])
            for k in ("excess_removed", "far_removed", "object_lost", "accuracy", "completeness", "time_s")
        }
        acc_ok = sum(r["accuracy"] <= hull[r["seed"]]["accuracy"] for r in rs)
        comp_ok = sum(r["completeness"] > hull[r["seed"]]["completeness"] for r in rs)
        s = dict(
            method=method,
            seeds=len(rs),
            **{f"median_{k}": float(np.median(v)) for k, v in col.items()},
            worst_excess_removed=float(col["excess_removed"].min()),
            worst_far_removed=float(col["far_removed"].min()),
            worst_object_lost=float(col["object_lost"].max()),
            worst_accuracy=float(col["accuracy"].max()),
            worst_completeness=float(col["completeness"].min()),
            worst_time_s=float(col["time_s"].max()),
            accuracy_at_least_hull=int(acc_ok),
            completeness_above_hull=int(comp_ok),
        )
        out.append(s)
        removed = (
            "— | —"
            if method == "visual hull"
            else (
                f"{s['median_excess_removed']:.1%} ({s['worst_excess_removed']:.1%}) | "
                f"{s['median_far_removed']:.1%} ({s['worst_far_removed']:.1%})"
            )
        )
        print(
            f"| {method} | {removed} | {s['median_object_lost']:.2%} ({s['worst_object_lost']:.2%}) | "
            f"{s['median_accuracy']:.4f} ({s['worst_accuracy']:.4f}) | {s['median_completeness']:.3f} "
            f"({s['worst_completeness']:.3f}) | {s['median_time_s']:.1f} s ({s['worst_time_s']:.1f} s) |"
        )
        if method != "visual hull":
            print(
                f"  {method}: accuracy at least the hull's on {acc_ok}/{len(rs)} seeds, "
                f"completeness above on {comp_ok}/{len(rs)}"
            )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    default_data = Path(os.environ.get("MVRECON_DATA", ROOT.parent / "shared" / "datasets"))
    ap.add_argument("--data", type=Path, default=default_data)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--skip-hull", action="store_true", help="no visual hull comparison")
    ap.add_argument("--skip-family", action="store_true", help="no scene-family figures")
    ap.add_argument("--seeds", type=int, nargs="+", help="family seeds (default: the report seeds)")
    ap.add_argument("--family-resolution", type=int, default=96)
    ap.add_argument("--max-rounds", type=int, help="space carving's round cap on the family (default: its own)")
    ap.add_argument(
        "--scenes",
        nargs="*",
        help="also these catalogue scenes at 128^3 (no names: dimple-box and wedding-cake; e.g. photo-box)",
    )
    ap.add_argument("--scene-resolution", type=int, default=128, help="grid of the --scenes runs (default 128)")
    ap.add_argument("--depth-search", type=int, help="outward re-test points (default: photo's)")
    ap.add_argument("--depth-step", type=float, help="their spacing in voxel edges (default: photo's)")
    ap.add_argument(
        "--cross-section",
        type=int,
        choices=(0, 1),
        help="1: footprints are the voxels' cross-sections in their tangent planes, 0: image squares "
        "(default: photo.CROSS_SECTION)",
    )
    ap.add_argument(
        "--inward-test", type=float, help="inward re-test offset in voxel edges, 0 = none (default: photo's)"
    )
    ap.add_argument(
        "--highlight-margin",
        nargs="+",
        metavar="METHOD=M",
        help="e.g. voxel-coloring=-1 space-carving=1 (negative: no highlight rule; default: photo's)",
    )
    ap.add_argument(
        "--max-angle",
        nargs="+",
        metavar="METHOD=A",
        help="e.g. space-carving=70 (degrees; default: photo.MAX_ANGLE for both)",
    )
    ap.add_argument(
        "--spread-factor",
        nargs="+",
        metavar="METHOD=F",
        help="e.g. space-carving=2.2: threshold over the consistent spread (default: calibrate.SPREAD_FACTOR)",
    )
    ap.add_argument(
        "--calibration-depths",
        type=float,
        nargs="+",
        metavar="D",
        help="inward offsets (voxels) of the calibration's samples (default: calibrate.CAL_DEPTHS; 0 alone: none)",
    )
    ap.add_argument(
        "--spread-quantile",
        type=float,
        help="percentile of the samples' values taken as the consistent spread (default: calibrate.SPREAD_QUANTILE)",
    )
    ap.add_argument(
        "--scene-set",
        nargs="+",
        metavar="[SCENE:]KEY=VALUE",
        help="spec overrides of the --scenes runs, e.g. rig.views=24 wedding-cake:object.round=true",
    )
    ap.add_argument(
        "--middlebury",
        action="store_true",
        help="carve the --scenes as written to Middlebury folders with their masks and loaded again",
    )
    args = ap.parse_args(argv)
    from mvrecon.carving import calibrate, photo

    def per_method(option: str, items) -> dict:
        out = {}
        for item in items or ():
            method, eq, value = item.partition("=")
            if method not in photo.HIGHLIGHT_MARGIN or not eq:
                ap.error(f"{option}: expected voxel-coloring=N or space-carving=N (got {item!r})")
            try:
                out[method] = float(value)
            except ValueError:
                ap.error(f"{option}: {value!r} is not a number (in {item!r})")
        return out

    angles = per_method("--max-angle", args.max_angle)
    # in place: mvrecon.carving.prepare holds the same dict
    calibrate.SPREAD_FACTOR.update(per_method("--spread-factor", args.spread_factor))
    if args.calibration_depths:
        if min(args.calibration_depths) != 0:
            ap.error("--calibration-depths: offsets are >= 0 and include 0 (the voxel itself)")
        calibrate.CAL_DEPTHS = tuple(sorted(set(args.calibration_depths)))
    if args.spread_quantile is not None:
        if not 0 < args.spread_quantile < 100:
            ap.error(f"--spread-quantile: a percentile in (0, 100) (got {args.spread_quantile})")
        calibrate.SPREAD_QUANTILE = args.spread_quantile
    overrides: dict = {}
    if args.scene_set:
        from bench_mvs import parse_set  # noqa: PLC0415 (beside this script; the same KEY=VALUE values)

        for item in args.scene_set:
            key, eq, value = item.partition("=")
            target, _, key = key.rpartition(":")
            if not key or not eq:
                ap.error(f"--scene-set: expected [SCENE:]KEY=VALUE (got {item!r})")
            overrides.setdefault(target, {}).update(parse_set([f"{key}={value}"]))

    if args.depth_search is not None:
        photo.DEPTH_SEARCH = args.depth_search
    if args.depth_step is not None:
        photo.DEPTH_STEP = args.depth_step
    if args.cross_section is not None:
        photo.CROSS_SECTION = bool(args.cross_section)
    if args.inward_test is not None:
        photo.INWARD_TEST = args.inward_test
    photo.HIGHLIGHT_MARGIN = {**photo.HIGHLIGHT_MARGIN, **per_method("--highlight-margin", args.highlight_margin)}
    print(
        f"carving: DEPTH_SEARCH={photo.DEPTH_SEARCH}, DEPTH_STEP={photo.DEPTH_STEP}, "
        f"CROSS_SECTION={photo.CROSS_SECTION}, INWARD_TEST={photo.INWARD_TEST}, "
        f"HIGHLIGHT_MARGIN={photo.HIGHLIGHT_MARGIN}, "
        f"MAX_ANGLE={photo.MAX_ANGLE} (given: {angles or 'none'}), SPREAD_FACTOR={calibrate.SPREAD_FACTOR}, "
        f"SPREAD_QUANTILE={calibrate.SPREAD_QUANTILE}, CAL_DEPTHS={calibrate.CAL_DEPTHS}"
    )
    settings = dict(
        max_angle=angles,
        spread_factor=calibrate.SPREAD_FACTOR,
        spread_quantile=calibrate.SPREAD_QUANTILE,
        calibration_depths=list(calibrate.CAL_DEPTHS),
        scene_set=overrides,
    )
    out = {"settings": settings}
    print(f"threads: NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'default')}, cpus={os.cpu_count()}")
    if args.skip_hull:
        pass
    elif (args.data / "middlebury-mvs" / "dinoSparseRing").is_dir():
        out["visual_hull"] = bench_hull(args.data, args.repeat)
    else:
        print(f"dinoSparseRing not found under {args.data}; skipping the visual hull comparison", file=sys.stderr)
    if not args.skip_family:
        from mvrecon.scenes.family import REPORT_SEEDS

        out["family"] = bench_family(args.seeds or REPORT_SEEDS, args.family_resolution, args.max_rounds, angles)
    if args.scenes is not None:
        from bench_photo import bench_photo  # noqa: PLC0415 (beside this script)

        out["photo"] = bench_photo(
            args.scene_resolution,
            scenes=args.scenes or ("dimple-box", "wedding-cake"),
            max_angle=angles,
            overrides=overrides,
            middlebury=args.middlebury,
        )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
