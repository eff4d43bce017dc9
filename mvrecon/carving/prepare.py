"""What voxel coloring and space carving share: arrays for the kernels and the starting volume."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_fill_holes

from ..bounds import ensure_bbox
from ..dataset import Dataset
from ..errors import InputError
from ..memory import array_bytes, check_memory
from ..volume import VoxelGrid, grid_bytes, grid_shape
from . import photo
from .calibrate import SPREAD_FACTOR, calibrate
from .photo import AGREE, DEFAULT_THRESHOLD, Lattice, PhotoTest, ViewArrays, measure_code
from .silhouette import check_masks, visual_hull
from .views import image_stack, projection_stack


@dataclass
class PhotoSetup:
    """What the photo-consistency kernels take: the packed views and the measure's code and threshold."""

    views: ViewArrays
    measure: int
    threshold: float
    names: list[str]
    info: dict
    method: str = "space-carving"

    def test(self, agree: float, max_angle: float, min_views: int) -> PhotoTest:
        """The kernels' :class:`PhotoTest` (scalars typed so that numba compiles one signature)."""
        cos_min = float(np.cos(np.radians(max_angle)))
        shade = float(photo.SHADE_OFFSET)
        search = int(photo.DEPTH_SEARCH)
        return PhotoTest(
            int(self.measure),
            float(self.threshold),
            float(agree),
            cos_min,
            int(min_views),
            shade,
            search,
            float(photo.DEPTH_STEP),
            bool(photo.CROSS_SECTION),
            float(photo.INWARD_TEST),
            float(photo.HIGHLIGHT_MARGIN[self.method]),
        )


def lattice(grid: VoxelGrid) -> Lattice:
    """The kernels' :class:`Lattice` of a grid."""
    return Lattice(np.asarray(grid.origin, np.float64), float(grid.size))


def photo_setup(
    ds: Dataset,
    measure: str,
    threshold: float | None,
    use_masks: bool,
    grid: VoxelGrid | None = None,
    agree: float = AGREE,
    fallback: float | None = None,
    method: str = "space-carving",
    max_angle: float = photo.MAX_ANGLE,
) -> PhotoSetup:
    """Pack the views for the kernels; ``valid`` is the silhouette where masks are used, else everything.

    With a starting ``grid`` that is the visual hull (``use_masks``), the exposure gains
    and, unless ``threshold`` is given, the threshold are estimated from it
    (:mod:`mvrecon.carving.calibrate`) and the images are divided by the gains. Otherwise
    the threshold is ``threshold``, else ``fallback``, else the measure's default.
    ``method`` picks the factor of the estimated threshold (:data:`~.calibrate.SPREAD_FACTOR`) and
    whether highlights are set aside (:data:`~.photo.HIGHLIGHT_MARGIN`);
    the statistics use the views within ``max_angle`` of a voxel's normal, as the method's test does.
    """
    code = measure_code(measure)
    views = ds.views
    H = max(v.camera.height for v in views)
    W = max(v.camera.width for v in views)
    check_memory(
        array_bytes((len(views), H, W, 3), np.float32) + 2 * array_bytes((len(views), H, W), bool),
        f"{len(views)} views of {W}x{H} (images, masks, occlusion bitmaps)",
        "use fewer or smaller views",
    )
    P, f, wh = projection_stack(views)
    images = image_stack(views, "image")
    valid = np.ones(images.shape[:3], bool)
    if use_masks:
        for i, v in enumerate(views):
            if v.mask_reliable:
                valid[i, : v.camera.height, : v.camera.width] = v.mask
    va = ViewArrays(P, f, wh, np.asarray(ds.centers, np.float64), images, valid)
    cal = None
    if use_masks and grid is not None:
        cal = calibrate(ds, grid, va, lattice(grid), measure, agree, SPREAD_FACTOR[method], max_angle=max_angle)
        images /= cal.gains[:, None, None, :].astype(np.float32)
    if threshold is not None:
        thr, source = float(threshold), "given"
    elif cal is not None and np.isfinite(cal.threshold):
        thr, source = cal.threshold, "estimated from the data"
    else:
        thr = DEFAULT_THRESHOLD[measure] if fallback is None else float(fallback)
        source = "default (no visual hull to measure on)"
    info = {} if cal is None else cal.info()
    info["threshold_source"] = source
    info["highlight_margin"] = float(photo.HIGHLIGHT_MARGIN[method])
    return PhotoSetup(va, code, thr, [v.name for v in views], info, method)


