"""Stereo: plane sweeps for calibrated views, multi-baseline and two-view matching."""

from ..mvs import plane_sweep, select_neighbors
from .match import StereoMatcher, match
from .multibaseline import multi_baseline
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
