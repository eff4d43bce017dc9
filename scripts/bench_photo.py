"""Voxel coloring and space carving at 128^3 on the synthetic concavity scenes (used by bench_carving.py).

Prints per scene and method: time, voxels tested per second (Seitz & Dyer 1997: 7.6 M voxels
tested in 7 minutes, about 18 K/s), share of the visual hull's excess volume removed, share of
the object's volume lost, accuracy (90 %) and completeness against the ground-truth mesh.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path


def bench_photo(
    resolution: int = 128,
    scenes=("dimple-box", "wedding-cake"),
    *,
    max_angle: dict | None = None,
    overrides: dict | None = None,
    middlebury: bool = False,
) -> list[dict]:
    """The rows printed; ``max_angle`` ``{method: degrees}`` replaces a photo method's default,
    ``overrides`` ``{scene or "": {dotted key: value}}`` changes the scenes' specs ("": every scene),
    and ``middlebury`` carves each scene as written to a Middlebury folder (with its masks) and loaded."""
    import mvrecon as mv
    from mvrecon.scenes import build_scene, scene_shape

    rows = []
    for name in scenes:
        spec = {**(overrides or {}).get("", {}), **(overrides or {}).get(name, {})}
        ds, truth = build_scene(name, spec)
        shape = scene_shape(ds)
        with tempfile.TemporaryDirectory() as tmp:
            if middlebury:
                ds = mv.load(mv.save_dataset(ds, Path(tmp) / name, format="middlebury"))
            rows += _carve_rows(name, ds, truth, shape, resolution, max_angle)
    return rows


def method_options(method: str, max_angle: dict | None, **given) -> dict:
    """Keyword arguments of a carving method: ``given`` plus its ``max_angle`` when one is set for it
    (keys ``voxel-coloring`` / ``space-carving``; ``method`` as printed, e.g. "voxel coloring")."""
    angle = (max_angle or {}).get(method.replace(" ", "-"))
    return given if angle is None else {**given, "max_angle": angle}


def _carve_rows(name, ds, truth, shape, resolution, max_angle) -> list[dict]:
    """Hull, voxel coloring and space carving of one scene: one row each, printed."""
    import mvrecon as mv
    from mvrecon.evaluate.surface import surface_metrics

    rows = []
    mv.visual_hull(ds, 32)  # compile
    mv.voxel_coloring(ds, 32)
    mv.space_carving(ds, 32, max_rounds=1)
    base = None
    for method, fn in (
        ("visual hull", mv.visual_hull),
        ("voxel coloring", mv.voxel_coloring),
        ("space carving", mv.space_carving),
    ):
        t = time.perf_counter()
        g = fn(ds, resolution, **method_options(method, max_angle))
        dt = time.perf_counter() - t
        inside = shape.contains(g.centers()).reshape(g.shape)
        excess = int((g.occupancy & ~inside).sum())
        lost = int((~g.occupancy & inside).sum())
        m = surface_metrics(g.to_mesh(), truth, ds.views)
        if base is None:
            base = excess
        row = dict(
            scene=name,
            method=method,
            time_s=dt,
            excess_removed=1 - excess / base,
            object_lost=lost / inside.sum(),
            accuracy=m["accuracy"],
            accuracy_voxels=m["accuracy"] / g.size,
            completeness=m["completeness"],
            tested=g.info.get("voxels_tested"),
            tested_per_s=g.info.get("voxels_tested_per_s"),
            rounds=g.info.get("rounds"),
            threshold=g.info.get("threshold"),
        )
        rows.append(row)
        tps = f", {row['tested']:,} tested = {row['tested_per_s'] / 1e6:.2f} M/s" if row["tested"] else ""
        print(
            f"{name:13s} {method:15s} {dt:6.2f} s  excess removed {row['excess_removed']:6.1%}  "
            f"object lost {row['object_lost']:5.2%}  accuracy {m['accuracy']:.4f} "
            f"({row['accuracy_voxels']:.2f} vox)  completeness {m['completeness']:.3f}{tps}"
            + (f"  threshold {row['threshold']:.4f}" if row["threshold"] else "")
        )
    return rows
