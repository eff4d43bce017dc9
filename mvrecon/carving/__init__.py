"""Volumetric carving: visual hull, voxel coloring, space carving.

:func:`carve` runs a method by name with a :class:`CarveOptions`; the three functions
keep their own keyword arguments.
"""

from .methods import carve
from .options import CARVE_METHODS, CarveOptions
from .silhouette import visual_hull
from .space_carving import space_carving
from .voxel_coloring import voxel_coloring

__all__ = ["CARVE_METHODS", "CarveOptions", "carve", "space_carving", "visual_hull", "voxel_coloring"]
