"""Structure from motion on the CPU with pycolmap: SIFT, matching, incremental (then global) mapping.

The pipeline of Schönberger & Frahm, "Structure-from-Motion Revisited" (CVPR 2016), as pycolmap
4.x exposes it: :func:`pycolmap.extract_features` (SIFT, Lowe 2004), :func:`pycolmap.match_exhaustive`
or :func:`pycolmap.match_sequential` (with two-view geometric verification), then
:func:`pycolmap.incremental_mapping` (bundle adjustment by Ceres). The output is a COLMAP workspace
(``images/``, ``sparse/0/``, ``database.db``) that :func:`mvrecon.io.load` reads.

When incremental mapping leaves images out (a sparse ring whose weak links split it into several
models), global SfM (GLOMAP: Pan et al., ECCV 2024; :func:`pycolmap.global_mapping`, rotation averaging
then global positioning) runs on the pairs re-verified with the intrinsics the incremental model
estimated; its model replaces the incremental one only when it registers more images and agrees with
every incremental model on the images they share (see :func:`run_sfm`'s ``mapper``).

The model is known up to a similarity (rotation, translation, scale): from images alone nothing
fixes the metric scale. ``scale=`` multiplies it by a factor, ``baseline=`` sets the distance between
two named cameras.

Determinism: the random seed of every RANSAC and of the mapper is fixed (``pycolmap.set_random_seed``
and ``random_seed`` options) and the mapper and bundle adjustment run on one thread. Feature
extraction and matching run on ``threads`` threads, and that is not quite order-free: two runs of
dinoRing (48 views, 2 threads) gave models with 3988 and 3986 points whose largest rotation errors
differed by 0.005 degrees. Different pycolmap, Ceres or BLAS builds may differ more.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DatasetError, InputError
from ..io.atomic import atomic_dir, refuse_existing
from ..io.images import IMAGE_EXTENSIONS_READ, image_size, read_mask
from ..io.masks import masks_from_folder

MATCHERS = ("exhaustive", "sequential")
#: ``auto``: incremental, then global SfM when images are left out; ``incremental``: never global;
#: ``global``: try global SfM even when incremental mapping registered every image.
MAPPERS = ("auto", "incremental", "global")
#: The smallest share of the images that must register (else :class:`DatasetError`).
MIN_REGISTERED_FRACTION = 0.5
#: The fewest registered images that make a model.
MIN_REGISTERED = 3
#: The seed of every random choice pycolmap makes (RANSAC, the mapper's initial pair).
SEED = 0
#: SIFT's peak threshold (COLMAP's default is 0.02 / 3): lower keeps the weak corners of sparsely
#: textured objects; on the Middlebury dino it takes adjacent ring views from 15 to 80+ verified matches.
PEAK_THRESHOLD = 0.001
#: Lowe's ratio test (COLMAP's default 0.8), relaxed a little: geometric verification re-checks every match.
MAX_RATIO = 0.85
#: The fewest 2D-3D inliers that register an image (COLMAP's default 30) and their least share of its
#: correspondences (default 0.25): a sparse ring of an untextured object links its views by 20 to 40
#: verified matches, of which only some see a triangulated point; on dinoSparseRing this registers
#: 10 of 16 views without guided matching (8 with COLMAP's defaults), the 48-view ring is unchanged.
ABS_POSE_MIN_INLIERS = 15
ABS_POSE_MIN_INLIER_RATIO = 0.1
#: Verified matches that make a pair usable by the mapper (COLMAP's default 15).
MIN_NUM_MATCHES = 10
#: Camera models without distortion parameters: bundle adjustment refines only the focal length.
NO_DISTORTION = ("SIMPLE_PINHOLE", "PINHOLE")
#: ``camera_model=`` choices: ``auto`` (see :data:`NARROW_FOCAL`) or a COLMAP model.
CAMERA_MODELS = ("auto", "SIMPLE_RADIAL", "SIMPLE_PINHOLE", "PINHOLE", "RADIAL", "OPENCV")
#: ``camera_model="auto"`` maps with ``SIMPLE_RADIAL`` first and switches to ``SIMPLE_PINHOLE`` when
#: that model's focal length exceeds this many times the larger image side (a field of view under
#: 28 degrees), or when it registers nothing. Across so narrow a view a radial term bends the image by
#: a fraction of its effect on a wide lens and trades off against the focal length and the poses: left
#: free it drifts and the mapper fragments or mis-joins the views. The value is the physical limit
#: above, not a fit: both Middlebury lenses (f = 2.4 and 5.2 x the width) are beyond it, a phone's main
#: camera (about 0.7) and lenses up to 50 mm full-frame equivalent (1.4) below it.
NARROW_FOCAL = 2.0
#: RANSAC threshold (pixels) of the re-verification before global SfM (COLMAP's default 4): with the
#: focal length known, essential matrices at 2 px give dinoSparseRing relative rotations that rotation
#: averaging closes into one ring (16 of 16 views); at 4 px and at 1 px it landed in wrong minima
#: (rotations 40 to 70 degrees off the published ones), the kind the agreement check below refuses.
GLOBAL_VERIFY_MAX_ERROR = 2.0
#: How far the global model may depart from an incremental model on their shared images (after the
#: best similarity of the centres) and still replace it: rotations in degrees, centres as a share of
#: the incremental model's extent. On dinoSparseRing the sound global model departs from the two
#: incremental ones by 0.2 and 1.2 degrees, 0.1 and 1.0 %; wrong minima by tens of degrees and percent.
GLOBAL_AGREE_DEG = 5.0
GLOBAL_AGREE_FRACTION = 0.05


@dataclass
class SfmReport:
    """What a structure-from-motion run found.

    Attributes
    ----------
    workspace : Path
        The COLMAP workspace written (``images/``, ``sparse/0/``, ``database.db``).
    images : int
        Input images.
    registered : int
        Images with a pose in the model written.
    registered_names : list of str
    mean_reprojection_error : float
        Mean reprojection error of the model's observations, pixels.
    points : int
        Sparse 3D points.
    models : int
        Models incremental mapping made (more than one means the images fell in groups it could not
        link; the largest is written unless global SfM joined them).
    mapper : str
        Which mapper made the model written: ``"incremental"`` or ``"global"``.
    scale : float
        Factor the model was multiplied by after mapping (1 when none was asked for).
    scale_note : str
        How the metric scale is (or is not) fixed.
    seconds : dict
        Wall time of each step.
    camera_model : str
        The COLMAP camera model of the model written.
    camera_note : str
        Why that model (given, a wide lens, or ``SIMPLE_RADIAL gave way: ...``).
    """

    workspace: Path
    images: int
    registered: int
    registered_names: list[str]
    mean_reprojection_error: float
    points: int
    models: int
    mapper: str = "incremental"
    scale: float = 1.0
    scale_note: str = ""
    seconds: dict = field(default_factory=dict)
    camera_model: str = "SIMPLE_RADIAL"
    camera_note: str = ""

    def summary(self) -> str:
        """One line for people: registered of N, reprojection error, points, scale."""
        return (
            f"SfM: {self.registered} of {self.images} images registered, mean reprojection error "
            f"{self.mean_reprojection_error:.3f} px, {self.points} points ({self.mapper} mapping, "
            f"{self.camera_model} cameras); {self.scale_note}"
        )

    def as_dict(self) -> dict:
        """JSON-ready fields (for run.json)."""
        return {
            "workspace": str(self.workspace),
            "images": self.images,
            "registered": self.registered,
            "registered_names": list(self.registered_names),
            "mean_reprojection_error_px": self.mean_reprojection_error,
            "points": self.points,
            "models": self.models,
            "mapper": self.mapper,
            "scale": self.scale,
            "scale_note": self.scale_note,
            "seconds": dict(self.seconds),
            "camera_model": self.camera_model,
            "camera_note": self.camera_note,
        }


def list_images(images_dir: str | Path) -> list[Path]:
    """The image files directly inside ``images_dir``, sorted by name (the order of a sequence)."""
    d = Path(images_dir)
    if not d.is_dir():
        raise InputError(f"{d}: not a folder of images")
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS_READ)
    if not files:
        raise InputError(f"{d}: no images ({', '.join(IMAGE_EXTENSIONS_READ)}) in the folder")
    return files


def is_photo_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder of plain images that no dataset format recognises (SfM's input)."""
    from ..io import FORMATS

    p = Path(path)
    if not p.is_dir() or any(module.detect(p) for module in FORMATS.values()):
        return False
    return any(f.is_file() and f.suffix.lower() in IMAGE_EXTENSIONS_READ for f in p.iterdir())


