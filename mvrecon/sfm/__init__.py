"""Structure from motion: camera poses of plain photos (pycolmap on the CPU) as a COLMAP workspace."""

from .align import ALIGNMENTS, RigErrors, rig_errors, similarity
from .colmap_sfm import CAMERA_MODELS, MAPPERS, MATCHERS, SfmReport, is_photo_folder, rescale, run_sfm, sfm_dataset

__all__ = [
    "ALIGNMENTS",
    "CAMERA_MODELS",
    "MAPPERS",
    "MATCHERS",
    "RigErrors",
    "SfmReport",
    "is_photo_folder",
    "rescale",
    "rig_errors",
    "run_sfm",
    "sfm_dataset",
    "similarity",
]
