"""Structure from motion on the images alone of a Middlebury ring, against the published calibration.

    .venv/bin/python scripts/bench_sfm.py [--dataset ../shared/datasets/middlebury-mvs/dinoSparseRing]
        [--matcher exhaustive] [--masks] [--guided] [--mapper auto] [--threads 2] [--camera-model auto]
        [--json out.json]

Prints the images registered, the mapper that made the model (``auto``: incremental, global SfM when
incremental mapping leaves images out), the mean reprojection error, and after the best similarity (Umeyama) of
the recovered camera centres to the published ones: the centre errors as a share of the ring's
diameter and the rotation errors in degrees; the same after the similarity whose rotation best aligns the
orientations (``rig_errors(align="rotations")``), and after the joint one (``align="joint"``).
Then the mesh test: a 128^3 visual hull (the dino's default method) from the recovered cameras and
from the published ones, each with the dataset's masks and its own box estimated from them, and the
mean silhouette IoU of each mesh against the masks.
Targets (issue 15): >= 90 % registered, centres within 1 % of the diameter, rotations within 1
degree, hull IoU within 0.03 of the published calibration's. Data: Seitz et al., CVPR 2006.

The SfM fixes the principal point at the image centre (it is not observable from images alone: refined
freely it drifts by 100+ px), while the published calibration has it at (316.7, 200.6) on these
640x480 images, 39 px above the centre at f = 3310: every recovered rotation then carries a tilt of
about atan(39.5 / 3325.5) = 0.68 degrees, a floor under the rotation errors measured here.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import mvrecon as mv
from mvrecon.evaluate.volume import silhouette_iou
from mvrecon.io.images import write_image
from mvrecon.sfm import CAMERA_MODELS, MAPPERS, rig_errors, run_sfm

ROOT = Path(__file__).resolve().parents[1]


def hull_iou(ds) -> float:
    """Mean silhouette IoU against the masks of the 128^3 visual hull of ``ds`` in its own box."""
    mesh = mv.visual_hull(ds, 128).to_mesh()
    return float(np.mean(silhouette_iou(mesh, list(ds))))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", type=Path, default=ROOT.parent / "shared/datasets/middlebury-mvs/dinoSparseRing")
    p.add_argument("--matcher", default="exhaustive", choices=("exhaustive", "sequential"))
    p.add_argument("--masks", action="store_true", help="keep features inside the dataset's silhouettes")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--guided", action="store_true", help="guided matching (off: it mis-joins the sparse ring)")
    p.add_argument("--mapper", default="auto", choices=MAPPERS, help="auto: global SfM when images are left out")
    p.add_argument("--camera-model", default="auto", choices=CAMERA_MODELS, help="as mvrecon sfm")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    ref = mv.load(a.dataset)
    with tempfile.TemporaryDirectory() as tmp:
        masks = Path(tmp) / "masks"
        masks.mkdir()
        for v in ref:
            write_image(masks / f"{Path(v.name).stem}.png", v.mask.astype("float32"))
        t = time.perf_counter()
        rep = run_sfm(
            a.dataset,
            Path(tmp) / "ws",
            masks=masks if a.masks else None,
            matcher=a.matcher,
            threads=a.threads,
            camera_model=a.camera_model,
            guided_matching=a.guided,
            mapper=a.mapper,
            progress=False,
        )
        secs = time.perf_counter() - t
        rec = mv.load(Path(tmp) / "ws", masks=masks)
        by_name = {Path(v.name).name: v.camera for v in ref}
        got, published = [v.camera for v in rec], [by_name[Path(v.name).name] for v in rec]
        err, err_rot, err_joint = (rig_errors(got, published, align=al) for al in ("centers", "rotations", "joint"))
        iou_sfm = hull_iou(rec)
        iou_ref = hull_iou(mv.load(a.dataset, masks=masks))
    out = {
        "dataset": str(a.dataset),
        "matcher": a.matcher,
        "masks": a.masks,
        "camera_model": a.camera_model,
        "guided_matching": a.guided,
        "mapper": a.mapper,
        "mapper_used": rep.mapper,
        "camera_model_used": rep.camera_model,
        "incremental_models": rep.models,
        "registered": rep.registered,
        "images": rep.images,
        "registered_fraction": rep.registered / rep.images,
        "mean_reprojection_error_px": rep.mean_reprojection_error,
        "points": rep.points,
        "center_error_max_fraction_of_diameter": err.max_center_fraction,
        "center_error_mean_fraction_of_diameter": float(err.center.mean() / err.diameter),
        "rotation_error_max_deg": float(err.rotation_deg.max()),
        "rotation_error_mean_deg": float(err.rotation_deg.mean()),
        "rotation_aligned": {
            "center_error_max_fraction_of_diameter": err_rot.max_center_fraction,
            "rotation_error_max_deg": float(err_rot.rotation_deg.max()),
            "rotation_error_mean_deg": float(err_rot.rotation_deg.mean()),
        },
        "joint": {
            "center_error_max_fraction_of_diameter": err_joint.max_center_fraction,
            "rotation_error_max_deg": float(err_joint.rotation_deg.max()),
            "rotation_error_mean_deg": float(err_joint.rotation_deg.mean()),
        },
        "hull_iou_sfm": iou_sfm,
        "hull_iou_published": iou_ref,
        "seconds": secs,
        "seconds_by_step": rep.seconds,
    }
    print(
        f"{a.dataset.name}: {rep.registered}/{rep.images} registered ({out['registered_fraction']:.0%}) by "
        f"{rep.mapper} mapping (incremental made {rep.models} model(s)), {rep.camera_model} cameras, "
        f"reprojection {rep.mean_reprojection_error:.3f} px, {rep.points} points, {secs:.1f} s\n"
        f"  after the best similarity: centres max {out['center_error_max_fraction_of_diameter']:.3%} "
        f"(mean {out['center_error_mean_fraction_of_diameter']:.3%}) of the ring's diameter, "
        f"rotations max {out['rotation_error_max_deg']:.3f} deg (mean {out['rotation_error_mean_deg']:.3f})\n"
        f"  after the similarity that best aligns the orientations: centres max {err_rot.max_center_fraction:.3%}, "
        f"rotations max {err_rot.rotation_deg.max():.3f} deg (mean {err_rot.rotation_deg.mean():.3f})\n"
        f"  after the joint similarity (1 % of the diameter weighs as 1 deg): centres max "
        f"{err_joint.max_center_fraction:.3%}, rotations max {err_joint.rotation_deg.max():.3f} deg "
        f"(mean {err_joint.rotation_deg.mean():.3f})\n"
        f"  128^3 visual hull, mean silhouette IoU: {iou_sfm:.4f} from the SfM cameras, {iou_ref:.4f} from the "
        f"published ones ({iou_sfm - iou_ref:+.4f})"
    )
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