def _write_masks(files: list[Path], masks: str | Path, out: Path) -> None:
    """COLMAP's mask files, ``<image name>.png`` (0 = no features there), from mvrecon's masks."""
    from PIL import Image

    out.mkdir()
    for img, mp in zip(files, masks_from_folder(masks, [f.name for f in files]), strict=True):
        # an image without a mask keeps all its features: an all-white mask
        m = np.ones(image_size(img)[::-1], bool) if mp is None else read_mask(mp)
        if m.shape != image_size(img)[::-1]:
            raise InputError(f"--masks {mp}: mask is {m.shape[1]}x{m.shape[0]}, image {img.name} is not")
        Image.fromarray(m.astype(np.uint8) * 255).save(out / f"{img.name}.png")


def _options(
    *,
    threads: int,
    matcher: str,
    masks_dir: Path | None,
    camera_model: str,
    single_camera: bool,
    features: int,
    guided: bool,
):
    """The pycolmap option objects of the three steps (CPU only, seeded)."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    if masks_dir is not None:
        reader.mask_path = str(masks_dir)
    extract = pycolmap.FeatureExtractionOptions()
    # one thread: with a pool the result varied between identical runs (dinoSparseRing at two threads:
    # 10 to 16 views registered, rotations 1.05 to 1.38 degrees off); on one thread three runs gave
    # the same model, at 3 to 7 s of extraction. Matching keeps ``threads``.
    extract.num_threads = 1
    extract.use_gpu = False
    extract.sift.peak_threshold = PEAK_THRESHOLD
    extract.sift.max_num_features = int(features)
    match = pycolmap.FeatureMatchingOptions()
    match.num_threads = threads
    match.use_gpu = False
    match.guided_matching = guided
    match.sift.max_ratio = MAX_RATIO
    verify = pycolmap.TwoViewGeometryOptions()
    verify.ransac.random_seed = SEED
    mode = pycolmap.CameraMode.SINGLE if single_camera else pycolmap.CameraMode.AUTO
    return reader, extract, match, verify, mode


def _mapping_options(camera_model: str):
    """Incremental mapping's options for ``camera_model``: seeded, one thread, principal point fixed."""
    import pycolmap

    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = 1  # one thread: the same model every run
    # keep the smaller models too (COLMAP drops those under 10 images): global SfM is checked against them
    mapping.min_model_size = MIN_REGISTERED
    mapping.random_seed = SEED
    mapping.mapper.random_seed = SEED
    mapping.mapper.num_threads = 1
    mapping.mapper.abs_pose_min_num_inliers = ABS_POSE_MIN_INLIERS
    mapping.mapper.abs_pose_min_inlier_ratio = ABS_POSE_MIN_INLIER_RATIO
    mapping.min_num_matches = MIN_NUM_MATCHES
    mapping.triangulation.random_seed = SEED
    mapping.ba_refine_principal_point = False
    if camera_model in NO_DISTORTION:  # nothing to refine, and nothing for a narrow lens to drift into
        mapping.ba_refine_extra_params = False
        mapping.mapper.abs_pose_refine_extra_params = False
    return mapping


