"""The ``mvrecon`` command line.

Every command: ``--help``; progress bars on long steps (``--quiet`` hides them); on
bad input one line on stderr naming the input and what to do, exit status 2, no
traceback unless ``--debug``; Ctrl-C leaves no partial output and exits 130.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from .errors import MvreconError

EPILOG_INFO = """examples:
  mvrecon info ../shared/datasets/middlebury-mvs/dinoSparseRing
  mvrecon info scene_dir --masks my_masks/
"""

EPILOG_SCENE = """examples:
  mvrecon scene --list
  mvrecon scene dimple-box -o out/dimple-box
  mvrecon scene sphere -o out/sphere --set rig.views=12 --set rig.width=160 --set rig.height=120
"""


def _dataset_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (Middlebury, NeRF, COLMAP, 7-Scenes RGB-D, native scene.json)")
    p.add_argument("--masks", metavar="DIR", help="folder of masks named like the images (any format)")
    p.add_argument(
        "--bbox",
        nargs=6,
        type=float,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="working volume (overrides the dataset's or the estimate)",
    )


def _common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=int, metavar="N", help="worker threads (default NUMBA_NUM_THREADS or all cores)")
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE.toml",
        help="options from a TOML file (same names as the flags); flags given here win",
    )


def load_dataset(args):
    """The dataset named by the common dataset options."""
    from .io import load

    bbox = None if args.bbox is None else (args.bbox[:3], args.bbox[3:])
    return load(args.dataset, masks=args.masks, bbox=bbox)


def cmd_info(args) -> int:
    import numpy as np

    ds = load_dataset(args)
    cams = ds.cameras
    sizes = sorted({(c.width, c.height) for c in cams})
    fx = np.array([c.K[0, 0] for c in cams])
    fy = np.array([c.K[1, 1] for c in cams])
    cx = np.array([c.K[0, 2] for c in cams])
    cy = np.array([c.K[1, 2] for c in cams])
    centers = ds.centers
    print(f"dataset      {ds.root}")
    print(f"format       {ds.format}")
    print(f"views        {len(ds)}  (first: {ds.views[0].name}, last: {ds.views[-1].name})")
    print(f"image size   {', '.join(f'{w}x{h}' for w, h in sizes)}")
    print(f"focal (px)   fx {fx.min():.2f}..{fx.max():.2f}  fy {fy.min():.2f}..{fy.max():.2f}")
    print(
        f"principal    cx {cx.min():.2f}..{cx.max():.2f}  cy {cy.min():.2f}..{cy.max():.2f}"
        "  (top-left pixel centre = 0,0)"
    )
    print(f"cameras      centres span {np.round(centers.min(0), 4).tolist()} .. {np.round(centers.max(0), 4).tolist()}")
    n_mask = sum(v.has_mask for v in ds.views)
    n_rel = len(ds.silhouette_views())
    print(f"masks        {n_mask} of {len(ds)} views ({n_rel} reliable), from {ds.mask_source}")
    n_depth = sum(v.has_depth for v in ds.views)
    if n_depth:
        print(f"depth        {n_depth} of {len(ds)} views")
    if ds.points is not None:
        print(f"points       {len(ds.points)} sparse points")
    bb = ds.bbox
    if bb is None:
        print(f"bounding box unknown ({ds.bbox_source})")
    else:
        size = bb[1] - bb[0]
        print(f"bounding box {np.round(bb[0], 6).tolist()} .. {np.round(bb[1], 6).tolist()}")
        print(f"             size {np.round(size, 6).tolist()}, {ds.bbox_source}")
    for k, v in ds.ground_truth.items():
        print(f"ground truth {k}: {v}")
    if ds.meta.get("undistorted"):
        print(f"note         undistorted on load from {', '.join(ds.meta['undistorted'])}")
    return 0


def _parse_set(items):
    import tomllib

    out = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        if not sep or not key:
            from .errors import InputError

            raise InputError(f"--set {item!r}: expected KEY=VALUE, e.g. rig.views=12")
        try:
            out[key] = tomllib.loads(f"v = {val}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = val
    return out


def cmd_scene(args) -> int:
    from .errors import InputError
    from .scenes import list_scenes, write_scene

    if args.list:
        for name, spec in list_scenes().items():
            print(f"{name:16s} {spec.get('description', '')}")
        return 0
    if not args.name or not args.output:
        raise InputError("mvrecon scene: give a scene NAME and -o DIR (or --list)")
    out = write_scene(
        args.name, args.output, overwrite=args.overwrite, overrides=_parse_set(args.set), progress=not args.quiet
    )
    print(f"wrote {out}/scene.json (images/, masks/, depth/, ground_truth/mesh.ply)")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the contract: one line on stderr, exit status 2).

    Epilogs (the examples) keep their line breaks in every command's help.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(
        prog="mvrecon",
        description="Multi-view volumetric 3D reconstruction from calibrated images.",
    )
    p.add_argument("--version", action="version", version=f"mvrecon {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("info", help="describe a dataset", epilog=EPILOG_INFO)
    _dataset_args(s)
    _common_args(s)
    s.set_defaults(func=cmd_info)

    s = sub.add_parser(
        "scene",
        help="render a synthetic dataset with exact ground truth",
        epilog=EPILOG_SCENE,
    )
    s.add_argument("name", nargs="?", help="scene name (see --list) or a .toml spec")
    s.add_argument("-o", "--output", metavar="DIR", help="output dataset folder")
    s.add_argument("--list", action="store_true", help="list the scenes, one per line")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a spec value, e.g. rig.views=12")
    s.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    _common_args(s)
    s.set_defaults(func=cmd_scene)

    from . import commands

    commands.add_commands(sub, _dataset_args, _common_args)
    return p


def apply_config(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Fill options not given on the command line from ``args.config`` (TOML, keys as the long flags)."""
    import tomllib

    from .errors import InputError

    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[args.command]
    try:
        cfg = tomllib.loads(Path(args.config).read_text())
    except FileNotFoundError:
        raise InputError(f"--config {args.config}: file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"--config {args.config}: invalid TOML ({e})") from None
    cfg = cfg.get(args.command, cfg) if isinstance(cfg.get(args.command), dict) else cfg
    actions = {a.dest: a for a in sub._actions}
    for key, val in cfg.items():
        if isinstance(val, dict):
            continue
        dest = key.replace("-", "_")
        if dest not in actions or dest in ("config", "func"):
            raise InputError(f"--config {args.config}: unknown option {key!r} for `mvrecon {args.command}`")
        if getattr(args, dest) == actions[dest].default:
            a = actions[dest]
            if a.type is not None and not isinstance(val, list | bool):
                try:
                    val = a.type(str(val))
                except (TypeError, ValueError, argparse.ArgumentTypeError) as e:
                    raise InputError(f"--config {args.config}: {key} = {val!r}: {e}") from None
            if a.choices is not None and val not in a.choices:
                raise InputError(f"--config {args.config}: {key} must be one of {', '.join(map(str, a.choices))}")
            setattr(args, dest, val)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    if getattr(args, "config", None) is not None:
        try:
            apply_config(parser, args)
        except MvreconError as e:
            print(f"mvrecon {args.command}: error: {e}", file=sys.stderr)
            return 2
    debug = getattr(args, "debug", False)
    if getattr(args, "quiet", False):
        os.environ["TQDM_DISABLE"] = "1"
    threads = getattr(args, "threads", None)
    if threads is not None:
        import numba

        if not 1 <= threads <= numba.config.NUMBA_NUM_THREADS:
            print(
                f"mvrecon {args.command}: error: --threads must be between 1 and "
                f"{numba.config.NUMBA_NUM_THREADS} (see mvrecon {args.command} --help)",
                file=sys.stderr,
            )
            return 2
        numba.set_num_threads(threads)
    if not debug:
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=RuntimeWarning, module="trimesh")
        warnings.formatwarning = lambda msg, cat, *a, **k: f"mvrecon: warning: {msg}\n"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("mvrecon: interrupted; no partial output was left", file=sys.stderr)
        return 130
    except MvreconError as e:
        if debug:
            raise
        print(f"mvrecon {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as e:
        if debug:
            raise
        print(f"mvrecon {args.command}: error: {e.filename}: {e.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
