"""mvrecon: multi-view volumetric 3D reconstruction from calibrated images.

The public API is imported on first use (PEP 562), so that ``import mvrecon`` and the
``mvrecon`` command start without loading numba, Open3D and every kernel up front.
"""

import importlib as _importlib
import warnings as _warnings

from .errors import ConfigurationError, DatasetError, InputError, MemoryLimitError, MvreconError
from .versions import __version__ as __version__

# numba probes TBB first and warns when the installed one is too old; it then uses its own
# thread pool, which is what mvrecon wants anyway.
_warnings.filterwarnings("ignore", message="The TBB threading layer requires TBB")

#: Public name -> module that defines it (imported on first access).
_API = {
    "Camera": "camera",
    "Dataset": "dataset",
    "View": "dataset",
    "VoxelGrid": "volume",
    "ensure_bbox": "bounds",
    "load": "io",
    "save_dataset": "io",
    "load_mesh": "io.mesh",
    "save_mesh": "io.mesh",
    "visual_hull": "carving",
    "voxel_coloring": "carving",
    "space_carving": "carving",
    "plane_sweep": "mvs",
    "patchmatch": "mvs.patchmatch",
    "TSDFVolume": "fusion.tsdf",
}
_SUBPACKAGES = ("stereo", "mvs", "carving", "fusion", "evaluate", "scenes", "io", "methods", "distributed")


def __getattr__(name: str):
    if name in _API:
        value = getattr(_importlib.import_module(f".{_API[name]}", __name__), name)
    elif name in _SUBPACKAGES:
        value = _importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'mvrecon' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API, *_SUBPACKAGES})


__all__ = [
    "Camera",
    "ConfigurationError",
    "Dataset",
    "DatasetError",
    "InputError",
    "MemoryLimitError",
    "MvreconError",
    "TSDFVolume",
    "View",
    "VoxelGrid",
    "ensure_bbox",
    "load",
    "load_mesh",
    "patchmatch",
    "plane_sweep",
    "save_dataset",
    "save_mesh",
    "space_carving",
    "stereo",
    "visual_hull",
    "voxel_coloring",
]
