"""Depth-map filtering before fusion: confidence threshold and geometric consistency across views.

A depth survives when at least ``min_agree`` neighbour depth maps see the same
surface point: the back-projected point, projected into the neighbour, lands on a
pixel whose depth agrees with the point's depth there within ``rel_tol``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit, prange

from ..camera import Camera
from ..kernels.arrays import read_only


@njit(cache=True, parallel=True)
def _agreement(depth, Kinv, R, t, K, Kn, Rn, tn, Knv, nbr_depths, nbr_wh, max_reproj, rel_depth, out, seen):
    """Per pixel, the neighbours whose depth maps agree (``out``): forward-backward reprojection within
    ``max_reproj`` pixels and relative depth, or (``max_reproj < 0``) the forward depth test alone; and
    the witnesses (``seen``): the agreeing neighbours and those where the point lands inside the image
    on a depth that is not in front of it by more than ``rel_depth``."""
    H, W = depth.shape
    N = Kn.shape[0]
    for y in prange(H):
        for x in range(W):
            d = depth[y, x]
            out[y, x] = 0
            seen[y, x] = 0
            if not (d > 0):
                continue
            # world point of this pixel
            c0 = (Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]) * d - t[0]
            c1 = (Kinv[1, 1] * y + Kinv[1, 2]) * d - t[1]
            c2 = d - t[2]
            # scalars, not small arrays: nothing is allocated per pixel inside the parallel loop
            X0 = R[0, 0] * c0 + R[1, 0] * c1 + R[2, 0] * c2
            X1 = R[0, 1] * c0 + R[1, 1] * c1 + R[2, 1] * c2
            X2 = R[0, 2] * c0 + R[1, 2] * c1 + R[2, 2] * c2
            n_ok = 0
            n_seen = 0
            for n in range(N):
                q0 = Rn[n, 0, 0] * X0 + Rn[n, 0, 1] * X1 + Rn[n, 0, 2] * X2 + tn[n, 0]
                q1 = Rn[n, 1, 0] * X0 + Rn[n, 1, 1] * X1 + Rn[n, 1, 2] * X2 + tn[n, 1]
                q2 = Rn[n, 2, 0] * X0 + Rn[n, 2, 1] * X1 + Rn[n, 2, 2] * X2 + tn[n, 2]
                if q2 <= 0:
                    continue
                u = (Kn[n, 0, 0] * q0 + Kn[n, 0, 1] * q1) / q2 + Kn[n, 0, 2]
                v = Kn[n, 1, 1] * q1 / q2 + Kn[n, 1, 2]
                ui = int(np.floor(u + 0.5))
                vi = int(np.floor(v + 0.5))
                if ui < 0 or vi < 0 or ui >= nbr_wh[n, 0] or vi >= nbr_wh[n, 1]:
                    continue
                dn = nbr_depths[n, vi, ui]
                if not (dn > 0):
                    continue
                if dn >= (1.0 - rel_depth) * q2:
                    n_seen += 1
                if max_reproj < 0:
                    # forward test only: the neighbour's depth at the pixel against the point's depth there
                    if abs(dn - q2) <= rel_depth * q2:
                        n_ok += 1
                    continue
                # the neighbour's own point at that pixel, back into this view
                e0 = (Knv[n, 0, 0] * ui + Knv[n, 0, 1] * vi + Knv[n, 0, 2]) * dn - tn[n, 0]
                e1 = (Knv[n, 1, 1] * vi + Knv[n, 1, 2]) * dn - tn[n, 1]
                e2 = dn - tn[n, 2]
                Y0 = Rn[n, 0, 0] * e0 + Rn[n, 1, 0] * e1 + Rn[n, 2, 0] * e2
                Y1 = Rn[n, 0, 1] * e0 + Rn[n, 1, 1] * e1 + Rn[n, 2, 1] * e2
                Y2 = Rn[n, 0, 2] * e0 + Rn[n, 1, 2] * e1 + Rn[n, 2, 2] * e2
                z = R[2, 0] * Y0 + R[2, 1] * Y1 + R[2, 2] * Y2 + t[2]
                if z <= 0:
                    continue
                a0 = R[0, 0] * Y0 + R[0, 1] * Y1 + R[0, 2] * Y2 + t[0]
                a1 = R[1, 0] * Y0 + R[1, 1] * Y1 + R[1, 2] * Y2 + t[1]
                bu = (K[0, 0] * a0 + K[0, 1] * a1) / z + K[0, 2]
                bv = K[1, 1] * a1 / z + K[1, 2]
                if (bu - x) ** 2 + (bv - y) ** 2 <= max_reproj**2 and abs(z - d) <= rel_depth * d:
                    n_ok += 1
                    if dn < (1.0 - rel_depth) * q2:
                        n_seen += 1  # agrees in this view's frame: it sees the point after all
            out[y, x] = n_ok
            seen[y, x] = n_seen


def agreement_count(
    depth: np.ndarray,
    camera: Camera,
    neighbors: Sequence[tuple[np.ndarray, Camera]],
    max_reproj: float | None = 2.0,
    rel_depth: float = 0.01,
) -> np.ndarray:
    """Per pixel, how many neighbour depth maps agree with this one (int32 (H, W)).

    A neighbour agrees when the pixel's point, projected into it, lands on a pixel whose point comes
    back within ``max_reproj`` pixels and ``rel_depth`` (relative) of the original depth (the
    forward-backward test of Schoenberger et al. 2016 and Xu & Tao 2019). ``max_reproj=None``: the
    forward test alone, the neighbour's depth at that pixel within ``rel_depth`` of the point's depth
    in the neighbour (:func:`consistency_count`).
    """
    return agreement_and_witnesses(depth, camera, neighbors, max_reproj, rel_depth)[0]


def agreement_and_witnesses(
    depth: np.ndarray,
    camera: Camera,
    neighbors: Sequence[tuple[np.ndarray, Camera]],
    max_reproj: float | None = 2.0,
    rel_depth: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the agreeing neighbours (:func:`agreement_count`) and the witnesses (int32 (H, W) each).

    A witness is a neighbour that sees the pixel's point: the point lands inside its image on a pixel
    with a depth, and that depth is not in front of the point by more than ``rel_depth`` (so the point
    is not occluded there). Agreeing neighbours are witnesses; the others see through the point
    (free space where it claims a surface). A wall inside a pocket, hidden from all the neighbours but
    one, has one witness at most; a floater in front of the surface has as many as see through it.
    """
    out = np.zeros(depth.shape, np.int32)
    seen = np.zeros(depth.shape, np.int32)
    if not neighbors:
        return out, seen
    H = max(c.height for _, c in neighbors)
    W = max(c.width for _, c in neighbors)
    nd = np.zeros((len(neighbors), H, W), np.float32)
    wh = np.zeros((len(neighbors), 2), np.int64)
    for i, (d, c) in enumerate(neighbors):
        nd[i, : c.height, : c.width] = d
        wh[i] = (c.width, c.height)
    cams = [c for _, c in neighbors]
    _agreement(
        read_only(depth, np.float32),
        np.linalg.inv(camera.K),
        camera.R,
        camera.t,
        camera.K,
        np.stack([c.K for c in cams]),
        np.stack([c.R for c in cams]),
        np.stack([c.t for c in cams]),
        np.stack([np.linalg.inv(c.K) for c in cams]),
        nd,
        wh,
        -1.0 if max_reproj is None else float(max_reproj),
        float(rel_depth),
        out,
        seen,
    )
    return out, seen


