"""Stereo: plane sweeps for calibrated views, multi-baseline and two-view matching."""

from ..mvs import plane_sweep, select_neighbors
from .match import MatchOptions, StereoMatcher, match
from .multibaseline import MultiBaselineOptions, multi_baseline
from .rectify import depth_from_disparity, disparity_points, rectify, warp_image

__all__ = [
    "MatchOptions",
    "MultiBaselineOptions",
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
