"""Stereo: plane sweeps for calibrated views, multi-baseline and two-view matching."""

from .match import StereoMatcher, match
from .multibaseline import multi_baseline
from .plane_sweep import plane_sweep, select_neighbors
from .rectify import depth_from_disparity, disparity_points, rectify, warp_image

__all__ = [
    "StereoMatcher",
    "depth_from_disparity",
    "disparity_points",
    "match",
    "multi_baseline",
    "plane_sweep",
    "rectify",
    "select_neighbors",
    "warp_image",
]
