"""Depth-map fusion (TSDF) and meshing."""
