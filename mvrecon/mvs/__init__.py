"""Multi-view depth on calibrated views: plane sweep, neighbour selection and depth bounds,
the depth-folder format, and cross-view consistency filtering."""

from .depthmaps import DepthMaps, DepthResult, compute_depths, read_depths, write_depths
from .filtering import consistency_count, filter_depths
from .neighbors import depth_bounds, select_neighbors
from .plane_sweep import SweepOptions, plane_sweep

__all__ = [
    "DepthMaps",
    "DepthResult",
    "SweepOptions",
    "compute_depths",
    "consistency_count",
    "depth_bounds",
    "filter_depths",
    "plane_sweep",
    "read_depths",
    "select_neighbors",
    "write_depths",
]
