"""Kernels of the sweep family, shared by two-view matching, multi-baseline stereo and the plane sweep.

A layer below :mod:`mvrecon.stereo` and :mod:`mvrecon.mvs` (it imports neither), in the spirit of
scikit-image's shared optical-flow driver: the methods are thin modules over these kernels.

- :mod:`~mvrecon.kernels.sampling`: bilinear samples through a homography (a plane's, or a shift);
- :mod:`~mvrecon.kernels.windows`: window sums by running sums (2-D images and integer volumes);
- :mod:`~mvrecon.kernels.costs`: the one cost vocabulary (``sad``, ``ssd``, ``zncc``, ``census``, ...;
  aliases ``ad``, ``sd``), census signatures, ZNCC from window sums, best k of N;
- :mod:`~mvrecon.kernels.sweep`: the multi-view sweep (plane sweep, multi-baseline): per-view window
  costs of sampled views, combined by best k of N, for every hypothesis;
- :mod:`~mvrecon.kernels.wta`: winner-take-all + parabola + confidence (its one definition);
- :mod:`~mvrecon.kernels.checks`: checks of option values, shared by the options dataclasses.
"""

from .costs import COST_ALIASES, COST_NAMES, INVALID, best_k_mean, canonical_cost, census_transform, zncc_cost
from .sampling import bilinear, bilinear_pixel, homography_sample
from .sweep import SweepInputs, sweep_volume, view_cost
from .windows import box_filter, box_sum, box_volume_into
from .wta import confidence, parabola, runner_up, subpixel_at, winner, wta_volume

__all__ = [
    "COST_ALIASES",
    "COST_NAMES",
    "INVALID",
    "SweepInputs",
    "best_k_mean",
    "bilinear",
    "bilinear_pixel",
    "box_filter",
    "box_sum",
    "box_volume_into",
    "canonical_cost",
    "census_transform",
    "confidence",
    "homography_sample",
    "parabola",
    "runner_up",
    "subpixel_at",
    "sweep_volume",
    "view_cost",
    "winner",
    "wta_volume",
    "zncc_cost",
]