def _narrow_lens(parts: list) -> str | None:
    """Why the radial model should give way to a pinhole one (see :data:`NARROW_FOCAL`), or None."""
    if not parts:
        return "the radial model registered no images"
    rec = parts[0]
    ratios = [c.focal_length / max(c.width, c.height) for c in rec.cameras.values()]
    ratio = float(np.median(ratios))
    if ratio <= NARROW_FOCAL:
        return None
    fov = float(np.degrees(2 * np.arctan(0.5 / ratio)))
    return f"its focal length is {ratio:.1f} x the image size (a narrow lens, {fov:.0f} degree field of view)"


def _to_pinhole(db: Path) -> None:
    """Replace every camera of a database by a ``SIMPLE_PINHOLE`` one with the same focal guess and centre."""
    import pycolmap

    database = pycolmap.Database.open(str(db))
    try:
        for cam in database.read_all_cameras():
            f, cx, cy = cam.focal_length, cam.principal_point_x, cam.principal_point_y
            new = pycolmap.Camera(model="SIMPLE_PINHOLE", width=cam.width, height=cam.height, params=[f, cx, cy],
                                  camera_id=cam.camera_id)  # fmt: skip
            new.has_prior_focal_length = cam.has_prior_focal_length
            database.update_camera(new)
    finally:
        database.close()


