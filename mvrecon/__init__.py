"""mvrecon: multi-view volumetric 3D reconstruction from calibrated images."""

from .camera import Camera
from .dataset import Dataset, View
from .errors import ConfigurationError, DatasetError, InputError, MemoryLimitError, MvreconError
from .io import load, save_dataset

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "ConfigurationError",
    "Dataset",
    "DatasetError",
    "InputError",
    "MemoryLimitError",
    "MvreconError",
    "View",
    "load",
    "save_dataset",
]
