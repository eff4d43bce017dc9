"""Volumetric carving: visual hull, voxel coloring, space carving."""

from .silhouette import visual_hull
from .space_carving import space_carving
from .voxel_coloring import voxel_coloring

__all__ = ["space_carving", "visual_hull", "voxel_coloring"]