def _by_size(models: dict) -> list:
    """The models, most registered images first (lowest id on ties)."""
    return [models[k] for k in sorted(models, key=lambda k: (-models[k].num_reg_images(), k))]


def _poses(rec) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Image name -> (world-to-camera rotation, camera centre) of a model's registered images."""
    out = {}
    for i in rec.reg_image_ids():
        pose = rec.images[i].cam_from_world()
        R = pose.rotation.matrix()
        out[rec.images[i].name] = (R, -R.T @ np.asarray(pose.translation))
    return out


def _disagreement(rec, other) -> tuple[float, float] | None:
    """Largest rotation (degrees) and centre (share of ``other``'s extent) difference of two models.

    Measured on their shared images after the best similarity of the centres; None when they share
    fewer than 3 images (nothing to compare).
    """
    from .align import similarity

    a, b = _poses(rec), _poses(other)
    common = sorted(set(a) & set(b))
    if len(common) < 3:
        return None
    src = np.array([a[n][1] for n in common])
    dst = np.array([b[n][1] for n in common])
    s, R, t = similarity(src, dst)
    extent = max(float(np.linalg.norm(dst[:, None] - dst[None], axis=2).max()), 1e-12)
    centre = float(np.linalg.norm(s * src @ R.T + t - dst, axis=1).max()) / extent
    cos = [(np.trace(a[n][0] @ R.T @ b[n][0].T) - 1) / 2 for n in common]
    return float(np.degrees(np.arccos(np.clip(min(cos), -1, 1)))), centre


def _global_options(camera_model: str):
    """GLOMAP's options: CPU, seeded, one thread; bundle adjustment refines what the incremental one does."""
    import pycolmap

    g = pycolmap.GlobalPipelineOptions()
    g.num_threads = 1
    g.random_seed = SEED
    g.min_num_matches = MIN_NUM_MATCHES
    m = g.mapper
    m.num_threads = 1
    m.random_seed = m.rotation_averaging.random_seed = m.global_positioning.random_seed = SEED
    m.retriangulation.random_seed = SEED
    m.global_positioning.use_gpu = False
    m.bundle_adjustment.ceres.use_gpu = False
    m.bundle_adjustment.refine_principal_point = False
    m.bundle_adjustment.refine_extra_params = camera_model not in NO_DISTORTION
    return g


def _global_model(pycolmap, db: Path, images: Path, work: Path, parts: list, camera_model: str, threads: int):
    """Global SfM on a copy of ``db`` whose cameras hold the intrinsics of the incremental ``parts``.

    Without a focal length the relative poses come from fundamental matrices with a guessed focal
    (1.2 x the image size: 4 times too short for the Middlebury lens), and rotation averaging of those
    fails; the incremental models' cameras, marked as priors, make the re-verification estimate
    essential matrices. Returns the global model, or None when it does not agree with every part
    (:data:`GLOBAL_AGREE_DEG`, :data:`GLOBAL_AGREE_FRACTION`).
    """
    copy = work / "global.db"
    shutil.copy(db, copy)
    database = pycolmap.Database.open(str(copy))
    try:
        for rec in reversed(parts):  # the largest model's estimate wins where two hold one camera
            for cam_id in {rec.images[i].camera_id for i in rec.reg_image_ids()}:
                cam = database.read_camera(cam_id)
                cam.params = rec.cameras[cam_id].params
                cam.has_prior_focal_length = True
                database.update_camera(cam)
        database.clear_two_view_geometries()
    finally:
        database.close()
    verify = pycolmap.TwoViewGeometryOptions()
    verify.ransac.random_seed = SEED
    verify.ransac.max_error = GLOBAL_VERIFY_MAX_ERROR
    verify.compute_relative_pose = True
    verifier = pycolmap.GeometricVerifierOptions()
    verifier.num_threads = threads
    pycolmap.geometric_verification(copy, verifier_options=verifier, two_view_geometry_options=verify)
    models = _by_size(pycolmap.global_mapping(copy, images, work / "global", options=_global_options(camera_model)))
    if not models:
        return None
    for rec in parts:
        d = _disagreement(models[0], rec)
        if d is not None and (d[0] > GLOBAL_AGREE_DEG or d[1] > GLOBAL_AGREE_FRACTION):
            return None
    return models[0]


