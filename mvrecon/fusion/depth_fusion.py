"""Depth maps to a mesh: consistency filtering, TSDF integration of every view, marching cubes.

Sensor depth (RGB-D) is fused as it is; computed depth (plane sweep) is first filtered by
confidence and cross-view agreement (the rule of :func:`mvrecon.mvs.filtering.filter_depths`,
applied one view at a time) and weighted by its confidence.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh
from tqdm import tqdm

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import InputError
from ..mvs.depthmaps import DepthResult
from ..mvs.filtering import consistency_count
from .tsdf import TSDFVolume


@dataclass(kw_only=True)
class FuseOptions:
    """Options of :func:`fuse_depths` (the ``fuse`` command and the TSDF route of ``reconstruct``).

    Attributes
    ----------
    voxel_size : float, optional
        Voxel edge in scene units; default: 1/256 of the longest side of the box.
    truncation : float, optional
        TSDF truncation in scene units; default: 4 voxels.
    min_conf : float
        Computed depths with lower confidence are dropped (0.1).
    min_agree : int
        Neighbour depth maps that must agree with a depth for it to survive (2).
    min_component : float
        Mesh components with fewer than this share of the faces are dropped (0.01).
    """

    voxel_size: float | None = None
    truncation: float | None = None
    min_conf: float = 0.1
    min_agree: int = 2
    min_component: float = 0.01

    def __post_init__(self) -> None:
        for name in ("voxel_size", "truncation"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number of scene units (got {v!r})")
        if not 0.0 <= self.min_conf <= 1.0:
            raise InputError(f"min_conf must be in [0, 1] (got {self.min_conf!r})")
        if self.min_agree < 0:
            raise InputError(f"min_agree must be >= 0 (got {self.min_agree!r})")
        if not 0.0 <= self.min_component < 1.0:
            raise InputError(f"min_component must be in [0, 1) (got {self.min_component!r})")


def default_voxel_size(ds: Dataset, voxels: int = 256) -> float:
    """Voxel size giving ``voxels`` voxels along the longest side of the box."""
    box = ensure_bbox(ds)
    if box is None:
        raise InputError("no bounding box: give --voxel-size and --bbox")
    return float(np.max(box[1] - box[0])) / voxels


def filtered_view(depths: DepthResult, cameras: list, i: int, min_conf: float, min_agree: int) -> np.ndarray:
    """View ``i``'s depth after the confidence and agreement rules (0 where rejected).

    The same arithmetic as :func:`mvrecon.mvs.filtering.filter_depths` for one view, reading only
    that view's maps and its neighbours' (so fusion holds a few maps at a time, not every view's).
    """
    d = np.array(depths.depths[i], dtype=np.float32, copy=True)
    d[depths.confs[i] < min_conf] = 0
    nb = [(depths.depths[j], cameras[j]) for j in depths.neighbors[i] if j != i]
    if nb and min_agree > 0:
        cnt = consistency_count(d, cameras[i], nb)
        d[cnt < min(min_agree, len(nb))] = 0
    return d


def fusion_frame(ds: Dataset, depths: DepthResult | None, o: FuseOptions, i: int):
    """Depth map and weight map (or None) of view ``i`` as the TSDF integrates them."""
    if depths is None:
        d = ds.views[i].depth
        if d is None:
            raise InputError("some views have no depth: run `mvrecon depth` first, or use --method with carving")
        return d, None
    return filtered_view(depths, ds.cameras, i, o.min_conf, o.min_agree), np.maximum(depths.confs[i], 0.05)


def fusion_grid(ds: Dataset, o: FuseOptions) -> tuple[tuple[np.ndarray, np.ndarray], float]:
    """The box and the voxel size fusion uses (one-line error without a box)."""
    vs = o.voxel_size or default_voxel_size(ds)
    box = ensure_bbox(ds)
    if box is None:
        raise InputError("no bounding box for the TSDF: give --bbox")
    return box, vs


def fuse_depths(
    ds: Dataset, depths: DepthResult | None = None, options: FuseOptions | None = None, *, progress: bool = True
) -> tuple[trimesh.Trimesh, dict]:
    """TSDF fusion of computed depth (filtered) or, with ``depths=None``, of the views' own sensor depth.

    Views are filtered and integrated one at a time (:func:`fusion_frame`): with a streamed
    :class:`~mvrecon.mvs.depthmaps.DepthResult` only a view's maps and its neighbours' are in
    memory at once.

    Returns
    -------
    mesh : trimesh.Trimesh
    info : dict
        Voxel size, truncation, blocks, memory, the filter settings and the time of each stage
        (``time_filter_s``, ``time_integrate_s``, ``time_extract_s``).
    """
    o = options or FuseOptions()
    box, vs = fusion_grid(ds, o)
    if depths is None and any(not v.has_depth for v in ds.views):
        raise InputError("some views have no depth: run `mvrecon depth` first, or use --method with carving")
    vol = TSDFVolume(box, vs, o.truncation)
    t_filter = t_int = 0.0
    for i in tqdm(range(len(ds)), desc="TSDF", unit="view", disable=not progress):
        t = time.perf_counter()
        d, w = fusion_frame(ds, depths, o, i)
        t_filter += time.perf_counter() - t
        t = time.perf_counter()
        v = ds.views[i]
        vol.integrate(d, v.camera, v.image, weight=w)
        v.release()
        t_int += time.perf_counter() - t
    t = time.perf_counter()
    mesh = vol.extract_mesh(min_component=o.min_component)
    info = dict(
        voxel_size=vs,
        truncation=vol.truncation,
        blocks=vol.n_blocks,
        memory_bytes=vol.nbytes,
        min_conf=o.min_conf,
        min_agree=o.min_agree,
        time_filter_s=t_filter,
        time_integrate_s=t_int,
        time_extract_s=time.perf_counter() - t,
    )
    return mesh, info
