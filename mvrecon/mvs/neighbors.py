"""Which views to match a reference view against, and the depth range to search.

Neighbours are ranked by the angle under which they see the working volume's centre
(neither nearly the same view, which gives no depth, nor a wide angle, which sees other
surfaces); the depth range comes from the box corners seen from the reference.
"""

from __future__ import annotations

import numpy as np

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import InputError


def select_neighbors(
    ds: Dataset, ref: int, n: int, min_angle: float = 3.0, max_angle: float = 45.0, best_angle: float = 15.0
) -> list[int]:
    """Neighbour views for a reference view, by viewing angle (towards the box centre) and baseline.

    Views seeing the volume centre under an angle between ``min_angle`` and ``max_angle``
    degrees from the reference are ranked by closeness to ``best_angle``; views with
    nearly no baseline give no depth and views at wide angles see other surfaces.
    """
    box = ensure_bbox(ds)
    target = (box[0] + box[1]) / 2 if box is not None else ds.views[ref].camera.center + ds.views[ref].camera.axis
    c0 = ds.views[ref].camera.center
    a0 = target - c0
    a0 /= np.linalg.norm(a0)
    scores = []
    for i, v in enumerate(ds.views):
        if i == ref:
            continue
        a = target - v.camera.center
        a /= np.linalg.norm(a)
        ang = np.degrees(np.arccos(np.clip(a @ a0, -1, 1)))
        base = np.linalg.norm(v.camera.center - c0)
        if base <= 0:
            continue
        if ang < min_angle:
            # forward-facing rigs: parallel axes, use the baseline instead of the angle
            ang = np.degrees(np.arctan2(base, np.linalg.norm(target - c0)))
        if ang >= min_angle:
            scores.append((ang > max_angle, abs(ang - best_angle), i))
    scores.sort()
    # views beyond max_angle only when too few are within it (sparse rings), and never beyond 75 degrees
    picked = [i for far, _, i in scores if not far][:n]
    if len(picked) < min(n, 2):
        picked += [i for far, d, i in scores if far and d + best_angle <= 75][: min(n, 2) - len(picked)]
    return picked


def depth_bounds(ds: Dataset, ref: int, margin: float = 0.05) -> tuple[float, float]:
    """Near and far depth of the working volume (box corners, or sparse points) seen from view ``ref``."""
    cam = ds.views[ref].camera
    box = ensure_bbox(ds)
    if box is None:
        raise InputError("plane sweep needs depth bounds: give a bounding box (--bbox) or sparse points")
    lo, hi = box
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    z = cam.to_camera(corners)[:, 2]
    far = float(z.max())
    if far <= 0:
        raise InputError(f"view {ds.views[ref].name}: the bounding box is behind the camera")
    # The box may contain the camera (scenes, RGB-D): start just in front of it.
    near = float(max(z.min(), 0.02 * far))
    return near * (1 - margin), far * (1 + margin)
