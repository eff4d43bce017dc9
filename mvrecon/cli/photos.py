"""``mvrecon sfm`` (camera poses of plain photos) and ``mvrecon texture`` (texture map for a mesh)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from ..io.atomic import check_writable, refuse_existing
from ..provenance import run_record, sidecar, write_run
from .parser import command, load_dataset, output_args, positive_float, positive_int

EPILOG_SFM = """examples:
  mvrecon sfm photos/ -o photos_ws                    # COLMAP workspace: images/, sparse/0/, database.db
  mvrecon sfm photos/ -o photos_ws --masks photos_masks/ --matcher sequential --scale 0.01
  mvrecon sfm photos/ -o photos_ws --baseline IMG_0001.JPG IMG_0002.JPG 0.25
  mvrecon sfm ../shared/datasets/middlebury-mvs/dinoSparseRing -o dino_ws
  mvrecon info photos_ws                              # then any command reads the workspace
"""

EPILOG_TEXTURE = """examples:
  mvrecon texture scene_dir rec/mesh.ply -o textured.glb          # embedded PNG base colour
  mvrecon texture scene_dir rec/mesh.ply -o textured.obj --size 2048   # + textured.mtl, textured.png
  mvrecon texture dino_ws rec/mesh.ply -o dino.glb --decimate 20000
"""

#: Mesh formats that hold a texture.
TEXTURE_FORMATS = (".glb", ".gltf", ".obj")


def cmd_sfm(args) -> int:
    from ..sfm import run_sfm

    refuse_existing(args.output, args.overwrite)
    baseline = None
    if args.baseline is not None:
        a, b, d = args.baseline
        try:
            baseline = (a, b, positive_float(d))
        except argparse.ArgumentTypeError as e:
            raise InputError(f"--baseline {a} {b} {d}: the distance {e}") from None
    report = run_sfm(
        args.images_dir,
        args.output,
        masks=args.masks,
        matcher=args.matcher,
        scale=args.scale,
        baseline=baseline,
        camera_model=args.camera_model,
        guided_matching=args.guided,
        mapper=args.mapper,
        threads=args.threads or 2,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    options = {"matcher": args.matcher, "masks": args.masks, "scale": args.scale, "baseline": args.baseline,
               "camera_model": args.camera_model, "guided": args.guided, "mapper": args.mapper}  # fmt: skip
    write_run(report.workspace / "run.json", run_record(None, options, sfm=report.as_dict()))
    if args.quiet:  # run_sfm prints its summary unless quiet; the result is worth one line anyway
        print(report.summary())
    print(f"wrote {report.workspace}/ (images/, sparse/0/, database.db, run.json)")
    return 0


def cmd_texture(args) -> int:
    from .. import pipeline
    from ..fusion.texture import texture_mesh
    from ..io.mesh import decimate, load_mesh, mesh_files
    from .reconstruction import write_outputs

    out = check_writable(args.output, args.overwrite)
    if out.suffix.lower() not in TEXTURE_FORMATS:
        raise InputError(f"{out}: a texture needs {', '.join(TEXTURE_FORMATS)} (PLY and STL hold no texture)")
    ds = load_dataset(args)
    mesh = load_mesh(args.mesh)
    faces = args.decimate
    if faces is None and len(mesh.faces) > pipeline.TEXTURE_FACES:
        # the UV atlas (xatlas) takes minutes on a fused mesh of some 10^5 faces (reconstruct --texture
        # always caps at this count; here --decimate may ask for more)
        faces = pipeline.TEXTURE_FACES
        print(f"texture: {len(mesh.faces)} faces decimated to {faces} for the UV atlas (--decimate FACES for another)")
    if faces:  # before texturing: decimation would drop the UVs
        mesh = decimate(mesh, faces)
    textured = texture_mesh(ds, mesh, size=args.size, progress=not args.quiet)
    info = textured.metadata["texture"]
    files = mesh_files(textured, out, up=ds.up if args.up == "auto" else args.up, recenter=args.recenter)
    for p in files:  # an OBJ's MTL and PNG too
        check_writable(p, args.overwrite)
    record = run_record(
        None,
        {"size": args.size, "decimate": faces, "up": args.up, "recenter": args.recenter},
        mesh=str(args.mesh),
        faces=len(textured.faces),
        texture={"size": list(info.size), "charts": info.charts, "views_used": info.views_used,
                 "faces_unseen": info.faces_unseen, "gains": info.gains.tolist()},
        timings_s=info.seconds,
    )  # fmt: skip
    write_outputs(dict(reversed(files.items())), record, out)
    print(f"wrote {out} ({len(textured.faces)} faces, {info.size[0]}x{info.size[1]} texture) and {sidecar(out)}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sfm`` and ``texture`` to the ``mvrecon`` sub-parsers."""
    from ..sfm import CAMERA_MODELS, MAPPERS, MATCHERS

    help = "structure from motion (pycolmap, CPU): a COLMAP workspace from plain photos"
    with command(sub, "sfm", help, cmd_sfm, epilog=EPILOG_SFM) as s:
        s.add_argument("images_dir", type=Path, help="folder of photos (sorted by name for --matcher sequential)")
        output_args(s, "output COLMAP workspace folder")
        s.add_argument("--masks", metavar="DIR", help="folder of masks named like the images: features only inside")
        s.add_argument("--matcher", choices=MATCHERS, default="exhaustive", help="pairs to match (exhaustive)")
        s.add_argument(
            "--camera-model",
            default="auto",
            choices=CAMERA_MODELS,
            help="COLMAP camera model (auto: SIMPLE_RADIAL, or SIMPLE_PINHOLE when the lens proves narrow)",
        )
        s.add_argument(
            "--guided", action="store_true", help="guided matching: more matches, slower; can mis-join weak links"
        )
        s.add_argument(
            "--mapper",
            choices=MAPPERS,
            default="auto",
            help="auto: incremental, then global SfM when images are left out and it agrees (auto)",
        )
        scale = s.add_mutually_exclusive_group()
        scale.add_argument("--scale", type=positive_float, help="multiply the model by S (it is up to a similarity)")
        scale.add_argument(
            "--baseline", nargs=3, metavar=("IMAGE_A", "IMAGE_B", "DIST"), help="known distance between two cameras"
        )
    help = "texture map (UV atlas + PNG) for a mesh from a dataset's views"
    with command(sub, "texture", help, cmd_texture, epilog=EPILOG_TEXTURE, dataset=True, mesh=True) as s:
        s.add_argument("mesh", type=Path, help="mesh file in the dataset's frame (.ply, .obj, .glb, ...)")
        output_args(s, "textured mesh (.glb, .gltf or .obj + .mtl + .png)")
        s.add_argument("--size", type=positive_int, metavar="N", help="texture side in texels (default from the views)")