def starting_grid(ds: Dataset, resolution: int, bbox, use_hull: bool | None) -> tuple[VoxelGrid, bool]:
    """The visual hull when reliable masks exist (or ``use_hull``), else a full grid; and whether masks are used."""
    box = bbox if bbox is not None else ensure_bbox(ds)
    if box is None:
        raise InputError("no bounding box: give --bbox (x0 y0 z0 x1 y1 z1) or masks to estimate one")
    have_masks = len(ds.silhouette_views()) >= 2
    if use_hull is None:
        use_hull = have_masks
    shape, _ = grid_shape(box, resolution)
    # colours, sdf, occupancy + the kernels' slot map and per-voxel statistics (estimate)
    need = grid_bytes(shape) + array_bytes(shape, np.int32) + int(0.3 * np.prod(shape)) * 14 * 8
    check_memory(need, f"carving grid {shape[0]}x{shape[1]}x{shape[2]}", "use a lower --resolution")
    if use_hull:
        start = _without_recipe_margin(ds)
        grid = visual_hull(start, resolution, bbox=box)
        check_masks(grid, start)
        if start is not ds:
            r, kept = ds.meta["mask_recipe"], start.meta["mask_recipe"]
            grid.info["start_masks"] = (
                f"the threshold recipe's silhouettes without its {r['dilate'] - r['erode']:g} px margin "
                f"(dilate {kept['dilate']:g}, erode {kept['erode']:g} px)"
            )
        # Carving removes only voxels next to empty ones, and no cavity may be left inside:
        # start from a volume without any (a hull has none unless masks have holes).
        grid.occupancy = binary_fill_holes(grid.occupancy)
    else:
        grid = VoxelGrid.empty(box, resolution, fill=True)
    grid.colors = np.zeros((*grid.shape, 3), np.uint8)
    return grid, use_hull


#: Pixels of the Middlebury recipe's silhouette margin that the photo methods' starting hull keeps
#: (0: none; chosen on the family's tuning seeds 0-7 written as Middlebury folders without masks,
#: where the 3 px the recipe keeps took voxel coloring's median removal from about 64 to 40 % with the
#: threshold's earlier statistic, and from 73.4 to 69.5 % at three times the median loss with today's;
#: docs/carving.md).
RECIPE_MARGIN_KEPT = 0.0


def _without_recipe_margin(ds: Dataset) -> Dataset:
    """``ds`` itself, or, when its masks are the Middlebury threshold recipe's (``ds.meta["mask_recipe"]``)
    with a dilation larger than the erosion, a dataset of the same views whose masks are the recipe's
    closing (erosion = dilation): the silhouettes the threshold found, their dark gaps closed, without
    the recipe's extra margin.

    The recipe widens every silhouette by ``dilate - erode`` pixels (3 px by default) so that a visual
    hull never cuts the object. For photo-consistency that margin is a shell of free space one to two
    voxels thick all round the object, too close to the surface for any view to see it as anything but
    the surface behind it: on the catalogue's dimple-box and wedding-cake written as Middlebury folders
    without masks (24 views at 640x480, 128^3), voxel coloring removed 5 and 21 % of the recipe hull's
    excess from it, and 56 and 70 % from the closing (object lost 1.1 and 0.05 %; from the scenes' exact
    masks 58 and 71 %). The images' own valid pixels stay the recipe's. The recipe erodes by a distance
    transform, so eroding its masks by the margin gives the closing without decoding the images again.
    """
    from scipy.ndimage import distance_transform_edt

    from ..dataset import View

    r = ds.meta.get("mask_recipe")
    if not r or r["dilate"] <= r["erode"]:
        return ds
    erode = max(r["erode"], r["dilate"] - RECIPE_MARGIN_KEPT)
    views = []
    for v in ds.views:
        m = v.mask
        if m is not None and m.any() and not m.all():
            m = distance_transform_edt(m) > erode - r["erode"]
        views.append(View(v.name, v.camera, image=v._sources["image"], mask=m, mask_reliable=v._mask_reliable))
    out = Dataset(views, root=ds.root, format=ds.format, mask_source=f"{ds.mask_source}, margin taken off")
    out.meta["mask_recipe"] = {**r, "erode": erode}
    if ds.bbox is not None:
        out.set_bbox(ds.bbox, ds.bbox_source)
    return out


def finish_sdf(grid: VoxelGrid) -> None:
    """Signed distance after photo carving: the hull's where untouched, half a voxel across carved faces."""
    h = 0.5 * grid.size
    if grid.sdf is None:
        grid.sdf = np.where(grid.occupancy, -h, h).astype(np.float32)
    else:
        grid.sdf = np.where(grid.occupancy, np.maximum(grid.sdf, -h), np.maximum(grid.sdf, h)).astype(np.float32)
