"""Stereo: plane sweeps for calibrated views, multi-baseline and two-view matching."""

from .plane_sweep import plane_sweep, select_neighbors

__all__ = ["plane_sweep", "select_neighbors"]
