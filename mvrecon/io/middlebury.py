"""Middlebury multi-view datasets (Seitz et al. 2006): ``*_par.txt`` folders.

The par file's first line is the view count, then one line per image:
``name k11..k33 r11..r33 t1 t2 t3`` with projection ``K [R | t]``, image origin at
the top-left pixel centre (used as given). Masks come from ``masks/`` when present,
else from the dataset authors' threshold recipe; ``*_good_silhouette_images.txt``
marks the views whose silhouettes are reliable; the bounding box is parsed from
README.txt.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from ..camera import ROTATION_WARN, Camera, orthonormalize
from ..dataset import Dataset, View
from ..errors import DatasetError, InputError
from .images import image_size, read_image, warn_unused_alpha
from .masks import MaskRecipe, mask_loader, masks_from_folder
from .paths import inside

_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_BOX = re.compile(
    rf"bounding\s+box.*?\(\s*({_FLOAT})[\s,]+({_FLOAT})[\s,]+({_FLOAT})\s*\)\s*"
    rf"(?:and|to|-)?\s*\(\s*({_FLOAT})[\s,]+({_FLOAT})[\s,]+({_FLOAT})\s*\)",
    re.IGNORECASE | re.DOTALL,
)


def find_par_file(folder: Path) -> Path | None:
    """The ``*_par.txt`` file in ``folder`` (None when there is none)."""
    pars = sorted(folder.glob("*_par.txt"))
    if len(pars) > 1:
        raise DatasetError(f"{folder}: several par files ({', '.join(p.name for p in pars)}); pass one of them")
    return pars[0] if pars else None


def parse_par(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray, int]]:
    """Parse a par file into ``(name, K, R, t, line_number)`` tuples (R not yet orthonormalised)."""
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")  # utf-8-sig: a byte-order mark is dropped
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read par file ({e})") from None
    # blank lines and whole-line '#' comments are skipped (line numbers stay the file's)
    lines = [
        (i + 1, ln.strip()) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise DatasetError(f"{path}: empty par file")
    try:
        count = int(lines[0][1])
    except ValueError:
        raise DatasetError(
            f"{path}:{lines[0][0]}: first line must be the view count, got {lines[0][1][:40]!r}"
        ) from None
    entries = lines[1:]
    if count != len(entries) or count <= 0:
        raise DatasetError(f"{path}: header says {count} views but the file has {len(entries)} camera lines")
    out = []
    for lineno, ln in entries:
        parts = ln.split()
        if len(parts) != 22:
            raise DatasetError(f"{path}:{lineno}: expected an image name and 21 numbers, got {len(parts)} fields")
        try:
            nums = np.array([float(x) for x in parts[1:]])
        except ValueError:
            raise DatasetError(f"{path}:{lineno}: camera line has a field that is not a number") from None
        if not np.all(np.isfinite(nums)):
            raise DatasetError(f"{path}:{lineno}: camera line has non-finite numbers (nan/inf)")
        out.append((parts[0], nums[:9].reshape(3, 3), nums[9:18].reshape(3, 3), nums[18:21], lineno))
    return out


def _read_text(path: Path) -> str:
    """The file's text ("" when it cannot be read)."""
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def parse_readme_bbox(path: str | Path):
    """Bounding box ``(min_xyz, max_xyz)`` from a Middlebury README.txt, or None."""
    return _bbox_in(_read_text(Path(path)))


def _bbox_in(text: str):
    m = _BOX.search(text)
    if not m:
        return None
    v = np.array([float(x) for x in m.groups()])
    lo, hi = np.minimum(v[:3], v[3:]), np.maximum(v[:3], v[3:])
    return (lo, hi) if np.all(hi > lo) else None


#: The silhouette recipe's steps as a Middlebury README states them ("thresholded at 0.19 (where
#: color values range from 0 to 1)", "dilated by 10 pixels", "eroded by 7 pixels").
_RECIPE = {
    "threshold": re.compile(rf"threshold(?:ed)?\s+(?:at|of)\s+({_FLOAT})", re.IGNORECASE),
    "dilate": re.compile(rf"dilat(?:ed|e|ion)\s+by\s+({_FLOAT})\s*(?:pixels?|px)", re.IGNORECASE),
    "erode": re.compile(rf"erod(?:ed|e)\s+by\s+({_FLOAT})\s*(?:pixels?|px)", re.IGNORECASE),
}


