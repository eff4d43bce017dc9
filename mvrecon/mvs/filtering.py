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


@njit(cache=True, parallel=True)
def _consistency_count(depth, Kinv, Rt, C, Ps, nbr_depths, nbr_wh, rel_tol, out):
    H, W = depth.shape
    N = Ps.shape[0]
    for y in prange(H):
        for x in range(W):
            d = depth[y, x]
            out[y, x] = 0
            if not (d > 0):
                continue
            rx = Kinv[0, 0] * x + Kinv[0, 1] * y + Kinv[0, 2]
            ry = Kinv[1, 1] * y + Kinv[1, 2]
            X0 = C[0] + d * (Rt[0, 0] * rx + Rt[0, 1] * ry + Rt[0, 2])
            X1 = C[1] + d * (Rt[1, 0] * rx + Rt[1, 1] * ry + Rt[1, 2])
            X2 = C[2] + d * (Rt[2, 0] * rx + Rt[2, 1] * ry + Rt[2, 2])
            n_ok = 0
            for n in range(N):
                P = Ps[n]
                z = P[2, 0] * X0 + P[2, 1] * X1 + P[2, 2] * X2 + P[2, 3]
                if z <= 0:
                    continue
                u = int(np.floor((P[0, 0] * X0 + P[0, 1] * X1 + P[0, 2] * X2 + P[0, 3]) / z + 0.5))
                v = int(np.floor((P[1, 0] * X0 + P[1, 1] * X1 + P[1, 2] * X2 + P[1, 3]) / z + 0.5))
                if u < 0 or v < 0 or u >= nbr_wh[n, 0] or v >= nbr_wh[n, 1]:
                    continue
                dn = nbr_depths[n, v, u]
                if dn > 0 and abs(dn - z) <= rel_tol * z:
                    n_ok += 1
            out[y, x] = n_ok


def consistency_count(
    depth: np.ndarray, camera: Camera, neighbors: Sequence[tuple[np.ndarray, Camera]], rel_tol: float = 0.01
) -> np.ndarray:
    """Per pixel, how many neighbour depth maps agree with this one (int32 (H, W))."""
    H = max(c.height for _, c in neighbors)
    W = max(c.width for _, c in neighbors)
    nd = np.zeros((len(neighbors), H, W), np.float32)
    wh = np.zeros((len(neighbors), 2), np.int64)
    for i, (d, c) in enumerate(neighbors):
        nd[i, : c.height, : c.width] = d
        wh[i] = (c.width, c.height)
    Ps = np.stack([c.P for _, c in neighbors])
    out = np.zeros(depth.shape, np.int32)
    _consistency_count(
        np.ascontiguousarray(depth, np.float32),
        np.linalg.inv(camera.K),
        camera.R.T.copy(),
        camera.center,
        Ps,
        nd,
        wh,
        float(rel_tol),
        out,
    )
    return out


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
