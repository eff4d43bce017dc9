"""mvrecon: multi-view volumetric 3D reconstruction from calibrated images."""

import warnings as _warnings

# numba probes TBB first and warns when the installed one is too old; it then uses its own
# thread pool, which is what mvrecon wants anyway.
_warnings.filterwarnings("ignore", message="The TBB threading layer requires TBB")

from . import stereo
from .bounds import ensure_bbox
from .camera import Camera
from .carving import space_carving, visual_hull, voxel_coloring
from .dataset import Dataset, View
from .errors import ConfigurationError, DatasetError, InputError, MemoryLimitError, MvreconError
from .fusion.tsdf import TSDFVolume
from .io import load, save_dataset
from .io.mesh import load_mesh, save_mesh
from .mvs import plane_sweep
from .versions import __version__ as __version__
from .volume import VoxelGrid

__all__ = [
    "Camera",
    "TSDFVolume",
    "ConfigurationError",
    "Dataset",
    "DatasetError",
    "InputError",
    "MemoryLimitError",
    "MvreconError",
    "View",
    "ensure_bbox",
    "VoxelGrid",
    "load",
    "plane_sweep",
    "stereo",
    "load_mesh",
    "save_dataset",
    "save_mesh",
    "space_carving",
    "visual_hull",
    "voxel_coloring",
]