def _centre(rec, name: str) -> np.ndarray:
    im = rec.find_image_with_name(name)
    if im is None or not im.has_pose:
        raise InputError(f"baseline: image {name!r} is not registered in the model")
    pose = im.cam_from_world()
    return -pose.rotation.matrix().T @ np.asarray(pose.translation)


def rescale(rec, *, scale: float | None = None, baseline: tuple[str, str, float] | None = None) -> tuple[float, str]:
    """Multiply a pycolmap reconstruction's scale in place; returns (factor, note on the scale).

    Parameters
    ----------
    rec : pycolmap.Reconstruction
    scale : float, optional
        Factor to multiply the model by.
    baseline : (str, str, float), optional
        Two image names and their known distance (scene units): the factor that makes the model's
        distance between the two camera centres equal to it.
    """
    import pycolmap

    if scale is not None and baseline is not None:
        raise InputError("give scale or baseline, not both")
    if baseline is not None:
        a, b, dist = baseline
        if not dist > 0:
            raise InputError(f"baseline distance must be positive (got {dist})")
        d = float(np.linalg.norm(_centre(rec, a) - _centre(rec, b)))
        if d <= 0:
            raise InputError(f"baseline: images {a!r} and {b!r} have the same camera centre")
        factor, note = dist / d, f"scale fixed by the baseline {a}-{b} = {dist:g}"
    elif scale is not None:
        if not 0 < scale < float("inf"):
            raise InputError(f"scale must be a positive number (got {scale})")
        factor, note = float(scale), f"model multiplied by {scale:g} (scale given)"
    else:
        return 1.0, "scale arbitrary: the model is up to a similarity (pass scale= or a known baseline)"
    rec.transform(pycolmap.Sim3d(factor, pycolmap.Rotation3d(), np.zeros(3)))
    return factor, note


def _check_registered(n_reg: int, n: int, images_dir: Path, models: int) -> None:
    if n_reg >= MIN_REGISTERED and n_reg >= MIN_REGISTERED_FRACTION * n:
        return
    extra = f" (largest of {models} disconnected models)" if models > 1 else ""
    raise DatasetError(
        f"{images_dir}: only {n_reg} of {n} images registered{extra}; need at least {MIN_REGISTERED} and "
        f"{MIN_REGISTERED_FRACTION:.0%}: use more overlapping, textured photos (or --masks to keep features on "
        "the object, --matcher exhaustive for unordered photos)"
    )


def _stage_images(files: list[Path], dst: Path) -> None:
    """The workspace's ``images/``: hard links where the file system allows, else copies."""
    dst.mkdir()
    for f in files:
        try:
            (dst / f.name).hardlink_to(f.resolve())
        except OSError:
            shutil.copy2(f, dst / f.name)