def consistency_count(
    depth: np.ndarray, camera: Camera, neighbors: Sequence[tuple[np.ndarray, Camera]], rel_tol: float = 0.01
) -> np.ndarray:
    """Per pixel, how many neighbour depth maps agree with this one by the forward depth test (int32 (H, W)):
    :func:`agreement_count` without the reprojection check."""
    return agreement_count(depth, camera, neighbors, None, rel_tol)


def filter_depths(
    depths: list[np.ndarray],
    confs: list[np.ndarray] | None,
    cameras: list[Camera],
    neighbors: list[list[int]],
    *,
    min_conf: float = 0.1,
    min_agree: int = 2,
    rel_tol: float = 0.01,
) -> list[np.ndarray]:
    """Filtered copies of the depth maps (0 where rejected).

    Parameters
    ----------
    depths, confs : per view (H, W) float32
    cameras : per view Camera
    neighbors : per view the indices of the views to check against
    min_conf : float
        Depths with lower confidence are dropped (documented default 0.1).
    min_agree : int
        Neighbour maps that must agree (default 2).
    rel_tol : float
        Relative depth agreement (default 1 %).
    """
    out = []
    for i, d in enumerate(depths):
        d = d.copy()
        if confs is not None:
            d[confs[i] < min_conf] = 0
        nb = [(depths[j], cameras[j]) for j in neighbors[i] if j != i]
        if nb and min_agree > 0:
            cnt = consistency_count(d, cameras[i], nb, rel_tol)
            d[cnt < min(min_agree, len(nb))] = 0
        out.append(d)
    return out
