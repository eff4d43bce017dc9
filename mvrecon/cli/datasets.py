"""``mvrecon info`` (describe a dataset) and ``mvrecon scene`` (render a synthetic one)."""

from __future__ import annotations

import numpy as np

from ..errors import DatasetError, InputError
from .parser import command, load_dataset, parse_set

EPILOG_INFO = """examples:
  mvrecon info ../shared/datasets/middlebury-mvs/dinoSparseRing
  mvrecon info scene_dir --check     # also decode every image and mask
  mvrecon info scene_dir --masks my_masks/
"""

EPILOG_SCENE = """examples:
  mvrecon scene --list
  mvrecon scene dimple-box -o out/dimple-box
  mvrecon scene sphere -o out/sphere --set rig.views=12 --set rig.width=160 --set rig.height=120
  mvrecon scene wedding-cake -o out/cake_mb --format middlebury   # a *_par.txt folder
"""


def _box_lines(ds) -> list[str]:
    bb = ds.bbox
    if bb is None:
        return [f"bounding box unknown ({ds.bbox_source})"]
    size = bb[1] - bb[0]
    return [
        f"bounding box {np.round(bb[0], 6).tolist()} .. {np.round(bb[1], 6).tolist()}",
        f"             size {np.round(size, 6).tolist()}, {ds.bbox_source}",
    ]


def check_files(ds, progress: bool = True) -> list[str]:
    """Decode every view's image, mask and depth; one line per file that fails (unreadable, mis-sized)."""
    from tqdm import tqdm

    from ..errors import MvreconError

    bad = []
    for v in tqdm(ds.views, desc="checking", unit="view", leave=False, disable=not progress):
        for what in ("image", "mask", "depth"):
            try:
                getattr(v, what)
            except (MvreconError, OSError, ValueError) as e:
                bad.append(f"{v.name} {what}: {e}")
        v.release()
    return bad


def cmd_info(args) -> int:
    ds = load_dataset(args)
    cams = ds.cameras
    sizes = sorted({(c.width, c.height) for c in cams})
    K = np.array([c.K for c in cams])
    fx, fy, cx, cy = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
    centers = ds.centers
    lines = [
        f"dataset      {ds.root}",
        f"format       {ds.format}",
        f"views        {len(ds)}  (first: {ds.views[0].name}, last: {ds.views[-1].name})",
        f"image size   {', '.join(f'{w}x{h}' for w, h in sizes)}",
        f"focal (px)   fx {fx.min():.2f}..{fx.max():.2f}  fy {fy.min():.2f}..{fy.max():.2f}",
        f"principal    cx {cx.min():.2f}..{cx.max():.2f}  cy {cy.min():.2f}..{cy.max():.2f}"
        "  (top-left pixel centre = 0,0)",
        f"cameras      centres span {np.round(centers.min(0), 4).tolist()} .. {np.round(centers.max(0), 4).tolist()}",
        f"masks        {sum(v.has_mask for v in ds.views)} of {len(ds)} views "
        f"({len(ds.silhouette_views())} reliable), from {ds.mask_source}",
    ]
    n_depth = sum(v.has_depth for v in ds.views)
    if n_depth:
        lines.append(f"depth        {n_depth} of {len(ds)} views")
    if ds.points is not None:
        lines.append(f"points       {len(ds.points)} sparse points")
    lines += _box_lines(ds)
    lines += [f"ground truth {k}: {v}" for k, v in ds.ground_truth.items()]
    if ds.meta.get("undistorted"):
        lines.append(f"note         undistorted on load from {', '.join(ds.meta['undistorted'])}")
    if not args.check:
        lines.append("files        images and masks not decoded (--check decodes every one)")
        print("\n".join(lines))
        return 0
    print("\n".join(lines))
    bad = check_files(ds, progress=not args.quiet)
    if bad:
        # every bad file on its own line here; the error stays one line, however many there are
        print("\n".join(f"bad file     {line}" for line in bad))
        shown = "; ".join(bad[:2]) + (f"; and {len(bad) - 2} more, each listed above" if len(bad) > 2 else "")
        raise DatasetError(f"{len(bad)} unreadable or mis-sized file(s): {shown}")
    print(f"files        every image, mask and depth map of the {len(ds)} views decodes at its camera's size")
    return 0


def cmd_scene(args) -> int:
    from ..scenes import list_scenes, write_scene

    if args.list:
        for name, spec in list_scenes().items():
            print(f"{name:16s} {spec.get('description', '')}")
        return 0
    if not args.name or not args.output:
        raise InputError("mvrecon scene: give a scene NAME and -o DIR (or --list)")
    out = write_scene(
        args.name,
        args.output,
        overwrite=args.overwrite,
        overrides=parse_set(args.set),
        progress=not args.quiet,
        format=args.format,
    )
    if args.format == "middlebury":
        print(f"wrote {out}/scene_par.txt (scene*.png, masks/, README.txt with the box, ground_truth/mesh.ply)")
    else:
        print(f"wrote {out}/scene.json (images/, masks/, depth/, ground_truth/mesh.ply)")
    return 0


def register(sub) -> None:
    """Add ``info`` and ``scene`` to the ``mvrecon`` sub-parsers."""
    with command(sub, "info", "describe a dataset", cmd_info, epilog=EPILOG_INFO, dataset=True) as s:
        s.add_argument("--check", action="store_true", help="decode every image and mask; exit 2 on any bad file")
    help = "render a synthetic dataset with exact ground truth"
    with command(sub, "scene", help, cmd_scene, epilog=EPILOG_SCENE) as s:
        s.add_argument("name", nargs="?", help="scene name (see --list) or a .toml spec")
        s.add_argument("-o", "--output", metavar="DIR", help="output dataset folder")
        s.add_argument("--list", action="store_true", help="list the scenes, one per line")
        s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a spec value, e.g. rig.views=12")
        s.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
        s.add_argument(
            "--format",
            choices=("native", "middlebury"),
            default="native",
            help="native (scene.json, exact round trip) or a Middlebury *_par.txt folder (8-bit images, masks/)",
        )