def run_sfm(
    images_dir: str | Path,
    workspace: str | Path,
    *,
    masks: str | Path | None = None,
    matcher: str = "exhaustive",
    scale: float | None = None,
    baseline: tuple[str, str, float] | None = None,
    camera_model: str = "auto",
    single_camera: bool | None = None,
    max_features: int = 8192,
    guided_matching: bool = False,
    mapper: str = "auto",
    threads: int = 2,
    overwrite: bool = False,
    progress: bool = True,
) -> SfmReport:
    """Recover the cameras of a folder of plain photos (pycolmap on the CPU) into a COLMAP workspace.

    Parameters
    ----------
    images_dir : path
        Folder of images (PNG, JPEG, ...), in sequence order for ``matcher="sequential"``.
    workspace : path
        Output folder: ``images/`` (links to or copies of the inputs), ``sparse/0/`` (the model,
        binary), ``database.db`` (features and matches). Built beside and swapped in when complete.
    masks : path, optional
        Folder of masks named like the images: features are kept only where the mask is set.
    matcher : {"exhaustive", "sequential"}
        Every pair (unordered photos, up to a few hundred), or neighbours in name order (video,
        turntables in order; quadratic overlap of 10, no loop closure).
    scale, baseline : optional
        Fix the arbitrary scale: multiply the model by ``scale``, or make the distance between the
        centres of the two named images ``baseline = (name_a, name_b, distance)``.
    camera_model : str
        COLMAP camera model, or ``"auto"`` (default): ``SIMPLE_RADIAL`` (the loader undistorts it),
        replaced by ``SIMPLE_PINHOLE`` when the radial model's focal length shows a narrow lens
        (:data:`NARROW_FOCAL`: over 2 x the larger image side, the Middlebury rings) or when it
        registers nothing. Across a narrow view a free radial term is poorly constrained and drifts:
        on dinoRing SIMPLE_RADIAL leaves 40 of 48 views in 17 fragments, on dinoSparseRing it
        registers all 16 in a model 35 degrees off the published rotations.
    single_camera : bool, optional
        One camera shared by every image; default when all images have the same size.
    max_features : int
        SIFT features kept per image (the strongest; matching time grows with its square).
    guided_matching : bool
        Match again under the verified two-view geometry: more matches across wide baselines, slower
        matching. Off by default: where a pair has only a few dozen correct matches, the geometry it
        is guided by can be wrong, and with a narrow lens the mapper then joins two halves of a ring
        in a mirrored (Necker-reversed) pose at a low reprojection error (dinoSparseRing: 16 of 16
        views "registered" at 0.9 px with rotations off by 70 to 160 degrees).
    mapper : {"auto", "incremental", "global"}
        ``auto``: incremental mapping, then, if it left images out, global SfM on the pairs re-verified
        with the focal length it found; the global model is kept when it registers more images and
        agrees with every incremental model (rotations within 5 degrees, centres within 5 %).
        ``incremental``: never global. ``global``: try global SfM even when every image registered
        (kept under the same checks when it registers at least as many).
    threads : int
        Threads for matching (extraction and the mappers use one, for determinism).
    overwrite : bool
        Replace an existing workspace.
    progress : bool
        Print each step.

    Returns
    -------
    SfmReport

    Raises
    ------
    DatasetError
        When fewer than 3 images, or fewer than half of them, register.
    """
    import pycolmap

    if matcher not in MATCHERS:
        raise InputError(f"matcher must be one of {', '.join(MATCHERS)} (got {matcher!r})")
    if mapper not in MAPPERS:
        raise InputError(f"mapper must be one of {', '.join(MAPPERS)} (got {mapper!r})")
    if camera_model not in CAMERA_MODELS:
        raise InputError(f"camera_model must be one of {', '.join(CAMERA_MODELS)} (got {camera_model!r})")
    images_dir = Path(images_dir)
    files = list_images(images_dir)
    if len(files) < MIN_REGISTERED:
        raise DatasetError(f"{images_dir}: {len(files)} images; structure from motion needs at least {MIN_REGISTERED}")
    out = refuse_existing(workspace, overwrite)
    if single_camera is None:
        single_camera = len({image_size(f) for f in files}) == 1
    pycolmap.set_random_seed(SEED)
    say = print if progress else (lambda *a, **k: None)
    level = pycolmap.logging.minloglevel
    # COLMAP logs every image and pair at INFO; our own lines say what is going on
    pycolmap.logging.minloglevel = 1 if progress else 2
    try:
        steps = {"threads": threads, "matcher": matcher, "camera_model": camera_model,
                 "single_camera": single_camera, "features": max_features, "guided": guided_matching}  # fmt: skip
        report = _run(pycolmap, files, images_dir, out, masks, scale, baseline, overwrite, say, steps, mapper)
    finally:
        pycolmap.logging.minloglevel = level
    say(report.summary())
    return report


