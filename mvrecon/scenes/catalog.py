"""The synthetic scene catalogue: TOML specs in the top-level ``scenes/`` folder.

A spec names an object (shape and its parameters), a solid texture, an optional
backdrop, a camera rig and rendering options; :func:`build_scene` renders it into a
:class:`~mvrecon.dataset.Dataset` with exact ground truth (depth, masks, mesh) and
:func:`write_scene` saves that in the native format.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import trimesh
from tqdm import tqdm

from ..dataset import Dataset, View
from ..errors import InputError
from .random_dots import random_dots_dataset
from .render import Renderer, Surface
from .rigs import make_rig
from .shapes import make_shape, plane_mesh


def scenes_dir() -> Path:
    """Folder of scene specs: ``$MVRECON_SCENES`` or the checkout's ``scenes/``."""
    env = os.environ.get("MVRECON_SCENES")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "scenes"


def list_scenes() -> dict[str, dict]:
    """All scene specs by name, sorted."""
    d = scenes_dir()
    if not d.is_dir():
        raise InputError(f"scene folder {d} not found; set MVRECON_SCENES to the folder of scene .toml files")
    out = {}
    for f in sorted(d.glob("*.toml")):
        try:
            spec = tomllib.loads(f.read_text())
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"{f}: invalid TOML ({e})") from None
        out[spec.get("name", f.stem)] = spec
    return out


def get_spec(name: str) -> dict:
    """The spec of scene ``name`` (or of a ``.toml`` file path)."""
    p = Path(name)
    if p.suffix == ".toml" and p.is_file():
        return tomllib.loads(p.read_text())
    specs = list_scenes()
    if name not in specs:
        raise InputError(f"unknown scene {name!r}; `mvrecon scene --list` shows: {', '.join(specs)}")
    return specs[name]


def _apply_overrides(spec: dict, overrides: dict | None) -> dict:
    spec = {k: dict(v) if isinstance(v, dict) else v for k, v in spec.items()}
    for key, val in (overrides or {}).items():
        section, _, field = key.rpartition(".")
        tgt = spec.setdefault(section, {}) if section else spec
        tgt[field] = val
    return spec


def build_scene(name_or_spec: str | dict, overrides: dict | None = None, progress: bool = False):
    """Render a scene.

    Parameters
    ----------
    name_or_spec : str or dict
        Catalogue name, ``.toml`` path, or a spec dict.
    overrides : dict, optional
        ``{"rig.views": 8, "rig.width": 160, ...}`` (dotted keys into the spec).

    Returns
    -------
    ds : Dataset
        Views with image, mask, depth; ``ds.bbox`` from the scene; ``ds.meta["scene"]`` the spec.
    mesh : trimesh.Trimesh
        Ground-truth surface (everything the cameras can see, object and backdrop).
    """
    spec = get_spec(name_or_spec) if isinstance(name_or_spec, str) else name_or_spec
    spec = _apply_overrides(spec, overrides)
    if spec.get("generator") == "random_dots":
        ds, mesh = random_dots_dataset(**spec.get("params", {}))
        ds.meta["scene"] = spec
        return ds, mesh
    shape = make_shape(spec["object"])
    obj_mesh = shape.mesh()
    surfaces = [Surface(obj_mesh, spec.get("texture", {"kind": "noise"}), True, shape.kind == "sphere")]
    if "backdrop" in spec:
        b = spec["backdrop"]
        bm = plane_mesh(b["center"], b["normal"], float(b.get("size", 6.0)))
        surfaces.append(Surface(bm, b.get("texture", spec.get("texture", {})), False, False))
    r = spec.get("render", {})
    renderer = Renderer(
        surfaces,
        light=r.get("light", (0.4, -0.3, 0.85)),
        ambient=r.get("ambient", 0.35),
        background=r.get("background", 0.0),
        supersample=r.get("supersample", 2),
        specular=r.get("specular", 0.0),
        shininess=r.get("shininess", 40.0),
    )
    cams = make_rig(spec.get("rig", {}))
    # Camera effects: a per-view exposure gain (log-normal, sigma ``exposure_jitter``) and
    # additive Gaussian noise (sigma ``noise``, colour values), seeded, before 8-bit quantisation.
    rng = np.random.default_rng(int(r.get("seed", 0)))
    gains = np.exp(rng.normal(0.0, float(r.get("exposure_jitter", 0.0)), len(cams)))
    noise = float(r.get("noise", 0.0))
    # The later effects draw from a second stream, so that scenes without them render as before.
    fx_rng = np.random.default_rng([int(r.get("seed", 0)), 1])
    wb = np.exp(fx_rng.normal(0.0, float(r.get("white_balance_jitter", 0.0)), (len(cams), 3)))
    mask_error = spec.get("masks", {})
    views = []
    for i, cam in enumerate(tqdm(cams, desc=f"render {spec.get('name', 'scene')}", disable=not progress, unit="view")):
        img, mask, depth = renderer.render(cam)
        if gains[i] != 1.0 or noise > 0 or (wb[i] != 1.0).any():
            img = img * (gains[i] * wb[i]) + (rng.normal(0.0, noise, img.shape) if noise > 0 else 0.0)
            img = (np.round(np.clip(img, 0, 1) * 255) / 255).astype(np.float32)
        if mask_error:
            mask = imperfect_mask(mask, fx_rng, **mask_error)
        views.append(View(f"images/{i:03d}.png", cam, image=img, mask=mask, depth=depth))
    mesh = trimesh.util.concatenate([s.mesh for s in surfaces]) if len(surfaces) > 1 else obj_mesh
    lo, hi = shape.bounds if len(surfaces) == 1 else mesh.bounds
    box = spec.get("box", {})
    lo_pad, hi_pad = _scene_box(lo, hi, box, fx_rng, spec.get("rig", {}).get("kind", "turntable") == "turntable")
    ds = Dataset(
        views,
        bbox=(lo_pad, hi_pad),
        bbox_source="file (scene spec)" + (", loose" if box.get("loose", 0) > 0 else ""),
        format="memory",
        mask_source="rendered, with boundary errors" if mask_error else "rendered (exact)",
    )
    ds.meta["scene"] = spec
    ds.meta["exposure_gains"] = gains.tolist()
    return ds, mesh