def parse_readme_recipe(path: str | Path) -> dict[str, float]:
    """The silhouette recipe's threshold (in 0..1) and dilate / erode radii (pixels) that a
    Middlebury README.txt states; the steps it does not state (or states implausibly) are left out.

    A threshold above 1 is read as 8-bit (divided by 255) when it is at most 255.
    """
    return _recipe_in(_read_text(Path(path)))


def _recipe_in(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for key, pattern in _RECIPE.items():
        m = pattern.search(text)
        if not m:
            continue
        v = float(m.group(1))
        if key == "threshold" and 1 < v <= 255:
            v /= 255.0
        if (key == "threshold" and 0 < v < 1) or (key != "threshold" and 0 <= v <= 100):
            out[key] = v
    return out


def load_middlebury(
    path: str | Path,
    *,
    masks: str | Path | None = None,
    mask_threshold: float | None = None,
    mask_dilate: float | None = None,
    mask_erode: float | None = None,
) -> Dataset:
    """Load a Middlebury multi-view folder (or its ``*_par.txt`` file).

    Parameters
    ----------
    path : path
        The folder holding ``*_par.txt`` and the images, or the par file.
    masks : path, optional
        Folder of mask images named like the views; wins over ``masks/`` and the recipe.
    mask_threshold, mask_dilate, mask_erode : float, optional
        The threshold recipe used when no mask folder exists (see :class:`MaskRecipe`). Each one not
        given is the value the folder's README.txt states for it (the dataset authors' recipe:
        :func:`parse_readme_recipe`), else :class:`MaskRecipe`'s default (0.19, 10, 7: the
        Middlebury dino's recipe).
    """
    path = Path(path)
    par = path if path.is_file() else find_par_file(path)
    if par is None:
        raise DatasetError(f"{path}: no *_par.txt file")
    root = par.parent
    entries = parse_par(par)
    readme_text = _read_text(root / "README.txt")  # read once: the recipe and the box
    stated = _recipe_in(readme_text)
    given = {"threshold": mask_threshold, "dilate": mask_dilate, "erode": mask_erode}
    recipe = MaskRecipe(**{**stated, **{k: v for k, v in given.items() if v is not None}})
    from_readme = [k for k in ("threshold", "dilate", "erode") if k in stated and given[k] is None]
    names = [e[0] for e in entries]
    good_files = sorted(root.glob("*_good_silhouette_images.txt"))
    good = _good_views(good_files[0], names) if good_files else None
    mask_dir = Path(masks) if masks is not None else (root / "masks" if (root / "masks").is_dir() else None)
    mask_paths = None
    if masks is not None:
        mask_paths = masks_from_folder(mask_dir, names)
    elif mask_dir is not None:
        try:
            mask_paths = masks_from_folder(mask_dir, names, label=f"{mask_dir} (found beside the par file)")
        except InputError as e:
            # a masks/ folder that was not asked for and fits no view: the recipe, not a refusal
            warnings.warn(f"{e}; using the threshold recipe instead", stacklevel=2)
            mask_dir = None
    if mask_dir is not None:
        mask_source = f"{mask_dir} folder"
    else:
        note = ""
        if from_readme:
            *first, last = from_readme
            note = f"{', '.join(first)} and {last}" if first else last
            note += " as README.txt states"
        mask_source = recipe.describe(note)

    views = []
    worst = 0.0
    off_centre = None
    for i, (name, K, R, t, lineno) in enumerate(entries):
        where = f"{par}:{lineno}"
        img_path = inside(root, name, where)
        if not img_path.is_file():
            raise DatasetError(f"{where}: image {name} not found in {root}")
        w, h = image_size(img_path)
        try:
            R, err = orthonormalize(R, where)
            cam = Camera(K, R, t, w, h)
        except InputError as e:
            msg = str(e)
            raise DatasetError(msg if msg.startswith(where) else f"{where}: {msg}") from None
        worst = max(worst, err)
        _check_principal_point(cam, where)
        if off_centre is None and not (0.25 <= cam.K[0, 2] / w <= 0.75 and 0.25 <= cam.K[1, 2] / h <= 0.75):
            off_centre = (where, name, w, h, cam.K[0, 2], cam.K[1, 2])
        image = _image_loader(img_path)
        if mask_paths is not None:
            mask = mask_loader(mask_paths[i]) if mask_paths[i] is not None else None
        else:
            mask = _recipe_loader(img_path, recipe)
        reliable = good is None or name in good
        views.append(View(name, cam, image=image, mask=mask, mask_reliable=reliable))
    if worst > ROTATION_WARN:
        warnings.warn(f"{par}: rotations were off by up to {worst:.2g}; re-orthonormalised", stacklevel=2)
    if off_centre is not None:
        # a par file holds no image size: an image resized after calibration shows as a principal
        # point far from its centre
        where, name, w, h, cx, cy = off_centre
        warnings.warn(
            f"{where}: principal point ({cx:.1f}, {cy:.1f}) lies outside the central half of {name} ({w}x{h}); "
            "if the image was resized after calibration, scale K with it",
            stacklevel=2,
        )
    warn_unused_alpha([root / v.name for v in views], root)
    ds = Dataset(views, root=root, format="middlebury", mask_source=mask_source)
    box = _bbox_in(readme_text)
    if box is not None:
        ds.set_bbox(box, "file (README.txt)")
    ds.meta["par_file"] = par.name
    if mask_dir is None:
        # the recipe's silhouettes are wider than what passes its threshold by dilate - erode pixels,
        # on purpose: the photo methods take that margin off their starting hull (carving.prepare)
        ds.meta["mask_recipe"] = {"threshold": recipe.threshold, "dilate": recipe.dilate, "erode": recipe.erode}
    if good is not None:
        ds.meta["good_silhouettes"] = good_files[0].name
    return ds


def _good_views(path: Path, names: list[str]) -> set[str]:
    """The views a ``*_good_silhouette_images.txt`` lists, matched by name or by the name without its
    extension (lists that leave it out); warns when some listed names match no view, and when none
    does (no view's silhouette then counts as reliable)."""
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    listed = {ln.strip() for ln in text.splitlines() if ln.strip()}

    def bare(n: str) -> str:
        return str(Path(n).with_suffix(""))

    keys = {bare(n) for n in listed} | listed
    good = {n for n in names if n in keys or bare(n) in keys}
    found = good | {bare(g) for g in good}
    unmatched = sum(n not in found and bare(n) not in found for n in listed)
    if listed and not good:
        warnings.warn(
            f"{path}: none of its {len(listed)} names is a view of the par file (e.g. {sorted(listed)[0]!r}); "
            "no silhouette counts as reliable",
            stacklevel=3,
        )
    elif unmatched > 0:
        warnings.warn(f"{path}: {unmatched} listed names match no view of the par file", stacklevel=3)
    return good


def _check_principal_point(cam: Camera, where: str) -> None:
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    if not (-cam.width <= cx <= 2 * cam.width and -cam.height <= cy <= 2 * cam.height):
        raise DatasetError(
            f"{where}: principal point ({cx:.1f}, {cy:.1f}) is far outside the {cam.width}x{cam.height} "
            "image; the calibration does not belong to this image size"
        )


def _image_loader(p: Path):
    return lambda: read_image(p)


def _recipe_loader(p: Path, recipe: MaskRecipe):
    return lambda: recipe(read_image(p))


def detect(p: Path) -> bool:
    """Whether ``p`` is a Middlebury multi-view dataset (a ``*_par.txt`` or a folder with one)."""
    return p.name.endswith("_par.txt") if p.is_file() else find_par_file(p) is not None


load = load_middlebury


def read_calib(path: str | Path) -> dict:
    """Middlebury 2014 stereo ``calib.txt``: ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``doffs``, ``baseline``.

    Returns
    -------
    dict
        ``K`` (3, 3) of the left camera, ``doffs`` (pixels: x-difference of the principal points)
        and ``baseline`` (the file's units, mm in Middlebury's).
    """
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise DatasetError(f"{path}: cannot read calibration ({e.strerror})") from None
    vals = {}
    for line in text.splitlines():
        key, sep, val = line.partition("=")
        if sep:
            vals[key.strip()] = val.strip()
    try:
        nums = [float(x) for x in re.findall(r"[-+0-9.eE]+", vals["cam0"])]
        K = np.array(nums[:9]).reshape(3, 3)
        doffs = float(vals.get("doffs", 0))
        baseline = float(vals["baseline"])
    except (KeyError, ValueError, IndexError):
        raise DatasetError(
            f"{path}: expected cam0=[...], doffs=..., baseline=... (Middlebury 2014 calib.txt)"
        ) from None
    return {"K": K, "doffs": doffs, "baseline": baseline}


def save_middlebury(
    ds: Dataset,
    directory: str | Path,
    *,
    overwrite: bool = False,
    name: str = "scene",
    masks: bool = True,
    extra: dict | None = None,
) -> Path:
    """Write ``ds`` as a Middlebury multi-view folder (atomically: built aside, then renamed).

    ``<name>_par.txt`` (the view count, then ``image k11..k33 r11..r33 t1 t2 t3`` per view, numbers
    written in full precision), the images as 8-bit ``<name>NNNN.png``, the box in ``README.txt``
    in the sentence :func:`parse_readme_bbox` reads, and, with ``masks``, a ``masks/`` folder of the
    views' masks and ``<name>_good_silhouette_images.txt`` listing the views whose masks are
    reliable (without ``masks``, loading falls back to the threshold recipe, as for the
    published datasets). ``extra``: files copied in as ``ground_truth/<key><suffix>`` (the loader
    ignores them).
    """
    import shutil

    from .atomic import atomic_dir
    from .images import write_image

    if not re.fullmatch(r"[A-Za-z0-9_-]+", name):
        raise InputError(f"Middlebury dataset name must be letters, digits, '_' or '-' (got {name!r})")
    out = Path(directory)
    with atomic_dir(out, overwrite) as tmp:
        lines = [str(len(ds))]
        good = []
        masks = masks and any(v.has_mask for v in ds.views)
        if masks:
            (tmp / "masks").mkdir()
        for i, v in enumerate(ds.views):
            img = f"{name}{i + 1:04d}.png"
            write_image(tmp / img, np.clip(v.image, 0, 1))
            c = v.camera
            nums = [*c.K.ravel(), *c.R.ravel(), *c.t.ravel()]
            lines.append(" ".join([img, *(repr(float(x)) for x in nums)]))
            if masks and v.has_mask and v.mask is not None:
                write_image(tmp / "masks" / img, v.mask)
                if v.mask_reliable:
                    good.append(img)
            v.release()
        (tmp / f"{name}_par.txt").write_text("\n".join(lines) + "\n")
        if masks:
            # written even when empty: without the file every view's mask would count as reliable
            (tmp / f"{name}_good_silhouette_images.txt").write_text("".join(f"{g}\n" for g in good))
        if ds.bbox is not None:
            lo, hi = (np.asarray(b, float) for b in ds.bbox)
            fmt = " ".join
            (tmp / "README.txt").write_text(
                f"Written by mvrecon ({len(ds)} views).\n"
                f"The bounding box is ({fmt(repr(float(x)) for x in lo)}) to ({fmt(repr(float(x)) for x in hi)})\n"
            )
        files = {k: p for k, p in ds.ground_truth.items() if isinstance(p, Path) and p.is_file()}
        for key, path in {**files, **(extra or {})}.items():
            (tmp / "ground_truth").mkdir(exist_ok=True)
            shutil.copyfile(path, tmp / "ground_truth" / f"{key}{Path(path).suffix}")
    return out