def _run(
    pycolmap, files, images_dir, out, masks, scale, baseline, overwrite, say, steps: dict, mapper: str
) -> SfmReport:
    """The pycolmap steps into a temporary folder swapped in for ``out`` (see :func:`run_sfm`).

    ``steps`` holds :func:`_options`' keyword arguments but the mask folder.
    """
    matcher = steps["matcher"]
    import time

    seconds = {}
    with atomic_dir(out, overwrite) as tmp:
        _stage_images(files, tmp / "images")
        mdir = None
        if masks is not None:
            mdir = tmp / "masks"
            _write_masks(files, masks, mdir)
        model = steps["camera_model"]
        first = "SIMPLE_RADIAL" if model == "auto" else model
        reader, extract, match, verify, mode = _options(masks_dir=mdir, **{**steps, "camera_model": first})
        db = tmp / "database.db"
        t = time.perf_counter()
        say(f"sfm: SIFT features of {len(files)} images")
        pycolmap.extract_features(
            db, tmp / "images", camera_mode=mode, reader_options=reader, extraction_options=extract,
            device=pycolmap.Device.cpu,
        )  # fmt: skip
        seconds["features"] = time.perf_counter() - t
        t = time.perf_counter()
        say(f"sfm: {matcher} matching")
        pair_up = pycolmap.match_exhaustive if matcher == "exhaustive" else pycolmap.match_sequential
        pair_up(db, matching_options=match, verification_options=verify, device=pycolmap.Device.cpu)
        seconds["matching"] = time.perf_counter() - t
        t = time.perf_counter()
        say(f"sfm: incremental mapping ({first})")
        with tempfile.TemporaryDirectory(dir=tmp) as maps_dir:
            options = _mapping_options(first)
            parts = _by_size(pycolmap.incremental_mapping(db, tmp / "images", maps_dir, options=options))
            used_model, model_note = first, "given" if model != "auto" else "a wide lens"
            why = _narrow_lens(parts) if model == "auto" else None
            if why is not None:
                say(f"sfm: incremental mapping again (SIMPLE_PINHOLE: {why})")
                _to_pinhole(db)
                used_model, model_note = "SIMPLE_PINHOLE", f"SIMPLE_RADIAL gave way: {why}"
                redo = Path(maps_dir) / "pinhole"
                redo.mkdir()
                parts = _by_size(pycolmap.incremental_mapping(db, tmp / "images", redo,
                                                              options=_mapping_options(used_model)))  # fmt: skip
            rec, used = (parts[0] if parts else None), "incremental"
            n_reg = 0 if rec is None else rec.num_reg_images()
            seconds["mapping"] = time.perf_counter() - t
            if parts and (mapper == "global" or (mapper == "auto" and n_reg < len(files))):
                t = time.perf_counter()
                say(f"sfm: global mapping ({n_reg} of {len(files)} images in the largest of {len(parts)} models)")
                g = _global_model(pycolmap, db, tmp / "images", Path(maps_dir), parts, used_model,
                                  steps["threads"])  # fmt: skip
                if g is not None and g.num_reg_images() >= (n_reg if mapper == "global" else n_reg + 1):
                    rec, used, n_reg = g, "global", g.num_reg_images()
                seconds["global_mapping"] = time.perf_counter() - t
            _check_registered(n_reg, len(files), images_dir, len(parts))
            factor, note = rescale(rec, scale=scale, baseline=baseline)
            (tmp / "sparse" / "0").mkdir(parents=True)
            rec.write(tmp / "sparse" / "0")
        names = sorted(rec.images[i].name for i in rec.reg_image_ids())
        report = SfmReport(
            out, len(files), n_reg, names, float(rec.compute_mean_reprojection_error()), rec.num_points3D(),
            len(parts), used, factor, note, seconds, used_model, model_note,
        )  # fmt: skip
    return report


def sfm_dataset(images_dir: str | Path, workspace: str | Path, *, masks: str | Path | None = None, **options):
    """Run :func:`run_sfm` and load the workspace it wrote: ``(Dataset, SfmReport)``.

    ``masks`` serves both steps (features kept on the object, then the dataset's silhouettes);
    ``options`` are :func:`run_sfm`'s (``matcher``, ``scale``, ``baseline``, ``threads``, ``overwrite``,
    ``progress``, ...). The dataset's ``meta["sfm"]`` holds the report's fields.
    """
    from ..io import load

    report = run_sfm(images_dir, workspace, masks=masks, **options)
    ds = load(report.workspace, masks=masks)
    ds.meta["sfm"] = report.as_dict()
    return ds, report