def _scene_box(lo, hi, box: dict, rng: np.random.Generator, turntable: bool):
    """The box a scene declares: padded by ``pad`` (share of the object's largest extent, 0.05) on
    every side, plus with ``loose`` a random extra share up to ``loose`` per side, as the hand-measured
    boxes of real captures are. A turntable box stands on the object's floor, loose or not: no camera
    sees below the object, so volume there could only be kept by every method (the turntable's top
    is the one bound a user always knows)."""
    ext = float(np.max(hi - lo))
    extra = rng.uniform(0.0, float(box.get("loose", 0.0)), (2, 3)) if box.get("loose", 0) > 0 else np.zeros((2, 3))
    pad = float(box.get("pad", 0.05))
    lo_pad = lo - (pad + extra[0]) * ext
    hi_pad = hi + (pad + extra[1]) * ext
    if turntable:
        lo_pad[2] = lo[2]
    return lo_pad, hi_pad


def imperfect_mask(
    mask: np.ndarray, rng: np.random.Generator, error: float = 1.5, bias: float = 0.5, scale: float = 8.0
) -> np.ndarray:
    """A mask with the boundary errors of a real segmentation: the exact mask's boundary moved by a
    smooth random offset (pixels; Gaussian field of correlation length ``scale``, standard deviation
    ``error``) plus ``bias`` (positive grows the mask: matting tools tend to include a rim of
    background)."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    if not mask.any() or mask.all():
        return mask
    sd = distance_transform_edt(mask) - distance_transform_edt(~mask)
    field = gaussian_filter(rng.normal(size=mask.shape), scale)
    field *= error / max(float(field.std()), 1e-12)
    return sd + field + bias > 0


def write_scene(
    name: str,
    out: str | Path,
    *,
    overwrite: bool = False,
    overrides: dict | None = None,
    progress: bool = True,
    format: str = "native",
) -> Path:
    """Render scene ``name`` and save it (``format``: ``native`` or ``middlebury``, see
    :func:`mvrecon.io.native.save_dataset`) with ``ground_truth/mesh.ply``."""
    from ..io.native import save_dataset

    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError(f"{out} exists; pass --overwrite to replace it")
    ds, mesh = build_scene(name, overrides, progress=progress)
    with tempfile.TemporaryDirectory() as tmp:
        mp = Path(tmp) / "mesh.ply"
        mesh.export(mp)
        return save_dataset(ds, out, overwrite=overwrite, extra={"mesh": mp}, format=format)


def scene_shape(ds: Dataset):
    """The analytic shape of a synthetic dataset's object (for inside tests), or None."""
    spec = ds.meta.get("scene")
    if not spec or "object" not in spec:
        return None
    return make_shape(spec["object"])


def ground_truth_mesh(ds: Dataset) -> trimesh.Trimesh | None:
    """The ground-truth mesh of a dataset written by :func:`write_scene`, or None."""
    p = ds.ground_truth.get("mesh")
    if p is None:
        return None
    return trimesh.load(p, force="mesh", process=False)
