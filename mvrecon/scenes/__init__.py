"""Synthetic scenes with exact ground truth (specs in the top-level ``scenes/`` folder)."""

from .catalog import build_scene, get_spec, ground_truth_mesh, list_scenes, scene_shape, write_scene
from .family import REPORT_SEEDS, TUNE_SEEDS, build_family_scene, family_spec
from .random_dots import random_dot_pair
from .render import Renderer, Surface
from .rigs import line, pair, turntable
from .shapes import Shape, make_shape

__all__ = [
    "REPORT_SEEDS",
    "TUNE_SEEDS",
    "build_family_scene",
    "family_spec",
    "Renderer",
    "Shape",
    "Surface",
    "build_scene",
    "get_spec",
    "ground_truth_mesh",
    "line",
    "list_scenes",
    "make_shape",
    "pair",
    "random_dot_pair",
    "scene_shape",
    "turntable",
    "write_scene",
]
