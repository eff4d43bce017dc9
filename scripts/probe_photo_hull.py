"""How much of the hull's excess a colour-consistency test tells from surface, with the true visibility.

A diagnosis for voxel coloring and space carving on one family scene. With the *true* shape's
visibility, a voxel of the visual hull's excess (centre outside the object, at least a voxel edge
from its surface: the bench's "beyond 1 voxel") is seen by every view whose ray through it reaches
the true surface behind it, and those views see the colours of unrelated surface points; a point
on the true surface is seen by the views where it is not occluded and that lie within
:data:`~mvrecon.carving.photo.MAX_ANGLE` of its normal. Both are sampled in the images blurred to
the voxel's projected width (roughly the footprint's averaging), divided by per-view gains
estimated from the surface points (:func:`mvrecon.carving.calibrate.estimate_gains`), and judged
by the robust measure of :mod:`mvrecon.carving.photo` (60 % of the views within a
brightness-scaled threshold of the median, uniform weights). Printed: the carver's calibrated
threshold (from a voxel coloring run), the shares of surface points and of the far excess that
the measure finds inconsistent at that threshold, and the far excess found inconsistent where 1 %
and 2 % of the surface points are. A carver sees fewer views of an excess voxel than this (the
hull still in place hides the rest), tests footprints rather than points and re-tests a voxel
before carving it, so the gap between the far excess found here and the far excess a carver
removed (``scripts/bench_carving.py``) includes what visibility and those rules cost, besides the
oracle's own advantages (gains from true surface points, one point sample per view, no view-angle
rule for the excess, voxel coloring's threshold for both carvers). Surface points found
inconsistent are not object lost: a carver loses a surface voxel only when every point of its
re-test fails. The surface shares are over the points seen by at least two views; the excess
shares over all of the far excess (a voxel seen by fewer than two views counts as consistent);
"nan" where the thresholds tried (0.005-0.4) do not reach the figure. The blur's width in a view
follows the median depth of the point set seen there, so surface points and excess voxels may be
blurred a little differently. It needs the true depth maps: family scenes only.

    NUMBA_NUM_THREADS=2 .venv/bin/python scripts/probe_photo_hull.py --seed 105 [--seed 110 ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy.ndimage import map_coordinates, uniform_filter

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_carving import far_excess  # noqa: E402
from bench_photo import method_options  # noqa: E402

import mvrecon as mv  # noqa: E402
from mvrecon.carving.calibrate import estimate_gains  # noqa: E402
from mvrecon.carving.photo import AGREE, MAX_ANGLE, SHADE_OFFSET  # noqa: E402
from mvrecon.scenes import scene_shape  # noqa: E402
from mvrecon.scenes.family import cached_family_scene  # noqa: E402

THRESHOLDS = np.round(np.geomspace(0.005, 0.4, 40), 4)


def colours(ds, points, voxel, normals=None):
    """(N, V, 3) colours the views see at ``points`` (nan where not seen) and the (N, V) seen mask.

    With ``normals`` (N, 3) the points are on the true surface, seen where not occluded and within
    :data:`~mvrecon.carving.photo.MAX_ANGLE` of their normals; without, they are free space, seen where
    the true surface lies behind them inside the silhouette.
    """
    N, V = len(points), len(ds)
    out = np.full((N, V, 3), np.nan)
    for k, v in enumerate(ds.views):
        cam = v.camera
        uv, z = cam.project(points)
        ok = cam.in_image(uv) & (z > 0)
        u = np.clip(np.floor(uv[:, 0] + 0.5).astype(int), 0, cam.width - 1)
        w = np.clip(np.floor(uv[:, 1] + 0.5).astype(int), 0, cam.height - 1)
        g = v.depth[w, u]
        if normals is not None:
            ok &= (g > 0) & (np.abs(g - z) < 0.01 * z)
            to_cam = cam.center[None, :] - points
            cos = (normals * to_cam).sum(axis=1) / np.linalg.norm(to_cam, axis=1)
            ok &= cos > np.cos(np.radians(MAX_ANGLE))
        else:  # free space in front of the true surface, inside the silhouette
            ok &= (g > z + 0.5 * voxel) & (v.mask[w, u] if v.mask is not None else True)
        img = np.asarray(v.image, np.float64)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        width = max(1, int(round(cam.K[0, 0] * voxel / max(float(np.median(z[ok])) if ok.any() else 1.0, 1e-6))))
        width |= 1  # odd: an even box filter would centre each pixel's average half a pixel up and left
        blurred = [uniform_filter(img[..., c], width, mode="nearest") for c in range(3)]
        # pixel centres at integer coordinates (the project's convention): sample at (row, col) = (v, u)
        coords = np.stack([uv[ok, 1], uv[ok, 0]])
        for c in range(3):
            out[ok, k, c] = map_coordinates(blurred[c], coords, order=1, mode="nearest")
    return out, ~np.isnan(out[..., 0])


def deviations(col, seen):
    """Per point the brightness scale of the threshold (N,) and each view's largest channel deviation from
    the views' median colour (N, V), inf where not seen: the robust measure's inputs, uniform weights."""
    # the lower middle value, as photo.weighted_median takes with uniform weights
    ref = np.nanpercentile(col, 50, axis=1, method="lower")  # (N, 3)
    b = np.nanmean(col, axis=(1, 2))
    d = np.max(np.abs(col - ref[:, None, :]), axis=2)  # nan where not seen
    return (b + SHADE_OFFSET) / (0.5 + SHADE_OFFSET), np.where(seen, d, np.inf)


def inconsistent(scale, dev, seen, t):
    """The robust measure at threshold ``t``: fewer than 2 or than 60 % of the seeing views agree, (N,) bool."""
    agree = (dev <= (t * scale)[:, None]).sum(axis=1)
    return (agree < 2) | (agree < AGREE * seen.sum(axis=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, action="append", required=True, help="family seed (repeatable)")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--surface-points", type=int, default=40_000)
    a = ap.parse_args(argv)
    print(
        "seed | texture | views | calibrated threshold | at it: surface inconsistent / excess inconsistent | "
        "excess inconsistent at 1 % / 2 % surface"
    )
    for seed in a.seed:
        ds, truth = cached_family_scene(seed)
        shape = scene_shape(ds)
        hull = mv.visual_hull(ds, a.resolution)
        far = far_excess(hull, truth, shape)
        X = hull.centers().reshape(-1, 3)[far.reshape(-1)]
        vc = mv.voxel_coloring(ds, a.resolution, **method_options("voxel coloring", None))
        t_cal = float(vc.info["threshold"])
        S, tri = trimesh.sample.sample_surface(truth, a.surface_points, seed=seed)
        cs, ss = colours(ds, S, hull.size, truth.face_normals[tri])
        keep = ss.sum(axis=1) >= 2
        cs, ss = cs[keep], ss[keep]
        lum = np.nan_to_num(cs.mean(axis=2))
        gains = estimate_gains(lum, ss)
        cs /= gains[None, :, None]
        cx, sx = colours(ds, X, hull.size)
        cx /= gains[None, :, None]
        keepx = sx.sum(axis=1) >= 2
        ds_, ss_ = deviations(cs, ss), deviations(cx[keepx], sx[keepx])
        loss = np.array([inconsistent(*ds_, ss, t).mean() for t in THRESHOLDS])
        # an excess voxel that fewer than two views see cannot be judged: it counts as kept
        rem = np.array([inconsistent(*ss_, sx[keepx], t).sum() / max(len(X), 1) for t in THRESHOLDS])
        inside = THRESHOLDS[0] <= t_cal <= THRESHOLDS[-1]
        at = [float(np.interp(np.log(t_cal), np.log(THRESHOLDS), f)) if inside else np.nan for f in (loss, rem)]
        # loss falls as the threshold rises: interpolate removal at a given loss on the reversed arrays
        r1, r2 = (
            float(np.interp(q, loss[::-1], rem[::-1])) if loss.min() <= q <= loss.max() else np.nan
            for q in (0.01, 0.02)
        )
        spec = ds.meta["scene"]
        r = spec["rig"]
        tex = f"{spec['texture']['kind']} {spec['texture'].get('name', '')}".strip()
        print(
            f"{seed} | {spec['object']['shape']}, {tex} | {len(ds)} at {r['width']}x{r['height']} | {t_cal:.4f} | "
            f"{at[0]:.1%} / {at[1]:.1%} | {r1:.1%} / {r2:.1%}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
