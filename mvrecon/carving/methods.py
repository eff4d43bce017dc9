"""One entry point for the three carving methods by their command-line names."""

from __future__ import annotations

from ..dataset import Dataset
from ..volume import VoxelGrid
from .options import CarveOptions
from .silhouette import check_masks, visual_hull
from .space_carving import space_carving
from .voxel_coloring import voxel_coloring

_FUNCTIONS = {"silhouette": visual_hull, "voxel-coloring": voxel_coloring, "space-carving": space_carving}


def carve(ds: Dataset, method: str, options: CarveOptions | None = None, *, progress: bool = True) -> VoxelGrid:
    """Run one carving method.

    Parameters
    ----------
    ds : Dataset
        Calibrated views (with reliable masks for ``"silhouette"``); the working volume is ``ds.bbox``.
    method : {"silhouette", "voxel-coloring", "space-carving"}
        See :data:`~mvrecon.carving.options.CARVE_METHODS`.
    options : CarveOptions, optional
        Resolution and method options (defaults when None). Options set (not None) that the
        method does not use are refused (see :mod:`mvrecon.carving.options`).
    progress : bool
        Show a progress bar.

    Returns
    -------
    VoxelGrid
        Occupancy and signed distance; colours for the photo methods; ``info`` with the
        parameters used (``info["threshold"]`` is the consistency threshold chosen,
        ``info["mask_coverage"]`` how well the masks agree: :func:`~.silhouette.check_masks`).

    Raises
    ------
    InputError
        Unknown method, or an option the method does not use.
    """
    options = CarveOptions() if options is None else options
    kwargs = options.kwargs_for(method)
    grid = _FUNCTIONS[method](ds, options.resolution, progress=progress, **kwargs)
    if method == "silhouette":
        check_masks(grid, ds)  # the photo methods check their starting hull themselves
    return grid
