"""Stereo: plane sweeps for calibrated views, multi-baseline and two-view matching."""

from .multibaseline import multi_baseline
from .plane_sweep import plane_sweep, select_neighbors

__all__ = ["multi_baseline", "plane_sweep", "select_neighbors"]
